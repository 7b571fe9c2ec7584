"""`gimbal-rig accept`: the automated acceptance test of the stabilization loop.

One session on the rig (or the emulator): the loop runs the designed
controller while the scheduler runs the swept-sine S_o measurement
(:mod:`rig.procedures.swept_sine`); then the singular-value tests of eq 23–25 are
evaluated on the measured S_o. The run directory gets, beside the loop's
files, ``report.md`` (for a person), ``acceptance.json`` (every figure and
the measured S_o), ``figure9.png`` (the paper's Figure 9: sigma(S_o)
against W_e^{-1}, and the tests per frequency) and ``junit.xml`` for the
test station.

Pass criteria, each a test case:

1. the loop ran the whole sweep (no safety stop, no late step);

A check that an earlier one makes meaningless is reported as skipped (a
JUnit ``<skipped>``), one whose evaluation failed as an error; every report
has all five.
2. the measurement is valid: the current never saturated and no gyro sample
   was lost in a dwell (a limited loop is not S_o; a gap breaks the fit's time base);
3. nominal performance  max_f sigma_max(W_e S_o) < ``np_limit`` (1);
4. robust stability     max_f sigma_max(W_1 T_o) < ``rs_limit`` (1);
5. robust performance   max_f [sigma_max(W_e S_o) + sigma_max(W_1 T_o)] <= ``rp_limit``.

``rp_limit`` defaults to 1.05: the paper calls its robust performance
"approximately satisfied", and the design's own sampled-data peak at 2 kHz
with one sample of computation delay is 1.0014.
"""

from __future__ import annotations

import datetime
import enum
import math
import traceback
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np
from matplotlib.figure import Figure

from controller.artifact import check_fits, load_artifact
from controller.robustness import response, sampled_loop_sensitivities
from controller.runtime import AntiWindup
from controller.weights import performance_weight, uncertainty_weight
from rig.analysis.sampled_loop import emulated_sensitivity
from rig.config.emulator import emulator_config
from rig.config.files import write_json
from rig.config.rigfile import RigConfig
from rig.jobs.run import controller_for, runtime_controller
from rig.loop.cycle import StopReason
from rig.procedures.scheduler import ProcedureOutcome
from rig.procedures.swept_sine import (
    MeasuredRobustness,
    SensitivityMeasurement,
    SweptSinePlan,
    log_frequencies,
    measure_sensitivity,
    swept_sine,
    weighted_tests,
)
from rig.session.hardware import uses_builtin_emulator
from rig.session.runlog import read_samples
from rig.session.session import RunOutcome, Session

#: Default sweep: 1 Hz to a fifth of the sample rate (400 Hz at 2 kHz), 20
#: frequencies, 0.05 rad/s (about 0.4 A at the loop's most sensitive frequency).
DEFAULT_F_MIN_HZ = 1.0
DEFAULT_F_MAX_FRACTION = 0.2
DEFAULT_POINTS = 20
DEFAULT_AMPLITUDE_RAD_S = 0.05


@dataclass(frozen=True)
class AcceptanceCriteria:
    np_limit: float = 1.0
    rs_limit: float = 1.0
    rp_limit: float = 1.05


class Verdict(enum.Enum):
    PASSED = "pass"
    FAILED = "FAIL"
    SKIPPED = "skip"  # not evaluated: an earlier check makes it meaningless
    ERROR = "ERROR"  # the evaluation itself failed


@dataclass(frozen=True)
class Check:
    """One criterion, as a JUnit test case."""

    name: str
    verdict: Verdict
    detail: str

    @property
    def passed(self) -> bool:
        return self.verdict is Verdict.PASSED


@dataclass
class AcceptanceResult:
    run: RunOutcome
    procedure: ProcedureOutcome
    plan: SweptSinePlan
    checks: list[Check] = field(default_factory=list)
    measurement: SensitivityMeasurement | None = None
    tests: MeasuredRobustness | None = None

    @property
    def passed(self) -> bool:
        """Every check passed (a skipped or errored one is no pass)."""
        return bool(self.checks) and all(c.passed for c in self.checks)


RAN = "the loop ran the whole sweep"
VALID = "measurement valid: no current saturation, no lost gyro sample"


def check_names(criteria: AcceptanceCriteria) -> list[str]:
    """The five checks, in order (every report has all five)."""
    return [
        RAN,
        VALID,
        f"nominal performance: max sigma(W_e S_o) < {criteria.np_limit:g}",
        f"robust stability: max sigma(W_1 T_o) < {criteria.rs_limit:g}",
        f"robust performance: max sigma(W_e S_o) + sigma(W_1 T_o) <= {criteria.rp_limit:g}",
    ]


def default_plan(cfg: RigConfig, controller_path: Path | None = None, points: int = DEFAULT_POINTS) -> SweptSinePlan:
    """The default sweep of a rig (see the module constants), on ``points`` log-spaced frequencies.

    With the controller artifact, the frequencies where its design report
    puts the NP, RS and RP peaks of the sampled-data loop are added (unless a
    grid point is within 2 % of one): the tests only see measured frequencies.
    """
    rate = cfg.rig.sample_rate_hz
    f_max_hz = DEFAULT_F_MAX_FRACTION * rate
    freqs = list(log_frequencies(DEFAULT_F_MIN_HZ, f_max_hz, points))
    if controller_path is not None:
        figures = load_artifact(controller_path).robustness.get("discrete") or {}
        for key in ("nominal_performance", "robust_stability", "robust_performance"):
            f = figures.get(f"{key}_peak_hz")
            near = isinstance(f, float) and any(abs(g - f) <= 0.02 * f for g in freqs)
            if isinstance(f, float) and DEFAULT_F_MIN_HZ <= f <= f_max_hz and not near:
                freqs.append(float(f"{f:.4g}"))
    return SweptSinePlan(tuple(sorted(freqs)), DEFAULT_AMPLITUDE_RAD_S, cfg.rig.sample_time_s)


def run_acceptance(
    session: Session,
    controller_path: Path | None = None,
    plan: SweptSinePlan | None = None,
    criteria: AcceptanceCriteria = AcceptanceCriteria(),
) -> AcceptanceResult:
    """Run the sweep on the session's rig, evaluate it, write the report; never raises for a failed test.

    ``plan`` None: the default sweep with the design's peak frequencies added
    (:func:`default_plan`; with no ``controller_path`` one is designed first,
    into the run directory). The session's ``progress`` gets one line with
    the sweep's extent, then one per dwell.

    Raises
    ------
    ArtifactError, ConfigError, BusError, GyroPortError
        Before the loop starts (as ``gimbal-rig run``).
    """
    cfg = session.cfg
    run_dir = session.new_run_directory("accept")
    controller_path = controller_for(cfg, controller_path, run_dir)
    artifact = load_artifact(controller_path)
    check_fits(artifact, cfg.rig.sample_time_s)
    if plan is None:
        plan = default_plan(cfg, controller_path)
    if not math.isclose(plan.sample_time_s, cfg.rig.sample_time_s):
        raise ValueError(f"sweep plan at T = {plan.sample_time_s} s, rig at {cfg.rig.sample_time_s} s")
    if session.progress is not None:
        f = plan.frequencies_hz
        session.progress(f"swept sine: {len(f)} frequencies {f[0]:g}..{f[-1]:g} Hz per axis, "
                         f"{plan.amplitude_rad_s:g} rad/s, {plan.duration_s:.0f} s of loop time")  # fmt: skip
    run = session.run(
        runtime_controller(cfg, artifact, AntiWindup.OBSERVER), procedure=swept_sine(plan),
        duration_s=plan.duration_s + 10.0, artifact_path=controller_path, run_dir=run_dir,
    )  # fmt: skip
    procedure = run.procedure
    assert procedure is not None  # a procedure ran
    result = AcceptanceResult(run, procedure, plan)
    names = check_names(criteria)
    verdicts: dict[str, Check] = {}
    try:
        r = run.result
        ran = procedure.completed and procedure.late_steps == 0 and r.safe_stop_ok
        ran = ran and r.reason is StopReason.REQUESTED  # the procedure, not a safety stop, ended it
        if r.reason is not StopReason.REQUESTED:
            why = f"loop stopped: {r.reason.value}" + (f": {r.detail}" if r.detail else "")
        elif procedure.late_steps:
            why = f"{procedure.late_steps} step(s) landed later than planned"
        else:
            why = procedure.error or ("the safe stop failed" if not r.safe_stop_ok else "")
        detail = f"{len(procedure.windows)} dwells, {r.samples} samples" if ran else why
        verdicts[RAN] = Check(RAN, Verdict.PASSED if ran else Verdict.FAILED, detail)
        if ran:
            verdicts.update({c.name: c for c in _evaluate(cfg, result, criteria, names)})
    except Exception as exc:  # reported as an error case, never lost with the report
        text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        for name in names:
            verdicts.setdefault(name, Check(name, Verdict.ERROR, f"evaluation failed: {text}"))
    skipped = "not evaluated: " + ("the sweep did not run" if RAN in verdicts and not verdicts[RAN].passed
                                   else "the measurement is not valid")  # fmt: skip
    result.checks = [verdicts.get(n, Check(n, Verdict.SKIPPED, skipped)) for n in names]
    _write_report(cfg, result, criteria)
    return result


def _evaluate(
    cfg: RigConfig, result: AcceptanceResult, criteria: AcceptanceCriteria, names: list[str]
) -> list[Check]:
    """The checks after the first: validity, then the three tests if the measurement is valid."""
    m = measure_sensitivity(read_samples(result.run.run_dir), result.procedure.windows, result.plan)
    weights = cfg.design_spec().weights
    t = weighted_tests(m, performance_weight(weights.performance), uncertainty_weight(weights))
    result.measurement, result.tests = m, t
    problems = [
        f"{a} at {f:g} Hz: " + ("saturated" if m.saturated[k, j] else f"{m.lost_samples[k, j]} samples lost")
        for k, f in enumerate(m.frequencies_hz)
        for j, a in enumerate(("az", "el"))
        if not m.valid[k, j]
    ]
    checks = [Check(VALID, Verdict.FAILED if problems else Verdict.PASSED, "; ".join(problems) or "yes")]
    if problems:
        return checks
    for name, values, limit, strict in zip(
        names[2:], (t.ws, t.wt, t.rp), (criteria.np_limit, criteria.rs_limit, criteria.rp_limit),
        (True, True, False), strict=True,
    ):  # fmt: skip
        peak, at_hz = t.peak(values)
        ok = peak < limit if strict else peak <= limit
        checks.append(Check(name, Verdict.PASSED if ok else Verdict.FAILED, f"{peak:.4f} at {at_hz:g} Hz"))
    return checks


def _predictions(cfg: RigConfig, controller_path: Path, f_hz: np.ndarray) -> dict[str, np.ndarray]:
    """S_o of the design's sampled-data loop (nominal plant) and, on the
    built-in emulator, of its truth, at ``f_hz``: (nf, 2, 2) each."""
    artifact = load_artifact(controller_path)
    S, _ = sampled_loop_sensitivities(
        cfg.design_spec().plant(), artifact.discrete, artifact.computation_delay_samples,
        artifact.computation_delay_fraction,
    )  # fmt: skip
    out = {"design (nominal plant, sampled)": np.moveaxis(response(S, 2 * np.pi * f_hz), -1, 0)}
    if uses_builtin_emulator(cfg):
        truth = emulator_config(cfg).truth
        out["emulator truth (analytic)"] = emulated_sensitivity(truth.az, truth.el, artifact.discrete, f_hz)
    return out


def _write_report(cfg: RigConfig, result: AcceptanceResult, criteria: AcceptanceCriteria) -> None:
    """junit.xml first (the station's verdict never waits on a plot), then the rest."""
    run_dir = result.run.run_dir
    _junit(result, run_dir / "junit.xml")
    report: dict[str, object] = {
        "passed": result.passed,
        "criteria": {"np_limit": criteria.np_limit, "rs_limit": criteria.rs_limit, "rp_limit": criteria.rp_limit},
        "checks": [
            {"name": c.name, "verdict": c.verdict.name.lower(), "detail": c.detail} for c in result.checks
        ],
        "plan": {
            "frequencies_hz": list(result.plan.frequencies_hz),
            "amplitude_rad_s": result.plan.amplitude_rad_s,
            "settle_samples": [result.plan.settle_samples(f) for f in result.plan.frequencies_hz],
            "measure_samples": [result.plan.measure_samples(f) for f in result.plan.frequencies_hz],
        },
        "windows": [
            {"label": list(w.label) if isinstance(w.label, tuple) else w.label, "start": w.start, "stop": w.stop}
            for w in result.procedure.windows
        ],
        "loop": result.run.summary,
    }
    m, t = result.measurement, result.tests
    try:
        if m is not None and t is not None:
            _add_measurement(cfg, result, criteria, report, m, t)
    except Exception as exc:  # the figures are extras: the verdict is already written
        report["report_error"] = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    write_json(run_dir / "acceptance.json", report)
    (run_dir / "report.md").write_text(_report_text(result, report))


def _add_measurement(
    cfg: RigConfig,
    result: AcceptanceResult,
    criteria: AcceptanceCriteria,
    report: dict[str, object],
    m: SensitivityMeasurement,
    t: MeasuredRobustness,
) -> None:
    run_dir = result.run.run_dir
    controller = run_dir / "controller.json"
    predicted = _predictions(cfg, controller, m.frequencies_hz)
    report["measurement"] = {
        "frequencies_hz": m.frequencies_hz.tolist(),
        "S_o_real": m.S_o.real.tolist(),
        "S_o_imag": m.S_o.imag.tolist(),
        "sigma": m.sigma().tolist(),
        "sigma_We_So": t.ws.tolist(),
        "sigma_W1_To": t.wt.tolist(),
    }
    report["deviation_from_prediction_db"] = {
        name: float(np.max(np.abs(20 * np.log10(np.abs(np.diagonal(m.S_o, axis1=1, axis2=2))
                                                 / np.abs(np.diagonal(S, axis1=1, axis2=2))))))
        for name, S in predicted.items()
    }  # fmt: skip
    artifact = load_artifact(controller)
    report["design_robustness"] = artifact.robustness.get("discrete")
    report["design"] = {
        "method": artifact.design_method,
        "computation_delay_samples": artifact.computation_delay_samples,
        "computation_delay_fraction": artifact.computation_delay_fraction,
    }
    _figure9(m, t, predicted, cfg, criteria, run_dir / "figure9.png")


def _figures_text(figures: object) -> str:
    if not isinstance(figures, dict):
        return "not in the artifact"
    return ", ".join(
        f"{name} {figures[f'{key}_peak']:.3f} at {figures[f'{key}_peak_hz']:.3g} Hz"
        for name, key in (("NP", "nominal_performance"), ("RS", "robust_stability"), ("RP", "robust_performance"))
        if isinstance(figures.get(f"{key}_peak"), float)
    )


def _design_text(design: object) -> str:
    if not isinstance(design, dict):
        return ""
    delay = design["computation_delay_samples"] + design["computation_delay_fraction"]
    made = "verified with" if design["method"] == "paper" else "designed for"
    return f"; {design['method']} method, {made} {delay:g} sample(s) of computation delay"


def _report_text(result: AcceptanceResult, report: dict[str, object]) -> str:
    """The report a person reads: verdict, checks, the measured S_o and tests per frequency."""
    summary = result.run.summary
    deviations = cast(dict[str, float], report.get("deviation_from_prediction_db", {}))
    started = datetime.datetime.fromtimestamp(float(cast(float, summary.get("started_unix_s", 0.0))))
    lines = [
        f"# Acceptance: {'PASSED' if result.passed else 'FAILED'}",
        "",
        f"Rig: {summary.get('rig')}; controller: {summary.get('controller')}; "
        f"{summary.get('sample_rate_hz')} Hz; started {started:%Y-%m-%d %H:%M:%S}.",
        f"Swept sine of {result.plan.amplitude_rad_s:g} rad/s on d_az, then d_el; "
        f"{len(result.plan.frequencies_hz)} frequencies per axis.",
        "",
        "| result | check | measured |",
        "|---|---|---|",
        *[
            f"| {c.verdict.value if c.passed else '**' + c.verdict.value + '**'} | {c.name} | {c.detail} |"
            for c in result.checks
        ],
    ]
    m, t = result.measurement, result.tests
    if m is not None and t is not None:
        with np.errstate(divide="ignore"):  # an uncoupled axis measures exactly 0: -inf dB
            db = 20 * np.log10(np.abs(m.S_o))
        lines += [
            "",
            "| f, Hz | S_o11, dB | S_o22, dB | S_o12, dB | S_o21, dB | sigma(W_e S_o) | sigma(W_1 T_o) | sum |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|",
            *[
                f"| {f:g} | {db[k, 0, 0]:.2f} | {db[k, 1, 1]:.2f} | {db[k, 0, 1]:.1f} | {db[k, 1, 0]:.1f} "
                f"| {t.ws[k]:.3f} | {t.wt[k]:.3f} | {t.rp[k]:.3f} |"
                for k, f in enumerate(m.frequencies_hz)
            ],
            "",
            f"Design prediction (sampled-data loop, nominal plant{_design_text(report.get('design'))}): "
            f"{_figures_text(report.get('design_robustness'))}.",
            "Largest deviation of the measured |S_o11|, |S_o22| from "
            + "; ".join(f"the {name}: {v:.2f} dB" for name, v in deviations.items()) + ".",
            "",
            "![Figure 9](figure9.png)",
        ]
    return "\n".join(lines) + "\n"


def _figure9(
    m: SensitivityMeasurement,
    t: MeasuredRobustness,
    predicted: dict[str, np.ndarray],
    cfg: RigConfig,
    criteria: AcceptanceCriteria,
    path: Path,
) -> None:
    """Figure 9: (a) sigma(S_o) measured and predicted with W_e^{-1}; (b) the tests per frequency."""
    f = m.frequencies_hz
    dense = np.geomspace(f[0], f[-1], 400)
    we = performance_weight(cfg.design_spec().weights.performance)
    we_resp = response(we, 2 * np.pi * dense)
    fig = Figure(figsize=(11, 4.5))
    a, b = fig.subplots(1, 2)
    sig = m.sigma()
    a.semilogx(f, 20 * np.log10(sig[:, 0]), "o-", ms=4, label="measured sigma_max(S_o)")
    a.semilogx(f, 20 * np.log10(sig[:, 1]), "s-", ms=3, label="measured sigma_min(S_o)")
    for name, S in predicted.items():
        a.semilogx(f, 20 * np.log10(np.linalg.svd(S, compute_uv=False)[:, 0]), "--", lw=1, label=f"{name}, sigma_max")
    a.semilogx(dense, -20 * np.log10(np.abs(we_resp[0, 0])), "k:", lw=1.5, label="1 / |w_e|")
    a.set_title("a: singular values of the sensitivity and W_e^-1", fontsize=10)
    a.set_ylabel("dB")
    b.semilogx(f, t.ws, "o-", ms=4, label="sigma_max(W_e S_o)  (eq 23)")
    b.semilogx(f, t.wt, "s-", ms=3, label="sigma_max(W_1 T_o)  (eq 24)")
    b.semilogx(f, t.rp, "^-", ms=4, label="sum  (eq 25)")
    b.axhline(1.0, color="k", lw=0.8)
    b.axhline(criteria.rp_limit, color="r", lw=0.8, ls="--", label=f"RP limit {criteria.rp_limit:g}")
    b.set_title("b: performance and robustness on the measured S_o", fontsize=10)
    for ax in (a, b):
        ax.set_xlabel("frequency, Hz")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def _junit(result: AcceptanceResult, path: Path) -> None:
    count = {v: sum(c.verdict is v for c in result.checks) for v in Verdict}
    suites = ET.Element("testsuites")
    suite = ET.SubElement(
        suites, "testsuite", name="gimbal-rig acceptance", tests=str(len(result.checks)),
        failures=str(count[Verdict.FAILED]), errors=str(count[Verdict.ERROR]),
        skipped=str(count[Verdict.SKIPPED]), time=f"{result.run.result.wall_time_s:.3f}",
    )  # fmt: skip
    element = {Verdict.FAILED: "failure", Verdict.ERROR: "error", Verdict.SKIPPED: "skipped"}
    for c in result.checks:
        case = ET.SubElement(suite, "testcase", classname="gimbal-rig.acceptance", name=c.name, time="0")
        if c.verdict is Verdict.PASSED:
            ET.SubElement(case, "system-out").text = c.detail
        else:
            ET.SubElement(case, element[c.verdict], message=c.detail).text = c.detail
    ET.ElementTree(suites).write(path, encoding="utf-8", xml_declaration=True)


def result_lines(result: AcceptanceResult) -> list[str]:
    """The human summary: one line per check, then the verdict."""
    lines = [f"{c.verdict.value.upper():<5} {c.name}: {c.detail}" for c in result.checks]
    lines.append(f"acceptance {'PASSED' if result.passed else 'FAILED'}; report in {result.run.run_dir}")
    return lines


__all__ = [
    "AcceptanceCriteria",
    "AcceptanceResult",
    "Check",
    "default_plan",
    "result_lines",
    "run_acceptance",
]
