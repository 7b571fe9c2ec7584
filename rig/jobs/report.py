"""`gimbal-rig report RUN_DIR`: figures and an HTML page of a finished run."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rig.reports.run_figures import currents_figure, latency_figure, rates_figure, saturation_figure
from rig.reports.run_page import run_page
from rig.session.runlog import sample_clock_s
from rig.session.runs import open_run

__all__ = ["RunReport", "report_run"]


@dataclass(frozen=True)
class RunReport:
    page: Path
    figures: list[Path]


def report_run(run_dir: Path) -> RunReport:
    """Write ``rates.png``, ``currents.png``, ``latency.png``, ``saturation.png``
    and ``report.html`` (which also renders ``report.md`` of an acceptance
    run) into the run directory.

    Raises
    ------
    ConfigError
        Not a run directory, or its files cannot be read.
    """
    run = open_run(run_dir)
    samples = run.samples
    cfg = run.config
    t = sample_clock_s(samples, cfg.rig.sample_time_s)
    figures = {
        "rates": rates_figure(samples, t),
        "currents": currents_figure(samples, t, cfg.rig.limits.current_limit_A),
        "latency": latency_figure(samples, cfg.rig.sample_time_s),
        "saturation": saturation_figure(samples, t),
    }
    paths = []
    for name, fig in figures.items():
        path = run.path / f"{name}.png"
        fig.savefig(path, dpi=100)
        paths.append(path)
    paths += [p for p in (run.path / "figure9.png", run.path / "demo-base-motion.png") if p.is_file()]
    acceptance = run.path / "report.md"
    text = run_page(
        f"gimbal-rig run {run.path.name}",
        {"samples_recorded": int(samples.size), **run.summary},
        paths,
        acceptance.read_text(encoding="utf-8") if acceptance.is_file() else None,
    )
    page = run.path / "report.html"
    page.write_text(text, encoding="utf-8")
    return RunReport(page, paths)
