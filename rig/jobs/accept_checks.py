"""The five checks of an acceptance run, from what it measured.

Order and skips: (1) stability and (2) validity are always evaluated; the
tests (3)–(5) only on a stable loop's valid, complete S_o (an unstable
loop's "S_o" is no frequency response, an invalid one no measurement): else
they are skipped, saying why. An evaluation that raises is an error case,
never a lost report.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import control as ct
import numpy as np

from rig.analysis.criteria import (
    Band,
    Certificate,
    Curves,
    Figure,
    curves,
    design_certificate,
    worst,
)
from rig.analysis.frf import FrequencyResponse
from rig.analysis.measurement import Accuracy
from rig.analysis.stability import Mode, StabilityEvidence
from rig.config.acceptance import Check, CheckId, Verdict, VerdictPolicy

NAMES = {
    CheckId.STABLE: "closed loop stable",
    CheckId.VALID: "measurement valid",
    CheckId.PAPER: "the paper's tests, eq 23-25, on the measured S_o",
    CheckId.NOMINAL_PERFORMANCE: "nominal performance of this unit",
    CheckId.IN_SET: "this unit within the uncertainty set the design covers",
}


@dataclass(frozen=True)
class Limits:
    np_limit: float = 1.0
    rs_limit: float = 1.0
    rp_limit: float = 1.05


@dataclass
class Evaluation:
    """The checks and what they were computed from."""

    checks: list[Check] = field(default_factory=list)
    figures: dict[str, Figure] = field(default_factory=dict)
    curves: Curves | None = None
    certificate: Certificate | None = None


def _timed(check_id: CheckId, policy: VerdictPolicy, work: Callable[[], tuple[Verdict, str]]) -> Check:
    started = time.perf_counter()
    try:
        verdict, detail = work()
    except Exception as exc:  # reported as an error case, never lost with the report
        verdict = Verdict.ERROR
        detail = "evaluation failed: " + "".join(traceback.format_exception_only(type(exc), exc)).strip()
    return Check(check_id, NAMES[check_id], verdict, detail, check_id in policy.deciding, time.perf_counter() - started)


def validity(
    m: FrequencyResponse | None,
    incomplete: str,
    accuracy: Accuracy,
    band: Band | None = None,
    modes: Sequence[Mode] = (),
) -> tuple[Verdict, str]:
    """Complete; the measured frequencies cover ``band`` and resolve each
    lightly damped mode the stability check saw (``modes``); no saturation, no
    lost, stale or status-flagged sample where measured; noise (and distortion) per point within the
    accuracy asked for."""
    problems = []
    if incomplete:
        problems.append(f"incomplete: {incomplete}")
    if m is None:
        return Verdict.FAILED, "; ".join(problems or ["nothing measured"])
    short = band.shortfall(m.frequencies_hz[m.measured]) if band is not None else ""
    if short:
        problems.append(short)
    problems += _unresolved(m.frequencies_hz[m.measured], modes)
    for k, f in enumerate(m.frequencies_hz):
        for j, a in enumerate(("az", "el")):
            if m.saturated[k, j]:
                problems.append(f"{a} at {f:.4g} Hz: saturated")
            elif m.lost_samples[k, j]:
                problems.append(f"{a} at {f:.4g} Hz: {m.lost_samples[k, j]} samples lost")
            elif m.stale[k, j]:
                problems.append(f"{a} at {f:.4g} Hz: {m.stale[k, j]} stale samples (not acted on)")
            elif m.flagged[k, j]:
                problems.append(f"{a} at {f:.4g} Hz: {m.flagged[k, j]} samples with a gyro status flag")
    noise = accuracy.coverage_for(m.noise_dof) * m.relative_noise(accuracy)
    allowed = accuracy.relative
    for k, f in enumerate(m.frequencies_hz):
        for j, a in enumerate(("az", "el")):
            if not math.isfinite(noise[k, j]) and m.measured[k]:
                problems.append(f"{a} at {f:.4g} Hz: no noise estimate")
            elif noise[k, j] > allowed:
                problems.append(f"{a} at {f:.4g} Hz: noise {100 * noise[k, j]:.2f} % (allowed {100 * allowed:.2f} %)")
    if math.isfinite(m.distortion) and m.distortion > allowed:
        problems.append(f"nonlinear distortion {100 * m.distortion:.2f} % of the response (allowed {100 * allowed:.2f} %)")
    if len(problems) > 6:
        problems = [*problems[:6], f"and {len(problems) - 6} more"]
    if problems:
        return Verdict.FAILED, "; ".join(problems)
    worst_noise = float(max((x for x in noise.ravel() if math.isfinite(x)), default=math.nan))
    dist = (
        "distortion below the noise" if m.distortion == 0.0
        else f"distortion {100 * m.distortion:.3g} % of the response" if math.isfinite(m.distortion) else ""
    )  # fmt: skip
    parts = [
        f"{m.frequencies_hz.size} frequencies, complete, no saturation, no lost sample",
        *([f"they cover {band.text()}"] if band is not None else []),
        f"noise at most {100 * worst_noise:.2f} % of S_o ({_coverage_text(accuracy, m.noise_dof)}; allowed {100 * allowed:.2f} %)",
    ]
    return Verdict.PASSED, "; ".join(parts + ([dist] if dist else []))


def _coverage_text(accuracy: Accuracy, dof: float) -> str:
    k = accuracy.coverage_for(dof)
    if not math.isfinite(dof):
        return f"coverage {k:g}"
    return f"coverage {k:.3g}: {accuracy.coverage:g} sigma's confidence with {dof:g} degrees of freedom"


def _unresolved(f_hz: np.ndarray, modes: Sequence[Mode]) -> list[str]:
    """The modes no measured frequency comes close enough to: between two grid
    points a resonance's peak in S_o is not measured, and the checks on the
    sup of S_o would pass on the points beside it."""
    problems = []
    for mode in modes:
        if f_hz.size and float(np.min(np.abs(f_hz - mode.frequency_hz))) <= mode.resolution_hz:
            continue
        below = f_hz[f_hz < mode.frequency_hz]
        above = f_hz[f_hz > mode.frequency_hz]
        between = (
            f"between the measured {below.max():.4g} and {above.min():.4g} Hz" if below.size and above.size
            else "outside the measured frequencies"
        )  # fmt: skip
        problems.append(
            f"{mode.text()} rings {between}: S_o's peak there is not measured; measure again with a frequency "
            f"within {mode.resolution_hz:.2g} Hz of it (the multisine's bins, or --frequencies)"
        )
    return problems


def evaluate(
    policy: VerdictPolicy,
    evidence: Callable[[], StabilityEvidence],
    measurement: Callable[[], FrequencyResponse],
    incomplete: str,
    accuracy: Accuracy,
    limits: Limits,
    weights: tuple[ct.StateSpace, ct.StateSpace],
    controller: ct.StateSpace,
    nominal_plant: ct.StateSpace,
    band: Band | None = None,
) -> tuple[Evaluation, StabilityEvidence | None, FrequencyResponse | None]:
    """The five checks (module docstring)."""
    out = Evaluation()
    ev_box: list[StabilityEvidence] = []
    m_box: list[FrequencyResponse] = []

    def stable() -> tuple[Verdict, str]:
        ev = evidence()
        ev_box.append(ev)
        if not ev.stable:
            return Verdict.FAILED, ev.detail()
        return (Verdict.PASSED if ev.conclusive else Verdict.SKIPPED), ev.detail()

    def valid() -> tuple[Verdict, str]:
        try:
            m = measurement()
        except ValueError as exc:
            return validity(None, incomplete or str(exc), accuracy, band)
        m_box.append(m)
        modes = ev_box[0].modes if ev_box else ()
        return validity(m, incomplete, accuracy, band, modes)

    out.checks.append(_timed(CheckId.STABLE, policy, stable))
    out.checks.append(_timed(CheckId.VALID, policy, valid))
    m = m_box[0] if m_box else None
    if out.checks[0].verdict is not Verdict.PASSED:
        why = "not evaluated: the closed loop is not shown stable (an unstable loop's S_o is no frequency response)"
    elif out.checks[1].verdict is not Verdict.PASSED:
        why = "not evaluated: the measurement is not valid"
    else:
        why = ""
    We, W1 = weights
    if not why and m is not None:
        c = accuracy.coverage_for(m.noise_dof)
        box: dict[str, Curves] = {}

        def paper() -> tuple[Verdict, str]:
            cv = curves(m.complete_points(), We, W1, controller, nominal_plant)
            box["c"] = cv
            out.curves = cv
            f = cv.f_hz
            figs = [
                cv.ws.figure(f, limits.np_limit, True, c),
                cv.wt.figure(f, limits.rs_limit, True, c),
                cv.rp.figure(f, limits.rp_limit, False, c),
            ]
            out.figures.update({g.name: g for g in figs})
            return worst(figs), "; ".join(g.text() for g in figs)

        def nominal() -> tuple[Verdict, str]:
            cv = box["c"]
            fig = cv.ws.figure(cv.f_hz, limits.np_limit, True, c)
            return fig.verdict, fig.text() + " (eq 23 on this unit's S_o)"

        def in_set() -> tuple[Verdict, str]:
            cv = box["c"]
            fig = cv.in_set.figure(cv.f_hz, 1.0, True, c)
            out.figures["in set"] = fig
            cert = design_certificate(nominal_plant, controller, We, W1)
            out.certificate = cert
            # the set is only shown where the unit's plant is measured: above the
            # grid the loop gain is too small to back the plant out of S_o
            text = f"max sigma(W_1^-1 E_o) = {fig.text()} over the measured {cv.f_hz.min():.3g}..{cv.f_hz.max():.4g} Hz"
            if not cert.stable:
                return Verdict.FAILED, text + "; the design's nominal sampled loop is unstable: it covers no set"
            cert_text = f"the design's certificate RP {cert.rp_peak:.4f} at {cert.rp_peak_hz:.3g} Hz covers the set"
            if cert.rp_peak > limits.rp_limit:
                return Verdict.FAILED, text + f"; but the design's certificate RP {cert.rp_peak:.4f} exceeds {limits.rp_limit:g}"
            return fig.verdict, text + "; " + cert_text

        out.checks.append(_timed(CheckId.PAPER, policy, paper))
        if "c" in box:
            out.checks.append(_timed(CheckId.NOMINAL_PERFORMANCE, policy, nominal))
            out.checks.append(_timed(CheckId.IN_SET, policy, in_set))
        else:
            for cid in (CheckId.NOMINAL_PERFORMANCE, CheckId.IN_SET):
                out.checks.append(Check(cid, NAMES[cid], Verdict.ERROR, out.checks[-1].detail, cid in policy.deciding))
    else:
        for cid in (CheckId.PAPER, CheckId.NOMINAL_PERFORMANCE, CheckId.IN_SET):
            out.checks.append(Check(cid, NAMES[cid], Verdict.SKIPPED, why or "not evaluated", cid in policy.deciding))
    return out, (ev_box[0] if ev_box else None), m


def with_policy(checks: list[Check], policy: VerdictPolicy) -> list[Check]:
    """The same checks, marked as the other policy counts them."""
    return [replace(c, decides=c.id in policy.deciding) for c in checks]


__all__ = ["NAMES", "Evaluation", "Limits", "evaluate", "validity", "with_policy"]
