"""`gimbal-rig accept`: the automated acceptance test of the stabilization loop.

One session on the rig (or the emulator): the loop runs the designed
controller while the scheduler runs the S_o measurement, a periodic
multisine on both axes at once (the default: seconds per unit, a dense grid)
or the paper's stepped sine (rig.procedures); then the five checks
(rig.jobs.accept_checks) and the report (rig.jobs.accept_report):
``junit.xml`` first, ``S_o.npz`` (python-control reads it back as an FRD),
``acceptance.json``, ``report.md`` and ``figure9.png``.

The verdict policy of the rig file (``[acceptance] policy``, or
``--policy``) says which checks decide; every report states the verdict
under both policies. Ctrl-C (or SIGTERM) mid-measurement: the loop's safe
stop, then the report of what was measured, marked incomplete.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from controller.artifact import ControllerArtifact, check_fits
from controller.plant import AxisParameters
from controller.runtime import AntiWindup
from controller.weights import performance_weight, uncertainty_weight
from rig.analysis.frf import FrequencyResponse
from rig.analysis.measurement import segments
from rig.analysis.stability import StabilityEvidence, StabilityThresholds, stability_evidence
from rig.config.acceptance import Check, Method, VerdictPolicy, policy_passes
from rig.config.artifact_file import load_artifact
from rig.config.records import StationRecord, collect_record
from rig.config.rigfile import RigConfig
from rig.jobs.accept_checks import Evaluation, Limits, evaluate, with_policy
from rig.jobs.accept_plan import (
    FrequencyOption,
    MethodPlan,
    accuracy_of,
    method_plan,
    nominal_plant,
    predicted_loop,
)
from rig.jobs.accept_report import write_report
from rig.jobs.run import controller_for, runtime_controller
from rig.loop.cycle import StopReason
from rig.session.hardware import RigHardware
from rig.session.runlog import read_samples
from rig.session.session import RunOutcome, Session

#: What a transient of the current may still be where the residual and the
#: closing quiet dwell count (sizes the settles; well below a drive's current
#: step, 2.5 mA on the built-in rig).
PLAN_CURRENT_TOLERANCE_A = 1e-3


@dataclass(frozen=True)
class AcceptanceOptions:
    """What the command line may change (None: the rig file's ``[acceptance]``)."""

    method: Method | None = None
    policy: VerdictPolicy | None = None
    frequencies: FrequencyOption | None = None
    amplitude_rad_s: float | None = None
    rp_limit: float | None = None
    #: False: a grid that misses the required band is measured all the same (a
    #: diagnostic run, whose measurement-valid check then fails); True: refused
    require_band: bool = True
    unit_serial: str = ""
    operator: str = ""
    station: str = ""


@dataclass
class AcceptanceResult:
    run: RunOutcome
    plan: MethodPlan
    policy: VerdictPolicy
    checks: list[Check]
    verdicts: dict[str, bool]
    record: StationRecord
    evaluation: Evaluation
    measurement: FrequencyResponse | None = None
    evidence: StabilityEvidence | None = None
    incomplete: str = ""
    #: loop time from the first sample to the end of the procedure's last dwell
    #: (the rig time a unit costs; the loop runs on until it sees the stop)
    measurement_time_s: float = 0.0

    @property
    def passed(self) -> bool:
        """The checks the policy counts all passed."""
        return self.verdicts[self.policy.value]

    @property
    def interrupted(self) -> bool:
        return self.run.result.reason is StopReason.INTERRUPTED


def designed_plant(cfg: RigConfig) -> tuple[AxisParameters, AxisParameters]:
    """The plant the acceptance's nominal loop is built on, which the controller must have been designed for."""
    return cfg.axis_parameters("az"), cfg.axis_parameters("el")


def check_acceptable(cfg: RigConfig, artifact: ControllerArtifact) -> None:
    """Refuse an artifact this rig file's acceptance cannot judge (:func:`controller.artifact.check_fits`):
    another sample time, an unstable loop with the rig's plant, another plant
    (:func:`designed_plant`) or other weights than the rig file's W_e and W_1.

    Raises
    ------
    ArtifactError
    """
    check_fits(
        artifact, cfg.rig.sample_time_s, plant=designed_plant(cfg), loop=cfg.sampled_loop(), weights=cfg.design_spec().weights
    )


def run_acceptance(
    session: Session, controller_path: Path | None = None, options: AcceptanceOptions = AcceptanceOptions()
) -> AcceptanceResult:
    """Measure, evaluate, report; never raises for a failed or interrupted test.

    ``controller_path`` None: one is designed first, into the run directory.
    The session's ``progress`` gets the plan's extent, then one line per
    dwell (per period for the multisine).

    Raises
    ------
    ArtifactError, ConfigError, BusError, GyroPortError
        Before the loop starts (as ``gimbal-rig run``).
    ValueError
        A plan out of range (frequencies, amplitude), before the loop starts.
    """
    started = time.time()
    cfg = session.cfg
    a = cfg.acceptance
    method = options.method or a.method
    policy = options.policy or a.policy
    limits = Limits(a.np_limit, a.rs_limit, a.rp_limit if options.rp_limit is None else options.rp_limit)
    run_dir = session.new_run_directory("accept")
    controller_path = controller_for(cfg, controller_path, run_dir)
    artifact = load_artifact(controller_path)
    check_acceptable(cfg, artifact)
    model = predicted_loop(cfg, artifact)
    plan = method_plan(
        cfg, artifact, model, method, options.frequencies, options.amplitude_rad_s, PLAN_CURRENT_TOLERANCE_A,
        options.require_band,
    )
    if session.progress is not None:
        session.progress(f"{plan.text}; {plan.duration_s:.1f} s of loop time")
    opened: list[RigHardware] = []
    run = session.run(
        runtime_controller(cfg, artifact, AntiWindup.OBSERVER), procedure=plan.procedure(),
        duration_s=1.5 * plan.duration_s + 10.0, artifact_path=controller_path, run_dir=run_dir,
        prepare=lambda loop, hw: opened.append(hw), summary={"method": method.value, "policy": policy.value},
    )  # fmt: skip
    procedure = run.procedure
    assert procedure is not None  # a procedure ran
    r = run.result
    incomplete = _incomplete(run)
    rows = read_samples(run_dir)
    segs = segments(procedure.windows)
    T = cfg.rig.sample_time_s
    # the drives' own resolution where they report it: the rig file's stands in, never overrides
    step_A = _drive_current_step(opened) or a.current_step_A or None
    # a saturation stop is evidence only where the plan never asks for the limit
    safety = None
    margin = StabilityThresholds.saturation_margin
    if r.reason is StopReason.SATURATION and plan.max_predicted_peak_A < margin * cfg.rig.limits.current_limit_A:
        safety = r.reason.value + (f": {r.detail}" if r.detail else "")

    def evidence() -> StabilityEvidence:
        if step_A is None:
            raise ValueError("the drives' current resolution is unknown: set [acceptance] current_step_A")
        thresholds = StabilityThresholds(step_A)
        return stability_evidence(rows, segs, T, thresholds, cfg.rig.limits.current_limit_A, plan.predicted_peak_A, safety)

    spec = cfg.design_spec()
    weights = (performance_weight(spec.weights.performance), uncertainty_weight(spec.weights))
    evaluation, ev, m = evaluate(
        policy, evidence, lambda: plan.estimate(rows, segs, not incomplete), incomplete, accuracy_of(cfg),
        limits, weights, artifact.discrete, nominal_plant(cfg, artifact), plan.band,
    )  # fmt: skip
    checks = evaluation.checks
    verdicts = {p.value: policy_passes(with_policy(checks, p), p) for p in VerdictPolicy}
    record = collect_record(cfg, options.unit_serial, options.operator, options.station, started, time.time() - started)
    measured_s = (procedure.windows[-1].stop if procedure.windows else 0) * T
    result = AcceptanceResult(run, plan, policy, checks, verdicts, record, evaluation, m, ev, incomplete, measured_s)
    write_report(cfg, artifact, model, result, limits, step_A)
    return result


def _incomplete(run: RunOutcome) -> str:
    """Why the measurement is not complete ('' if it is)."""
    p, r = run.procedure, run.result
    assert p is not None
    if r.reason is not StopReason.REQUESTED:
        return f"the loop stopped: {r.reason.value}" + (f" ({r.detail})" if r.detail else "")
    if not p.completed:
        return p.error or "the procedure did not complete"
    if p.late_steps:
        return f"{p.late_steps} step(s) landed later than planned"
    if not r.safe_stop_ok:
        return "the safe stop failed"
    return ""


def _drive_current_step(opened: list[RigHardware]) -> float | None:
    """One unit of the drives' target torque as a current [A] (the coarser axis)."""
    steps = []
    for hw in opened:
        for drive in (hw.amplifiers.az, hw.amplifiers.el):
            scaling = getattr(drive, "scaling", None)
            gain = getattr(scaling, "gain_permille_per_A", None)
            if isinstance(gain, float | int) and gain > 0:
                steps.append(1.0 / float(gain))
    return max(steps) if steps else None


def result_lines(result: AcceptanceResult) -> list[str]:
    """The human summary: one line per check, then the verdicts."""
    lines = [
        f"{c.verdict.value.upper():<8} {c.id.value}. {c.name}{'' if c.decides else ' (informational)'}: {c.detail}"
        for c in result.checks
    ]
    others = ", ".join(f"{p}: {'PASS' if ok else 'FAIL'}" for p, ok in result.verdicts.items())
    state = "PASSED" if result.passed else "FAILED"
    if result.incomplete:
        state += f" (incomplete: {result.incomplete})"
    lines.append(f"acceptance {state} under policy {result.policy.value} ({others}); report in {result.run.run_dir}")
    return lines


__all__ = ["AcceptanceOptions", "AcceptanceResult", "result_lines", "run_acceptance"]
