"""The delay-aware design: discrete LQG/LTR on the held, delayed plant, its
truncation, its tuning, and the figures it reaches on the sampled-data loop.

Independent checks: python-control's ``dlqr`` for the regulator, the
decorrelated filter Riccati equation, the separation principle for the
loop's poles, the bilinear map for the Hankel singular values, and a dense
grid built from python-control's ZOH plant and e^{-j w k T} for the peaks.
"""

import dataclasses
import math

import control as ct
import numpy as np
import pytest
import scipy.linalg as la

from controller.delay_aware import DesignMethod, SampledRpOnGrid
from controller.design import DesignSpec, run_design
from controller.discrete_lqg_ltr import (
    discrete_kalman_gains,
    discrete_regulator_gain,
    synthesize_discrete,
)
from controller.errors import DesignError
from controller.lqg_ltr import augment
from controller.reduction import (
    balanced_truncation_discrete,
    hankel_singular_values,
    inverse_tustin,
    tustin,
)
from controller.robustness import response
from controller.sampled_data import LoopDelay, held_plant
from controller.weights import Weights, performance_weight, uncertainty_weight

SPEC = DesignSpec(sample_rate_hz=1000.0, method=DesignMethod.DELAY_AWARE)
PLANT = SPEC.plant()
T_S = SPEC.sample_time_s
W_E = performance_weight(Weights().performance)
W_1 = uncertainty_weight(Weights())
SHAPING_D = tustin(ct.ss(performance_weight(Weights().shaping(2))), T_S)
PLANT_D = held_plant(PLANT, T_S, LoopDelay(1))


@pytest.fixture(scope="module")
def result_1khz():
    return run_design(SPEC)


@pytest.fixture(scope="module")
def synthesis():
    return synthesize_discrete(PLANT_D, SHAPING_D, 1e-4, 0.4)


def test_the_discrete_regulator_is_python_controls_dlqr(synthesis) -> None:
    aug = synthesis.augmented
    K_ct, _, _ = ct.dlqr(aug.A, aug.B, aug.C.T @ aug.C, 1e-4 * np.eye(2))
    # slycot's solution solves the DARE to about 1e-9 (relative residual), scipy's to 1e-14
    np.testing.assert_allclose(synthesis.regulator_gain, K_ct, rtol=1e-4, atol=1e-7 * np.abs(K_ct).max())


def test_the_discrete_kalman_filter_matches_the_decorrelated_problem() -> None:
    # Independent route: x+ = (A - N V^-1 C) x + ... removes the correlation;
    # the ordinary filter DARE then has W' = W - N V^-1 N^T.
    aug = augment(PLANT_D, SHAPING_D)
    V = 0.4 * np.eye(2) + aug.D_d @ aug.D_d.T
    N = aug.Gamma @ aug.D_d.T
    Vi = np.linalg.inv(V)
    A1 = aug.A - N @ Vi @ aug.C
    W1 = aug.Gamma @ aug.Gamma.T - N @ Vi @ N.T
    P = la.solve_discrete_are(A1.T, aug.C.T, W1, V)
    R_e = aug.C @ P @ aug.C.T + V
    L_expected = (aug.A @ P @ aug.C.T + N) @ np.linalg.inv(R_e)
    L, M = discrete_kalman_gains(aug, 0.4)
    np.testing.assert_allclose(L, L_expected, rtol=1e-6, atol=1e-9 * np.abs(L_expected).max())
    np.testing.assert_allclose(M, P @ aug.C.T @ np.linalg.inv(R_e), rtol=1e-6, atol=1e-12)
    assert np.max(np.abs(np.linalg.eigvals(aug.A - L @ aug.C))) < 1.0


def test_the_loop_poles_are_the_regulators_and_the_filters(synthesis) -> None:
    """Separation: controller and held plant close to eig(A - B K) and
    eig(A - L C) of the augmented model, less the shaping filter's poles
    (they are the disturbance model's, not the loop's)."""
    aug = synthesis.augmented
    L, K = synthesis.kalman_gain, synthesis.regulator_gain
    loop = ct.feedback(PLANT_D * synthesis.controller, np.eye(2))
    got = np.sort_complex(np.linalg.eigvals(loop.A))
    regulator = list(np.linalg.eigvals(aug.A - aug.B @ K))
    for p in np.linalg.eigvals(SHAPING_D.A):
        regulator.pop(int(np.argmin(np.abs(np.array(regulator) - p))))
    expected = np.sort_complex(np.r_[regulator, np.linalg.eigvals(aug.A - L @ aug.C)])
    assert got.size == expected.size == PLANT_D.nstates + synthesis.controller.nstates
    dist = [np.min(np.abs(expected - g)) for g in got]
    assert max(dist) < 1e-5


def test_discrete_balanced_truncation_keeps_the_hankel_singular_values_of_the_bilinear_map(synthesis) -> None:
    K = synthesis.controller
    hsv_d = hankel_singular_values(K)
    hsv_c = hankel_singular_values(inverse_tustin(K))
    np.testing.assert_allclose(hsv_d, hsv_c, rtol=1e-5, atol=1e-9 * hsv_d[0])
    K12 = balanced_truncation_discrete(K, 12)
    assert K12.nstates == 12 and K12.isdtime() and K12.dt == K.dt
    w = np.geomspace(0.1, math.pi / T_S, 3000)
    err = np.linalg.svd(np.moveaxis(response(K, w) - response(K12, w), -1, 0), compute_uv=False)[:, 0]
    assert err.max() <= 2 * hsv_d[12:].sum() * (1 + 1e-6)
    assert err.max() > 0.0


def test_inverse_tustin_is_undone_by_tustin(synthesis) -> None:
    K = synthesis.controller
    back = tustin(inverse_tustin(K), T_S)
    w = np.geomspace(0.1, math.pi / T_S * 0.99, 400)
    g = response(K, w)
    np.testing.assert_allclose(response(back, w), g, rtol=1e-7, atol=1e-7 * np.abs(g).max())


def test_what_cannot_be_done_is_refused_with_the_reason(synthesis) -> None:
    with pytest.raises(DesignError, match="discrete system"):
        balanced_truncation_discrete(inverse_tustin(synthesis.controller), 12)
    with pytest.raises(DesignError, match="poles on or outside"):
        balanced_truncation_discrete(ct.ss([[1.5]], [[1.0]], [[1.0]], [[0.0]], T_S), 1)
    with pytest.raises(DesignError, match="z = -1"):
        inverse_tustin(ct.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], T_S))
    with pytest.raises(DesignError, match=r"rho must be > 0, got 0\.0"):
        discrete_regulator_gain(synthesis.augmented, 0.0)
    with pytest.raises(DesignError, match="one sample time"):
        synthesize_discrete(PLANT_D, performance_weight(Weights().shaping(2)), 1e-4)


def dense_sampled_curves(K: ct.StateSpace, delay_samples: int, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """sigma(W_e S_o) and sigma(W_1 T_o) of the sampled loop, point by point,
    from python-control's ZOH plant and e^{-j w k T} (not held_plant)."""
    Gd = ct.sample_system(PLANT, K.dt, method="zoh")
    g = np.moveaxis(response(Gd, w), -1, 0) * np.exp(-1j * w * K.dt * delay_samples)[:, None, None]
    k = np.moveaxis(response(K, w), -1, 0)
    S = np.linalg.inv(np.eye(2) + g @ k)
    T = np.eye(2) - S
    ws = np.linalg.svd(np.moveaxis(response(W_E, w), -1, 0) @ S, compute_uv=False)[:, 0]
    wt = np.linalg.svd(np.moveaxis(response(W_1, w), -1, 0) @ T, compute_uv=False)[:, 0]
    return ws, wt


@pytest.mark.slow
def test_at_1_khz_with_one_sample_of_delay_it_passes_all_three_tests(result_1khz) -> None:
    f = result_1khz.figures_discrete
    assert f.closed_loop_stable
    assert f.nominal_performance_peak < 1.0
    assert f.robust_stability_peak < 1.0
    assert f.robust_performance_peak <= 1.0
    # the paper's method at the same rate and delay does not (RP 1.033)
    paper = run_design(dataclasses.replace(SPEC, method=DesignMethod.PAPER)).figures_discrete
    assert paper.robust_performance_peak > 1.02
    assert f.robust_performance_peak < paper.robust_performance_peak - 0.1
    # what runs is 12th order, discrete at 1 kHz
    assert result_1khz.discrete.nstates == 12 and result_1khz.discrete.dt == pytest.approx(1e-3)


@pytest.mark.slow
def test_the_sampled_data_peaks_agree_with_a_dense_grid(result_1khz) -> None:
    K, f = result_1khz.discrete, result_1khz.figures_discrete
    w = np.geomspace(1e-2, math.pi / K.dt, 40000)
    ws, wt = dense_sampled_curves(K, 1, w)
    for peak, dense in ((f.nominal_performance_peak, ws), (f.robust_stability_peak, wt), (f.robust_performance_peak, ws + wt)):
        assert abs(peak - dense.max()) / dense.max() < 1e-3
        assert peak >= dense.max() * (1 - 1e-9)  # the refinement is never below the grid


@pytest.mark.slow
def test_the_continuous_counterpart_peaks_agree_with_ab13dd_and_a_dense_grid(result_1khz) -> None:
    """The continuous loops (no hold, no delay) of the delay-aware controller:
    the figures come from ab13dd; a dense grid of G(jw) K(jw) agrees."""
    K, f = result_1khz.reduced, result_1khz.figures_reduced
    w = np.concatenate([np.geomspace(1e-2, 1e5, 20000), 2 * math.pi * np.linspace(50, 150, 20000)])
    g, k = (np.moveaxis(response(s, w), -1, 0) for s in (PLANT, K))
    S = np.linalg.inv(np.eye(2) + g @ k)
    ws = np.linalg.svd(np.moveaxis(response(W_E, w), -1, 0) @ S, compute_uv=False)[:, 0]
    wt = np.linalg.svd(np.moveaxis(response(W_1, w), -1, 0) @ (np.eye(2) - S), compute_uv=False)[:, 0]
    assert abs(f.nominal_performance_peak - ws.max()) / ws.max() < 1e-3
    assert abs(f.robust_stability_peak - wt.max()) / wt.max() < 1e-3
    # it counts on the delay: without it robust performance is lost
    assert f.robust_performance_peak > 1.0


def test_the_tuning_is_recorded_and_its_spec_reproduces_the_controller(result_1khz) -> None:
    t = result_1khz.tuning
    assert t is not None and (t.start_rho, t.start_measurement_intensity) == (1e-4, 1.0)
    assert 0 < t.evaluations <= 80
    assert result_1khz.spec.tune is False
    assert (result_1khz.spec.rho, result_1khz.spec.measurement_intensity) == (t.rho, t.measurement_intensity)
    # the grid objective is what the final figure says, to the grid's resolution
    assert t.rp_peak_on_grid == pytest.approx(result_1khz.figures_discrete.robust_performance_peak, rel=5e-3)
    again = run_design(result_1khz.spec)
    assert again.tuning is None
    np.testing.assert_array_equal(again.discrete.A, result_1khz.discrete.A)
    report = result_1khz.report()
    assert report["method"] == "delay-aware" and report["tuning"]["rho"] == t.rho


def test_untuned_with_the_papers_rho_and_v_it_is_no_better_than_the_paper() -> None:
    """Why the tuning: with rho = 1e-4 and V = 1 the LQG trade moves the RP
    peak to the low frequencies, and the peak is higher than the paper's."""
    f = run_design(dataclasses.replace(SPEC, tune=False)).figures_discrete
    assert f.robust_performance_peak > 1.05  # 1.088
    assert f.robust_performance_peak_hz < 3.0  # at 2 Hz, where W_e S_o is 0.93 (the paper's: 0.83)
    assert f.nominal_performance_peak > 0.9


def test_the_delay_aware_controller_is_tuned_to_its_delay(result_1khz) -> None:
    """Run with one sample less delay than designed, it loses robust performance."""
    objective_0 = SampledRpOnGrid(PLANT, T_S, LoopDelay(0), W_E, W_1)
    objective_1 = SampledRpOnGrid(PLANT, T_S, LoopDelay(1), W_E, W_1)
    assert objective_1.peak(result_1khz.discrete) <= 1.0 < objective_0.peak(result_1khz.discrete)


@pytest.mark.slow
def test_a_fractional_delay_is_designed_for_and_verified_with() -> None:
    spec = dataclasses.replace(SPEC, computation_delay_samples=0, computation_delay_fraction=0.4)
    r = run_design(spec)
    assert r.report()["computation_delay_fraction"] == 0.4
    assert r.figures_discrete.robust_performance_peak <= 1.0
    objective = SampledRpOnGrid(PLANT, T_S, LoopDelay(0, 0.4), W_E, W_1)
    assert objective.peak(r.discrete) == pytest.approx(r.figures_discrete.robust_performance_peak, rel=5e-3)


@pytest.mark.slow
def test_the_discrete_synthesis_beats_the_pade_of_hold_and_delay(result_1khz) -> None:
    """The two approaches, both tuned: discrete synthesis on the exact held
    plant against a Padé of hold + delay appended to the continuous plant."""
    pade = run_design(dataclasses.replace(SPEC, method=DesignMethod.PADE_HOLD_DELAY))
    assert pade.figures_discrete.closed_loop_stable
    assert pade.figures_discrete.robust_performance_peak < 1.0
    assert result_1khz.figures_discrete.robust_performance_peak < pade.figures_discrete.robust_performance_peak - 0.03
    assert pade.full_continuous.nstates == 18 and pade.discrete.nstates == 12
