"""The polarity check: does each axis' motor turn the gimbal the way its gyro channel says?

A reversed motor (or phase order), a wrong channel sign in ``[gyro]``, or
the two drives' node ids swapped make the stabilization loop's feedback
positive: the current grows until the saturation limit stops the loop. This
procedure finds it in open loop with small current pulses, before any loop
is closed.

Per axis, in turn (the controller commands zero): a quiet baseline, then a
current doublet, ``+i`` for ``pulse`` samples and ``-i`` for as many (the
second half brakes the axis back to about rest, so it travels little:
``K_a K_t i t^2 / J``), then a settle long enough for the gyro's delay. The
response of a channel is the signed extremum of its rate, less its baseline
mean, from the doublet's start to the settle's end; for a correctly wired
axis the doublet's first half drives its own channel positive.

The verdict (:func:`polarity_verdicts`), in this order:

- the other axis' channel moved more than :data:`CROSS_RATIO` times the
  own one: the axes are swapped (node ids or gyro channels);
- the own channel moved less than :data:`MIN_RESPONSE_FRACTION` of the
  nominal plant's response (or within the baseline's noise): no response;
- it moved negative: reversed;
- else ok.

The scheduler's final safe step takes the currents to zero, and the
session's safe stop disables the drives, on every exit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rig.loop.injection import Constant, Zero
from rig.procedures.scheduler import Axis, Dwell, Procedure, SampleWindow, SetCurrent

__all__ = [
    "CROSS_RATIO",
    "MIN_RESPONSE_FRACTION",
    "AxisPolarity",
    "AxisWiring",
    "PolarityPlan",
    "polarity_procedure",
    "polarity_verdicts",
]

#: The other axis' channel may move this fraction of the own one's response
#: (a real gimbal couples its axes a little; swapped axes move the wrong
#: channel many times more than the right one).
CROSS_RATIO = 0.5
#: The own channel must move at least this fraction of the nominal plant's
#: response (generous: the rig file's inertia may be off by a factor of several).
MIN_RESPONSE_FRACTION = 0.2
#: ... and at least this many times the baseline's noise (its standard deviation).
NOISE_FACTOR = 10.0

_OTHER: Mapping[Axis, Axis] = {"az": "el", "el": "az"}


@dataclass(frozen=True)
class PolarityPlan:
    """The pulses: ``current_A`` for ``pulse_samples``, then minus it as long.

    Attributes
    ----------
    current_A : the doublet's amplitude, A (> 0)
    pulse_samples : each half's length
    baseline_samples : the quiet samples before each doublet
    settle_samples : the samples after it (at least the gyro's delay)
    axes : which axes, in order
    """

    current_A: float
    pulse_samples: int
    baseline_samples: int
    settle_samples: int
    axes: tuple[Axis, ...] = ("az", "el")

    @property
    def samples(self) -> int:
        """The procedure's length in samples."""
        return len(self.axes) * (self.baseline_samples + 2 * self.pulse_samples + self.settle_samples)


@dataclass(frozen=True)
class AxisWiring:
    """What the rig file says about one axis, for the verdict's words and its expectation.

    Attributes
    ----------
    axis : ``"az"`` or ``"el"``
    node_id : the axis' drive
    channel : its signed gyro channel (``"+Z"``)
    expected_rad_s : the nominal plant's response to the doublet's first
        half, K_a K_t i t / J (friction and the gyro's dynamics neglected)
    """

    axis: Axis
    node_id: int
    channel: str
    expected_rad_s: float


@dataclass(frozen=True)
class AxisPolarity:
    """One axis' verdict.

    Attributes
    ----------
    axis, node_id, channel : which
    current_A, pulse_s : the doublet
    own_rad_s : the signed response of the axis' own channel
    other_rad_s : that of the other axis' channel
    expected_rad_s : the nominal plant's
    noise_rad_s : the baseline's standard deviation on the own channel
    ok : the axis turns the gimbal the way its channel says
    detail : one line: what moved, and the verdict
    """

    axis: Axis
    node_id: int
    channel: str
    current_A: float
    pulse_s: float
    own_rad_s: float
    other_rad_s: float
    expected_rad_s: float
    noise_rad_s: float
    ok: bool
    detail: str

    def document(self) -> dict[str, object]:
        """The verdict as JSON-ready data (an unchecked axis' responses as None)."""

        def number(x: float) -> float | None:
            return None if math.isnan(x) else x

        return {
            "axis": self.axis,
            "node_id": self.node_id,
            "gyro_channel": self.channel,
            "current_A": self.current_A,
            "pulse_s": self.pulse_s,
            "own_response_rad_s": number(self.own_rad_s),
            "other_response_rad_s": number(self.other_rad_s),
            "expected_rad_s": self.expected_rad_s,
            "noise_rad_s": number(self.noise_rad_s),
            "ok": self.ok,
            "detail": self.detail,
        }


def polarity_procedure(plan: PolarityPlan) -> Procedure:
    """Per axis: baseline, ``+i``, ``-i``, zero and settle (the windows labelled ``"az push"`` and so on)."""
    for axis in plan.axes:
        yield Dwell(plan.baseline_samples, label=f"{axis} baseline")
        yield SetCurrent(axis, Constant(plan.current_A))
        yield Dwell(plan.pulse_samples, label=f"{axis} push")
        yield SetCurrent(axis, Constant(-plan.current_A))
        yield Dwell(plan.pulse_samples, label=f"{axis} brake")
        yield SetCurrent(axis, Zero())
        yield Dwell(plan.settle_samples, label=f"{axis} settle")


def _signed_extremum(x: np.ndarray) -> float:
    return float(x[int(np.argmax(np.abs(x)))]) if x.size else 0.0


def polarity_verdicts(
    rows: np.ndarray,
    windows: Sequence[SampleWindow],
    plan: PolarityPlan,
    wiring: Mapping[Axis, AxisWiring],
    sample_time_s: float,
) -> list[AxisPolarity]:
    """Each planned axis' verdict from the run's rows and the procedure's windows.

    Parameters
    ----------
    rows : the run's sample log (``rate_az_rad_s``, ``rate_el_rad_s``)
    windows : the completed dwells (an axis whose windows are missing is
        reported not ok: the run ended before its doublet)
    plan : the pulses that ran
    wiring : per axis its node, channel and expected response
    sample_time_s : T, for the pulse's length in words
    """
    by_label = {w.label: w for w in windows}
    pulse_s = plan.pulse_samples * sample_time_s
    out = []
    for axis in plan.axes:
        w = wiring[axis]
        other = _OTHER[axis]
        name = f"axis {axis} (node {w.node_id}, gyro {w.channel})"
        pulse = f"{plan.current_A:+.3g} A for {pulse_s * 1e3:.0f} ms"
        base, push, settle = (by_label.get(f"{axis} {part}") for part in ("baseline", "push", "settle"))
        if base is None or push is None or settle is None or settle.stop > len(rows):
            out.append(
                AxisPolarity(axis, w.node_id, w.channel, plan.current_A, pulse_s, math.nan, math.nan,
                             w.expected_rad_s, math.nan, False, f"{name}: not checked, the run ended before its pulse")
            )  # fmt: skip
            continue
        own_rate = np.asarray(rows[f"rate_{axis}_rad_s"], dtype=float)
        other_rate = np.asarray(rows[f"rate_{other}_rad_s"], dtype=float)
        quiet = slice(base.start, base.stop)
        moving = slice(push.start, settle.stop)
        own = _signed_extremum(own_rate[moving] - own_rate[quiet].mean())
        cross = _signed_extremum(other_rate[moving] - other_rate[quiet].mean())
        noise = float(own_rate[quiet].std())
        floor = max(MIN_RESPONSE_FRACTION * abs(w.expected_rad_s), NOISE_FACTOR * noise)
        moved = f"{pulse} moved its channel by {own:+.3g} rad/s (nominal {w.expected_rad_s:+.3g})"
        moved += f" and {other}'s by {cross:+.3g} rad/s"
        if abs(cross) > CROSS_RATIO * abs(own) and abs(cross) >= floor:
            ok, verdict = False, (
                f"the {other} axis moved, not this one: az and el swapped (the drives' [axes] node_id, "
                f"or [gyro] azimuth_channel / elevation_channel)"
            )
        elif abs(own) < floor:
            ok, verdict = False, (
                f"no response (at least {floor:.3g} rad/s expected): drive not powered, a brake on, "
                f"or this axis on another gyro channel"
            )
        elif own < 0.0:
            key = "azimuth_channel" if axis == "az" else "elevation_channel"
            ok, verdict = False, (
                f"the wrong way: a reversed motor (or phase order), or the wrong sign of [gyro] {key}; "
                "closed, the loop's feedback would be positive"
            )
        else:
            ok, verdict = True, "ok"
        out.append(
            AxisPolarity(axis, w.node_id, w.channel, plan.current_A, pulse_s, own, cross,
                         w.expected_rad_s, noise, ok, f"{name}: {moved}: {verdict}")
        )  # fmt: skip
    return out
