"""Frequency-shaped LQG/LTR synthesis (§2, §5) pinned to the paper's results."""

import numpy as np
import pytest
import scipy.linalg as la

from controller.design import DesignSpec
from controller.lqg_ltr import StateWeight, augment, kalman_gain, sweep_rho, synthesize
from controller.robustness import robustness_continuous
from controller.weights import Weights, performance_weight, uncertainty_weight

SPEC = DesignSpec()
PLANT = SPEC.plant()
WEIGHTS = Weights()
W_E = performance_weight(WEIGHTS.performance)
W_1 = uncertainty_weight(WEIGHTS)


def figures(design, rho, **kw):
    shaping = performance_weight(WEIGHTS.shaping(design))
    d = synthesize(PLANT, shaping, rho, **kw)
    return d, robustness_continuous(PLANT, d.controller, W_E, W_1)


def test_augmented_plant_and_controller_have_order_14():
    d, _ = figures(2, 1e-4)
    assert d.augmented.n_states == 14
    assert d.controller.nstates == 14
    assert (d.controller.ninputs, d.controller.noutputs) == (2, 2)


def test_kalman_gain_with_cross_covariance_matches_the_decorrelated_problem():
    # Independent route: remove the correlation by A' = A - N V^-1 C,
    # W' = W - N V^-1 N^T, solve the ordinary filter Riccati equation.
    aug = augment(PLANT, performance_weight(WEIGHTS.shaping(2)))
    V = np.eye(2) + aug.D_d @ aug.D_d.T
    N = aug.Gamma @ aug.D_d.T
    W = aug.Gamma @ aug.Gamma.T
    Vi = np.linalg.inv(V)
    A1 = aug.A - N @ Vi @ aug.C
    W1 = W - N @ Vi @ N.T
    P = la.solve_continuous_are(A1.T, aug.C.T, W1, V)
    expected = (P @ aug.C.T + N) @ Vi
    L = kalman_gain(aug)
    np.testing.assert_allclose(L, expected, rtol=1e-6, atol=1e-9 * np.abs(expected).max())
    # and the filter is stable
    assert np.all(np.linalg.eigvals(aug.A - L @ aug.C).real < 0)


def test_kalman_gain_solves_the_filter_riccati_equation_with_cross_term():
    # A P + P A^T - (P C^T + N) V^-1 (P C^T + N)^T + W = 0 and L = (P C^T + N) V^-1
    aug = augment(PLANT, performance_weight(WEIGHTS.shaping(2)))
    V = np.eye(2) + aug.D_d @ aug.D_d.T
    N = aug.Gamma @ aug.D_d.T
    W = aug.Gamma @ aug.Gamma.T
    L = kalman_gain(aug)
    P = la.solve_continuous_are(aug.A.T, aug.C.T, W, V, s=N)
    gain_term = L @ V  # = P C^T + N
    np.testing.assert_allclose(gain_term, P @ aug.C.T + N, rtol=1e-8, atol=1e-10 * np.abs(gain_term).max())
    residual = aug.A @ P + P @ aug.A.T - gain_term @ np.linalg.inv(V) @ gain_term.T + W
    assert np.abs(residual).max() < 1e-9 * np.abs(W).max()


@pytest.mark.parametrize("rho", [1e-3, 1e-4, 1e-6, 1e-8])
def test_design1_does_not_recover(rho):
    _, f = figures(1, rho)
    assert f.closed_loop_stable
    assert f.nominal_performance_peak > 1.0


def test_design2_meets_nominal_performance_and_robust_stability_for_both_rho():
    for rho in (1e-3, 1e-4):
        _, f = figures(2, rho)
        assert f.closed_loop_stable
        assert f.nominal_performance_peak < 1.0
        assert f.robust_stability_peak < 1.0


def test_design2_robust_performance_is_very_close_to_one_at_rho_1e4_and_fails_at_1e3():
    _, f4 = figures(2, 1e-4)
    _, f3 = figures(2, 1e-3)
    assert 0.95 <= f4.robust_performance_peak <= 1.02
    assert f3.robust_performance_peak > 1.0
    # the figures this reading of design 2 gives (continuous, full order)
    assert f4.nominal_performance_peak == pytest.approx(0.8288, abs=5e-4)
    assert f4.robust_stability_peak == pytest.approx(0.4660, abs=5e-4)
    assert f4.robust_performance_peak == pytest.approx(0.9911, abs=5e-4)


def test_lowering_rho_lowers_np_and_raises_rs():
    _, f3 = figures(2, 1e-3)
    _, f4 = figures(2, 1e-4)
    assert f4.nominal_performance_peak < f3.nominal_performance_peak
    assert f4.robust_stability_peak > f3.robust_stability_peak


def test_open_loop_approaches_the_kalman_loop_as_rho_falls():
    designs = sweep_rho(PLANT, performance_weight(WEIGHTS.shaping(2)), [1e-3, 1e-6, 1e-9])
    w = 2 * np.pi * np.array([1.0, 5.0, 20.0])  # below the plant's NMP zeros
    target = np.asarray(designs[0].kalman_loop(1j * w))
    errors = []
    for d in designs:
        loop = np.asarray((PLANT * d.controller)(1j * w))
        errors.append(np.max(np.abs(loop - target) / np.abs(target[0, 0])))
    assert errors[0] > errors[1] > errors[2]


def test_measurement_intensity_moves_the_filter_loop():
    aug = augment(PLANT, performance_weight(WEIGHTS.shaping(2)))
    assert np.linalg.norm(kalman_gain(aug, 0.1)) > np.linalg.norm(kalman_gain(aug, 1.0))


def test_identity_state_weight_is_available_and_stabilizes():
    _, f = figures(2, 1e-4, state_weight=StateWeight.IDENTITY)
    # Q = I weighs this realization's states, not the output: at the paper's
    # rho it gives almost no feedback (S_o ~ 1, so NP ~ 1/epsilon at dc).
    assert f.closed_loop_stable
    assert f.nominal_performance_peak > 10.0


def test_rho_must_be_positive():
    from controller.errors import DesignError

    with pytest.raises(DesignError, match="rho must be > 0"):
        figures(2, 0.0)
