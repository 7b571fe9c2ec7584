"""The run-time controller on its own: exact linear step, limits, anti-windup."""

import math
import tracemalloc

import numpy as np
import pytest

from controller.design import DesignSpec, run_design
from controller.errors import DesignError
from controller.runtime import AntiWindup, RuntimeController, StepForm, anti_windup_gain
from controller.scalar_step import MAX_COEFFICIENTS, scalar_form

T_S = 1 / 2000


@pytest.fixture(scope="module")
def kd():
    return run_design(DesignSpec()).discrete


def make(kd, limit=1e6, slew=np.inf, aw=AntiWindup.OBSERVER, form=StepForm.AUTO):
    return RuntimeController(kd.A, kd.B, kd.C, kd.D, T_S, limit, slew, aw, form)


def test_unsaturated_step_is_exactly_the_discrete_state_space(kd):
    rng = np.random.default_rng(1)
    e = rng.normal(0.0, 1e-3, size=(400, 2))
    c = make(kd)
    got = np.array([c.step(ek).copy() for ek in e])
    x = np.zeros(kd.nstates)
    expected = []
    for ek in e:
        expected.append(kd.C @ x + kd.D @ ek)
        x = kd.A @ x + kd.B @ ek
    np.testing.assert_allclose(got, np.array(expected), rtol=1e-12, atol=1e-15)
    assert not c.saturated.any()


def test_step_allocates_nothing(kd):
    c = make(kd)
    e = np.array([1e-3, -2e-3])
    for _ in range(10):
        c.step(e)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(2000):
        c.step(e)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 2048  # bytes, over 2000 steps: no per-call allocation that is kept


def test_output_is_clamped_and_flagged(kd):
    c = make(kd, limit=0.5)
    for _ in range(50):
        u = c.step(np.array([10.0, -10.0]))
    assert np.all(np.abs(u) <= 0.5)
    assert c.saturated.all()


def test_slew_limit_bounds_the_change_per_sample(kd):
    slew = 100.0  # A/s -> 0.05 A per sample
    c = make(kd, limit=4.0, slew=slew)
    prev = np.zeros(2)
    for k in range(200):
        u = c.step(np.array([1.0, -1.0]) if k < 100 else np.zeros(2)).copy()
        assert np.all(np.abs(u - prev) <= slew * T_S * (1 + 1e-12))
        prev = u


def test_anti_windup_gain_stabilizes_the_conditioned_controller(kd):
    H = anti_windup_gain(kd.A, kd.B, kd.C)
    assert np.max(np.abs(np.linalg.eigvals(kd.A - H @ kd.C))) < 1.0


def test_anti_windup_shortens_recovery_after_saturation(kd):
    """0.5 s of a rate error that saturates the current, then zero error:
    with the observer scheme the controller leaves saturation and settles
    sooner, and its state stays far smaller, than with none."""

    def run(aw):
        c = make(kd, limit=0.5, aw=aw)
        n_sat, n_after = int(0.5 / T_S), int(2.0 / T_S)
        peak_state = 0.0
        for _ in range(n_sat):
            c.step(np.array([0.5, 0.5]))
            peak_state = max(peak_state, float(np.linalg.norm(c.x)))
        saturated_after = 0
        for _ in range(n_after):
            c.step(np.zeros(2))
            saturated_after += int(c.saturated.any())
        return peak_state, saturated_after

    state_aw, sat_aw = run(AntiWindup.OBSERVER)
    state_none, sat_none = run(AntiWindup.NONE)
    assert state_aw < 0.2 * state_none
    assert sat_aw < 0.5 * sat_none


def test_reset_clears_state_and_history(kd):
    c = make(kd, limit=0.5)
    c.step(np.array([1.0, 1.0]))
    c.reset()
    assert not c.x.any() and not c.u_applied.any() and not c.saturated.any()


def test_bad_matrices_or_limits_are_refused(kd):
    with pytest.raises(DesignError, match="do not fit"):
        RuntimeController(kd.A, kd.B[:, :1], kd.C, kd.D, T_S, 1.0)
    with pytest.raises(DesignError, match="limits must be > 0"):
        RuntimeController(kd.A, kd.B, kd.C, kd.D, T_S, 0.0)


def sequential_step(M: np.ndarray, z: list[float]) -> list[float]:
    """Each row of M z summed left to right in Python floats: the order the step promises."""
    out = []
    for row in M.tolist():
        acc = row[0] * z[0]
        for m, v in zip(row[1:], z[1:], strict=True):
            acc = acc + m * v
        out.append(acc)
    return out


def test_the_step_sums_left_to_right_bit_for_bit_and_blas_would_not(kd):
    """The fixed order that the C export reproduces; a BLAS product differs
    in the last bits on the same numbers (the reason for the order)."""
    c = make(kd)
    M = np.block([[kd.C, kd.D], [kd.A, kd.B]])
    rng = np.random.default_rng(3)
    x = [0.0] * kd.nstates
    blas_differs = 0
    for _ in range(300):
        e = rng.normal(0.0, 1e-2, size=2)
        z = [*x, *e.tolist()]
        expected = sequential_step(M, z)
        u = c.step(e)
        assert u.tolist() == expected[:2]
        assert c.x.tolist() == expected[2:]
        blas_differs += int(not np.array_equal(M @ np.array(z), np.array(expected)))
        x = expected[2:]
    assert blas_differs > 0


def test_the_paper_controller_steps_in_its_scalar_form_by_default(kd):
    assert make(kd).form is StepForm.SCALAR
    assert make(kd, form=StepForm.ARRAYS).form is StepForm.ARRAYS


@pytest.mark.parametrize("form", [StepForm.SCALAR, StepForm.ARRAYS])
def test_both_forms_sum_left_to_right_bit_for_bit_through_clamp_slew_and_anti_windup(kd, form):
    """Each form against the sequential reference, with the limits and the
    anti-windup term (x+ += H du, H du's row summed left to right first) active."""
    c = make(kd, limit=0.3, slew=400.0, form=form)
    M = np.block([[kd.C, kd.D], [kd.A, kd.B]])
    H = c.H.tolist()
    rng = np.random.default_rng(7)
    x = [0.0] * kd.nstates
    lo, hi = [-400.0 * T_S] * 2, [400.0 * T_S] * 2  # the slew window around 0
    limited_steps = 0
    for _ in range(400):
        e = rng.normal(0.0, 0.5, size=2).tolist()
        z = [*x, *e]
        full = sequential_step(M, z)
        u, x_next = full[:2], full[2:]
        applied = [min(max(v, lo_i), hi_i) for v, lo_i, hi_i in zip(u, lo, hi, strict=True)]
        if applied != u:
            limited_steps += 1
            du = [a - v for a, v in zip(applied, u, strict=True)]
            x_next = [xj + sequential_step(np.array([row]), du)[0] for xj, row in zip(x_next, H, strict=True)]
        got = c.step_values(e)
        assert got == applied
        assert c.computed_values == u
        assert c.x.tolist() == x_next
        assert c.saturated_values == [a != v for a, v in zip(applied, u, strict=True)]
        lo = [max(a - 400.0 * T_S, -0.3) for a in applied]
        hi = [min(a + 400.0 * T_S, 0.3) for a in applied]
        x = x_next
    assert limited_steps > 50  # the anti-windup path ran


def test_step_and_step_values_agree(kd):
    a, b = make(kd, limit=0.5), make(kd, limit=0.5)
    rng = np.random.default_rng(5)
    for _ in range(200):
        e = rng.normal(0.0, 1.0, size=2)
        assert a.step(e).tolist() == b.step_values(e.tolist())
        assert a.saturated.tolist() == b.saturated_values
        assert a.u.tolist() == b.computed_values


@pytest.mark.parametrize("form", [StepForm.SCALAR, StepForm.ARRAYS])
def test_the_step_in_two_halves_is_the_whole_step_bit_for_bit(kd, form):
    """output_values before the command leaves, update_state after it (the
    cycle's order): the same currents and states as step_values, with the
    clamp, the slew limit and the anti-windup active; an update skipped is
    made up for by the next output_values, and reading x completes a step."""
    whole, halves = make(kd, limit=0.3, slew=400.0, form=form), make(kd, limit=0.3, slew=400.0, form=form)
    rng = np.random.default_rng(11)
    for k in range(400):
        e = rng.normal(0.0, 0.5, size=2).tolist()
        expected = list(whole.step_values(e))
        got = list(halves.output_values(list(e)))
        assert got == expected
        assert halves.computed_values == whole.computed_values
        assert halves.saturated_values == whole.saturated_values
        if k % 7 == 3:
            continue  # no update_state: the next output_values completes this step first
        if k % 11 == 5:
            assert halves.x.tolist() == whole.x.tolist()  # completes the step
        halves.update_state()
        halves.update_state()  # a second call is a no-op
        assert halves.x.tolist() == whole.x.tolist()


def test_the_first_output_of_a_zero_state_keeps_the_rows_signed_zeros():
    """u = C x + D e summed left to right from x = 0: with every coefficient of
    a row negative it is -0.0, at the first step and after a reset alike (the
    C export's bit pattern). The scalar form only: numpy's reduction in the
    array form starts from +0.0."""
    c = RuntimeController(0.5 * np.eye(2), np.eye(2), -np.eye(2), -np.eye(2), T_S, 1.0, form=StepForm.SCALAR)
    for _ in range(2):
        u = c.step_values([0.0, 0.0])
        assert [math.copysign(1.0, v) for v in u] == [-1.0, -1.0]
        assert [math.copysign(1.0, v) for v in c.computed_values] == [-1.0, -1.0]
        c.reset()


def test_a_nan_error_propagates_in_both_forms(kd):
    for form in (StepForm.SCALAR, StepForm.ARRAYS):
        c = make(kd, limit=0.5, form=form)
        out = c.step_values([float("nan"), 0.0])
        assert np.isnan(out).any()


def test_no_scalar_form_beyond_its_size_or_with_a_non_finite_coefficient(kd):
    n = 30  # (30 + 2) * (30 + 2) coefficients > MAX_COEFFICIENTS
    assert (n + 2) ** 2 > MAX_COEFFICIENTS
    A, B, C, D = 0.5 * np.eye(n), np.ones((n, 2)), np.ones((2, n)), np.zeros((2, 2))
    assert scalar_form(A, B, C, D, np.zeros((n, 2))) is None
    assert RuntimeController(A, B, C, D, T_S, 1.0, anti_windup=AntiWindup.NONE).form is StepForm.ARRAYS
    with pytest.raises(DesignError, match="no scalar form"):
        RuntimeController(A, B, C, D, T_S, 1.0, anti_windup=AntiWindup.NONE, form=StepForm.SCALAR)
    bad_A = kd.A.copy()
    bad_A[0, 0] = np.inf
    assert scalar_form(bad_A, kd.B, kd.C, kd.D, np.zeros((kd.nstates, 2))) is None
