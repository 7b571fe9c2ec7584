"""Robustness tests (eq 23–25), reduction and discretization (§7).

The peaks are checked against an independent computation: G(jw) and K(jw)
evaluated separately on a dense grid, S_o = (I + G K)^{-1} formed point by
point (or at z = e^{jwT} with the ZOH plant and the delay for the sampled
loop).
"""

import math

import control as ct
import numpy as np
import pytest

from controller.design import DesignSpec, run_design
from controller.reduction import balanced_truncation, tustin
from controller.robustness import RobustnessFigures, robustness_continuous, robustness_sampled
from controller.weights import Weights, performance_weight, uncertainty_weight

SPEC = DesignSpec()
PLANT = SPEC.plant()
W_E = performance_weight(Weights().performance)
W_1 = uncertainty_weight(Weights())


@pytest.fixture(scope="module")
def result():
    return run_design(SPEC)


def fr(sys, w):
    """(nw, p, m) frequency response; discrete systems at e^{jwT}."""
    z = np.exp(1j * w * sys.dt) if sys.isdtime() else 1j * w
    out = np.empty((len(w), sys.noutputs, sys.ninputs), complex)
    A, B, C, D = sys.A, sys.B, sys.C, sys.D
    n = A.shape[0]
    for i, zi in enumerate(z):
        out[i] = C @ np.linalg.solve(zi * np.eye(n) - A, B) + D if n else D
    return out


def dense_curves(G, K, w, delay_samples=0):
    g, k = fr(G, w), fr(K, w)
    if delay_samples:
        g = g * np.exp(-1j * w * K.dt * delay_samples)[:, None, None]
    eye = np.eye(2)
    S = np.linalg.inv(eye + g @ k)
    T = eye - S
    ws = np.linalg.svd(fr(W_E, w) @ S, compute_uv=False)[:, 0]
    wt = np.linalg.svd(fr(W_1, w) @ T, compute_uv=False)[:, 0]
    return ws, wt


def rel(a, b):
    return abs(a - b) / abs(b)


@pytest.mark.slow
def test_continuous_peaks_agree_with_a_dense_grid(result):
    K = result.full.controller
    f = result.figures_full
    w = np.concatenate([np.logspace(-2, 5, 20000), 2 * math.pi * np.linspace(0.5, 20, 20000)])
    ws, wt = dense_curves(PLANT, K, w)
    assert rel(f.nominal_performance_peak, ws.max()) < 1e-3
    assert rel(f.robust_stability_peak, wt.max()) < 1e-3
    assert rel(f.robust_performance_peak, (ws + wt).max()) < 1e-3
    # a finer grid can only find a larger value: the routine is not below it
    assert f.nominal_performance_peak >= ws.max() * (1 - 1e-9)
    assert f.robust_performance_peak >= (ws + wt).max() * (1 - 1e-9)
    assert rel(f.robust_performance_peak_hz, w[np.argmax(ws + wt)] / (2 * math.pi)) < 0.05


@pytest.mark.slow
def test_sampled_loop_peaks_agree_with_a_dense_grid(result):
    K = result.discrete
    f = result.figures_discrete
    w = np.logspace(-2, math.log10(math.pi / K.dt), 40000)
    Gd = ct.sample_system(PLANT, K.dt, method="zoh")
    ws, wt = dense_curves(Gd, K, w, delay_samples=SPEC.computation_delay_samples)
    assert rel(f.nominal_performance_peak, ws.max()) < 1e-3
    assert rel(f.robust_stability_peak, wt.max()) < 1e-3
    assert rel(f.robust_performance_peak, (ws + wt).max()) < 1e-3


def test_unstable_loop_is_reported_unstable_never_as_a_finite_peak(result):
    positive_feedback = -30.0 * result.full.controller
    f = robustness_continuous(PLANT, positive_feedback, W_E, W_1)
    assert f == RobustnessFigures.unstable()
    assert not f.closed_loop_stable and not f.passes
    assert math.isinf(f.nominal_performance_peak) and math.isinf(f.robust_performance_peak)
    assert f.to_json()["robust_performance_peak"] is None
    # the sampled loop too: 20 samples of delay destabilize it
    g = robustness_sampled(PLANT, result.discrete, 20, W_E, W_1)
    assert not g.closed_loop_stable and math.isinf(g.robust_stability_peak)


def test_balanced_truncation_to_12_changes_rp_by_less_than_one_percent(result):
    assert result.full.controller.nstates == 14
    assert result.reduced.nstates == 12
    change = abs(result.figures_reduced.robust_performance_peak / result.figures_full.robust_performance_peak - 1)
    assert change < 0.01
    # error bound: ||K14 - K12||_inf <= 2 (sum of the two discarded HSVs)
    w = np.logspace(-2, 5, 4000)
    err = np.linalg.svd(fr(result.full.controller, w) - fr(result.reduced, w), compute_uv=False)[:, 0]
    assert err.max() <= 2 * result.hankel_singular_values[12:].sum() * (1 + 1e-6)


def test_discrete_12th_order_controller_at_2khz_with_one_sample_delay(result):
    f = result.figures_discrete
    assert result.discrete.dt == pytest.approx(1 / 2000)
    assert result.discrete.nstates == 12
    assert f.closed_loop_stable
    assert f.nominal_performance_peak < 1.0 and f.robust_stability_peak < 1.0
    report = result.report()
    by_rate = report["discretization_by_rate_hz"]
    assert set(by_rate) == {"1000", "2000"}
    # the cost grows as the rate falls: about +0.01 at 2 kHz, +0.04 at 1 kHz
    assert 0.0 < by_rate["2000"]["robust_performance_cost"] < by_rate["1000"]["robust_performance_cost"]
    assert by_rate["2000"]["robust_performance_peak"] == pytest.approx(1.00, abs=0.01)
    assert by_rate["1000"]["robust_performance_peak"] == pytest.approx(1.03, abs=0.01)


def test_tustin_prewarp_matches_the_continuous_response_exactly_at_the_prewarp_frequency(result):
    K = result.reduced
    f_p = 100.0
    Kd = tustin(K, 1 / 2000, prewarp_hz=f_p)
    w = np.array([2 * math.pi * f_p])
    np.testing.assert_allclose(fr(Kd, w), fr(K, w), rtol=1e-9)
    plain = tustin(K, 1 / 2000)
    assert np.abs(fr(plain, w) - fr(K, w)).max() > 1e-6 * np.abs(fr(K, w)).max()


def test_balanced_truncation_refuses_discrete_and_unstable_systems(result):
    from controller.errors import DesignError

    with pytest.raises(DesignError, match="continuous"):
        balanced_truncation(result.discrete, 10)
    with pytest.raises(DesignError, match="unstable"):
        balanced_truncation(ct.ss([[1.0]], [[1.0]], [[1.0]], [[0.0]]), 1)
    with pytest.raises(DesignError, match="reduced order"):
        balanced_truncation(result.full.controller, 15)


def test_a_response_comes_in_the_order_of_the_frequencies_asked_for(result):
    # python-control answers on sorted frequencies; data measured on a
    # descending or unsorted grid must still line up with its weights
    w = np.array([2 * np.pi * 100.0, 2 * np.pi * 1.0, 2 * np.pi * 5.0, 2 * np.pi * 1.0, 2 * np.pi * 400.0])
    from controller.robustness import response

    for sys in (W_E, result.discrete):
        got = np.moveaxis(response(sys, w), -1, 0)
        np.testing.assert_allclose(got, fr(sys, w), rtol=1e-10, atol=1e-12)
