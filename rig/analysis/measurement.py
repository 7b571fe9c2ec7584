"""What an S_o measurement is made of: the segments a procedure injects and
the accuracy it is asked for.

A procedure labels each of its dwells with a :class:`Segment` (what was
injected, what of it is transient); the estimators and the stability
evidence read the run's sample log through those labels and the dwells'
sample windows (:class:`Window`, which the scheduler's ``SampleWindow``
is).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Protocol

import scipy.stats

AXES = ("az", "el")


class SegmentKind(enum.Enum):
    QUIET_START = "quiet, before any injection"
    QUIET_END = "quiet, after the injection"
    TONE = "stepped sine"
    SETTLE = "multisine, settling"
    PERIOD = "multisine, measured period"


@dataclass(frozen=True)
class Segment:
    """One dwell of a procedure (its label).

    Attributes
    ----------
    kind : what the dwell is
    axis : TONE: the axis whose d carries the sine (0 az, 1 el)
    frequency_hz : TONE: the sine's frequency (whole periods of samples)
    settle_samples : samples at the dwell's start that are transient, not measured
    cycles : TONE: whole periods of the sine in the measured part
    experiment, period : SETTLE, PERIOD: the multisine experiment (0: both
        axes +, 1: elevation's sign flipped) and the period's index
    index, total : where the dwell is in the procedure (progress)
    refined : TONE: added near a peak the first pass found
    amplitude_rad_s : TONE: the sine's amplitude
    """

    kind: SegmentKind
    axis: int = -1
    frequency_hz: float = 0.0
    settle_samples: int = 0
    cycles: int = 0
    experiment: int = -1
    period: int = -1
    index: int = 0
    total: int = 0
    refined: bool = False
    amplitude_rad_s: float = 0.0

    def __str__(self) -> str:
        where = f"[{self.index}/{self.total}]" if self.total else ""
        if self.kind is SegmentKind.TONE:
            what = f"{AXES[self.axis]} {self.frequency_hz:.4g} Hz" + (" (refinement)" if self.refined else "")
        elif self.kind in (SegmentKind.SETTLE, SegmentKind.PERIOD):
            name = "AB"[self.experiment]
            what = f"multisine {name} " + ("settling" if self.kind is SegmentKind.SETTLE else f"period {self.period + 1}")
        else:
            what = self.kind.value
        return f"{where} {what}".strip()


class Window(Protocol):
    """A dwell's samples, ``start`` (inclusive) to ``stop`` (exclusive) of the run."""

    @property
    def label(self) -> Hashable: ...
    @property
    def start(self) -> int: ...
    @property
    def stop(self) -> int: ...


def segments(windows: Sequence[Window]) -> list[tuple[Segment, int, int]]:
    """(segment, start, stop) of every window labelled with a :class:`Segment`."""
    return [(w.label, w.start, w.stop) for w in windows if isinstance(w.label, Segment)]


@dataclass(frozen=True)
class Accuracy:
    """The accuracy a measurement of S_o is asked for.

    Within ``magnitude_db`` and ``phase_deg`` of the truth where |S_o| is
    above ``floor_db``; below it, the same absolute error as at the floor.

    Attributes
    ----------
    coverage : the coverage factor of a stated uncertainty (2: about 95 %)
        when the standard deviation is known; for one estimated from few
        degrees of freedom see :meth:`coverage_for`
    """

    magnitude_db: float = 0.3
    phase_deg: float = 2.0
    floor_db: float = -30.0
    coverage: float = 2.0

    def __post_init__(self) -> None:
        for name in ("magnitude_db", "phase_deg", "coverage"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"accuracy {name} must be > 0, got {value!r}")
        if not math.isfinite(self.floor_db):
            raise ValueError(f"accuracy floor_db must be finite, got {self.floor_db!r}")

    def coverage_for(self, degrees_of_freedom: float) -> float:
        """The coverage factor of a standard deviation estimated with ``degrees_of_freedom``:
        Student's t quantile at the confidence ``coverage`` gives a known one
        (2: 97.7 % one-sided, 95.4 % two-sided). A multisine's three periods
        give four (the complex spread over P periods has 2 (P - 1)): 2.87, not 2."""
        if not math.isfinite(degrees_of_freedom):
            return self.coverage
        if degrees_of_freedom < 1.0:
            return math.inf
        return float(scipy.stats.t.ppf(scipy.stats.norm.cdf(self.coverage), degrees_of_freedom))

    @property
    def relative(self) -> float:
        """The complex relative error both bounds allow (the smaller of the two)."""
        return min(10.0 ** (self.magnitude_db / 20.0) - 1.0, math.radians(self.phase_deg))

    @property
    def floor(self) -> float:
        return 10.0 ** (self.floor_db / 20.0)

    def transient_tolerance(self, amplitude: float, gain: float) -> float:
        """What a transient may add to the estimate of ``gain`` (|S_o|) times an
        input of ``amplitude``: a third of the budget (the rest: the noise, and
        the difference between the design's model that sized the settle and
        the unit)."""
        return self.relative / 3.0 * amplitude * max(gain, self.floor)


__all__ = ["AXES", "Accuracy", "Segment", "SegmentKind", "Window", "segments"]
