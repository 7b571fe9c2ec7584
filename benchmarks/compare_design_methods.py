"""The design table: the paper's method against the delay-aware ones, at 1 and 2 kHz.

For each rate, one sample of computation delay, the rows are

- paper: the paper's method as it stands (rho = 1e-4, V = 1);
- paper, tuned: the same, rho and V tuned for the lowest sampled-data RP
  peak (what retuning alone buys, without the delay in the model);
- pade-hold-delay, tuned: a Padé of hold + delay appended to the plant;
- delay-aware, untuned: discrete synthesis on the held plant, rho = 1e-4, V = 1;
- delay-aware (tuned): the one ``gimbal-rig design --method delay-aware`` keeps;

each with NP, RS and RP of the continuous loop (full and reduced order: for
the delay-aware methods the controller's continuous counterpart, no hold
and no delay) and of the exact sampled-data loop. Then the delay-aware
controller on loops with one sample less and more delay than it was made
for, and the phase that hold and delay take at the paper's RP peak.

Run: ``.venv/bin/python benchmarks/compare_design_methods.py`` (about a minute).
"""

from __future__ import annotations

import dataclasses
import time

import control as ct

from controller.delay_aware import DesignMethod, SampledRpOnGrid, tune
from controller.design import DesignResult, DesignSpec, run_design
from controller.lqg_ltr import synthesize
from controller.reduction import balanced_truncation, tustin
from controller.robustness import RobustnessFigures, robustness_sampled
from controller.weights import performance_weight, uncertainty_weight


def _paper_tuned(spec: DesignSpec) -> DesignSpec:
    plant = spec.plant()
    shaping = performance_weight(spec.weights.shaping(spec.design))
    We, W1 = performance_weight(spec.weights.performance), uncertainty_weight(spec.weights)

    def controller_for(rho: float, v: float) -> ct.StateSpace:
        k = synthesize(plant, shaping, rho, v, spec.state_weight).controller
        return tustin(balanced_truncation(k, spec.reduced_order), spec.sample_time_s)

    objective = SampledRpOnGrid(plant, spec.sample_time_s, spec.loop_delay, We, W1)
    t = tune(controller_for, objective, spec.rho, spec.measurement_intensity)
    return dataclasses.replace(spec, rho=t.rho, measurement_intensity=t.measurement_intensity)


def _cells(f: RobustnessFigures) -> str:
    if not f.closed_loop_stable:
        return f"{'unstable':>23}"
    return f"{f.nominal_performance_peak:7.3f}{f.robust_stability_peak:8.3f}{f.robust_performance_peak:8.3f}"


def main() -> int:
    header = (
        f"{'rate':>6} {'method':<24}{'rho':>9}{'V':>7}  {'continuous, full':>23}  "
        f"{'continuous, reduced':>23}  {'sampled-data':>23}{'RP at Hz':>10}{'time s':>8}"
    )
    sub = f"{'':>6} {'':<24}{'':>9}{'':>7}  " + "  ".join([f"{'NP':>7}{'RS':>8}{'RP':>8}"] * 3)
    print("one sample of computation delay; sampled-data: ZOH plant, delay, discrete controller (exact)")
    print(header)
    print(sub)
    kept: dict[float, DesignResult] = {}
    papers: dict[float, DesignResult] = {}
    for rate in (1000.0, 2000.0):
        base = DesignSpec(sample_rate_hz=rate, comparison_rates_hz=(rate,))
        rows: list[tuple[str, DesignSpec | None]] = [
            ("paper", base),
            ("paper, tuned", None),
            ("pade-hold-delay, tuned", dataclasses.replace(base, method=DesignMethod.PADE_HOLD_DELAY)),
            ("delay-aware, untuned", dataclasses.replace(base, method=DesignMethod.DELAY_AWARE, tune=False)),
            ("delay-aware (tuned)", dataclasses.replace(base, method=DesignMethod.DELAY_AWARE)),
        ]
        for name, spec in rows:
            start = time.perf_counter()
            r = run_design(_paper_tuned(base) if spec is None else spec)
            elapsed = time.perf_counter() - start
            sd = r.figures_discrete
            print(
                f"{rate:6.0f} {name:<24}{r.spec.rho:9.2g}{r.spec.measurement_intensity:7.3f}  "
                f"{_cells(r.figures_full)}  {_cells(r.figures_reduced)}  {_cells(sd)}"
                f"{sd.robust_performance_peak_hz:10.1f}{elapsed:8.1f}"
            )
            if name == "delay-aware (tuned)":
                kept[rate] = r
            if name == "paper":
                papers[rate] = r
    print("\nthe delay-aware controller on loops with another delay than it was made for (1 sample):")
    for rate, r in kept.items():
        s = r.spec
        We, W1 = performance_weight(s.weights.performance), uncertainty_weight(s.weights)
        cells = []
        for k in (0, 1, 2):
            f = robustness_sampled(s.plant(), r.discrete, k, We, W1)
            cells.append(f"{k} sample(s): RP {f.robust_performance_peak:.3f}")
        print(f"  {rate:.0f} Hz: " + ", ".join(cells))
    print("\nphase of hold + delay (1.5 samples) at the paper's sampled-data RP peak:")
    for rate, r in papers.items():
        f_hz = r.figures_discrete.robust_performance_peak_hz
        phase = 360.0 * f_hz * 1.5 / rate
        print(f"  {rate:.0f} Hz: {phase:.1f} deg at {f_hz:.1f} Hz (RP {r.figures_discrete.robust_performance_peak:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
