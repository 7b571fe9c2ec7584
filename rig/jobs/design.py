"""`gimbal-rig design`: run the pipeline and write what a user keeps."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from controller.artifact import artifact_document, save_artifact
from controller.design import DesignResult, Progress, run_design
from controller.robustness import RobustnessFigures
from rig.config.rigfile import RigConfig
from rig.reports.design_figures import write_design_plots


@dataclass(frozen=True)
class DesignOutputs:
    result: DesignResult
    controller_path: Path
    report_path: Path
    plot_paths: list[Path]


def design_to_directory(
    cfg: RigConfig,
    out_dir: Path,
    design: int | None = None,
    rho: float | None = None,
    plots: bool = True,
    progress: Progress = lambda _: None,
) -> DesignOutputs:
    """Design, verify and write ``controller.json``, ``design-report.json``
    and (optionally) the plots of Figures 5, 6 and 8 into ``out_dir``."""
    spec = cfg.design_spec(design, rho)
    result = run_design(spec, progress)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = result.report()
    doc = artifact_document(
        result.discrete,
        result.reduced,
        result.full.controller,
        spec.computation_delay_samples,
        spec,
        {
            "continuous_full": report["continuous_full"],
            "continuous_reduced": report["continuous_reduced"],
            "discrete": report["discrete"],
        },
        spec.prewarp_hz,
    )
    controller_path = out_dir / "controller.json"
    save_artifact(controller_path, doc)
    report_path = out_dir / "design-report.json"
    report_path.write_text(json.dumps({**report, "rig_file": cfg.source}, indent=1, allow_nan=False) + "\n")
    plot_paths: list[Path] = []
    if plots:
        progress("plotting Figures 5, 6 and 8")
        plot_paths = write_design_plots(spec, out_dir)
    return DesignOutputs(result, controller_path, report_path, plot_paths)


def summary_lines(result: DesignResult) -> list[str]:
    """A short human summary of the three loops' figures."""
    lines = [
        f"design {result.spec.design}, rho = {result.spec.rho:g}: controller order "
        f"{result.full.controller.nstates} -> {result.reduced.nstates}, "
        f"discrete at {result.spec.sample_rate_hz:g} Hz with {result.spec.computation_delay_samples} sample(s) delay",
        f"{'loop':<22}{'stable':>7}{'NP peak':>10}{'RS peak':>10}{'RP peak':>10}   robust performance",
    ]
    rows = [
        ("continuous, full", result.figures_full),
        ("continuous, reduced", result.figures_reduced),
        *((f"discrete, {rate:g} Hz", fig) for rate, fig in result.figures_by_rate.items()),
    ]
    for name, f in rows:
        lines.append(
            f"{name:<22}{'yes' if f.closed_loop_stable else 'NO':>7}{f.nominal_performance_peak:>10.4f}"
            f"{f.robust_stability_peak:>10.4f}{f.robust_performance_peak:>10.4f}   "
            f"{verdict(f)}"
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
