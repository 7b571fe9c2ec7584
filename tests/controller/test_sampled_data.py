"""The held, delayed plant (modified z-transform) against independent routes:
python-control's ZOH with whole-sample delays, and a simulation on a finer
grid where the fractional delay is a whole number of fine steps."""

import math

import control as ct
import numpy as np
import pytest

from controller.design import DesignSpec
from controller.errors import DesignError
from controller.robustness import delay, response
from controller.sampled_data import LoopDelay, held_plant, hold_and_delay_pade

PLANT = DesignSpec().plant()
T_S = 1e-3


@pytest.mark.parametrize("samples", [0, 1, 2])
def test_whole_sample_delays_are_python_controls_zoh_times_z_to_the_minus_k(samples: int) -> None:
    ours = held_plant(PLANT, T_S, LoopDelay(samples))
    theirs = ct.sample_system(PLANT, T_S, method="zoh") * delay(samples, 2, T_S)
    assert ours.nstates == PLANT.nstates + 2 * samples
    w = np.geomspace(0.1, math.pi / T_S, 200)
    g = response(theirs, w)
    np.testing.assert_allclose(response(ours, w), g, rtol=1e-9, atol=1e-10 * np.abs(g).max())


def simulate(sys: ct.StateSpace, u: np.ndarray) -> np.ndarray:
    """y_k of a discrete system from rest for inputs u_k (k, m)."""
    x = np.zeros(sys.nstates)
    out = []
    for uk in u:
        out.append(sys.C @ x + sys.D @ uk)
        x = sys.A @ x + sys.B @ uk
    return np.array(out)


@pytest.mark.parametrize(("samples", "fine_steps"), [(0, 3), (1, 3), (1, 7), (2, 1)])
def test_a_fractional_delay_matches_a_finer_grid_with_a_whole_number_of_fine_steps(
    samples: int, fine_steps: int
) -> None:
    """Delay (m + q/N) T: on the grid T/N it is m N + q fine samples of delay
    and the command is held for N fine samples; python-control's ZOH at T/N
    with z^-(mN+q) is exact there."""
    N = 10
    fraction = fine_steps / N
    rng = np.random.default_rng(samples * 10 + fine_steps)
    u = rng.normal(size=(60, 2))
    ours = simulate(held_plant(PLANT, T_S, LoopDelay(samples, fraction)), u)
    fine = ct.sample_system(PLANT, T_S / N, method="zoh") * delay(samples * N + fine_steps, 2, T_S / N)
    y_fine = simulate(fine, np.repeat(u, N, axis=0))[::N]
    np.testing.assert_allclose(ours, y_fine, rtol=1e-9, atol=1e-9 * np.abs(y_fine).max())
    assert np.abs(y_fine).max() > 0.0


def test_a_feedthrough_sees_the_input_applied_at_the_sample_instant() -> None:
    static = ct.ss([[-1.0]], [[1.0]], [[0.0]], [[2.0]])  # y = 2 u(t): only the feedthrough
    u = np.arange(1.0, 7.0)[:, None]
    for d, lag in ((LoopDelay(0), 0), (LoopDelay(1), 1), (LoopDelay(0, 0.5), 1), (LoopDelay(2, 0.25), 3)):
        y = simulate(held_plant(static, T_S, d), u)[:, 0]
        np.testing.assert_array_equal(y, 2.0 * np.r_[np.zeros(lag), u[: u.size - lag, 0]])


def test_the_pade_of_hold_and_delay_has_the_phase_of_m_plus_f_plus_a_half_periods() -> None:
    d = LoopDelay(1, 0.3)
    pade = hold_and_delay_pade(T_S, d, 2)
    w = 2 * math.pi * np.array([1.0, 10.0, 50.0])
    g = response(pade, w)
    np.testing.assert_allclose(np.abs(g[0, 0]), 1.0, rtol=1e-12)  # all-pass
    np.testing.assert_allclose(np.angle(g[0, 0]), -w * 1.8 * T_S, rtol=1e-3)  # Padé-2 phase error (w tau)^5/720
    assert g[0, 1].tolist() == [0, 0, 0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"samples": -1}, "whole number of samples >= 0, got -1"),
        ({"samples": 1.5}, "whole number of samples >= 0, got 1.5"),
        ({"fraction": 1.0}, r"fraction must be in \[0, 1\), got 1.0"),
        ({"fraction": -0.1}, r"fraction must be in \[0, 1\), got -0.1"),
    ],
)
def test_a_bad_delay_is_refused_with_its_value(kwargs: dict, message: str) -> None:
    with pytest.raises(DesignError, match=message):
        LoopDelay(**kwargs)


def test_held_plant_refuses_a_discrete_plant() -> None:
    with pytest.raises(DesignError, match="continuous plant"):
        held_plant(ct.sample_system(PLANT, T_S), T_S, LoopDelay())
