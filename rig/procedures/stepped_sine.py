"""The stepped-sine measurement of S_o (paper §7, eq 26–27): the paper's method.

A sine on d_az alone gives the first column of S_o (S_o11, S_o21), on d_el
alone the second. The sine keeps its phase across the frequency steps. At
each frequency the dwell is

- a settle: as long as the design's predicted loop
  (:class:`rig.analysis.loop_model.LoopModel`) says the transient of this
  step, mode by mode and the slowest included, needs to add less than a
  third of the accuracy asked for to the estimate (so a step between close
  frequencies, or a long window, settles fast; a step from rest or a light
  mode takes longer);
- then whole periods of the sine, at least ``min_measure_s``, the frequency
  snapped so that they are a whole number of samples (the DFT at the sine's
  bin is then exact).

The sweep runs from the highest frequency down: the longest dwell comes
last, and while it runs the procedure reads back what it measured
(``Collect``) and adds points next to the peaks of sigma(S_o), of the
tests of eq 23–25, where the grid leaves them unresolved; those are
measured on both axes after the sweep. Quiet dwells (no injection) open and
close the procedure: the evidence of stability compares them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass

import numpy as np

from rig.analysis.frf import assemble_tones, estimate_tone
from rig.analysis.loop_model import LoopModel
from rig.analysis.measurement import AXES, Accuracy, Segment, SegmentKind
from rig.analysis.refine import refinement_frequencies
from rig.analysis.stability import BLOCK_S as RESIDUAL_BLOCK_S
from rig.loop.injection import Sine, Zero
from rig.procedures.scheduler import (
    Collect,
    Dwell,
    Procedure,
    Retune,
    SampleWindow,
    SetDisturbance,
    Step,
)

#: Figures to refine on, from the measured S_o at the frequencies of a first
#: pass: (n_figures, nf).
RefineOn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def log_frequencies(f_min_hz: float, f_max_hz: float, n: int) -> tuple[float, ...]:
    """``n`` frequencies evenly spaced in log between the two, rounded to 4 digits."""
    return tuple(float(f"{f:.4g}") for f in np.geomspace(f_min_hz, f_max_hz, n))


def check_frequencies(frequencies_hz: Sequence[float], sample_time_s: float, what: str = "frequency") -> None:
    """Raise ValueError naming the first frequency not in (0, Nyquist)."""
    nyquist = 0.5 / sample_time_s
    if len(frequencies_hz) == 0:
        raise ValueError(f"a measurement needs at least one {what}")
    for f in frequencies_hz:
        if not (isinstance(f, int | float) and math.isfinite(f) and 0.0 < f < nyquist):
            raise ValueError(f"{what} {f!r} Hz must be in (0, {nyquist:g}) Hz (Nyquist)")


@dataclass(frozen=True)
class SteppedSinePlan:
    """The frequencies, level and accuracy of one stepped-sine measurement.

    ``frequencies_hz`` in any order (the sweep sorts them; the measurement
    comes out sorted with its data). The sine's amplitude is
    ``amplitude_rad_s`` at every frequency, or, with a ``current_fraction``,
    at most that: the design's predicted K S_o then sets it per frequency and
    axis so that the current peaks at that fraction of ``current_limit_A``
    (at low frequencies, where the current is cheap, the sine stays at
    ``amplitude_rad_s``; where |K S_o| is large it is lowered).
    """

    frequencies_hz: tuple[float, ...]
    amplitude_rad_s: float
    sample_time_s: float
    accuracy: Accuracy = Accuracy()
    min_measure_s: float = 0.05
    quiet_s: float = 0.25
    refine: bool = True
    current_fraction: float | None = None
    current_limit_A: float = math.inf

    def amplitude(self, model: LoopModel, axis: int, f_hz: float) -> float:
        """The sine's amplitude at ``f_hz`` on ``axis`` (see the class)."""
        if self.current_fraction is None:
            return self.amplitude_rad_s
        gain = float(np.max(np.abs(model.current_gain(np.array([f_hz]))[0][:, axis])))
        return min(self.amplitude_rad_s, self.current_fraction * self.current_limit_A / max(gain, 1e-12))

    def __post_init__(self) -> None:
        check_frequencies(self.frequencies_hz, self.sample_time_s, "stepped-sine frequency")
        if not (math.isfinite(self.amplitude_rad_s) and self.amplitude_rad_s > 0.0):
            raise ValueError(f"stepped-sine amplitude must be > 0 rad/s, got {self.amplitude_rad_s!r}")
        for name in ("min_measure_s", "quiet_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0.0):
                raise ValueError(f"stepped-sine {name} must be > 0 s, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class Tone:
    """One scheduled frequency: snapped so that ``cycles`` periods are ``samples`` samples."""

    frequency_hz: float
    cycles: int
    samples: int


def snap(f_hz: float, min_measure_s: float, sample_time_s: float) -> Tone:
    """Whole periods of at least ``min_measure_s`` (and one), snapped to samples, below Nyquist."""
    cycles = max(1, math.ceil(f_hz * min_measure_s))
    samples = max(round(cycles / (f_hz * sample_time_s)), 2 * cycles + 1)
    return Tone(cycles / (samples * sample_time_s), cycles, samples)


def tones(plan: SteppedSinePlan, frequencies_hz: Sequence[float] | None = None) -> list[Tone]:
    """The plan's frequencies snapped, one per distinct result, highest first."""
    out: dict[float, Tone] = {}
    for f in plan.frequencies_hz if frequencies_hz is None else frequencies_hz:
        t = snap(f, plan.min_measure_s, plan.sample_time_s)
        out.setdefault(round(t.frequency_hz, 9), t)
    return sorted(out.values(), key=lambda t: -t.frequency_hz)


def settle_samples(
    model: LoopModel,
    plan: SteppedSinePlan,
    axis: int,
    tone: Tone,
    previous: Tone | None,
    current_tolerance_A: float,
    stopped: tuple[int, Tone] | None = None,
) -> int:
    """The settle of a step to ``tone`` from the steady state at ``previous``
    (None: from rest), with the sine of axis ``stopped`` stopped at the same
    sample if given: until the estimate is within its transient tolerance and
    the currents' transient adds less than ``current_tolerance_A`` to the
    amplitude spectrum of a residual block (what the stability evidence
    reads)."""
    a = plan.amplitude(model, axis, tone.frequency_hz)
    X = model.state_response(tone.frequency_hz, axis) * a
    X0 = np.zeros_like(X)
    if previous is not None:
        X0 = model.state_response(previous.frequency_hz, axis) * plan.amplitude(model, axis, previous.frequency_hz)
    jumps = [X0 - X]
    if stopped is not None:
        f_off = stopped[1].frequency_hz
        jumps.append(model.state_response(f_off, stopped[0]) * plan.amplitude(model, stopped[0], f_off))
    S = model.sensitivity(np.array([tone.frequency_hz]))[0]
    tol = np.full((4, 1), np.inf)
    for i in range(2):
        tol[i, 0] = plan.accuracy.transient_tolerance(a, float(abs(S[i, axis])))
    dx = np.zeros(X.shape[0])
    estimate = model.settle_samples(np.stack(jumps), dx, tol, (np.array([tone.frequency_hz]), tone.samples))
    # the currents' transient as the stability evidence reads it: in the amplitude spectrum of a residual block
    current = np.array([[np.inf], [np.inf], [current_tolerance_A], [current_tolerance_A]])
    block = round(RESIDUAL_BLOCK_S / plan.sample_time_s)
    return max(estimate, model.settle_samples(np.stack(jumps), dx, current, (None, block)))


def quiet_end_settle(
    model: LoopModel, axis: int, f_hz: float, amplitude: float, current_tolerance_A: float
) -> int:
    """Samples until the current's transient after the injection stops is within the tolerance."""
    X = model.state_response(f_hz, axis) * amplitude
    tol = np.array([np.inf, np.inf, current_tolerance_A, current_tolerance_A])
    return model.settle_samples(X, np.zeros(X.shape[0]), tol)


def planned_duration_s(plan: SteppedSinePlan, model: LoopModel, current_tolerance_A: float) -> float:
    """Loop time of the sweep without refinement (both axes, quiet dwells, settles)."""
    T = plan.sample_time_s
    grid = tones(plan)
    total = 2 * round(plan.quiet_s / T)
    for axis in range(2):
        previous = None
        stopped = (0, grid[-1]) if axis == 1 else None
        for t in grid:
            total += settle_samples(model, plan, axis, t, previous, current_tolerance_A, stopped) + t.samples
            previous, stopped = t, None
    f_last = grid[-1].frequency_hz
    total += quiet_end_settle(model, 1, f_last, plan.amplitude(model, 1, f_last), current_tolerance_A)
    return total * T


def stepped_sine(
    plan: SteppedSinePlan,
    model: LoopModel,
    refine_on: RefineOn | None = None,
    current_tolerance_A: float = 1e-3,
) -> Procedure:
    """The procedure (module docstring). Each dwell is labelled with its :class:`Segment`.

    ``refine_on`` gives the figures whose peaks are refined (None: no
    refinement); ``current_tolerance_A`` is what the current's transient may
    still be when the closing quiet dwell starts to count.
    """
    T = plan.sample_time_s
    quiet = round(plan.quiet_s / T)
    grid = tones(plan)
    refine = plan.refine and refine_on is not None and len(grid) >= 3
    count = _Count(total=2 + 2 * len(grid))
    count.index += 1
    yield Dwell(quiet, Segment(SegmentKind.QUIET_START, index=count.index, total=count.total))
    windows: list[SampleWindow] = []
    extra: list[Tone] = []
    for axis in range(2):
        sine = Sine(plan.amplitude(model, axis, grid[0].frequency_hz), grid[0].frequency_hz, T)
        yield SetDisturbance(AXES[axis], sine)  # type: ignore[arg-type]
        stopped = (0, grid[-1]) if axis == 1 else None
        windows += yield from _sweep(plan, model, axis, sine, grid, None, count, current_tolerance_A, stopped)
        if axis == 0:
            yield SetDisturbance("az", Zero())
    # Refinement: read back all but elevation's last dwell (its lowest frequency,
    # which is running by then), then measure the new points on elevation (its
    # sine goes on), then on azimuth.
    last = (1, grid[-1])
    if refine:
        rows = yield Collect(windows[0].start, windows[-2].stop)
        assert isinstance(rows, np.ndarray)
        assert refine_on is not None
        extra = _refinement(plan, model, rows, windows[:-1], windows[0].start, refine_on, grid)
        count.total += 2 * len(extra)
    if extra:
        yield from _sweep(plan, model, 1, sine, extra, grid[-1], count, current_tolerance_A, refined=True)
        yield SetDisturbance("el", Zero())
        sine = Sine(plan.amplitude(model, 0, extra[0].frequency_hz), extra[0].frequency_hz, T)
        yield SetDisturbance("az", sine)
        yield from _sweep(
            plan, model, 0, sine, extra, None, count, current_tolerance_A, (1, extra[-1]), refined=True
        )
        yield SetDisturbance("az", Zero())
        last = (0, extra[-1])
    else:
        yield SetDisturbance("el", Zero())
    f_last = last[1].frequency_hz
    end_settle = quiet_end_settle(model, last[0], f_last, plan.amplitude(model, last[0], f_last), current_tolerance_A)
    count.index += 1
    end = Segment(SegmentKind.QUIET_END, settle_samples=end_settle, index=count.index, total=count.total)
    yield Dwell(end_settle + quiet, end)


@dataclass
class _Count:
    """Where the procedure is, for the progress lines."""

    total: int
    index: int = 0


def _sweep(
    plan: SteppedSinePlan,
    model: LoopModel,
    axis: int,
    sine: Sine,
    seq: Sequence[Tone],
    previous: Tone | None,
    count: _Count,
    current_tolerance_A: float,
    stopped: tuple[int, Tone] | None = None,
    refined: bool = False,
) -> Generator[Step, SampleWindow | np.ndarray | None, list[SampleWindow]]:
    """The dwells of ``seq`` on one axis, the sine running (retuned from
    ``previous``); the first dwell also waits out the sine ``stopped`` on
    the other axis at its start."""
    windows = []
    for t in seq:
        amplitude = plan.amplitude(model, axis, t.frequency_hz)
        if previous is not None:
            yield Retune(sine, t.frequency_hz, amplitude)
        settle = settle_samples(model, plan, axis, t, previous, current_tolerance_A, stopped)
        stopped = None
        count.index += 1
        segment = Segment(
            SegmentKind.TONE, axis, t.frequency_hz, settle, t.cycles,
            index=count.index, total=count.total, refined=refined, amplitude_rad_s=amplitude,
        )  # fmt: skip
        window = yield Dwell(settle + t.samples, segment)
        assert isinstance(window, SampleWindow)
        windows.append(window)
        previous = t
    return windows


def _refinement(
    plan: SteppedSinePlan,
    model: LoopModel,
    rows: np.ndarray,
    windows: list[SampleWindow],
    offset: int,
    refine_on: RefineOn,
    grid: list[Tone],
) -> list[Tone]:
    """New tones next to unresolved peaks, from the dwells measured so far (ascending)."""
    def shape(f: np.ndarray, output: int) -> np.ndarray:
        return np.abs(model.sensitivity(f)[:, output, output])

    estimates = []
    for w in windows:
        if isinstance(w.label, Segment):
            estimates.append(estimate_tone(rows, w.label, w.start - offset, w.stop - offset, shape))
    m = assemble_tones(estimates).complete_points()
    if m.frequencies_hz.size < 3:
        return []
    figures = refine_on(m.frequencies_hz, m.S_o)
    noise = plan.accuracy.coverage_for(m.noise_dof) * np.max(m.relative_noise(plan.accuracy), axis=1)
    wanted = refinement_frequencies(
        m.frequencies_hz, figures, plan.accuracy.relative / 2.0, [t.frequency_hz for t in grid], noise
    )
    done = {round(t.frequency_hz, 9) for t in grid}
    fresh = [t for t in tones(plan, wanted) if round(t.frequency_hz, 9) not in done]
    return sorted(fresh, key=lambda t: t.frequency_hz)


__all__ = [
    "RefineOn",
    "SteppedSinePlan",
    "Tone",
    "check_frequencies",
    "log_frequencies",
    "planned_duration_s",
    "snap",
    "stepped_sine",
    "tones",
]
