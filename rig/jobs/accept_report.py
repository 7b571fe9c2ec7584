"""The files of an acceptance run: ``junit.xml`` first (the station's verdict
never waits on a plot), then ``S_o.npz``, ``acceptance.json``, ``report.md``
and ``figure9.png``. A failure past the JUnit file is recorded in the
document, never lost with the verdict."""

from __future__ import annotations

import math
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.artifact import ControllerArtifact
from controller.robustness import response
from controller.weights import performance_weight
from rig.analysis.loop_model import LoopModel
from rig.analysis.sampled_loop import emulated_sensitivity
from rig.config.emulator import emulator_config
from rig.config.files import write_json
from rig.config.rigfile import RigConfig
from rig.jobs.accept_plan import accuracy_of, computation_delay
from rig.reports.acceptance_figure import acceptance_figure
from rig.reports.acceptance_report import frequency_table, report_markdown
from rig.reports.frd_file import save_frd
from rig.reports.junit import write_junit
from rig.session.hardware import uses_builtin_emulator

if TYPE_CHECKING:
    from rig.jobs.accept import AcceptanceResult
    from rig.jobs.accept_checks import Limits

FIGURE = "figure9.png"
FRD_FILE = "S_o.npz"


def _predictions(cfg: RigConfig, artifact: ControllerArtifact, model: LoopModel, f_hz: np.ndarray) -> dict[str, np.ndarray]:
    """S_o of the design's sampled loop and, on the built-in emulator, of its truth: (nf, 2, 2) each."""
    out = {"design (nominal plant, sampled)": model.sensitivity(f_hz)}
    if uses_builtin_emulator(cfg):
        truth = emulator_config(cfg).truth
        out["emulator truth (analytic)"] = emulated_sensitivity(truth.az, truth.el, artifact.discrete, f_hz)
    return out


def _deviation(S: np.ndarray, predicted: np.ndarray, floor: float) -> dict[str, float]:
    """Largest |dB| and degrees of the diagonal from a prediction, where |S_o| is above the floor."""
    d = np.diagonal(S, axis1=1, axis2=2)
    p = np.diagonal(predicted, axis1=1, axis2=2)
    keep = (np.abs(p) > floor) & np.isfinite(d)
    if not np.any(keep):
        return {"db": math.nan, "deg": math.nan}
    ratio = d[keep] / p[keep]
    return {"db": float(np.max(np.abs(20 * np.log10(np.abs(ratio))))), "deg": float(np.max(np.abs(np.degrees(np.angle(ratio)))))}


def write_report(
    cfg: RigConfig,
    artifact: ControllerArtifact,
    model: LoopModel,
    result: AcceptanceResult,
    limits: Limits,
    current_step_A: float | None,
) -> None:
    """Every file of the run (module docstring)."""
    run_dir = result.run.run_dir
    r = result.run.result
    rig_time_s = result.measurement_time_s
    complete = not result.incomplete
    write_junit(
        run_dir / "junit.xml", result.checks, result.record, result.record.duration_s,
        {"policy": result.policy.value, "method": result.plan.method.value, "complete": complete,
         "rig_time_s": f"{rig_time_s:.3f}", **{f"verdict_{p}": ok for p, ok in result.verdicts.items()}},
    )  # fmt: skip
    # the coverage factor of the measurement's standard deviations (Student's t for their degrees of freedom)
    noise_dof = result.measurement.noise_dof if result.measurement is not None else float("inf")
    coverage = accuracy_of(cfg).coverage_for(noise_dof)
    doc: dict[str, Any] = {
        "schema": "gimbal-rig/acceptance",
        "schema_version": 2,
        "passed": result.passed,
        "policy": result.policy.value,
        "verdicts": result.verdicts,
        "complete": complete,
        "incomplete": result.incomplete,
        "interrupted": result.interrupted,
        "method": result.plan.method.value,
        "method_text": result.plan.text,
        "plan": result.plan.to_json(),
        "records": result.record.to_json(),
        "record_lines": result.record.lines(),
        "rig_time_s": rig_time_s,
        "loop_time_s": r.samples * cfg.rig.sample_time_s,
        "wall_time_s": r.wall_time_s,
        "coverage": coverage,
        "coverage_sigma": accuracy_of(cfg).coverage,
        "noise_degrees_of_freedom": noise_dof if math.isfinite(noise_dof) else None,
        "criteria": {
            "np_limit": limits.np_limit, "rs_limit": limits.rs_limit, "rp_limit": limits.rp_limit, "in_set_limit": 1.0,
            "accuracy_db": cfg.acceptance.accuracy_db, "accuracy_deg": cfg.acceptance.accuracy_deg,
            "accuracy_floor_db": cfg.acceptance.accuracy_floor_db, "current_step_A": current_step_A,
        },
        "checks": [
            {"id": c.id.value, "name": c.name, "verdict": c.verdict.name.lower(), "verdict_text": c.verdict.value,
             "detail": c.detail, "decides": c.decides, "time_s": c.time_s}
            for c in result.checks
        ],
        "figures": {name: f.to_json() for name, f in result.evaluation.figures.items()},
        "computation_delay_samples": computation_delay(artifact),
        "design": {
            "method": artifact.design_method,
            "computation_delay_samples": artifact.computation_delay_samples,
            "computation_delay_fraction": artifact.computation_delay_fraction,
        },
        "loop": result.run.summary,
        "windows": [
            {"label": str(w.label), "start": w.start, "stop": w.stop} for w in (result.run.procedure.windows if result.run.procedure else [])
        ],
        "notes": [],
    }
    if result.evaluation.certificate is not None:
        c = result.evaluation.certificate
        doc["certificate"] = {"stable": c.stable, "np_peak": c.np_peak, "rp_peak": c.rp_peak, "rp_peak_hz": c.rp_peak_hz}
    ev = result.evidence
    if ev is not None:
        doc["stability"] = {
            "stable": ev.stable, "reasons": ev.reasons, "frequency_hz": ev.frequency_hz,
            "strongest": None if ev.strongest is None else ev.strongest.text(), "quiet_rms_A": ev.quiet_rms_A,
            "growth": ev.growth, "saturated_fraction": ev.saturated_fraction,
            "unexpected_saturated_fraction": ev.unexpected_saturated_fraction, "allowance_A": ev.allowance_A,
        }  # fmt: skip
        doc["notes"] += ev.notes
    table: list[str] = []
    figure: str | None = None
    m = result.measurement
    try:
        if m is not None:
            save_frd(run_dir / FRD_FILE, m.frequencies_hz, m.S_o, m.std, complete, cfg.rig.sample_time_s)
            doc["frequency_response_file"] = FRD_FILE
            doc["measurement"] = {
                "frequencies_hz": m.frequencies_hz.tolist(), "S_o_real": m.S_o.real.tolist(), "S_o_imag": m.S_o.imag.tolist(),
                "S_o_std": m.std.tolist(), "distortion": m.distortion,
            }  # fmt: skip
            cv = result.evaluation.curves
            curve_values = {} if cv is None else {c.name: c.values for c in (cv.ws, cv.wt, cv.rp, cv.in_set)}
            full = {n: _on(m.frequencies_hz, cv.f_hz if cv else np.zeros(0), v) for n, v in curve_values.items()}
            table = frequency_table(m.frequencies_hz, m.S_o, full, coverage, m.std)
            predicted = _predictions(cfg, artifact, model, m.frequencies_hz)
            floor = 10 ** (cfg.acceptance.accuracy_floor_db / 20)
            doc["deviation_from_prediction"] = {name: _deviation(m.S_o, S, floor) for name, S in predicted.items()}
            doc["deviation_from_prediction_db"] = {n: d["db"] for n, d in doc["deviation_from_prediction"].items()}
            _figure(cfg, artifact, model, result, limits, coverage, run_dir / FIGURE)
            figure = FIGURE
    except Exception as exc:  # the extras: the verdict is already written
        doc["report_error"] = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        doc["notes"].append(f"part of the report could not be made: {doc['report_error']}")
    write_json(run_dir / "acceptance.json", json_ready(doc))
    (run_dir / "report.md").write_text(report_markdown(doc, table, figure))


def json_ready(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None and numpy values as Python ones (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        return json_ready(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _on(f_all: np.ndarray, f_some: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Values given at ``f_some`` placed on ``f_all`` (NaN elsewhere)."""
    out = np.full(f_all.size, np.nan)
    index = {round(float(f), 9): k for k, f in enumerate(f_all)}
    for f, v in zip(f_some, values, strict=True):
        out[index[round(float(f), 9)]] = v
    return out


def _figure(
    cfg: RigConfig,
    artifact: ControllerArtifact,
    model: LoopModel,
    result: AcceptanceResult,
    limits: Limits,
    coverage: float,
    path: Path,
) -> None:
    m = result.measurement
    assert m is not None
    f = m.frequencies_hz
    finite = f[np.isfinite(f)]
    dense = np.geomspace(float(finite.min()), float(finite.max()), 400) if finite.size > 1 else finite
    predicted = {name: (dense, S) for name, S in _predictions(cfg, artifact, model, dense).items()}
    we = performance_weight(cfg.design_spec().weights.performance)
    we_inv = (dense, 1.0 / np.abs(response(we, 2 * np.pi * dense)[0, 0]))
    cv = result.evaluation.curves
    curves = {}
    if cv is not None:
        for c in (cv.ws, cv.wt, cv.rp, cv.in_set):
            curves[c.name] = (_on(f, cv.f_hz, c.values), _on(f, cv.f_hz, c.std))
    state = "PASSED" if result.passed else "FAILED"
    title = (
        f"acceptance {state} (policy {result.policy.value}), {result.plan.method.value}; unit "
        f"{result.record.unit_serial or '(no serial)'}; {result.record.started}"
    )
    acceptance_figure(
        path, f, m.S_o, m.std, predicted, we_inv, curves, {"NP": limits.np_limit, "RP": limits.rp_limit}, coverage, title,
    )


__all__ = ["FIGURE", "FRD_FILE", "write_report"]
