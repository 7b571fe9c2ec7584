"""A design that knows the loop it runs in: hold and computation delay (§7).

The paper designs K(s) for the continuous plant of eq 16 and discretizes it
by Tustin; the sampled-data loop then has a zero-order hold (about half a
period of delay) and the computation delay (m + f periods) that the design
never saw. At 2 kHz that costs about 0.01 of the robust-performance peak, at
1 kHz about 0.04 (RP 1.033 against 0.991), and retuning rho and V of the
paper's method for its sampled-data loop does not win it back (1.013 at
best, rho = 6.9e-5, V = 0.79).

Two ways to put the hold and the delay into the design model, both followed
by the paper's LQG/LTR recipe with the same weights (eq 18–22), and both
verified on the exact sampled-data loop of :mod:`controller.robustness`:

- ``DesignMethod.PADE_HOLD_DELAY``: a second-order Padé approximant of
  e^{-s (m + f + 1/2) T} on each input is appended to the continuous plant
  before the synthesis (eq 4–10); the 18th-order controller is truncated
  and discretized by Tustin as in the paper.
- ``DesignMethod.DELAY_AWARE``: the synthesis is done in discrete time on
  the held, delayed plant (:func:`controller.sampled_data.held_plant`,
  exact, no approximation) with the Tustin-discretized shaping filter
  (:mod:`controller.discrete_lqg_ltr`); the controller is truncated with the
  discrete Gramians. Nothing is approximated but the weights' warping.

With the paper's rho = 1e-4 and V = 1 neither beats the paper's method (the
LQG cost trades a little low-frequency sensitivity for the delay, and the RP
peak of eq 25 moves to 2 Hz). The measurement intensity V sets the filter
loop's crossover, and with the delay in the model a faster filter pays off:
both methods are therefore tuned, rho and V together, to the lowest
robust-performance peak of their sampled-data loop (:func:`tune`, a
Nelder–Mead search in log rho, log V from the rig file's values). At 1 kHz
with one sample of delay the discrete synthesis reaches RP 0.88 (NP 0.68,
RS 0.63) and the Padé route 0.94; at 2 kHz 0.86 and 0.88. The discrete
synthesis is kept as "delay-aware"; the Padé route stays selectable for the
comparison. A delay-aware controller is tuned to its delay: run with one
sample less it loses (RP about 1.07 at 1 kHz), so the rig file's delay must
be the one the loop has.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.optimize as so

from controller.discrete_lqg_ltr import synthesize_discrete
from controller.errors import DesignError
from controller.lqg_ltr import LqgLtrDesign, StateWeight, synthesize
from controller.reduction import balanced_truncation, balanced_truncation_discrete, tustin
from controller.robustness import response, sigma_max
from controller.sampled_data import LoopDelay, held_plant, hold_and_delay_pade

PADE_ORDER = 2
#: The tuning's search: bounds of log10 rho and log10 V, its tolerances.
LOG_RHO_BOUNDS = (-8.0, -1.0)
LOG_V_BOUNDS = (-2.0, 2.0)
TUNING_MAX_EVALUATIONS = 80
TUNING_GRID_POINTS = 300
TUNING_F_MIN_HZ = 0.1
_UNUSABLE = 100.0  # the objective of a design that fails or does not stabilize


class DesignMethod(enum.Enum):
    """How the controller is designed."""

    PAPER = "paper"  # continuous LQG/LTR on eq 16, Tustin (the paper's method, the default)
    DELAY_AWARE = "delay-aware"  # discrete LQG/LTR on the held, delayed plant
    PADE_HOLD_DELAY = "pade-hold-delay"  # Padé of hold + delay appended, continuous LQG/LTR

    @property
    def tunable(self) -> bool:
        """The methods whose rho and V :func:`tune` adjusts (never the paper's)."""
        return self is not DesignMethod.PAPER


@dataclass(frozen=True)
class DelayAwareDesign:
    """One synthesis of a delay-aware method.

    Attributes
    ----------
    synthesis : the LQG/LTR result; its controller is discrete (DELAY_AWARE)
        or continuous with the Padé states (PADE_HOLD_DELAY)
    reduced_discrete : the truncated discrete controller that runs
    reduced_continuous : its continuous counterpart (inverse Tustin for
        DELAY_AWARE; the truncated K(s) for PADE_HOLD_DELAY)
    """

    synthesis: LqgLtrDesign
    reduced_discrete: ct.StateSpace
    reduced_continuous: ct.StateSpace | None


def design_delay_aware(
    method: DesignMethod,
    plant: ct.StateSpace,
    shaping: ct.StateSpace,
    sample_time_s: float,
    delay: LoopDelay,
    rho: float,
    measurement_intensity: float,
    reduced_order: int,
    state_weight: StateWeight = StateWeight.OUTPUT,
) -> DelayAwareDesign:
    """Synthesize and truncate with one of the delay-aware methods (module docstring).

    ``reduced_order`` is capped at the controller's order.

    Raises
    ------
    DesignError
        For the paper's method (see :func:`controller.design.run_design`),
        or if a Riccati equation or the truncation fails.
    """
    if method is DesignMethod.DELAY_AWARE:
        plant_d = held_plant(plant, sample_time_s, delay)
        shaping_d = tustin(shaping, sample_time_s)
        d = synthesize_discrete(plant_d, shaping_d, rho, measurement_intensity, state_weight)
        order = min(reduced_order, d.controller.nstates)
        return DelayAwareDesign(d, balanced_truncation_discrete(d.controller, order), None)
    if method is DesignMethod.PADE_HOLD_DELAY:
        pade = hold_and_delay_pade(sample_time_s, delay, plant.ninputs, PADE_ORDER)
        d = synthesize(plant * pade, shaping, rho, measurement_intensity, state_weight)
        reduced = balanced_truncation(d.controller, min(reduced_order, d.controller.nstates))
        return DelayAwareDesign(d, tustin(reduced, sample_time_s), reduced)
    raise DesignError(f"design_delay_aware does not do the {method.value!r} method")


class SampledRpOnGrid:
    """The robust-performance curve of eq 25 on the sampled-data loop, fast.

    The held plant's and the weights' responses are computed once on a log
    grid up to Nyquist; each call forms S_o = (I + G K)^{-1} point by point
    from the controller's response. It is the tuning's objective; the
    figures a design reports come from :func:`controller.robustness.robustness_sampled`.
    """

    def __init__(
        self,
        plant: ct.StateSpace,
        sample_time_s: float,
        delay: LoopDelay,
        performance_weight: ct.StateSpace,
        uncertainty_weight: ct.StateSpace,
        points: int = TUNING_GRID_POINTS,
    ) -> None:
        self.plant_d = held_plant(plant, sample_time_s, delay)
        nyquist = math.pi / sample_time_s
        self.w_rad_s = np.geomspace(2.0 * math.pi * TUNING_F_MIN_HZ, nyquist, points)
        self._g = np.moveaxis(response(self.plant_d, self.w_rad_s), -1, 0)
        self._we = np.moveaxis(response(performance_weight, self.w_rad_s), -1, 0)
        self._w1 = np.moveaxis(response(uncertainty_weight, self.w_rad_s), -1, 0)

    def peak(self, controller: ct.StateSpace) -> float:
        """max_w sigma(W_e S_o) + sigma(W_1 T_o) on the grid; ``inf`` if the loop is unstable."""
        loop = ct.feedback(self.plant_d * controller, np.eye(self.plant_d.noutputs))
        if np.any(np.abs(np.linalg.eigvals(loop.A)) >= 1.0 - 1e-9):
            return math.inf
        k = np.moveaxis(response(controller, self.w_rad_s), -1, 0)
        eye = np.eye(self._g.shape[1])
        S = np.linalg.inv(eye + self._g @ k)
        T = eye - S
        ws = sigma_max(np.moveaxis(self._we @ S, 0, -1))
        wt = sigma_max(np.moveaxis(self._w1 @ T, 0, -1))
        return float(np.max(ws + wt))


@dataclass(frozen=True)
class Tuning:
    """What :func:`tune` found, and where it started."""

    rho: float
    measurement_intensity: float
    start_rho: float
    start_measurement_intensity: float
    rp_peak_on_grid: float
    evaluations: int

    def to_json(self) -> dict[str, float | int]:
        return {
            "rho": self.rho,
            "measurement_intensity": self.measurement_intensity,
            "start_rho": self.start_rho,
            "start_measurement_intensity": self.start_measurement_intensity,
            "rp_peak_on_grid": self.rp_peak_on_grid,
            "evaluations": self.evaluations,
        }


def tune(
    controller_for: Callable[[float, float], ct.StateSpace],
    objective: SampledRpOnGrid,
    start_rho: float,
    start_measurement_intensity: float,
) -> Tuning:
    """rho and V with the lowest sampled-data RP peak (eq 25) of the controller they give.

    Nelder–Mead in (log10 rho, log10 V) inside :data:`LOG_RHO_BOUNDS` and
    :data:`LOG_V_BOUNDS`, from the start values, first steps of a decade in
    rho and half a decade down in V; at most :data:`TUNING_MAX_EVALUATIONS`
    designs. Deterministic. RP bounds NP and RS from above, so minimizing
    it serves all three tests.

    Parameters
    ----------
    controller_for : (rho, V) -> the discrete controller that would run
    objective : the RP curve of the loop it runs in
    start_rho, start_measurement_intensity : where the search starts

    Raises
    ------
    DesignError
        If no (rho, V) the search tried gives a stabilizing controller.
    """
    lo = np.array([LOG_RHO_BOUNDS[0], LOG_V_BOUNDS[0]])
    hi = np.array([LOG_RHO_BOUNDS[1], LOG_V_BOUNDS[1]])
    x0 = np.clip([math.log10(start_rho), math.log10(start_measurement_intensity)], lo, hi)
    tried: dict[tuple[float, float], float] = {}

    def cost(x: np.ndarray) -> float:
        key = (float(x[0]), float(x[1]))
        if key not in tried:
            try:
                value = objective.peak(controller_for(10.0 ** key[0], 10.0 ** key[1]))
            except DesignError:
                value = math.inf
            tried[key] = value
        return min(tried[key], _UNUSABLE)

    first_steps = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, -0.5]])
    simplex = np.clip(x0 + first_steps, lo, hi)
    so.minimize(
        cost, x0, method="Nelder-Mead", bounds=list(zip(lo, hi, strict=True)),
        options={"initial_simplex": simplex, "xatol": 0.01, "fatol": 1e-4, "maxfev": TUNING_MAX_EVALUATIONS},
    )  # fmt: skip
    # the record is every design tried: the best of them, not the simplex's last point
    (best_rho, best_v), best = min(tried.items(), key=lambda kv: kv[1])
    if not math.isfinite(best):
        raise DesignError(
            f"tuning found no stabilizing controller in {len(tried)} designs from rho = {start_rho:g}, "
            f"V = {start_measurement_intensity:g}"
        )
    return Tuning(10.0**best_rho, 10.0**best_v, start_rho, start_measurement_intensity, best, len(tried))
