"""The CD-EKF of §3 (eq 15): convergence of J and B_v from wrong guesses.

Figures (2 kHz, a 4 Hz current sine of 0.2 A, white gyro noise of 2e-3 rad/s
per sample, i.e. a STIM300's 0.15 deg/sqrt(h); initial guesses J 50 % high,
B_v 50 % low):

- data of the simplified model of eq 14 (the EKF's own model): both axes of
  Table 2 within 1 % after 1 s of data, within 0.5 % at 4 s; the reported
  sigma shrinks and 3 sigma covers the error;
- data of the emulator's truth (exact 4.5 ms delay, gyro quantization): within
  2 % after 1 s (the first-order lag of eq 12 has a gain of 0.994 at 4 Hz
  where the delay has 1: J comes out about 0.6 % low, B_v within 1 %).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from controller.plant import AxisParameters, axis_plant_simplified
from identification.ekf import (
    AxisModel,
    EkfTuning,
    IdentificationResult,
    ParameterEKF,
    identify_axis,
    jacobian,
    state_derivative,
)
from identification.errors import IdentificationError
from rig.emulator.plant import AxisTruth, DiscreteTruth, GimbalTruth

T_S = 1 / 2000
AMPLITUDE_A = 0.2
FREQUENCY_HZ = 4.0
NOISE_STD_RAD_S = 2e-3
TABLE_2 = {"az": (0.1736, 1.15), "el": (0.063, 0.61)}


def sine(seconds: float) -> np.ndarray:
    t = np.arange(round(seconds / T_S)) * T_S
    return AMPLITUDE_A * np.sin(2 * np.pi * FREQUENCY_HZ * t)


def simulate_simplified(p: AxisParameters, u: np.ndarray, seed: int) -> np.ndarray:
    """Eq 14, discretized exactly (ZOH on u); y_k is the rate before u_k acts."""
    g = axis_plant_simplified(p)
    M = np.zeros((5, 5))
    M[:4, :4] = g.A * T_S
    M[:4, 4:] = g.B * T_S
    E = scipy.linalg.expm(M)
    Ad, Bd = E[:4, :4], E[:4, 4]
    x = np.zeros(4)
    y = np.empty(u.size)
    for k in range(u.size):
        y[k] = x[0]
        x = Ad @ x + Bd * u[k]
    return y + np.random.default_rng(seed).normal(0.0, NOISE_STD_RAD_S, u.size)


def simulate_truth(u: np.ndarray, seed: int) -> np.ndarray:
    """The emulator's truth (exact delay, quantized gyro, 0.15 deg/sqrt(h)); both axes get u."""
    truth = GimbalTruth(
        az=AxisTruth(gyro_arw_deg_sqrt_h=0.15),
        el=AxisTruth(J_kgm2=0.063, B_v_Nms=0.61, gyro_arw_deg_sqrt_h=0.15),
    )
    plant = DiscreteTruth(truth, T_S)
    rng = np.random.default_rng(seed)
    state = plant.initial_state()
    y = np.zeros(2)
    out = np.empty((u.size, 2))
    for k in range(u.size):
        out[k] = y
        state, step = plant.step(state, np.array([u[k], u[k]]), rng.normal(0.0, 1.0, 2) * plant.noise_std_rad_s)
        y = step.rate_rad_s
    return out


def at(result: IdentificationResult, seconds: float) -> int:
    return round(seconds / T_S) - 1


def relative_errors(r: IdentificationResult, k: int, J: float, B: float) -> tuple[float, float]:
    return abs(r.inertia_kgm2[k] / J - 1), abs(r.viscous_friction_Nms_per_rad[k] / B - 1)


@pytest.mark.parametrize("axis", ["az", "el"])
def test_converges_on_the_simplified_model_from_wrong_guesses(axis: str) -> None:
    J, B = TABLE_2[axis]
    p = AxisParameters(inertia_kgm2=J, viscous_friction_Nms_per_rad=B)
    u = sine(4.0)
    y = simulate_simplified(p, u, seed=11)
    r = identify_axis(AxisModel.from_axis_parameters(p), T_S, u, y, 1.5 * J, 0.5 * B)
    assert r.time_s.shape == r.inertia_kgm2.shape == (u.size,)
    e_J, e_B = relative_errors(r, at(r, 1.0), J, B)
    assert e_J < 0.01 and e_B < 0.01, (e_J, e_B)
    end = at(r, 4.0)
    e_J, e_B = relative_errors(r, end, J, B)
    assert e_J < 0.005 and e_B < 0.005, (e_J, e_B)
    # the start is far off: the filter did move
    assert abs(r.inertia_kgm2[0] / J - 1) > 0.4 and abs(r.viscous_friction_Nms_per_rad[0] / B - 1) > 0.4
    # sigma shrinks (start, 0.1 s, 1 s, end) and 3 sigma covers the error at the end
    for std in (r.inertia_std_kgm2, r.viscous_friction_std_Nms_per_rad):
        marks = std[[0, at(r, 0.1), at(r, 1.0), end]]
        assert np.all(np.diff(marks) < 0), marks
    assert abs(r.final_inertia_kgm2 - J) < 3 * r.final_inertia_std_kgm2
    assert abs(r.final_viscous_friction_Nms_per_rad - B) < 3 * r.final_viscous_friction_std_Nms_per_rad
    # the innovations are the measurement noise: the model explains the data
    assert np.std(r.innovation_rad_s[at(r, 1.0) :]) == pytest.approx(NOISE_STD_RAD_S, rel=0.05)


def test_converges_on_the_emulator_truth_with_its_exact_delay() -> None:
    u = sine(2.0)
    rates = simulate_truth(u, seed=5)
    for column, axis in enumerate(("az", "el")):
        J, B = TABLE_2[axis]
        r = identify_axis(AxisModel(), T_S, u, rates[:, column], 1.5 * J, 0.5 * B)
        for seconds in (1.0, 2.0):
            e_J, e_B = relative_errors(r, at(r, seconds), J, B)
            assert e_J < 0.02 and e_B < 0.02, (axis, seconds, e_J, e_B)
        # the lag of eq 12 has gain 0.994 at 4 Hz: J comes out a little low (0.3 to 1 %)
        assert 0.003 < 1 - r.final_inertia_kgm2 / J < 0.01


def test_jacobian_matches_finite_differences() -> None:
    model = AxisModel()
    x = np.array([0.3, -20.0, 0.25, 0.4, 0.2, 1.0])
    F = jacobian(x, model)
    num = np.empty((6, 6))
    for j in range(6):
        dx = np.zeros(6)
        dx[j] = 1e-6 * max(1.0, abs(x[j]))
        num[:, j] = (state_derivative(x + dx, 0.1, model) - state_derivative(x - dx, 0.1, model)) / (2 * dx[j])
    np.testing.assert_allclose(F, num, rtol=1e-6, atol=1e-6)


def test_the_torque_gain_is_Ka_Kt() -> None:
    # eq 15 as printed has K_t alone; the model uses K_a K_t of eq 11
    model = AxisModel(amplifier_gain_A_per_A=2.0, torque_constant_Nm_per_A=2.18)
    f = state_derivative(np.array([0.0, 0.0, 0.0, 1.0, 0.5, 1.0]), 0.0, model)
    assert f[2] == pytest.approx(2.0 * 2.18 / 0.5)


@pytest.mark.parametrize("J0", [0.0, -0.1, float("nan")])
def test_a_non_positive_initial_inertia_is_refused(J0: float) -> None:
    u = sine(0.01)
    with pytest.raises(IdentificationError, match="initial_inertia_kgm2 must be finite and > 0"):
        identify_axis(AxisModel(), T_S, u, u, J0, 1.0)
    with pytest.raises(ValueError):
        ParameterEKF(AxisModel(), T_S, J0, 1.0)


def test_mismatched_or_bad_arrays_are_refused() -> None:
    u = sine(0.01)
    with pytest.raises(IdentificationError, match="same length, got 20 and 19"):
        identify_axis(AxisModel(), T_S, u, u[:-1], 0.2, 1.0)
    with pytest.raises(IdentificationError, match="one-dimensional"):
        identify_axis(AxisModel(), T_S, u.reshape(2, 10), u.reshape(2, 10), 0.2, 1.0)
    bad = u.copy()
    bad[3] = np.nan
    with pytest.raises(IdentificationError, match="finite"):
        identify_axis(AxisModel(), T_S, u, bad, 0.2, 1.0)
    with pytest.raises(IdentificationError, match="substeps"):
        EkfTuning(substeps=0)
    with pytest.raises(IdentificationError, match="gyro_delay_s"):
        AxisModel(gyro_delay_s=0.0)
    assert issubclass(IdentificationError, ValueError)
