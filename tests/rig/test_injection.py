"""Sample-exact injection signals."""

import math

import numpy as np
import pytest

from rig.loop.injection import AxisInjection, Constant, Multisine, Samples, Sine, Zero

T_S = 1 / 2000


def take(signal, n):
    return np.array([signal.next_value() for _ in range(n)])


def test_sine_is_exact_on_the_sample_grid():
    y = take(Sine(0.3, 7.0, T_S, phase_rad=0.4), 1000)
    k = np.arange(1000)
    np.testing.assert_allclose(y, 0.3 * np.sin(2 * np.pi * 7.0 * k * T_S + 0.4), atol=1e-12)


def test_retune_keeps_the_phase_continuous():
    s = Sine(1.0, 5.0, T_S)
    before = take(s, 137)
    phase_at_switch = s.phase_rad
    s.retune(11.0, amplitude=0.5)
    after = take(s, 50)
    # the first new sample continues from the accumulated phase, no jump
    assert after[0] == pytest.approx(0.5 * math.sin(phase_at_switch), abs=1e-12)
    expected = 0.5 * np.sin(phase_at_switch + 2 * np.pi * 11.0 * T_S * np.arange(50))
    np.testing.assert_allclose(after, expected, atol=1e-12)
    assert before[-1] == pytest.approx(math.sin(2 * np.pi * 5.0 * 136 * T_S), abs=1e-12)


def test_sine_refuses_frequencies_at_or_above_nyquist():
    with pytest.raises(ValueError, match="Nyquist"):
        Sine(1.0, 1000.0, T_S)
    s = Sine(1.0, 10.0, T_S)
    with pytest.raises(ValueError, match="Nyquist"):
        s.retune(1500.0)


def test_multisine_is_the_sum_of_its_tones():
    m = Multisine([0.1, 0.2], [3.0, 40.0], T_S, phases_rad=[0.0, 1.0])
    k = np.arange(500)
    expected = 0.1 * np.sin(2 * np.pi * 3.0 * k * T_S) + 0.2 * np.sin(2 * np.pi * 40.0 * k * T_S + 1.0)
    np.testing.assert_allclose(take(m, 500), expected, atol=1e-12)
    with pytest.raises(ValueError, match="one amplitude per frequency"):
        Multisine([0.1], [3.0, 4.0], T_S)
    with pytest.raises(ValueError, match="Nyquist"):
        Multisine([0.1], [1000.0], T_S)


def test_samples_play_the_array_then_hold_the_after_value():
    assert take(Samples([1.0, 2.0, 3.0], after=-1.0), 5).tolist() == [1.0, 2.0, 3.0, -1.0, -1.0]
    assert take(Constant(0.25), 3).tolist() == [0.25] * 3
    assert take(Zero(), 2).tolist() == [0.0, 0.0]


def test_axis_injection_swaps_signals_between_samples():
    a = AxisInjection()
    assert a.disturbance.next_value() == 0.0 and a.reference.next_value() == 0.0
    a.set_disturbance(Constant(2.0))
    a.set_reference(Samples([5.0]))
    assert a.disturbance.next_value() == 2.0 and a.reference.next_value() == 5.0


def test_an_axis_is_active_while_any_of_its_signals_is_not_zero():
    """The cycle skips the six evaluations while both axes are inactive."""
    a = AxisInjection()
    assert a.active is False
    a.set_current(Constant(0.5))
    assert a.active is True
    a.disturbance = Sine(1e-3, 10.0, 5e-4)  # assigning is the same as set_disturbance
    a.set_current(Zero())
    assert a.active is True  # the disturbance is still there
    a.disturbance = Zero()
    assert a.active is False
    a.reference = Constant(0.0)  # a constant 0 is a signal in place, not Zero
    assert a.active is True
