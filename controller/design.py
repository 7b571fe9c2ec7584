"""The whole design pipeline: parameters -> verified, reduced, discrete controller.

1. nominal two-axis plant, eq 16 (10 states);
2. shaping weight of design 1 (eq 18–19) or design 2 (§5.2), LQG/LTR
   synthesis (eq 4–10) -> K(s), 14 states;
3. the tests of eq 23–25 on the continuous loop;
4. balanced truncation to ``reduced_order`` (12) and the tests again;
5. Tustin discretization at the rig's sample rate and the tests on the
   sampled-data loop with the computation delay; the same at the comparison
   rates, to show what discretization and delay cost.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import control as ct
import numpy as np

from controller.lqg_ltr import LqgLtrDesign, StateWeight, synthesize
from controller.plant import AxisParameters, two_axis_plant
from controller.reduction import balanced_truncation, hankel_singular_values, tustin
from controller.robustness import RobustnessFigures, robustness_continuous, robustness_sampled
from controller.weights import Weights, performance_weight, uncertainty_weight

ELEVATION_DEFAULT = AxisParameters(inertia_kgm2=0.063, viscous_friction_Nms_per_rad=0.61)

Progress = Callable[[str], None]


@dataclass(frozen=True)
class DesignSpec:
    """Everything a design depends on (the design inputs of the artifact)."""

    azimuth: AxisParameters = field(default_factory=AxisParameters)
    elevation: AxisParameters = ELEVATION_DEFAULT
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

    @property
    def sample_time_s(self) -> float:
        return 1.0 / self.sample_rate_hz

    def plant(self) -> ct.StateSpace:
        return two_axis_plant(self.azimuth, self.elevation, self.cross_coupling)


@dataclass(frozen=True)
class DesignResult:
    spec: DesignSpec
    full: LqgLtrDesign
    reduced: ct.StateSpace
    discrete: ct.StateSpace
    hankel_singular_values: np.ndarray
    figures_full: RobustnessFigures
    figures_reduced: RobustnessFigures
    figures_discrete: RobustnessFigures
    figures_by_rate: dict[float, RobustnessFigures]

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
            "design": self.spec.design,
            "rho": self.spec.rho,
            "order_full": self.full.controller.nstates,
            "order_reduced": self.reduced.nstates,
            "sample_rate_hz": self.spec.sample_rate_hz,
            "computation_delay_samples": self.spec.computation_delay_samples,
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
    """Design, reduce, discretize and verify (module docstring steps 1–5).

    Raises
    ------
    DesignError
        If a Riccati equation fails or the controller cannot be reduced.
    """
    plant = spec.plant()
    We = performance_weight(spec.weights.performance)
    W1 = uncertainty_weight(spec.weights)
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
        progress(f"sampled-data loop at {rate:g} Hz, {spec.computation_delay_samples} sample(s) delay")
        k_d = discrete if rate == spec.sample_rate_hz else tustin(reduced, 1.0 / rate, spec.prewarp_hz)
        by_rate[rate] = robustness_sampled(plant, k_d, spec.computation_delay_samples, We, W1)
    return DesignResult(
        spec, full, reduced, discrete, hsv, fig_full, fig_reduced, by_rate[spec.sample_rate_hz], by_rate
    )
