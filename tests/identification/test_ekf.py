"""The CD-EKF of §3, sample by sample: convergence, its two discretizations, its updates.

Figures (2 kHz, a 4 Hz current sine of 0.2 A, white gyro noise of 2e-3 rad/s
per sample; initial guesses J 50 % high, B_v 50 % low):

- data of the simplified model of eq 14 (the EKF's own model): both axes of
  Table 2 within 1 % after 1 s of data, within 0.5 % at 4 s; the reported
  sigma shrinks and 3 sigma covers the error;
- the exact discretization and the RK4 reference on the same data of the
  emulator's truth agree to a small fraction of sigma, the measurement
  update written out and filterpy's to rounding.

The accuracy against the emulator's truth (exact delay, STIM300 noise) over
the guesses and models is in test_identification_truth.py.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from controller.plant import AZIMUTH, AxisParameters, axis_plant_simplified
from identification.ekf import (
    N_STATES,
    AxisModel,
    Discretization,
    EkfTuning,
    MeasurementUpdate,
    ParameterEKF,
    jacobian,
    state_derivative,
)
from identification.errors import FilterDivergedError, IdentificationError
from identification.model import DelayModel, ModelStructure, Parameterization
from identification.online import IdentificationResult, identify_axis
from tests.identification.truth import T_S, measured_rates, sine

NOISE_STD_RAD_S = 2e-3
TABLE_2 = {"az": (0.1736, 1.15), "el": (0.063, 0.61)}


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


def at(seconds: float) -> int:
    return round(seconds / T_S) - 1


def relative_errors(r: IdentificationResult, k: int, J: float, B: float) -> tuple[float, float]:
    return abs(r.inertia_kgm2[k] / J - 1), abs(r.viscous_friction_Nms_per_rad[k] / B - 1)


@pytest.mark.slow
@pytest.mark.parametrize("axis", ["az", "el"])
def test_converges_on_the_simplified_model_from_wrong_guesses(axis: str) -> None:
    J, B = TABLE_2[axis]
    p = dataclasses.replace(AZIMUTH, inertia_kgm2=J, viscous_friction_Nms_per_rad=B)
    u = sine(4.0, amplitude_A=0.2)
    y = simulate_simplified(p, u, seed=11)
    r = identify_axis(AxisModel.from_axis_parameters(p), T_S, u, y, 1.5 * J, 0.5 * B)
    assert r.time_s.shape == r.inertia_kgm2.shape == (u.size,)
    e_J, e_B = relative_errors(r, at(1.0), J, B)
    assert e_J < 0.01 and e_B < 0.01, (e_J, e_B)
    end = at(4.0)
    e_J, e_B = relative_errors(r, end, J, B)
    assert e_J < 0.005 and e_B < 0.005, (e_J, e_B)
    # the start is far off: the filter did move
    assert abs(r.inertia_kgm2[0] / J - 1) > 0.4 and abs(r.viscous_friction_Nms_per_rad[0] / B - 1) > 0.4
    # sigma shrinks (start, 0.1 s, 1 s, end) and 3 sigma covers the error at the end
    for std in (r.inertia_std_kgm2, r.viscous_friction_std_Nms_per_rad):
        marks = std[[0, at(0.1), at(1.0), end]]
        assert np.all(np.diff(marks) < 0), marks
    assert abs(r.final_inertia_kgm2 - J) < 3 * r.final_inertia_std_kgm2
    assert abs(r.final_viscous_friction_Nms_per_rad - B) < 3 * r.final_viscous_friction_std_Nms_per_rad
    # the innovations are the measurement noise: the model explains the data
    assert np.std(r.innovation_rad_s[at(1.0) :]) == pytest.approx(NOISE_STD_RAD_S, rel=0.05)
    assert r.consistency is not None and r.consistency.verdict.value == "adequate"


def run(structure: ModelStructure, tuning: EkfTuning, u: np.ndarray, y: np.ndarray) -> ParameterEKF:
    ekf = ParameterEKF(AxisModel(), T_S, 0.5 * 0.1736, 2 * 1.15, tuning, initial_rate_rad_s=float(y[0]), structure=structure)
    for uk, yk in zip(u, y, strict=True):
        ekf.step(uk, yk)
    return ekf


@pytest.mark.parametrize(
    "structure",
    [ModelStructure(), ModelStructure(DelayModel.PADE2), ModelStructure(DelayModel.SAMPLES, coulomb=True)],
    ids=lambda s: s.label,
)
@pytest.mark.slow
def test_the_exact_discretization_and_the_rk4_reference_agree(structure: ModelStructure) -> None:
    u = sine(1.0)
    y = measured_rates(u, seed=4)
    exact = run(structure, EkfTuning(), u, y)
    rk4 = run(structure, EkfTuning(discretization=Discretization.RK4), u, y)
    v_e, c_e = exact.parameters()
    v_r, c_r = rk4.parameters()
    s_e, s_r = np.sqrt(np.diag(c_e)), np.sqrt(np.diag(c_r))
    # the same estimate to a fraction of its sigma, the same sigma within 2 %
    assert np.all(np.abs(v_e - v_r) < 0.2 * s_r), ((v_e - v_r) / s_r)
    np.testing.assert_allclose(s_e, s_r, rtol=0.02)


@pytest.mark.parametrize("structure", [ModelStructure(d, c) for d in DelayModel for c in (False, True)], ids=lambda s: s.label)
def test_one_exact_step_of_the_mean_is_rk4_in_the_limit(structure: ModelStructure) -> None:
    # with the parameters held, f is linear in the dynamic states and the input:
    # the exact step is RK4's limit (the Coulomb term is linearized locally, so
    # there only to second order); the covariances are compared on whole runs
    # (the exact and the RK4 filter on the same data, above)
    out = {}
    for disc, substeps in ((Discretization.EXACT, 1), (Discretization.RK4, 64)):
        tuning = EkfTuning(discretization=disc, substeps=substeps)
        ekf = ParameterEKF(AxisModel(), T_S, 0.2, 1.0, tuning, initial_rate_rad_s=0.4, initial_current_A=0.3, structure=structure, initial_coulomb_Nm=0.1)
        ekf.predict(0.5)
        out[disc] = ekf.x
    np.testing.assert_allclose(out[Discretization.EXACT], out[Discretization.RK4], rtol=1e-8, atol=1e-12)


@pytest.mark.slow
def test_the_written_out_update_is_filterpys() -> None:
    u = sine(0.2)
    y = measured_rates(u, seed=2)
    a = run(ModelStructure(), EkfTuning(hold_parameters_until_rate_std=0.0), u, y)
    b = run(ModelStructure(), EkfTuning(hold_parameters_until_rate_std=0.0, update=MeasurementUpdate.FILTERPY), u, y)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-7, atol=1e-12 * np.abs(a.P).max())


def test_the_parameters_are_held_until_the_motion_stands_out_of_the_noise() -> None:
    u = sine(0.1)
    y = measured_rates(u, seed=3)
    ekf = ParameterEKF(AxisModel(), T_S, 0.1, 2.0, EkfTuning(), initial_rate_rad_s=float(y[0]))
    theta0 = ekf.theta_view.copy()
    released = -1
    for k, (uk, yk) in enumerate(zip(u, y, strict=True)):
        ekf.step(uk, yk)
        if ekf.parameters_released_at < 0:
            np.testing.assert_array_equal(ekf.theta_view, theta0)
        elif released < 0:
            released = k
    # 10 sigma of the noise: |y - y0| first above 2e-2 rad/s
    first = int(np.argmax(np.abs(y - y[0]) >= 10 * 2e-3))
    assert released == first == ekf.parameters_released_at
    assert 0.005 < first * T_S < 0.03


@pytest.mark.slow
def test_the_papers_coordinates_still_converge_from_a_mild_guess() -> None:
    # eq 15 as printed (x5 = J, x6 = B_v), with the projection onto the bounds
    u = sine(2.0)
    y = measured_rates(u, seed=5)
    tuning = EkfTuning(parameterization=Parameterization.PHYSICAL)
    r = identify_axis(AxisModel(), T_S, u, y, 1.5 * 0.1736, 0.5 * 1.15, tuning)
    assert abs(r.final_inertia_kgm2 / 0.1736 - 1) < 0.01
    assert abs(r.final_viscous_friction_Nms_per_rad / 1.15 - 1) < 0.01
    ekf = ParameterEKF(AxisModel(), T_S, 0.2, 1.0, tuning)
    assert ekf.x.size == N_STATES and ekf.theta_view.tolist() == [0.2, 1.0]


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


def test_mismatched_or_bad_arrays_and_settings_are_refused() -> None:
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
    with pytest.raises(IdentificationError, match=r"discretization must be a Discretization \(exact, rk4\), got 'exact'"):
        EkfTuning(discretization="exact")  # type: ignore[arg-type]
    with pytest.raises(IdentificationError, match="delay must be a DelayModel"):
        ModelStructure(delay="lag")  # type: ignore[arg-type]
    with pytest.raises(IdentificationError, match="initial_coulomb_Nm must be finite and >= 0"):
        ParameterEKF(AxisModel(), T_S, 0.2, 1.0, structure=ModelStructure(coulomb=True), initial_coulomb_Nm=-0.1)
    assert issubclass(IdentificationError, ValueError)


@pytest.mark.slow
def test_a_reversed_axis_diverges_and_is_never_a_result() -> None:
    # the gyro (or the current) with the wrong sign: the filter wants J < 0
    u = sine(1.0)
    y = measured_rates(u, seed=1)
    for parameterization in Parameterization:
        with pytest.raises(FilterDivergedError, match=r"diverged: J stayed outside|lost track at sample"):
            identify_axis(AxisModel(), T_S, u, -y, 0.1736, 1.15, EkfTuning(parameterization=parameterization))
    assert issubclass(FilterDivergedError, IdentificationError) and issubclass(FilterDivergedError, ArithmeticError)


def test_a_non_finite_state_is_a_divergence() -> None:
    ekf = ParameterEKF(AxisModel(), T_S, 0.2, 1.0)
    ekf.step(0.1, 0.0)
    ekf.check()
    ekf._P[0, 0] = np.nan  # what a numerical blow-up leaves
    with pytest.raises(FilterDivergedError, match="non-finite state or covariance"):
        ekf.check()
    with pytest.raises(FilterDivergedError, match="innovation variance nan"):
        ekf.update(0.0)
