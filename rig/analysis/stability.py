"""Evidence that the closed loop is stable, which a frequency grid cannot step over.

A measurement at chosen frequencies says nothing about a lightly damped
mode between them; an unstable or limit-cycling loop shows itself in the
current instead, whatever is injected:

1. residual: the current with what was injected taken out (a stepped
   sine's tone and its harmonics, fitted exactly on whole periods; a
   multisine's periodic part, the mean period; the quiet dwells' mean),
   analysed in blocks of ``BLOCK_S``, holds noise and nothing narrowband;
2. quiet dwells: without injection, the current's energy at the end is that
   at the start (a stable loop returns to rest; an unstable one keeps what
   the sweep excited, and grows);
3. growth: the strongest narrowband component of the residual does not grow
   from the first segments of the procedure to the last;
4. saturation: the fraction of the whole procedure with the current
   clamped, where the design's predicted current stays below the limit.

Thresholds, and why:

- A narrowband component counts when it is significant against the local
  noise floor (the median of the neighbouring residual lines: a periodogram
  line of noise is exponentially distributed, so the line exceeds
  ``ln(M / false_alarm)`` times the floor's mean with probability
  ``false_alarm / M`` over M lines tested) *and* larger than the allowance
  of ``allowance_steps`` steps of the drives' current resolution q. The
  allowance is physics: a drive whose current comes in steps of q holds a
  stable loop in a limit cycle of its quantizer, the command oscillating
  around the first step with an amplitude between q/2 and about q (the
  quantizer's describing function is zero below q/2 and falls towards 1
  above); twice the step is still such a limit cycle at most, while an
  unstable mode or a clamp-limited oscillation grows far beyond.
- The quiet dwells' variance ratio is tested against the F distribution at
  the same false-alarm probability, with the equivalent degrees of freedom
  of each periodogram, and must also exceed the allowance's RMS.
- A component that dies out (its envelope falling below ``DECAYED`` of
  itself within the block or the closing dwell: a time constant under about
  0.27 s over the 0.25 s dwell) is a transient of a lightly damped but
  stable mode, ringing longer than the design's loop said: it is noted, not
  failed. An unstable mode grows, a limit cycle keeps its amplitude. Each
  such mode is kept (:class:`Mode`, with its decay time constant): a
  frequency grid that steps over it has not measured S_o's peak there, and
  the validity check asks for a measured frequency within its
  :attr:`Mode.resolution_hz`.
- Growth counts when the component ends more than ``growth_factor`` larger
  than it started, significant, and above q (half the allowance): the
  quantizer's limit cycle, once there, keeps its amplitude, at most q.
- Saturation counts when more than ``saturation_fraction`` of the
  procedure is clamped where the predicted peak current is below
  ``saturation_margin`` of the limit: a clamp-limited oscillation clamps a
  sizeable part of every cycle, an excitation that grazes the limit a few
  samples (that, with an excitation predicted near the limit, only spoils
  the measurement, a check of its own). A segment predicted at the limit is
  no evidence either way: its residual is not analysed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.stats

from rig.analysis.measurement import AXES, Segment, SegmentKind

#: Neighbouring residual lines on each side that give the local noise floor.
FLOOR_LINES = 8
#: Harmonics of a stepped sine's tone left out of its residual (distortion, not instability).
TONE_HARMONICS = 5


@dataclass(frozen=True)
class StabilityThresholds:
    """See the module docstring."""

    current_step_A: float
    allowance_steps: float = 2.0
    false_alarm: float = 1e-3
    growth_factor: float = 2.0
    saturation_fraction: float = 0.01
    saturation_margin: float = 0.8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.current_step_A) and self.current_step_A > 0.0):
            raise ValueError(f"current step must be > 0 A, got {self.current_step_A!r}")

    @property
    def allowance_A(self) -> float:
        return self.allowance_steps * self.current_step_A


@dataclass(frozen=True)
class Component:
    """A narrowband component of the current's residual."""

    axis: int
    frequency_hz: float
    amplitude_A: float
    floor_A: float
    significant: bool
    where: str
    time_s: float

    def text(self) -> str:
        return f"{self.amplitude_A * 1e3:.3g} mA at {self.frequency_hz:.4g} Hz on {AXES[self.axis]} ({self.where})"


@dataclass(frozen=True)
class Mode:
    """A lightly damped, stable mode seen ringing and dying out.

    Attributes
    ----------
    axis : 0 (az) or 1 (el)
    frequency_hz : where it rings
    time_constant_s : of its envelope's decay, e^(-t/tau): tau = 1 / (zeta w_n)
    """

    axis: int
    frequency_hz: float
    time_constant_s: float

    @property
    def resolution_hz(self) -> float:
        """Half its half-power half-bandwidth, 1 / (4 pi tau): a frequency this
        close reads its resonance's peak within 1 dB (|1 / (1 + j/2)|)."""
        return 1.0 / (4.0 * math.pi * self.time_constant_s) if self.time_constant_s > 0.0 else math.inf

    def text(self) -> str:
        return (
            f"a lightly damped mode at {self.frequency_hz:.4g} Hz on {AXES[self.axis]} "
            f"(decay time constant {self.time_constant_s:.3g} s)"
        )


@dataclass
class StabilityEvidence:
    """What the run shows; :attr:`stable` is the check's verdict."""

    reasons: list[str] = field(default_factory=list)
    frequency_hz: float | None = None
    strongest: Component | None = None
    quiet_rms_A: tuple[tuple[float, float], tuple[float, float]] | None = None
    quiet_threshold: tuple[float, float] | None = None
    growth: tuple[float, float] | None = None  # (factor, frequency)
    saturated_fraction: float = 0.0
    unexpected_saturated_fraction: float = 0.0
    allowance_A: float = 0.0
    notes: list[str] = field(default_factory=list)
    conclusive: bool = False  # the closing quiet dwell was measured
    ringing: list[int] = field(default_factory=list)  # axes whose closing dwell holds a dying transient
    modes: list[Mode] = field(default_factory=list)  # the lightly damped modes seen dying out

    @property
    def stable(self) -> bool:
        """No failing evidence (see :attr:`conclusive` for whether the evidence is whole)."""
        return not self.reasons

    def fail(self, reason: str, frequency_hz: float | None) -> None:
        self.reasons.append(reason)
        if self.frequency_hz is None and frequency_hz is not None:
            self.frequency_hz = frequency_hz

    def detail(self) -> str:
        if self.reasons:
            head = f"NOT STABLE at {self.frequency_hz:.4g} Hz: " if self.frequency_hz is not None else "NOT STABLE: "
            return head + "; ".join(self.reasons)
        parts = [f"no narrowband residual above {self.allowance_A * 1e3:.3g} mA"]
        if self.strongest is not None:
            parts.append(f"largest {self.strongest.text()}")
        if self.quiet_rms_A is not None:
            (s_az, s_el), (e_az, e_el) = self.quiet_rms_A
            parts.append(f"quiet RMS start {s_az * 1e3:.3g}/{s_el * 1e3:.3g} mA, end {e_az * 1e3:.3g}/{e_el * 1e3:.3g} mA")
        parts.append(f"saturated {100 * self.saturated_fraction:.2f} % of the procedure")
        text = "; ".join(parts)
        if not self.conclusive:
            text = "not shown: the procedure ended before its closing quiet dwell (no failing evidence in what was measured: " + text + ")"
        return text


#: Length of the blocks the residual is analysed in (2 Hz lines).
BLOCK_S = 0.5
#: A block with less of its samples measured than this is not analysed.
MIN_BLOCK_FILL = 0.5


@dataclass(frozen=True)
class _Spectrum:
    """A residual amplitude spectrum of one axis in one block of the run."""

    f_hz: np.ndarray
    amplitude_A: np.ndarray
    floor_A: np.ndarray  # NaN where not a residual line
    keep: np.ndarray  # the residual lines
    where: str
    time_s: float
    residual: np.ndarray  # the block's residual samples (0 where not measured)
    measured: np.ndarray  # which of them are measured

    def dying(self, f_hz: float, T: float) -> bool:
        """The component at ``f_hz`` dies out within the block: its envelope over the
        last quarter is below ``DECAYED`` of that over the first (a transient
        ringing, not a sustained oscillation); False when a quarter is not measured."""
        ratio = self._envelope_ratio(f_hz, T)
        return ratio is not None and ratio < DECAYED

    def time_constant_s(self, f_hz: float, T: float) -> float:
        """The decay time constant of the component at ``f_hz`` from its envelope's
        ratio between the block's first and last quarter (3/4 of the block apart)."""
        ratio = self._envelope_ratio(f_hz, T)
        span_s = 0.75 * self.residual.size * T
        return -span_s / math.log(ratio) if ratio is not None and 0.0 < ratio < 1.0 else 0.0

    def _envelope_ratio(self, f_hz: float, T: float) -> float | None:
        n = self.residual.size // 4
        phasor = np.exp(-2j * math.pi * f_hz * np.arange(self.residual.size) * T)
        z = self.residual * phasor
        quarters = []
        for part in (slice(0, n), slice(self.residual.size - n, self.residual.size)):
            m = self.measured[part]
            if np.sum(m) < 0.25 * n:
                return None
            quarters.append(abs(np.sum(z[part][m])) / np.sum(m))
        return quarters[1] / quarters[0] if quarters[0] > 0 else None


def _hann_amplitude(x: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    w = np.hanning(x.size)
    X = np.fft.rfft((x - x.mean()) * w)
    return np.fft.rfftfreq(x.size, T), 2.0 * np.abs(X) / np.sum(w)


def _floor(amplitude: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Local mean noise amplitude (sqrt of the mean power) from the median of
    the kept lines around each line."""
    power = amplitude**2
    idx = np.flatnonzero(keep)
    out = np.full(amplitude.size, np.nan)
    for pos, i in enumerate(idx):
        lo, hi = max(0, pos - FLOOR_LINES), min(idx.size, pos + FLOOR_LINES + 1)
        out[i] = math.sqrt(float(np.median(power[idx[lo:hi]])) / math.log(2.0))
    return out


def _keep_lines(X: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """The signal made of the DFT lines ``lines`` of X only."""
    Y = np.zeros_like(X)
    Y[lines] = X[lines]
    return Y


def residual(
    rows: np.ndarray, segments: Sequence[tuple[Segment, int, int]], analysed: Callable[[Segment], bool]
) -> tuple[np.ndarray, np.ndarray]:
    """The current with what was injected taken out, per axis, and where it is measured.

    Returns (r, measured): (2, n) each over the whole log. A stepped sine's
    dwell loses its mean, its tone and the tone's harmonics (an exact fit on
    whole periods: all of them when the dwell has several periods, the first
    ``TONE_HARMONICS`` when it has one, where every line is a harmonic); a
    multisine record its periodic part (the mean period); quiet dwells their
    mean. Settling parts are not measured, nor segments ``analysed`` refuses
    (where the current is predicted at its limit, the loop is not linear).
    """
    n = len(rows)
    r = np.zeros((2, n))
    measured = np.zeros(n, bool)
    records: dict[int, list[tuple[int, int]]] = {}
    for seg, a, b in segments:
        a0, b = a + seg.settle_samples, min(b, n)
        if a0 >= b or not analysed(seg):
            continue
        if seg.kind is SegmentKind.PERIOD:
            records.setdefault(seg.experiment, []).append((a0, b))
            continue
        if seg.kind is SegmentKind.SETTLE:
            continue
        for axis in range(2):
            u = np.asarray(rows[f"applied_{AXES[axis]}_A"][a0:b], dtype=float)
            if seg.kind is SegmentKind.TONE:
                X = np.fft.rfft(u)
                c = seg.cycles
                lines = np.arange(0, X.size, c) if c > 1 else np.arange(min(TONE_HARMONICS + 1, X.size))
                r[axis, a0:b] = u - np.fft.irfft(_keep_lines(X, lines), u.size)
            else:
                r[axis, a0:b] = u - u.mean()
        measured[a0:b] = True
    for spans in records.values():
        lengths = {b - a for a, b in spans}
        if len(lengths) != 1:
            continue
        for axis in range(2):
            periods = np.stack([np.asarray(rows[f"applied_{AXES[axis]}_A"][a:b], float) for a, b in spans])
            mean = periods.mean(axis=0)
            for (a, b), u in zip(spans, periods, strict=True):
                r[axis, a:b] = u - mean
        for a, b in spans:
            measured[a:b] = True
    return r, measured


def _spectra(
    rows: np.ndarray, segments: Sequence[tuple[Segment, int, int]], T: float, analysed: Callable[[Segment], bool]
) -> list[tuple[int, _Spectrum]]:
    """Residual spectra per axis in blocks of ``BLOCK_S`` over the procedure, in time order.

    Samples not measured (settling) are left out of a block with its window
    (zero weight): a component that lasts through them keeps its phase.
    """
    r, measured = residual(rows, segments, analysed)
    if not segments:
        return []
    a0, b0 = segments[0][1], min(segments[-1][2], len(rows))
    L = round(BLOCK_S / T)
    w = np.hanning(L)
    f = np.fft.rfftfreq(L, T)
    out: list[tuple[int, _Spectrum]] = []
    names = {k: str(seg) for seg, k, _ in segments}
    starts = sorted(names)
    # tiled back from the end (the closing quiet dwell is always whole), plus the start
    blocks = sorted({a0, *range(b0 - L, a0 - 1, -L)}) if b0 - a0 >= L else []
    for a in blocks:
        b = a + L
        m = measured[a:b]
        weight = w * m
        if np.sum(m) < MIN_BLOCK_FILL * L:
            continue
        where = names[starts[max(0, int(np.searchsorted(starts, a + L // 2, side="right")) - 1)]]
        for axis in range(2):
            X = np.fft.rfft(r[axis, a:b] * weight)
            amp = 2.0 * np.abs(X) / np.sum(weight)
            keep = np.ones(f.size, bool)
            keep[:2] = False  # the mean's and the window's own lines
            text = f"{a * T:.2f}-{b * T:.2f} s, {where}"
            out.append((axis, _Spectrum(f, amp, _floor(amp, keep), keep, text, a * T, r[axis, a:b] * m, m)))
    return out


def _peak_frequency(f: np.ndarray, amp: np.ndarray, i: int) -> float:
    """The peak's frequency by parabolic interpolation of the log amplitude."""
    if 0 < i < amp.size - 1 and np.all(amp[i - 1 : i + 2] > 0):
        a, b, c = np.log(amp[i - 1 : i + 2])
        den = a - 2 * b + c
        if den < 0:
            return float(f[i] + 0.5 * (a - c) / den * (f[1] - f[0]))
    return float(f[i])


def stability_evidence(
    rows: np.ndarray,
    segments: Sequence[tuple[Segment, int, int]],
    sample_time_s: float,
    thresholds: StabilityThresholds,
    current_limit_A: float,
    predicted_peak_A: Callable[[Segment], float],
    safety_stop: str | None = None,
) -> StabilityEvidence:
    """The four kinds of evidence of the module docstring, over the run's rows.

    Parameters
    ----------
    segments : the procedure's dwells, (segment, start, stop)
    predicted_peak_A : the design's predicted peak current of a segment
    safety_stop : why the loop stopped itself, if it did and the plan never
        asks for the current limit (it counts as evidence; the frequency is
        then named from the last samples)
    """
    T = sample_time_s
    ev = StabilityEvidence(allowance_A=thresholds.allowance_A)

    def analysed(seg: Segment) -> bool:
        return predicted_peak_A(seg) < thresholds.saturation_margin * current_limit_A

    # the closing quiet dwell first: a mode still dying out there is no residual of its own
    _quiet(rows, segments, T, thresholds, ev)
    end_start = min((a for s, a, _ in segments if s.kind is SegmentKind.QUIET_END), default=None)
    spectra = [
        (axis, sp)
        for axis, sp in _spectra(rows, segments, T, analysed)
        if not (axis in ev.ringing and end_start is not None and sp.time_s + BLOCK_S > end_start * T)
    ]
    lines = sum(int(np.sum(s.keep)) for _, s in spectra)
    gamma = math.log(max(lines, 1) / thresholds.false_alarm)
    # 1. residual
    detections: list[Component] = []
    dying: list[Component] = []
    best: Component | None = None
    for axis, s in spectra:
        if not np.any(s.keep):
            continue
        amp = np.where(s.keep, s.amplitude_A, 0.0)
        i = int(np.argmax(amp))
        floor = float(s.floor_A[i])
        significant = bool(amp[i] ** 2 > gamma * floor**2)
        comp = Component(axis, _peak_frequency(s.f_hz, s.amplitude_A, i), float(amp[i]), floor, significant, s.where, s.time_s)
        if best is None or comp.amplitude_A > best.amplitude_A:
            best = comp
        if significant and comp.amplitude_A > thresholds.allowance_A:
            if s.dying(comp.frequency_hz, T):
                dying.append(comp)
                ev.modes.append(Mode(axis, comp.frequency_hz, s.time_constant_s(comp.frequency_hz, T)))
            else:
                detections.append(comp)
    ev.strongest = best
    if dying and not detections:
        loudest = max(dying, key=lambda c: c.amplitude_A)
        ev.notes.append(f"a transient rings and dies out: {loudest.text()} (a lightly damped mode, stable)")
    if detections:
        worst = max(detections, key=lambda c: c.amplitude_A)
        ev.fail(f"narrowband residual {worst.text()}, above the allowance of {thresholds.allowance_A * 1e3:.3g} mA", worst.frequency_hz)
    # 3. growth
    if best is not None:
        _growth(spectra, best, thresholds, gamma, ev)
    # 4. saturation
    _saturation(rows, segments, T, thresholds, current_limit_A, predicted_peak_A, ev)
    if safety_stop:
        tail = rows[max(0, len(rows) - round(0.5 / T)) :]
        f_stop = None
        if len(tail) > 16:
            amps = [_hann_amplitude(np.asarray(tail[f"applied_{a}_A"], float), T) for a in AXES]
            axis = int(np.argmax([a[1][2:].max() for a in amps]))
            f, amp = amps[axis]
            f_stop = _peak_frequency(f, amp, int(np.argmax(amp[2:])) + 2)
        ev.fail(f"the loop stopped itself: {safety_stop}", f_stop)
    return ev


def _quiet(
    rows: np.ndarray, segments: Sequence[tuple[Segment, int, int]], T: float, th: StabilityThresholds, ev: StabilityEvidence
) -> None:
    start = [(a + s.settle_samples, b) for s, a, b in segments if s.kind is SegmentKind.QUIET_START]
    end = [(a + s.settle_samples, b) for s, a, b in segments if s.kind is SegmentKind.QUIET_END]
    if not start or not end or end[-1][1] > len(rows):
        if not end:
            ev.notes.append("no closing quiet dwell (the procedure did not reach it)")
        return
    rms: list[list[float]] = [[], []]
    thresholds = []
    for a_name in AXES:
        (s0, s1), (e0, e1) = start[0], end[-1]
        xs = np.asarray(rows[f"applied_{a_name}_A"][s0:s1], float)
        xe = np.asarray(rows[f"applied_{a_name}_A"][e0:e1], float)
        vs, ve = float(np.var(xs)), float(np.var(xe))
        rms[0].append(math.sqrt(vs))
        rms[1].append(math.sqrt(ve))
        crit = float(scipy.stats.f.ppf(1.0 - th.false_alarm, _dof(xe), _dof(xs)))
        thresholds.append(crit)
        if ve > vs * crit and math.sqrt(ve) > th.allowance_A / math.sqrt(2.0):
            f, amp = _hann_amplitude(xe, T)
            f_end = _peak_frequency(f, amp, int(np.argmax(amp[2:])) + 2)
            ratio = _envelope_ratio(xe, f_end, T)
            grew = f"the current's RMS on {a_name} without injection grew from {math.sqrt(vs) * 1e3:.3g} mA at the start to {math.sqrt(ve) * 1e3:.3g} mA at the end (mostly at {f_end:.4g} Hz"
            if ratio < DECAYED:
                # a stable, lightly damped mode still ringing after the injection: it dies out
                tau = -(e1 - e0) * T / math.log(ratio) if ratio > 0 else 0.0
                ev.ringing.append(AXES.index(a_name))
                ev.modes.append(Mode(AXES.index(a_name), f_end, tau))
                ev.notes.append(f"{grew}, decaying: time constant {tau:.3g} s): a lightly damped mode, stable")
            else:
                ev.fail(f"{grew}, not decaying)", f_end)
    ev.quiet_rms_A = ((rms[0][0], rms[0][1]), (rms[1][0], rms[1][1]))
    ev.quiet_threshold = (thresholds[0], thresholds[1])
    ev.conclusive = True


#: The closing quiet dwell's dominant component counts as dying out when its
#: envelope over the last quarter of the dwell is below this fraction of that
#: over the first quarter (a sustained or growing one stays near 1 or above).
DECAYED = 0.5


def _envelope_ratio(x: np.ndarray, f_hz: float, T: float) -> float:
    """|amplitude at f| over the last quarter of x over that over the first quarter."""
    n = x.size // 4
    if n < 2:
        return 1.0
    phasor = np.exp(-2j * math.pi * f_hz * np.arange(x.size) * T)
    z = (x - x.mean()) * phasor
    first, last = abs(np.mean(z[:n])), abs(np.mean(z[-n:]))
    return last / first if first > 0 else math.inf


def _dof(x: np.ndarray) -> float:
    """Equivalent degrees of freedom of a variance estimate: (sum P)^2 / sum P^2 over the periodogram, times 2."""
    P = np.abs(np.fft.rfft(x - x.mean()))[1:] ** 2
    if P.size == 0 or not np.any(P > 0):
        return 2.0
    return max(2.0, 2.0 * float(np.sum(P)) ** 2 / float(np.sum(P**2)))


def _growth(
    spectra: list[tuple[int, _Spectrum]], best: Component, th: StabilityThresholds, gamma: float, ev: StabilityEvidence
) -> None:
    """The strongest component's amplitude, segment by segment in time order."""
    track = []
    for axis, s in spectra:
        if axis != best.axis or s.f_hz.size < 3:
            continue
        df = s.f_hz[1] - s.f_hz[0]
        i = round(best.frequency_hz / df)
        if not 2 <= i < s.f_hz.size - 1:
            continue
        near = s.floor_A[i - 1 : i + 2]
        floor = float(np.nanmax(near)) if np.any(np.isfinite(near)) else math.nan
        track.append((float(np.max(s.amplitude_A[i - 1 : i + 2])), floor))
    if len(track) < 3:
        return
    first = float(np.median([a for a, _ in track[: max(1, len(track) // 3)]]))
    last, last_floor = track[-1]
    factor = last / first if first > 0 else math.inf
    ev.growth = (factor, best.frequency_hz)
    significant = last**2 > gamma * last_floor**2 if math.isfinite(last_floor) else True
    if factor > th.growth_factor and last > th.current_step_A and significant:
        ev.fail(
            f"the component at {best.frequency_hz:.4g} Hz on {AXES[best.axis]} grew {factor:.3g}-fold across the "
            f"procedure to {last * 1e3:.3g} mA",
            best.frequency_hz,
        )


def _saturation(
    rows: np.ndarray,
    segments: Sequence[tuple[Segment, int, int]],
    T: float,
    th: StabilityThresholds,
    limit_A: float,
    predicted_peak_A: Callable[[Segment], float],
    ev: StabilityEvidence,
) -> None:
    if not segments:
        return
    a0, b0 = segments[0][1], min(segments[-1][2], len(rows))
    sat = np.asarray(rows["saturated_az"][a0:b0], bool) | np.asarray(rows["saturated_el"][a0:b0], bool)
    if sat.size == 0:
        return
    ev.saturated_fraction = float(np.mean(sat))
    unexpected = 0
    worst: tuple[int, int, int] | None = None
    for seg, a, b in segments:
        if predicted_peak_A(seg) >= th.saturation_margin * limit_A:
            continue
        n = int(np.sum(sat[max(a - a0, 0) : max(min(b, b0) - a0, 0)]))
        unexpected += n
        if n and (worst is None or n > worst[0]):
            worst = (n, a, b)
    ev.unexpected_saturated_fraction = unexpected / sat.size
    if ev.unexpected_saturated_fraction > th.saturation_fraction and worst is not None:
        _, a, b = worst
        amps = [_hann_amplitude(np.asarray(rows[f"applied_{x}_A"][a:b], float), T) for x in AXES]
        axis = int(np.argmax([m[1][2:].max() if m[1].size > 2 else 0.0 for m in amps]))
        f, amp = amps[axis]
        i = int(np.argmax(amp[2:])) + 2 if amp.size > 2 else 0
        f_sat = _peak_frequency(f, amp, i)
        ev.fail(
            f"the current was clamped {100 * ev.unexpected_saturated_fraction:.1f} % of the procedure where the design "
            f"predicts it below {th.saturation_margin:g} of the limit (an oscillation against the clamp at {f_sat:.4g} Hz)",
            f_sat,
        )


__all__ = ["Component", "Mode", "StabilityEvidence", "StabilityThresholds", "stability_evidence"]
