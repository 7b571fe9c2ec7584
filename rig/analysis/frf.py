"""Estimates of S_o from a run's sample log, with their uncertainty.

With r = 0 and the output disturbance d injected into the feedback, the
loop's feedback signal is y_fb = S_o d (eq 27), y_fb = r - e from the log.

Stepped sine (the paper's method): each dwell has a sine on d_j alone and
measures whole periods, so the DFT at the sine's bin is exact::

    S_o,ij(f) = Y_i / D_j,   Y = (2/N) sum_n y_n e^{-j 2 pi c n / N}   (c periods in N samples)

and its uncertainty is the noise level around f, from the neighbouring
bins of the same window that are not harmonics of f. The rate noise enters
where d does (y_fb = S_o (d + n)), so that y_fb's noise follows |S_o|,
steeply at low frequencies: each bin is referred to the input by the
expected |S_o,ii| there (``noise_shape``, the design's prediction) and
the mean level brought back to f. With one period every bin is a harmonic;
the even ones are read then: the loop's nonlinearities (the drives'
quantization, the current clamp) are odd-symmetric, and a tone through an
odd-symmetric nonlinearity makes odd harmonics only, so that 2f, 4f, ...
hold the noise.

Multisine: both axes at once in two experiments, A with (m_az, m_el) and B
with (m_az, -m_el), P whole periods each. Per period p and bin k::

    [Y_A  Y_B] = S_o [M_az  M_az; M_el  -M_el]
    S_o[:, 0] = (Y_A + Y_B) / (2 M_az),   S_o[:, 1] = (Y_A - Y_B) / (2 M_el)

S_o is the mean over the periods and its standard deviation the spread
across them over sqrt(P). Bins of the period that are not excited carry
no linear response: their periodic part (the mean over periods) is the
nonlinear distortion, their spread the noise.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import control as ct
import numpy as np

from rig.analysis.measurement import AXES, Accuracy, Segment, SegmentKind

#: Neighbouring bins on each side that give a stepped-sine point's noise level.
NOISE_BINS = 4


def feedback_signal(rows: np.ndarray, axis: int) -> np.ndarray:
    """y_fb of an axis from the log: r - e."""
    a = AXES[axis]
    return np.asarray(rows[f"reference_{a}_rad_s"] - rows[f"error_{a}_rad_s"], dtype=float)


def disturbance(rows: np.ndarray, axis: int) -> np.ndarray:
    return np.asarray(rows[f"disturbance_{AXES[axis]}_rad_s"], dtype=float)


@dataclass(frozen=True)
class FrequencyResponse:
    """A measured S_o(e^{j 2 pi f T}), sorted by frequency with its data.

    Attributes
    ----------
    frequencies_hz : (nf,) ascending
    S_o : (nf, 2, 2) complex; ``S_o[k, i, j]`` from d_j to y_fb,i (NaN: not measured)
    std : (nf, 2, 2) standard deviation of each complex entry (sqrt E|dS|^2)
    saturated : (nf, 2) the current was limited while column j at f was measured
    lost_samples : (nf, 2) gyro samples lost then
    complete : every point of the plan was measured (False: a partial
        measurement, e.g. interrupted)
    stale_samples : (nf, 2) rows the loop did not act on (too old: nothing sent), or None: none
    status_samples : (nf, 2) rows with a gyro status flag set (counted, acted on), or None: none
    distortion : relative level of the nonlinear distortion, where measured
        (multisine), else NaN
    noise_dof : the degrees of freedom of ``std`` (the fewest of any point):
        a multisine's spread over P periods has 2 (P - 1), a stepped-sine
        dwell's noise level two per neighbouring bin it is read from
    """

    frequencies_hz: np.ndarray
    S_o: np.ndarray
    std: np.ndarray
    saturated: np.ndarray
    lost_samples: np.ndarray
    complete: bool = True
    distortion: float = math.nan
    notes: tuple[str, ...] = field(default=())
    stale_samples: np.ndarray | None = None
    status_samples: np.ndarray | None = None
    noise_dof: float = math.inf

    @property
    def stale(self) -> np.ndarray:
        return np.zeros_like(self.lost_samples) if self.stale_samples is None else self.stale_samples

    @property
    def flagged(self) -> np.ndarray:
        return np.zeros_like(self.lost_samples) if self.status_samples is None else self.status_samples

    @staticmethod
    def sorted(
        f_hz: np.ndarray, S: np.ndarray, std: np.ndarray, saturated: np.ndarray, lost: np.ndarray, **kw: object
    ) -> FrequencyResponse:
        """Sorted by frequency, every array with it."""
        order = np.argsort(np.asarray(f_hz, dtype=float), kind="stable")
        for key in ("stale_samples", "status_samples"):
            if kw.get(key) is not None:
                kw[key] = np.asarray(kw[key])[order]
        return FrequencyResponse(
            np.asarray(f_hz, dtype=float)[order], np.asarray(S)[order], np.asarray(std)[order],
            np.asarray(saturated)[order], np.asarray(lost)[order], **kw,  # type: ignore[arg-type]
        )  # fmt: skip

    @property
    def measured(self) -> np.ndarray:
        """(nf,) both columns measured at f."""
        return np.all(np.isfinite(self.S_o.reshape(len(self.frequencies_hz), -1)), axis=1)

    @property
    def valid(self) -> np.ndarray:
        """(nf, 2): measured, not saturated, no lost sample."""
        finite = np.all(np.isfinite(self.S_o), axis=1)
        return finite & ~self.saturated & (self.lost_samples == 0) & (self.stale == 0) & (self.flagged == 0)

    def relative_noise(self, accuracy: Accuracy) -> np.ndarray:
        """(nf, 2): the largest std of column j over its size (at least the floor); NaN where not measured."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a column not measured is all NaN
            size = np.maximum(np.nanmax(np.abs(self.S_o), axis=1), accuracy.floor)
            return np.asarray(np.nanmax(self.std, axis=1) / size)

    def complete_points(self) -> FrequencyResponse:
        """The frequencies where the whole matrix was measured."""
        k = self.measured
        return FrequencyResponse(
            self.frequencies_hz[k], self.S_o[k], self.std[k], self.saturated[k], self.lost_samples[k],
            self.complete, self.distortion, self.notes, self.stale[k], self.flagged[k], self.noise_dof,
        )  # fmt: skip

    def frd(self) -> ct.FrequencyResponseData:
        """As python-control's FRD (2 x 2, frequencies in rad/s)."""
        return ct.frd(np.moveaxis(self.S_o, 0, -1), 2 * np.pi * self.frequencies_hz)

    def sigma(self) -> np.ndarray:
        """Singular values (nf, 2), largest first."""
        return np.linalg.svd(self.S_o, compute_uv=False)


# --- stepped sine --------------------------------------------------------------
@dataclass(frozen=True)
class ToneEstimate:
    """One dwell of a stepped sine: column ``axis`` of S_o at ``frequency_hz``."""

    axis: int
    frequency_hz: float
    column: np.ndarray  # (2,) complex
    std: np.ndarray  # (2,)
    saturated: bool
    lost_samples: int
    stale_samples: int = 0
    status_samples: int = 0
    noise_dof: float = math.inf  # of ``std``: two per bin its noise level is read from


def tone_dft(x: np.ndarray, cycles: int) -> complex:
    """(2/N) sum x_n e^{-j 2 pi c n / N}: the complex amplitude of c whole periods."""
    n = np.arange(x.size)
    return complex(2.0 / x.size * np.sum(x * np.exp(-2j * math.pi * cycles * n / x.size)))


#: The expected |S_o,ii| at some frequencies (f_hz, output i): the shape of y_fb's noise.
NoiseShape = Callable[[np.ndarray, int], np.ndarray]


def _noise_bins(cycles: int, n_bins: int) -> list[int]:
    """The bins a dwell's noise level is read from: around the tone's, not its
    harmonics (with one period: the even harmonics), not DC."""
    if cycles == 1:
        return [b for b in range(2, 2 * NOISE_BINS + 1, 2) if b < n_bins]
    near = range(cycles - NOISE_BINS, cycles + NOISE_BINS + 1)
    return [b for b in near if b % cycles and 1 <= b < n_bins]


def _noise_level(x: np.ndarray, cycles: int, f_tone_hz: float, shape: NoiseShape | None, output: int) -> float:
    """The (2/N)-scaled DFT's noise at the tone's bin, from :func:`_noise_bins`,
    referred through ``shape`` (module docstring)."""
    X = 2.0 / x.size * np.fft.rfft(x - x.mean())
    bins = _noise_bins(cycles, X.size)
    if not bins:
        return math.nan
    power = np.abs(X[bins]) ** 2
    if shape is None:
        return float(np.sqrt(np.mean(power)))
    f_bins = np.asarray(bins, dtype=float) * f_tone_hz / cycles
    expected = shape(np.r_[f_tone_hz, f_bins], output)
    return float(np.sqrt(np.mean(power / np.maximum(expected[1:], 1e-12) ** 2)) * expected[0])


def estimate_tone(
    rows: np.ndarray, segment: Segment, start: int, stop: int, noise_shape: NoiseShape | None = None
) -> ToneEstimate:
    """The column of one stepped-sine dwell (rows of the whole run, window start..stop).

    ``noise_shape``: the expected |S_o,ii| (module docstring); None: the
    noise taken as flat around f.

    Raises
    ------
    ValueError
        The window is not a tone or lies outside the log.
    """
    if segment.kind is not SegmentKind.TONE:
        raise ValueError(f"not a stepped-sine dwell: {segment}")
    a, b = start + segment.settle_samples, stop
    if b > len(rows) or a >= b:
        raise ValueError(f"dwell {segment} ({start}..{stop}) outside the {len(rows)} samples logged")
    part = rows[a:b]
    D = tone_dft(disturbance(part, segment.axis), segment.cycles)
    col = np.empty(2, complex)
    std = np.empty(2)
    for i in range(2):
        y = feedback_signal(part, i)
        col[i] = tone_dft(y, segment.cycles) / D
        std[i] = _noise_level(y, segment.cycles, segment.frequency_hz, noise_shape, i) / abs(D)
    window = rows[start:stop]
    saturated = bool(np.any(window["saturated_az"]) or np.any(window["saturated_el"]))
    dof = 2.0 * len(_noise_bins(segment.cycles, (b - a) // 2 + 1))
    return ToneEstimate(
        segment.axis, segment.frequency_hz, col, std, saturated, int(np.sum(window["lost_samples"])),
        *_flagged_rows(window), noise_dof=dof,
    )  # fmt: skip


def _flagged_rows(rows: np.ndarray) -> tuple[int, int]:
    """(stale rows, rows with a gyro status flag): the loop did not act on the first, the gyro
    doubted the second; a measured window with either is no valid point."""
    return int(np.count_nonzero(rows["stale"])), int(np.count_nonzero(rows["gyro_status"]))


def assemble_tones(tones: Sequence[ToneEstimate], complete: bool = True) -> FrequencyResponse:
    """S_o from the columns of a stepped sine (a frequency one axis lacks is NaN there)."""
    freqs = sorted({round(t.frequency_hz, 9) for t in tones})
    index = {f: k for k, f in enumerate(freqs)}
    nf = len(freqs)
    S = np.full((nf, 2, 2), np.nan + 0j)
    std = np.full((nf, 2, 2), np.nan)
    sat = np.zeros((nf, 2), bool)
    lost = np.zeros((nf, 2), int)
    stale = np.zeros((nf, 2), int)
    flagged = np.zeros((nf, 2), int)
    for t in tones:
        k = index[round(t.frequency_hz, 9)]
        S[k, :, t.axis], std[k, :, t.axis] = t.column, t.std
        sat[k, t.axis] |= t.saturated
        lost[k, t.axis] += t.lost_samples
        stale[k, t.axis] += t.stale_samples
        flagged[k, t.axis] += t.status_samples
    dof = min((t.noise_dof for t in tones), default=math.inf)
    return FrequencyResponse.sorted(
        np.array(freqs), S, std, sat, lost, complete=complete, stale_samples=stale, status_samples=flagged,
        noise_dof=dof,
    )  # fmt: skip


# --- multisine -------------------------------------------------------------------
def multisine_estimate(
    rows: np.ndarray,
    periods: Sequence[tuple[Segment, int, int]],
    bins: Sequence[int],
    period_samples: int,
    sample_time_s: float,
    complete: bool = True,
) -> FrequencyResponse:
    """S_o from the measured periods of both experiments (module docstring).

    ``periods``: the PERIOD segments with their windows. A period pair (A_p,
    B_p) gives one estimate; the mean over pairs is S_o, the spread over
    sqrt(pairs) its standard deviation. Saturation and lost samples are
    counted over the experiment's periods.

    Raises
    ------
    ValueError
        No complete pair of periods, or a window of the wrong length.
    """
    N = period_samples
    k = np.asarray(bins, dtype=int)
    by = {(s.experiment, s.period): (a, b) for s, a, b in periods if s.kind is SegmentKind.PERIOD}
    pairs = sorted(p for (e, p) in by if e == 0 and (1, p) in by)
    if not pairs:
        raise ValueError("multisine: no period of both experiments in the run")
    spectra = {}
    sat = np.zeros(2, bool)
    lost = np.zeros(2, int)
    stale, flagged = 0, 0
    for (e, p), (a, b) in by.items():
        if b - a != N or b > len(rows):
            raise ValueError(f"multisine: period {e}/{p} ({a}..{b}) is not {N} logged samples")
        part = rows[a:b]
        D = np.stack([np.fft.rfft(disturbance(part, j))[k] for j in range(2)])
        Y = np.stack([np.fft.rfft(feedback_signal(part, i))[k] for i in range(2)])
        spectra[e, p] = (D, Y)
        sat[e] |= bool(np.any(part["saturated_az"]) or np.any(part["saturated_el"]))
        lost[e] += int(np.sum(part["lost_samples"]))
        n_stale, n_flagged = _flagged_rows(part)
        stale, flagged = stale + n_stale, flagged + n_flagged
    est = []
    for p in pairs:
        (DA, YA), (DB, YB) = spectra[0, p], spectra[1, p]
        S = np.empty((k.size, 2, 2), complex)
        # D_A = (M_az, M_el), D_B = (M_az, -M_el): solve [Y_A Y_B] = S [D_A D_B] per bin
        Dm = np.stack([DA, DB], axis=1)  # (2 inputs, 2 experiments, bins)
        Ym = np.stack([YA, YB], axis=1)  # (2 outputs, 2 experiments, bins)
        for b in range(k.size):
            S[b] = Ym[:, :, b] @ np.linalg.inv(Dm[:, :, b])
        est.append(S)
    E = np.stack(est)  # (pairs, bins, 2, 2)
    S_mean = E.mean(axis=0)
    if len(pairs) > 1:
        std = np.sqrt(np.sum(np.abs(E - S_mean) ** 2, axis=0) / (len(pairs) - 1) / len(pairs))
    else:
        std = np.full(S_mean.shape, np.nan)
    f = k / (N * sample_time_s)
    # each column is excited in both experiments: one saturation or gap spoils both
    saturated = np.broadcast_to(sat.any(), (k.size, 2)).copy()
    lost_samples = np.broadcast_to(lost.sum(), (k.size, 2)).copy()
    distortion = _distortion(rows, by, k, N)
    return FrequencyResponse.sorted(
        f, S_mean, std, saturated, lost_samples, complete=complete, distortion=distortion,
        noise_dof=2.0 * (len(pairs) - 1) if len(pairs) > 1 else math.inf,
        stale_samples=np.full((k.size, 2), stale), status_samples=np.full((k.size, 2), flagged),
    )  # fmt: skip


def _distortion(rows: np.ndarray, by: dict[tuple[int, int], tuple[int, int]], bins: np.ndarray, N: int) -> float:
    """The periodic response at bins not excited, RMS over those bins and both
    outputs, relative to the RMS response at the excited bins; NaN where it
    is not above the noise (the spread across periods) there."""
    excited = np.zeros(N // 2 + 1, bool)
    excited[bins] = True
    excited[0] = True
    idle = np.flatnonzero(~excited)
    idle = idle[idle < N // 2]
    if idle.size == 0:
        return math.nan
    ratios = []
    for e in (0, 1):
        spans = [by[e, p] for p in sorted(p for (ee, p) in by if ee == e)]
        if len(spans) < 2:
            continue
        Y = np.stack([[np.fft.rfft(feedback_signal(rows[a:b], i)) for i in range(2)] for a, b in spans])
        mean = Y.mean(axis=0)
        periodic = np.mean(np.abs(mean[:, idle]) ** 2)
        noise = np.mean(np.var(Y[:, :, idle], axis=0)) / len(spans)
        response = np.mean(np.abs(mean[:, bins]) ** 2)
        if response > 0 and periodic > 3.0 * noise:
            ratios.append(math.sqrt((periodic - noise) / response))
        else:
            ratios.append(0.0 if response > 0 else math.nan)
    return max(ratios) if ratios else math.nan


__all__ = [
    "FrequencyResponse",
    "NoiseShape",
    "ToneEstimate",
    "assemble_tones",
    "disturbance",
    "estimate_tone",
    "feedback_signal",
    "multisine_estimate",
    "tone_dft",
]
