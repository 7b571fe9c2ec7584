"""The truth model alone: frequency response, step, delay, nonlinear paths."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rig.emulator.plant import AxisTruth, BaseMotion, DiscreteTruth, GimbalTruth, Resonance
from tests.emulator.test_emulator_analytic import AZ, EL, zoh_sampled, zoh_sampled_nominal

FS_HZ = 2000.0
T_S = 1 / FS_HZ
N_PERIOD = 4000  # 0.5 Hz resolution
TONES_HZ = np.array([0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 31.5, 63.0, 125.0, 200.0, 300.0, 400.0])


def multisine(n: int, amplitude_A: float = 0.3, seed: int = 1) -> np.ndarray:
    """Periodic (N_PERIOD) multisine at TONES_HZ, random phases."""
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, TONES_HZ.size)
    k = np.arange(n)[:, None]
    return amplitude_A * np.sum(np.sin(2 * np.pi * TONES_HZ * k * T_S + ph), axis=1)


def simulate(model: DiscreteTruth, u_az: np.ndarray, u_el: np.ndarray) -> np.ndarray:
    """y[k] = gyro rates at time kT (y[0] = 0) for inputs held over [kT, (k+1)T)."""
    state = model.initial_state()
    y = np.zeros((u_az.size, 2))
    for k in range(u_az.size - 1):
        state, out = model.step(state, np.array([u_az[k], u_el[k]]))
        y[k + 1] = out.rate_rad_s
    return y


def measured_response(u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Response at TONES_HZ from the last full period."""
    bins = np.rint(TONES_HZ * N_PERIOD * T_S).astype(int)
    U = np.fft.rfft(u[-N_PERIOD:])[bins]
    Y = np.fft.rfft(y[-N_PERIOD:])[bins]
    return Y / U


def db_deg(ratio: np.ndarray) -> tuple[float, float]:
    return (
        float(np.max(np.abs(20 * np.log10(np.abs(ratio))))),
        float(np.max(np.abs(np.degrees(np.angle(ratio))))),
    )


@pytest.fixture(scope="module")
def exact_run() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    truth = GimbalTruth(
        az=AxisTruth(gyro_quantization_deg_s=None),
        el=AxisTruth(inertia_kgm2=EL[0], viscous_friction_Nms_per_rad=EL[1], gyro_quantization_deg_s=None),
    )
    model = DiscreteTruth(truth, T_S, substeps=4)
    n = 3 * N_PERIOD + 1
    u_az, u_el = multisine(n, seed=1), multisine(n, seed=2)
    y = simulate(model, u_az, u_el)
    return u_az[:-1], u_el[:-1], y[:-1]


def test_frequency_response_is_the_exact_zoh_sampled_truth(exact_run) -> None:  # type: ignore[no-untyped-def]
    u_az, u_el, y = exact_run
    for u, yy, (J, B) in ((u_az, y[:, 0], AZ), (u_el, y[:, 1], EL)):
        ratio = measured_response(u, yy) / zoh_sampled(TONES_HZ, J, B, T_S)
        gain_db, phase_deg = db_deg(ratio)
        assert gain_db < 1e-4 and phase_deg < 1e-3, (gain_db, phase_deg)


def pade_error(f_Hz: np.ndarray, d: float = 4.5e-3) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude [dB] and phase [deg] of e^{-jωd} / Padé(jω): 0 dB, the phase error."""
    w = 2 * np.pi * f_Hz
    pade_phase = np.unwrap(-2 * np.arctan2(w * d / 2, 1 - (w * d) ** 2 / 12))
    return np.zeros_like(w), np.degrees(-w * d - pade_phase)


def test_the_truth_differs_from_the_nominal_pade_model_by_the_pade_error(exact_run) -> None:  # type: ignore[no-untyped-def]
    u_az, u_el, y = exact_run
    for u, yy, par in ((u_az, y[:, 0], AZ), (u_el, y[:, 1], EL)):
        ratio = measured_response(u, yy) / zoh_sampled_nominal(TONES_HZ, *par, T_S)
        _, err_deg = pade_error(TONES_HZ)
        # below 100 Hz aliasing is negligible and the difference IS the Padé error
        low = TONES_HZ < 100
        assert np.max(np.abs(20 * np.log10(np.abs(ratio[low])))) < 0.01
        diff_deg = np.degrees(np.angle(ratio * np.exp(-1j * np.radians(err_deg))))
        assert np.max(np.abs(diff_deg[low])) < 0.05
        # the figure: 0.0 deg at 4 Hz (the identification frequency), huge at 400 Hz
        assert abs(err_deg[TONES_HZ == 4.0][0]) < 0.01
        assert abs(err_deg[-1]) > 100


def test_step_shows_dc_gain_time_constant_and_delay() -> None:
    model = DiscreteTruth(GimbalTruth(), T_S, substeps=4)
    n = 6000
    y = simulate(model, np.ones(n), np.ones(n))
    lsb = np.deg2rad(2**-14)
    for col, (J, B) in enumerate((AZ, EL)):
        gain = 2.0 * 2.18 / B
        assert abs(y[-1, col] - gain) < 2 * lsb
        # nothing before the delay (9 samples), something right after it
        assert np.all(y[:10, col] == 0.0) and y[10, col] > 0.0
        # log-linear fit of the settling after the gyro transient: slope = -B/J
        t = np.arange(n) * T_S
        sel = (t > 0.03) & (t < 0.0045 + 3 * J / B)
        slope = np.polyfit(t[sel], np.log(1 - y[sel, col] / gain), 1)[0]
        assert abs(-1 / slope - J / B) / (J / B) < 2e-3


def test_fractional_delay_is_exact() -> None:
    d = 4.61e-3  # 36.88 internal steps
    az = AxisTruth(delay_s=d, gyro_quantization_deg_s=None)
    model = DiscreteTruth(GimbalTruth(az=az), T_S, substeps=4)
    n = 3 * N_PERIOD + 1
    u = multisine(n)
    y = simulate(model, u, np.zeros(n))
    ratio = measured_response(u[:-1], y[:-1, 0]) / zoh_sampled(TONES_HZ, *AZ, T_S, delay_s=d)
    gain_db, phase_deg = db_deg(ratio)
    assert gain_db < 1e-4 and phase_deg < 1e-3


@pytest.mark.slow
def test_substep_path_equals_lifted_path_and_friction_slows_the_axis() -> None:
    far = AxisTruth(travel_limits_rad=(-1e9, 1e9))  # forces the per-substep path
    lifted = DiscreteTruth(GimbalTruth(), T_S)
    explicit = DiscreteTruth(GimbalTruth(az=far), T_S)
    assert lifted.lifted and not explicit.lifted
    u = multisine(2000)
    assert np.allclose(simulate(lifted, u, u), simulate(explicit, u, u), atol=1e-12)
    rough = DiscreteTruth(GimbalTruth(az=AxisTruth(coulomb_Nm=1.0)), T_S)
    y = simulate(rough, np.ones(4000), np.zeros(4000))
    assert abs(y[-1, 0] - (2 * 2.18 - 1.0) / 1.15) < 1e-3
    # a command below breakaway does not move the axis
    y = simulate(rough, np.full(2000, 0.2), np.zeros(2000))
    assert np.max(np.abs(y[:, 0])) < 1e-3


@pytest.mark.slow
def test_saturation_travel_limits_resonance_coupling_and_base_motion() -> None:
    sat = DiscreteTruth(GimbalTruth(az=AxisTruth(current_limit_A=1.0)), T_S)
    assert abs(simulate(sat, np.ones(8000), np.zeros(8000))[-1, 0] - 2.18 / 1.15) < 1e-4
    stop = DiscreteTruth(
        GimbalTruth(el=replace(GimbalTruth().el, travel_limits_rad=(-0.1, 0.1))), T_S
    )
    state = stop.initial_state()
    for _ in range(2000):
        state, out = stop.step(state, np.array([0.0, 1.0]))
    assert stop.angle_rad(state)[1] == pytest.approx(0.1) and abs(out.rate_rad_s[1]) < 1e-4
    res = Resonance(frequency_Hz=150.0, damping=0.05, peak_gain=5.0)
    peaky = DiscreteTruth(
        GimbalTruth(az=AxisTruth(resonance=res, gyro_quantization_deg_s=None)), T_S
    )
    k = np.arange(3 * N_PERIOD)
    for f, expect in ((150.0, 5.0), (1.0, 1.0)):
        u = 0.1 * np.sin(2 * np.pi * f * k * T_S)
        y = simulate(peaky, u, u)[:, 0]
        bin_ = int(f * N_PERIOD * T_S)
        H = np.fft.rfft(y[-N_PERIOD:])[bin_] / np.fft.rfft(u[-N_PERIOD:])[bin_]
        assert abs(H) / abs(zoh_sampled(np.array([f]), *AZ, T_S)[0]) == pytest.approx(
            expect, rel=2e-2
        )
    coupled = DiscreteTruth(GimbalTruth(coupling_el_from_az=0.1), T_S)
    y = simulate(coupled, np.ones(6000), np.zeros(6000))
    assert y[-1, 1] == pytest.approx(0.1 * 2 * 2.18 / 0.61, rel=1e-4)
    # base motion is an output disturbance seen through the gyro: 1 Hz, 0.01 rad/s
    moving = DiscreteTruth(GimbalTruth(base=BaseMotion(tones_az=((1.0, 0.01, 0.0),))), T_S)
    y = simulate(moving, np.zeros(4000), np.zeros(4000))[:, 0]
    assert np.max(np.abs(y[2000:])) == pytest.approx(0.01, rel=1e-3)
    spec = BaseMotion.from_spectrum([1.0, 2.0, 3.0], [1e-4, 1e-4, 1e-4], [0.0, 0.0, 0.0])
    assert sum(a * a / 2 for _, a, _ in spec.tones_az) == pytest.approx(3e-4)


@pytest.mark.slow
def test_the_in_place_stepper_follows_the_pure_step() -> None:
    """The emulator's stepper (delay line and base tones in one product) is the same model."""
    base = BaseMotion(tones_az=((1.0, 0.01, 0.3), (37.0, 0.002, 1.0)), tones_el=((5.0, 0.02, 0.0),))
    odd = GimbalTruth(
        az=AxisTruth(current_limit_A=0.5, gyro_bias_rad_s=0.01, delay_s=4.33e-3),
        el=AxisTruth(delay_s=1e-4, amplifier_bandwidth_Hz=500.0, gyro_quantization_deg_s=None),
        coupling_el_from_az=0.1,
        base=base,
    )
    rng = np.random.default_rng(3)
    for truth in (GimbalTruth(), GimbalTruth(base=base), odd):
        model = DiscreteTruth(truth, T_S)
        state, stepper = model.initial_state(), model.stepper()
        u = 0.3 * rng.standard_normal((3000, 2))  # 1.5 s: past one phasor resync
        for k in range(u.shape[0]):
            noise = 1e-4 * rng.standard_normal(2) if k % 2 else None
            state, out = model.step(state, u[k], noise)
            rate = stepper.step(float(u[k, 0]), float(u[k, 1]), noise)
            assert np.allclose(rate, out.rate_rad_s, rtol=0.0, atol=1e-12)
        snap = stepper.state()
        assert snap.k == state.k
        assert np.allclose(snap.x, state.x, rtol=0.0, atol=1e-12)
        assert np.array_equal(snap.history_A, state.history_A)
