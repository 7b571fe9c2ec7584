"""The whole design pipeline: parameters -> verified, reduced, discrete controller.

1. nominal two-axis plant, eq 16 (10 states);
2. shaping weight of design 1 (eq 18–19) or design 2 (§5.2), LQG/LTR
   synthesis (eq 4–10) -> K(s), 14 states;
3. the tests of eq 23–25 on the continuous loop;
4. balanced truncation to ``reduced_order`` (12) and the tests again;
5. Tustin discretization at the rig's sample rate and the tests on the
   sampled-data loop with the computation delay; the same at the comparison
   rates, to show what discretization and delay cost.

That is the paper's method (``DesignMethod.PAPER``, the default). The
delay-aware methods of :mod:`controller.delay_aware` replace steps 2, 4 and
5 by a synthesis whose model has the hold and the computation delay in it,
with rho and V tuned on the sampled-data loop (unless ``tune`` is off); the
tests of step 3 are then run on the controller's continuous counterpart
(no hold, no delay: what the controller would do in the paper's loop), and
those of step 5 on the same exact sampled-data loop as the paper's
controller, at the design's rate only (the controller is made for it).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import control as ct
import numpy as np

from controller.delay_aware import (
    DelayAwareDesign,
    DesignMethod,
    SampledRpOnGrid,
    Tuning,
    design_delay_aware,
    tune,
)
from controller.errors import DesignError
from controller.lqg_ltr import LqgLtrDesign, StateWeight, synthesize
from controller.plant import AZIMUTH, ELEVATION, AxisParameters, two_axis_plant
from controller.reduction import balanced_truncation, hankel_singular_values, inverse_tustin, tustin
from controller.robustness import RobustnessFigures, robustness_continuous, robustness_sampled
from controller.sampled_data import LoopDelay
from controller.weights import Weights, performance_weight, uncertainty_weight

Progress = Callable[[str], None]


@dataclass(frozen=True)
class DesignSpec:
    """Everything a design depends on (the design inputs of the artifact)."""

    azimuth: AxisParameters = AZIMUTH
    elevation: AxisParameters = ELEVATION
    cross_coupling: float = 0.0
    weights: Weights = field(default_factory=Weights)
    design: int = 2
    rho: float = 1e-4
    measurement_intensity: float = 1.0
    state_weight: StateWeight = StateWeight.OUTPUT
    reduced_order: int = 12
    sample_rate_hz: float = 2000.0
    computation_delay_samples: int = 1
    prewarp_hz: float | None = None
    comparison_rates_hz: tuple[float, ...] = (1000.0, 2000.0)
    method: DesignMethod = DesignMethod.PAPER
    computation_delay_fraction: float = 0.0
    tune: bool = True

    @property
    def sample_time_s(self) -> float:
        return 1.0 / self.sample_rate_hz

    @property
    def loop_delay(self) -> LoopDelay:
        """The computation delay the sampled-data loop has (and a delay-aware design assumes)."""
        return LoopDelay(self.computation_delay_samples, self.computation_delay_fraction)

    def plant(self) -> ct.StateSpace:
        return two_axis_plant(self.azimuth, self.elevation, self.cross_coupling)


@dataclass(frozen=True)
class DesignResult:
    """One design and its figures.

    Attributes
    ----------
    spec : the inputs that reproduce this controller (after a tuning: the
        tuned rho and V, with ``tune`` off)
    full : the synthesis (its controller is discrete for the delay-aware
        method)
    full_continuous : the full-order controller in continuous time
    reduced : the truncated controller in continuous time
    discrete : the controller that runs
    figures_full, figures_reduced : eq 23–25 on the continuous loop with
        ``full_continuous``, ``reduced``
    figures_discrete : eq 23–25 on the sampled-data loop at the design's rate
    figures_by_rate : the same at each comparison rate (paper's method; the
        design's rate only otherwise)
    tuning : what the tuning found, if there was one
    """

    spec: DesignSpec
    full: LqgLtrDesign
    full_continuous: ct.StateSpace
    reduced: ct.StateSpace
    discrete: ct.StateSpace
    hankel_singular_values: np.ndarray
    figures_full: RobustnessFigures
    figures_reduced: RobustnessFigures
    figures_discrete: RobustnessFigures
    figures_by_rate: dict[float, RobustnessFigures]
    tuning: Tuning | None = None

    @property
    def method(self) -> DesignMethod:
        return self.spec.method

    def report(self) -> dict[str, object]:
        """The design report (``design-report.json``)."""
        base = self.figures_reduced.robust_performance_peak
        by_rate = {
            f"{rate:g}": {
                **fig.to_json(),
                "robust_performance_cost": (
                    fig.robust_performance_peak - base if fig.closed_loop_stable else None
                ),
            }
            for rate, fig in self.figures_by_rate.items()
        }
        return {
            "method": self.spec.method.value,
            "design": self.spec.design,
            "rho": self.spec.rho,
            "measurement_intensity": self.spec.measurement_intensity,
            "tuning": None if self.tuning is None else self.tuning.to_json(),
            "order_full": self.full_continuous.nstates,
            "order_reduced": self.reduced.nstates,
            "sample_rate_hz": self.spec.sample_rate_hz,
            "computation_delay_samples": self.spec.computation_delay_samples,
            "computation_delay_fraction": self.spec.computation_delay_fraction,
            "continuous_full": self.figures_full.to_json(),
            "continuous_reduced": self.figures_reduced.to_json(),
            "discrete": self.figures_discrete.to_json(),
            "reduction_rp_change_relative": (
                (self.figures_reduced.robust_performance_peak - self.figures_full.robust_performance_peak)
                / self.figures_full.robust_performance_peak
            ),
            "discretization_by_rate_hz": by_rate,
            "hankel_singular_values": [float(h) for h in self.hankel_singular_values],
        }


def _quiet(_: str) -> None:
    return None


def run_design(spec: DesignSpec, progress: Progress = _quiet) -> DesignResult:
    """Design, reduce, discretize and verify (module docstring).

    Raises
    ------
    DesignError
        If a Riccati equation fails, the controller cannot be reduced, the
        tuning finds no stabilizing controller, or the numbers overflow (inputs
        far outside any gimbal: J = 1e300, rho = 1e300): one line naming the
        design inputs and what failed.
    """
    design = _run_design if spec.method is DesignMethod.PAPER else _run_delay_aware
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            result = design(spec, progress)
    except DesignError:
        raise
    except (ArithmeticError, ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0].strip()
        raise DesignError(
            f"design {spec.design}, rho = {spec.rho:g}: no controller from these inputs "
            f"({type(exc).__name__}: {first or 'no message'}); check the plant and weights"
        ) from exc
    k = result.discrete
    matrices_finite = all(np.all(np.isfinite(np.asarray(m, dtype=float))) for m in (k.A, k.B, k.C, k.D))
    try:
        json.dumps(result.report(), allow_nan=False)
        report_finite = True
    except ValueError:
        report_finite = False
    if not (matrices_finite and report_finite):
        raise DesignError(
            f"design {spec.design}, rho = {spec.rho:g}: the controller or its robustness figures are not "
            "finite numbers; check the plant and weights"
        )
    return result


def _run_design(spec: DesignSpec, progress: Progress) -> DesignResult:
    plant = spec.plant()
    We = performance_weight(spec.weights.performance)
    W1 = uncertainty_weight(spec.weights)
    delay = spec.loop_delay
    progress(f"synthesizing design {spec.design}, rho = {spec.rho:g}")
    shaping = performance_weight(spec.weights.shaping(spec.design))
    full = synthesize(plant, shaping, spec.rho, spec.measurement_intensity, spec.state_weight)
    progress("robustness tests: continuous, full order")
    fig_full = robustness_continuous(plant, full.controller, We, W1)
    progress(f"balanced truncation {full.controller.nstates} -> {spec.reduced_order}")
    hsv = hankel_singular_values(full.controller)
    reduced = balanced_truncation(full.controller, spec.reduced_order)
    fig_reduced = robustness_continuous(plant, reduced, We, W1)
    by_rate: dict[float, RobustnessFigures] = {}
    rates = sorted({*spec.comparison_rates_hz, spec.sample_rate_hz})
    discrete = tustin(reduced, spec.sample_time_s, spec.prewarp_hz)
    for rate in rates:
        progress(f"sampled-data loop at {rate:g} Hz, {delay} delay")
        k_d = discrete if rate == spec.sample_rate_hz else tustin(reduced, 1.0 / rate, spec.prewarp_hz)
        by_rate[rate] = robustness_sampled(plant, k_d, delay.samples, We, W1, delay_fraction=delay.fraction)
    return DesignResult(
        spec, full, full.controller, reduced, discrete, hsv, fig_full, fig_reduced, by_rate[spec.sample_rate_hz], by_rate
    )


def _run_delay_aware(spec: DesignSpec, progress: Progress) -> DesignResult:
    """The delay-aware methods (:mod:`controller.delay_aware`): tune, synthesize, verify."""
    plant = spec.plant()
    We = performance_weight(spec.weights.performance)
    W1 = uncertainty_weight(spec.weights)
    shaping = performance_weight(spec.weights.shaping(spec.design))
    T, delay, method = spec.sample_time_s, spec.loop_delay, spec.method

    def design(rho: float, v: float) -> DelayAwareDesign:
        return design_delay_aware(method, plant, shaping, T, delay, rho, v, spec.reduced_order, spec.state_weight)

    tuning = None
    if spec.tune:
        progress(
            f"tuning rho and V of the {method.value} design {spec.design} for the lowest RP peak at "
            f"{spec.sample_rate_hz:g} Hz with {delay} delay, from rho = {spec.rho:g}, V = {spec.measurement_intensity:g}"
        )
        objective = SampledRpOnGrid(plant, T, delay, We, W1)
        tuning = tune(lambda rho, v: design(rho, v).reduced_discrete, objective, spec.rho, spec.measurement_intensity)
        spec = replace(spec, rho=tuning.rho, measurement_intensity=tuning.measurement_intensity, tune=False)
    progress(f"synthesizing ({method.value}) design {spec.design}, rho = {spec.rho:.3g}, V = {spec.measurement_intensity:.3g}")
    d = design(spec.rho, spec.measurement_intensity)
    if method is DesignMethod.DELAY_AWARE:
        full_continuous = inverse_tustin(d.synthesis.controller)
        reduced = inverse_tustin(d.reduced_discrete)
    else:
        full_continuous = d.synthesis.controller
        reduced = d.reduced_continuous if d.reduced_continuous is not None else inverse_tustin(d.reduced_discrete)
    progress("robustness tests: continuous counterpart (no hold, no delay), full order and reduced")
    fig_full = robustness_continuous(plant, full_continuous, We, W1)
    fig_reduced = robustness_continuous(plant, reduced, We, W1)
    hsv = hankel_singular_values(d.synthesis.controller)
    progress(f"sampled-data loop at {spec.sample_rate_hz:g} Hz, {delay} delay")
    fig_sd = robustness_sampled(plant, d.reduced_discrete, delay.samples, We, W1, delay_fraction=delay.fraction)
    return DesignResult(
        spec, d.synthesis, full_continuous, reduced, d.reduced_discrete, hsv, fig_full, fig_reduced, fig_sd,
        {spec.sample_rate_hz: fig_sd}, tuning,
    )  # fmt: skip
