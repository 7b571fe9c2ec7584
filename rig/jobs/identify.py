"""`gimbal-rig identify`: J and B_v (F_c) of one or both axes, estimated live while they move.

One session (:meth:`rig.session.session.Session.run`: the real-time policy,
status line, run directory, sample log and safe stop of every job) in open
loop: the controller commands zero and the identification procedure
(:mod:`rig.procedures.identification`) injects a current sine on each
excited axis, each at its own frequency (the paper's 4 Hz on azimuth, §3).
The loop's rows stream to a consumer process (:mod:`rig.jobs.identify_live`)
in which each axis has its own CD-EKF (eq 15,
:class:`identification.online.OnlineIdentifier`), fed row k's applied
current ``applied_<axis>_A`` and gyro rate ``rate_<axis>_rad_s`` (the rate
measured before that current acts, the filter's convention). The status line
shows J and B_v ± σ as they converge; the procedure ends when every axis has
converged (the rig file's ``[identification]`` criterion) or at the
duration limit, and the scheduler's final step takes the current to zero.

Written into the run directory, beside the session's files:

- ``identification.json``: per axis the model, each estimate with its filter
  σ and model error apart, the adequacy verdict and its evidence, when it
  converged; what the consumer did (how far behind it ran). Always, also
  when there is no result (the evidence);
- ``identification.png``: Figure 4, the estimates over a log time axis with
  ±2σ, the guess, the final value and, on the built-in emulator, the truth;
- ``plant-parameters.json`` (or merged into ``--plant FILE``): only if no
  axis' model was found inadequate.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from controller.artifact import package_versions
from identification.consistency import Adequacy
from identification.ekf import EkfTuning
from identification.errors import IdentificationError
from identification.model import AxisModel, DelayModel, ModelStructure
from identification.online import ConvergenceCriterion, IdentificationResult
from rig.config.files import check_writable, write_json
from rig.config.plant_file import (
    IDENTIFIED_THROUGH,
    AxisEstimate,
    load_plant_parameters,
    write_plant_parameters,
)
from rig.config.rigfile import RigConfig
from rig.emulator.config import TimeMode
from rig.errors import ConfigError, IdentificationFailedError, SafetyStopError
from rig.jobs.identify_live import AxisPlan, LiveIdentification, LiveOutcome, LivePlan
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import LoopResult, StopReason
from rig.procedures.identification import (
    AXES,
    AxisExcitation,
    check_excitations,
    check_motion,
    identification_procedure,
)
from rig.realtime import default_cpus
from rig.reports.identification_figure import AxisPanel, identification_figure
from rig.session.hardware import uses_builtin_emulator
from rig.session.session import Session

__all__ = ["AxisOutcome", "IdentifyOutcome", "identify_session", "summary_lines", "truth_of"]

#: The loop runs this much longer than the excitation, so that the
#: procedure (not the loop's own limit) ends it, with its final safe step.
LOOP_MARGIN_S = 1.0

#: the identification's parameter -> its stem and unit in the plant file
_KEYS = {
    "J_kgm2": ("inertia", "kgm2"),
    "B_v_Nms_per_rad": ("viscous_friction", "Nms_per_rad"),
    "F_c_Nm": ("coulomb_friction", "Nm"),
}


@dataclass(frozen=True)
class AxisOutcome:
    """One axis' identification."""

    axis: str
    excitation: AxisExcitation
    initial_guess: tuple[float, float, float]
    result: IdentificationResult
    estimate: AxisEstimate
    truth: dict[str, float] | None

    @property
    def verdict(self) -> Adequacy:
        assert self.result.consistency is not None
        return self.result.consistency.verdict


@dataclass(frozen=True)
class IdentifyOutcome:
    """What a session produced.

    Attributes
    ----------
    axes : per excited axis, its result (empty if the filters gave none)
    loop : the loop's result
    live : what the consumer did and sent
    run_dir : the run directory (samples, log, summary, identification.json, the plot)
    plant_path : the plant-parameters file written (None: not written, see ``problem``)
    plot_path : Figure 4 (None without results)
    problem : why no result was written ('' if one was)
    """

    axes: dict[str, AxisOutcome]
    loop: LoopResult
    live: LiveOutcome
    run_dir: Path
    plant_path: Path | None
    plot_path: Path | None
    problem: str = ""
    notes: list[str] = field(default_factory=list)
    sample_period_s: float = 0.0

    @property
    def written(self) -> bool:
        return self.plant_path is not None


def truth_of(cfg: RigConfig, axis: str) -> dict[str, float] | None:
    """The built-in emulator's truth of ``axis`` (None on any other rig)."""
    if not uses_builtin_emulator(cfg):
        return None
    e = getattr(cfg.emulator, axis)
    return {
        "J_kgm2": e.inertia_kgm2,
        "B_v_Nms_per_rad": e.viscous_friction_Nms_per_rad,
        "F_c_Nm": e.coulomb_friction_Nm,
    }


def _guess(cfg: RigConfig, axis: str, given: Sequence[float] | None) -> tuple[float, float, float]:
    values = (
        tuple(given) if given is not None else getattr(cfg.identification, f"initial_guess_{axis}")
    )
    if not values:
        section = getattr(cfg.axes, axis)
        values = (section.inertia_kgm2, section.viscous_friction_Nms_per_rad)
    if len(values) not in (2, 3):
        raise ConfigError(f"initial guess of {axis} {list(values)} must be J B_v or J B_v F_c")
    J, B, *rest = (float(v) for v in values)
    F = rest[0] if rest else 0.0
    if not (
        math.isfinite(J) and J > 0 and math.isfinite(B) and B > 0 and math.isfinite(F) and F >= 0
    ):
        raise ConfigError(
            f"initial guess of {axis} (J, B_v, F_c) = ({J:g}, {B:g}, {F:g}): J and B_v must be > 0, F_c >= 0"
        )
    return J, B, F


def identify_session(
    session: Session,
    axes: Sequence[str] = AXES,
    duration_s: float | None = None,
    amplitude_A: float | None = None,
    frequencies_hz: Mapping[str, float] | None = None,
    initial_guesses: Mapping[str, Sequence[float]] | None = None,
    delay_model: DelayModel | None = None,
    coulomb: bool | None = None,
    criterion: ConvergenceCriterion | None = None,
    plant_path: Path | None = None,
) -> IdentifyOutcome:
    """Excite ``axes`` with current sines, identify each live, write the results.

    Every argument left None takes the rig file's ``[identification]`` value
    (the guesses: ``initial_guess_<axis>``, else ``[axes.<axis>]``).

    Parameters
    ----------
    session : the rig, its real-time policy, status stream and run root
    axes : "az", "el" or both (one session, each at its own frequency)
    duration_s : the excitation's limit; it ends earlier on convergence
    amplitude_A : the sines' amplitude
    frequencies_hz : per axis
    initial_guesses : per axis (J, B_v) or (J, B_v, F_c)
    delay_model, coulomb : the EKF's model
    criterion : when the estimates count as converged
    plant_path : the plant-parameters file to write or merge into
        (default: ``plant-parameters.json`` in the run directory)

    Returns
    -------
    IdentifyOutcome
        With ``plant_path`` None when no result was written: an axis' model
        was inadequate, the loop stopped on a fault or was interrupted
        (``problem`` says which; the evidence stays in the run directory).

    Raises
    ------
    ConfigError
        Bad arguments (unknown axis, an amplitude above the current limit,
        a frequency above Nyquist, two harmonic frequencies, a bad duration,
        guess or criterion), before anything is enabled.
    IdentificationFailedError
        A filter diverged, or the live consumer failed (nothing written as
        a result; the run directory keeps the evidence).
    SafetyStopError
        The loop stopped on a fault before there was any result (e.g. the
        drives could not be enabled).
    BusError, GyroPortError
        The rig cannot be opened.
    """
    cfg = session.cfg
    ic = cfg.identification
    T = cfg.rig.sample_time_s
    for axis in axes:
        if axis not in AXES:
            raise ConfigError(f"axis {axis!r} is unknown: must be 'az' or 'el'")
    axes = tuple(a for a in AXES if a in axes)
    duration_s = ic.duration_s if duration_s is None else duration_s
    amplitude_A = ic.amplitude_A if amplitude_A is None else amplitude_A
    freqs = {"az": ic.frequency_az_hz, "el": ic.frequency_el_hz, **(frequencies_hz or {})}
    excitations = [AxisExcitation(a, amplitude_A, freqs[a]) for a in axes]  # type: ignore[arg-type]
    check_excitations(excitations, T, cfg.rig.limits.current_limit_A, cfg.rig.limits.slew_limit_A_per_s)
    plants = {a: cfg.axis_parameters(a) for a in axes}  # what the bench knows of the gimbal before this
    check_motion(excitations, plants, ic.max_rate_deg_s, ic.max_travel_deg)
    try:
        criterion = criterion or ConvergenceCriterion(
            ic.relative_std, ic.relative_drift, ic.drift_window_s, ic.min_time_s
        )
    except IdentificationError as exc:
        raise ConfigError(str(exc)) from None
    if not (math.isfinite(duration_s) and duration_s > criterion.min_time_s):
        raise ConfigError(
            f"duration {duration_s!r} s must be longer than the convergence criterion's minimum time {criterion.min_time_s:g} s"
        )
    structure = ModelStructure(
        ic.delay_model if delay_model is None else delay_model,
        ic.coulomb if coulomb is None else coulomb,
    )
    tuning = EkfTuning(measurement_std_rad_s=ic.measurement_std_rad_s)
    guesses = {a: _guess(cfg, a, (initial_guesses or {}).get(a)) for a in axes}
    plans = tuple(
        AxisPlan(
            a,
            AxisModel.from_axis_parameters(cfg.axis_parameters(a)),
            guesses[a],
            structure,
            tuning,
            criterion,
        )
        for a in axes
    )
    for p in plans:  # the filter's own checks of the guesses, now rather than in the consumer
        try:
            p.identifier(T, 0.1)
        except IdentificationError as exc:
            raise ConfigError(f"initial guess of {p.axis}: {exc}") from None
    if plant_path is not None:  # it is written (or merged into) at the end: refused now, not then
        check_writable(plant_path, "plant file")
        if plant_path.exists():
            load_plant_parameters(plant_path)
    max_rows = round(duration_s / T)
    rt = session.realtime
    loop_cpu = (rt.cpu if rt.cpu is not None else default_cpus()[0]) if rt.enabled else None
    plan = LivePlan(plans, T, max_rows, idle_only=rt.enabled, avoid_cpu=loop_cpu)
    progress = session.progress or (lambda _: None)
    label = "identify-" + "-".join(axes)
    progress(
        "exciting "
        + ", ".join(
            f"{e.axis} with {e.amplitude_A:g} A at {e.frequency_hz:g} Hz" for e in excitations
        )
        + f", open loop, until converged (at most {duration_s:g} s); EKF model {structure.label}"
    )
    lockstep = uses_builtin_emulator(cfg) and (session.time_mode or TimeMode(cfg.emulator.time_mode)) is TimeMode.LOCKSTEP
    with LiveIdentification(plan, max_rows + round(LOOP_MARGIN_S / T) + 1, lockstep) as live:
        procedure = identification_procedure(excitations, T, live.done, max_rows)
        run = session.run(
            open_loop_controller(T), label=label, duration_s=duration_s + LOOP_MARGIN_S, procedure=procedure,
            stream=live.stream, status_detail=live.status_text,
            summary={"excitation": [e.__dict__ for e in excitations], "model": structure.label},
        )  # fmt: skip
        outcome = live.finish(timeout_s=60.0 + max_rows * T * 2)
    run_dir, loop = run.run_dir, run.result
    live_doc = outcome.document(T)
    progress(
        f"run ended ({loop.reason.value}) after {loop.samples} samples; the EKF fed {outcome.fed}"
        + (f", fell behind {outcome.behind_episodes} time(s) by up to {live_doc['max_backlog_s'] * 1e3:.0f} ms and caught up"
           if outcome.behind_episodes else "")
    )  # fmt: skip
    summary = dict(run.summary)
    summary["identification"] = _json_safe(live_doc)
    write_json(run_dir / "summary.json", summary)

    evidence: dict[str, Any] = {
        "rig": summary.get("rig"),
        "rig_file": cfg.source,
        "run_dir": str(run_dir),
        "stop_reason": loop.reason.value,
        "live": live_doc,
        "axes": {},
    }
    if outcome.error:
        evidence["error"] = outcome.error
        write_json(run_dir / "identification.json", _json_safe(evidence))
        if loop.fault and not outcome.diverged:  # the loop's reason is the one to tell
            raise SafetyStopError(
                f"the loop stopped on a fault ({loop.reason.value}: {loop.detail}) before the identification had a "
                f"result; evidence in {run_dir}"
            )
        what = "a filter diverged" if outcome.diverged else "no result"
        raise IdentificationFailedError(
            f"{outcome.error} ({what}; nothing written as a result; evidence in {run_dir})"
        )

    results: dict[str, AxisOutcome] = {}
    for e in excitations:
        r = outcome.results[e.axis]
        estimate = _estimate(cfg, e, r, guesses[e.axis], loop, run_dir, summary, outcome)
        results[e.axis] = AxisOutcome(
            e.axis, e, guesses[e.axis], r, estimate, truth_of(cfg, e.axis)
        )
        evidence["axes"][e.axis] = estimate.document()
    write_json(run_dir / "identification.json", _json_safe(evidence))
    plot_path = run_dir / "identification.png"
    panels = [
        AxisPanel(o.axis, o.result, o.result.initial_guess, o.truth) for o in results.values()
    ]
    identification_figure(panels).savefig(plot_path, dpi=110)

    problem, notes = _problems(results, loop, duration_s)
    written: Path | None = None
    if not problem:
        written = plant_path if plant_path is not None else run_dir / "plant-parameters.json"
        write_plant_parameters(written, {a: o.estimate for a, o in results.items()})
    return IdentifyOutcome(results, loop, outcome, run_dir, written, plot_path, problem, notes, T)


def _problems(
    results: dict[str, AxisOutcome], loop: LoopResult, duration_s: float
) -> tuple[str, list[str]]:
    """Why the result must not be written ('' if it may), and what to say beside it."""
    notes: list[str] = []
    if loop.reason is StopReason.INTERRUPTED:
        return "interrupted before the end: the estimates are not a result", notes
    if loop.fault:
        return f"the loop stopped on a fault ({loop.reason.value}: {loop.detail})", notes
    # The filters are fed the current the loop applied; a drive at its own
    # limit made less, and the estimates fit a motor weaker than the real one.
    limited = {a: t for a, t in loop.drive_limited_time_by_axis_s.items() if a in results and t > 0.0}
    if limited:
        return (
            "the drive of " + " and ".join(f"{a} limited its current itself for {t:.3g} s" for a, t in limited.items())
            + " (statusword bit 11, internal limit active): the motor did not get the current the filter was fed; "
            "lower the amplitude (--amplitude-A) or raise the drive's own current limit",
            notes,
        )
    bad = [o for o in results.values() if o.verdict is Adequacy.INADEQUATE]
    if bad:
        reasons = "; ".join(
            f"{o.axis}: {o.result.consistency.reasons[0]}" for o in bad if o.result.consistency
        )
        return (
            f"the model ({bad[0].result.structure.label}) does not fit the data of {', '.join(o.axis for o in bad)} ({reasons})",
            notes,
        )
    # The estimates of an axis whose parameters were never updated are its
    # initial guesses, and a model that was never excited "fits" its noise;
    # an unconverged one is somewhere on the way. Neither is a plant to design for.
    held = [o.axis for o in results.values() if o.result.parameters_released_at_s is None]
    if held:
        return (
            f"the filter never updated J and B_v of {', '.join(held)}: the rate never rose out of the gyro noise, "
            "so the estimates are the initial guesses; raise the amplitude (--amplitude-A) or the duration (--duration)",
            notes,
        )
    unconverged = [o.axis for o in results.values() if o.result.converged_at_s is None]
    if unconverged:
        return (
            f"{', '.join(unconverged)} not converged within {duration_s:g} s (the criterion's sigma and drift "
            "not met): the estimates are still moving; run longer (--duration) or raise the amplitude (--amplitude-A)",
            notes,
        )
    for o in results.values():
        if o.verdict is Adequacy.INCONCLUSIVE and o.result.consistency is not None:
            notes.append(
                f"{o.axis}: the model's fit is inconclusive ({o.result.consistency.reasons[0]})"
            )
    return "", notes


def _estimate(
    cfg: RigConfig,
    e: AxisExcitation,
    r: IdentificationResult,
    guess: tuple[float, float, float],
    loop: LoopResult,
    run_dir: Path,
    summary: Mapping[str, object],
    live: LiveOutcome,
) -> AxisEstimate:
    assert r.inertia is not None and r.viscous_friction is not None and r.consistency is not None
    extra: dict[str, Any] = {}
    for p in r.parameters:
        stem, unit = _KEYS[p.name]
        if p.name == "F_c_Nm":  # J and B_v with their sigma are stated below
            extra["coulomb_friction_Nm"], extra["coulomb_friction_std_Nm"] = p.value, p.filter_std
        extra[f"{stem}_model_error_{unit}"] = None if math.isnan(p.model_error) else p.model_error
        extra[f"{stem}_total_uncertainty_{unit}"] = p.total_uncertainty
    extra["std_is"] = (
        "the *_std_* values are the EKF's sigma (measurement noise, the model taken as true)"
    )
    extra["model_error_is"] = (
        f"|estimate - estimate of the '{r.reference_structure.label if r.reference_structure else ''}' model on the "
        "same data|, a bias bound, not a sigma"
    )
    extra["total_uncertainty_is"] = (
        f"{r.inertia.coverage_factor:g} x std + model_error (half-width)"
    )
    extra["adequacy"] = r.consistency.verdict
    T = r.sample_period_s
    data = {
        "run_dir": str(run_dir),
        "rig": summary.get("rig"),
        "rig_file": cfg.source,
        "samples": int(r.time_s.size),
        "sample_rate_hz": cfg.rig.sample_rate_hz,
        "duration_s": r.time_s.size * T,
        "lost_samples": int(live.lost_samples),
        "stop_reason": loop.reason.value,
        "stopped_on_convergence": live.stopped_on_convergence,
        "excitation": {
            "kind": "current sine",
            "amplitude_A": e.amplitude_A,
            "frequency_hz": e.frequency_hz,
        },
        "columns": [f"applied_{e.axis}_A", f"rate_{e.axis}_rad_s"],
        "initial_guess": dict(r.initial_guess),
        # J and B_v are identified through these (torque = K_a K_t i, the gyro's
        # model): a design on another rig file's values would misread them
        "plant": {name: getattr(cfg.plant, name) for name in IDENTIFIED_THROUGH},
        "method": f"CD-EKF (eq 15) live beside the loop, model {r.structure.label}",
        "identification": r.document(),
        "identified_unix_s": time.time(),
    }
    return AxisEstimate(
        inertia_kgm2=r.inertia.value,
        inertia_std_kgm2=r.inertia.filter_std,
        viscous_friction_Nms_per_rad=r.viscous_friction.value,
        viscous_friction_std_Nms_per_rad=r.viscous_friction.filter_std,
        data=_json_safe(data),
        versions=_versions(),
        **_json_safe(extra),
    )


def _json_safe(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None (JSON has neither; a statistic of too few samples is NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _versions() -> dict[str, str]:
    out = {**package_versions(), "python": platform.python_version()}
    try:
        out["filterpy"] = metadata.version("filterpy")
    except metadata.PackageNotFoundError:
        out["filterpy"] = "not installed"
    return out


def summary_lines(outcome: IdentifyOutcome) -> list[str]:
    """What the CLI prints at the end: per axis the estimates with both uncertainties, the verdict."""
    lines = []
    for o in outcome.axes.values():
        r = o.result
        conv = (
            f"converged at {r.converged_at_s:.2f} s"
            if r.converged_at_s is not None
            else "not converged"
        )
        assert r.consistency is not None
        lines.append(
            f"{o.axis}: {conv}, model {r.structure.label}, fit {r.consistency.verdict.value}"
        )
        for p in r.parameters:
            me = "n/a" if math.isnan(p.model_error) else f"{p.model_error:.2g}"
            lines.append(
                f"  {p.name} = {p.value:.6g} ± {p.total_uncertainty:.2g} (sigma {p.filter_std:.2g}, model error {me})"
            )
    L, live = outcome.loop, outcome.live
    lines.append(
        f"loop: {L.reason.value}, {L.samples} samples, {L.lost_samples} lost; EKF fed {live.fed} samples"
    )
    if live.behind_episodes:
        lines.append(
            f"the EKF fell behind the loop {live.behind_episodes} time(s), by up to "
            f"{live.max_backlog_rows * outcome.sample_period_s * 1e3:.0f} ms of data, and caught up"
        )
    lines.extend(outcome.notes)
    return lines
