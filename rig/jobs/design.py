"""`gimbal-rig design`: run the pipeline and write what a user keeps.

The continuous loops of a delay-aware controller are those of its
continuous counterpart with no hold and no delay (it counts on the delay it
was made for, so they are worse); its sampled-data loop is the same exact
loop as the paper's controller's. The paper's controller is shown at every
comparison rate (the same K(s) discretized at each), a delay-aware one at
the rate it was designed for.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

from controller.artifact import artifact_document
from controller.delay_aware import DesignMethod
from controller.design import DesignResult, Progress, run_design
from controller.robustness import RobustnessFigures
from rig.config.artifact_file import save_artifact
from rig.config.files import make_directory
from rig.config.rigfile import RigConfig
from rig.reports.design_figures import write_design_plots


@dataclass(frozen=True)
class DesignOutputs:
    result: DesignResult
    controller_path: Path
    report_path: Path
    plot_paths: list[Path]
    comparison: DesignResult | None = None


def counterpart(method: DesignMethod) -> DesignMethod:
    """The method a design is shown beside: the paper's beside a delay-aware
    one, the delay-aware one beside the paper's."""
    return DesignMethod.DELAY_AWARE if method is DesignMethod.PAPER else DesignMethod.PAPER


def loops_json(result: DesignResult) -> dict[str, object]:
    """The three loops of one design, for the side-by-side of the report."""
    report = result.report()
    return {
        key: report[key]
        for key in (
            "rho", "measurement_intensity", "tuning", "order_full", "order_reduced",
            "continuous_full", "continuous_reduced", "discrete",
        )
    }  # fmt: skip


def design_to_directory(
    cfg: RigConfig,
    out_dir: Path,
    design: int | None = None,
    rho: float | None = None,
    plots: bool = True,
    progress: Progress = lambda _: None,
    method: DesignMethod | None = None,
    compare: bool = False,
) -> DesignOutputs:
    """Design, verify and write ``controller.json``, ``design-report.json``
    and (optionally) the plots of Figures 5, 6 and 8 into ``out_dir``.

    ``method`` None: the rig file's. With ``compare`` the counterpart method
    (:func:`counterpart`) is designed too, at the same rate and delay, and
    the report shows both (``comparison``); the artifact is the one of
    ``method``.
    """
    spec = cfg.design_spec(design, rho, method)
    make_directory(out_dir, "output folder")  # before the design: a folder that cannot be made fails at once
    result = run_design(spec, progress)
    other = None
    if compare:
        progress(f"for comparison: the {counterpart(spec.method).value} method at the same rate and delay")
        other = run_design(replace(spec, method=counterpart(spec.method)), progress)
    report = result.report()
    if other is not None:
        report["comparison"] = {r.method.value: loops_json(r) for r in (result, other)}
    doc = artifact_document(
        result.discrete,
        result.reduced,
        result.full_continuous,
        spec.computation_delay_samples,
        result.spec,
        {
            "continuous_full": report["continuous_full"],
            "continuous_reduced": report["continuous_reduced"],
            "discrete": report["discrete"],
        },
        spec.prewarp_hz if spec.method is DesignMethod.PAPER else None,
        design_method=spec.method.value,
        computation_delay_fraction=spec.computation_delay_fraction,
        tuning=None if result.tuning is None else result.tuning.to_json(),
    )
    controller_path = out_dir / "controller.json"
    save_artifact(controller_path, doc)
    report_path = out_dir / "design-report.json"
    report_path.write_text(json.dumps({**report, "rig_file": cfg.source}, indent=1, allow_nan=False) + "\n")
    plot_paths: list[Path] = []
    if plots:
        progress("plotting Figures 5, 6 and 8")
        plot_paths = write_design_plots(spec, out_dir)
    return DesignOutputs(result, controller_path, report_path, plot_paths, other)


_MODELS = {
    DesignMethod.PAPER: "continuous LQG/LTR on eq 16, Tustin",
    DesignMethod.DELAY_AWARE: "discrete LQG/LTR on the held plant with the computation delay",
    DesignMethod.PADE_HOLD_DELAY: "continuous LQG/LTR on eq 16 with a Pade of hold and delay, Tustin",
}


def _method_line(r: DesignResult) -> str:
    tuned = ""
    if r.tuning is not None:
        t = r.tuning
        tuned = (f" (tuned from rho = {t.start_rho:g}, V = {t.start_measurement_intensity:g} "
                 f"in {t.evaluations} designs)")  # fmt: skip
    return (
        f"{r.method.value}: {_MODELS[r.method]}; rho = {r.spec.rho:.3g}, V = {r.spec.measurement_intensity:.3g}"
        f"{tuned}; order {r.full_continuous.nstates} -> {r.reduced.nstates}"
    )


def summary_lines(result: DesignResult, comparison: DesignResult | None = None) -> list[str]:
    """A short human summary: the controller written, then the figures of
    its loops (and of the comparison's, side by side)."""
    spec = result.spec
    lines = [
        f"design {spec.design}, rho = {spec.rho:.3g}: controller order "
        f"{result.full_continuous.nstates} -> {result.reduced.nstates}, "
        f"discrete at {spec.sample_rate_hz:g} Hz with {spec.loop_delay} delay ({spec.method.value} method)",
        *(_method_line(r) for r in (result, comparison) if r is not None),
        f"{'method':<17}{'loop':<22}{'stable':>7}{'NP peak':>10}{'RS peak':>10}{'RP peak':>10}   robust performance",
    ]
    for r in (result, comparison):
        if r is None:
            continue
        rows = [
            ("continuous, full", r.figures_full),
            ("continuous, reduced", r.figures_reduced),
            *((f"sampled, {rate:g} Hz", fig) for rate, fig in r.figures_by_rate.items()),
        ]
        for name, f in rows:
            lines.append(
                f"{r.method.value:<17}{name:<22}{'yes' if f.closed_loop_stable else 'NO':>7}"
                f"{f.nominal_performance_peak:>10.4f}{f.robust_stability_peak:>10.4f}"
                f"{f.robust_performance_peak:>10.4f}   {verdict(f)}"
            )
    if any(r is not None and r.method is not DesignMethod.PAPER for r in (result, comparison)):
        lines.append(
            "(continuous rows of a delay-aware controller: its continuous counterpart with no hold and "
            "no delay, which it counts on)"
        )
    return lines


MARGINAL_RP = 1.02


def verdict(f: RobustnessFigures) -> str:
    """pass (RP < 1), marginal (RP < 1.02: the paper's "very close to 1"), or FAIL."""
    if not f.closed_loop_stable:
        return "FAIL (unstable)"
    if f.robust_performance_peak < 1.0:
        return "pass"
    if f.robust_performance_peak < MARGINAL_RP:
        return f"marginal (< {MARGINAL_RP:g})"
    return "FAIL"
