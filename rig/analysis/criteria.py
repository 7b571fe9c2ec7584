"""The acceptance criteria on a measured S_o, each figure with its uncertainty.

On the measured frequencies (a peak between them is not seen; the dense
multisine grid and the stepped sine's refinement are there for that):

- eq 23–25 (paper §6):  sigma_max(W_e S_o) < 1, sigma_max(W_1 T_o) < 1 with
  T_o = I - S_o, and their sum, W_e and W_1 at s = jw;
- this unit within the uncertainty set the design covers: the unit's plant
  backed out of S_o and the known controller, on the sample grid with the
  computation delay the design assumed::

      L_o = S_o^{-1} - I = P K,   P = L_o K^{-1}
      E_o = (P - P_nom) P_nom^{-1}           (output multiplicative deviation)
      in the set where  sigma_max(W_1^{-1} E_o) < 1   (E_o = W_1 Delta, ||Delta|| <= 1)

  with P_nom the nominal model sampled the same way (held input, exact
  delay, computation delay: rig.analysis.loop_model). The design's own
  robust-performance certificate, computed for that same P_nom, then covers
  every plant of the set (:func:`design_certificate`).

Uncertainty: S_o's standard deviation (from the periods, or the noise
around each stepped-sine point) is propagated by drawing S_o + dS, dS
complex Gaussian with that deviation per entry, and taking each figure's
spread over the draws. A test is marginal when its limit lies within the
interval of the sup over the measured frequencies, [max(v - c std),
max(v + c std)] with c = ``coverage``: a point next to the peak whose
uncertainty reaches the limit counts as much as the peak's own.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import control as ct
import numpy as np

from controller.robustness import maximize_on_grid, response, sigma_max
from rig.analysis.frf import FrequencyResponse
from rig.config.acceptance import Verdict

DRAWS = 200
SEED = 20240917

#: The measured band must reach this factor below the lowest and above the
#: highest of the design's predicted NP, RS and RP peaks (an octave each side).
BAND_FACTOR = 2.0
#: ... with at least this many measured frequencies per decade over that band.
POINTS_PER_DECADE = 5.0
#: The required band stops here, as a fraction of the sample rate: the highest
#: frequency either method measures by default (a rig at 1 kHz puts its RS
#: peak near 130 Hz, and an octave above it would be refused there).
BAND_TOP_FRACTION = 0.2


@dataclass(frozen=True)
class Curve:
    """A figure per measured frequency with its standard deviation."""

    name: str
    values: np.ndarray
    std: np.ndarray

    def peak(self, f_hz: np.ndarray) -> tuple[float, float, float]:
        """(peak, its standard deviation, frequency)."""
        k = int(np.nanargmax(self.values))
        return float(self.values[k]), float(self.std[k]), float(f_hz[k])

    def figure(self, f_hz: np.ndarray, limit: float, strict: bool = True, coverage: float = 2.0) -> Figure:
        """The sup over the points against ``limit``, with the sup's interval over
        every point: [max(v - c std), max(v + c std)] (a point next to the peak
        whose uncertainty reaches the limit makes the test marginal too)."""
        value, std, at_hz = self.peak(f_hz)
        sd = np.where(np.isfinite(self.std), self.std, math.inf)
        ok = np.isfinite(self.values)
        lower = float(np.max(self.values[ok] - coverage * sd[ok]))
        upper = float(np.max(self.values[ok] + coverage * sd[ok]))
        return Figure(self.name, value, std, at_hz, limit, strict, coverage, lower, upper)


@dataclass(frozen=True)
class Figure:
    """A peak against its limit: ``value < limit`` (strict) or ``<=``."""

    name: str
    value: float
    std: float
    at_hz: float
    limit: float
    strict: bool = True
    coverage: float = 2.0
    #: the sup's interval over every point (Curve.figure); NaN: the peak's own, value -+ uncertainty
    lower: float = math.nan
    upper: float = math.nan

    @property
    def uncertainty(self) -> float:
        return self.coverage * self.std if math.isfinite(self.std) else math.inf

    @property
    def interval(self) -> tuple[float, float]:
        """Where the sup over the measured frequencies lies (coverage ``coverage``)."""
        lo = self.lower if not math.isnan(self.lower) else self.value - self.uncertainty
        hi = self.upper if not math.isnan(self.upper) else self.value + self.uncertainty
        return lo, hi

    @property
    def _wider(self) -> bool:
        """The interval reaches beyond the peak's own value -+ uncertainty."""
        lo, hi = self.interval
        return lo < self.value - self.uncertainty or hi > self.value + self.uncertainty

    @property
    def verdict(self) -> Verdict:
        if not math.isfinite(self.value):
            return Verdict.FAILED
        lo, hi = self.interval
        if lo <= self.limit <= hi:
            return Verdict.MARGINAL
        ok = self.value < self.limit if self.strict else self.value <= self.limit
        return Verdict.PASSED if ok else Verdict.FAILED

    def text(self) -> str:
        u = f" ± {self.uncertainty:.2g}" if math.isfinite(self.uncertainty) else " (uncertainty unknown)"
        op = "<" if self.strict else "<="
        lo, hi = self.interval
        sup = f", the sup over the frequencies in [{lo:.4f}, {hi:.4f}]" if self._wider else ""
        mark = " MARGINAL: the limit is inside the uncertainty" if self.verdict is Verdict.MARGINAL else ""
        return f"{self.name} {self.value:.4f}{u} at {self.at_hz:.4g} Hz{sup} (limit {op} {self.limit:g}){mark}"

    def to_json(self) -> dict[str, object]:
        lo, hi = self.interval
        return {
            "name": self.name, "value": self.value, "std": self.std, "uncertainty": self.uncertainty,
            "coverage": self.coverage, "at_hz": self.at_hz, "limit": self.limit, "strict": self.strict,
            "interval": [lo, hi], "verdict": self.verdict.name.lower(),
        }  # fmt: skip


def worst(figures: list[Figure]) -> Verdict:
    """FAILED if any fails, else MARGINAL if any is, else PASSED."""
    verdicts = {f.verdict for f in figures}
    for v in (Verdict.FAILED, Verdict.MARGINAL):
        if v in verdicts:
            return v
    return Verdict.PASSED


def _at(sys: ct.StateSpace, f_hz: np.ndarray) -> np.ndarray:
    return np.moveaxis(response(sys, 2 * np.pi * f_hz), -1, 0)


def _draws(m: FrequencyResponse, draws: int, seed: int) -> np.ndarray:
    """(draws + 1, nf, 2, 2): the estimate first, then S_o + dS."""
    rng = np.random.default_rng(seed)
    std = np.nan_to_num(m.std, nan=0.0)
    noise = (rng.standard_normal((draws, *m.S_o.shape)) + 1j * rng.standard_normal((draws, *m.S_o.shape))) / math.sqrt(2)
    return np.concatenate([m.S_o[None], m.S_o[None] + std[None] * noise])


def _curve(name: str, values: np.ndarray) -> Curve:
    return Curve(name, values[0], np.std(values[1:], axis=0) if values.shape[0] > 1 else np.zeros(values.shape[1]))


@dataclass(frozen=True)
class Curves:
    """Every per-frequency figure of a measurement."""

    f_hz: np.ndarray
    ws: Curve  # sigma_max(W_e S_o), eq 23
    wt: Curve  # sigma_max(W_1 T_o), eq 24
    rp: Curve  # their sum, eq 25
    in_set: Curve  # sigma_max(W_1^{-1} E_o)
    plant: np.ndarray  # the unit's backed-out P (nf, 2, 2)


def curves(
    m: FrequencyResponse,
    We: ct.StateSpace,
    W1: ct.StateSpace,
    controller: ct.StateSpace,
    nominal_plant: ct.StateSpace,
    draws: int = DRAWS,
    seed: int = SEED,
) -> Curves:
    """The figures of the module docstring at the measured frequencies (complete points only)."""
    f = m.frequencies_hz
    S = _draws(m, draws, seed)
    we, w1 = _at(We, f), _at(W1, f)
    T = np.eye(2) - S
    ws = np.linalg.svd(we[None] @ S, compute_uv=False)[..., 0]
    wt = np.linalg.svd(w1[None] @ T, compute_uv=False)[..., 0]
    K, Pn = _at(controller, f), _at(nominal_plant, f)
    P = (np.linalg.inv(S) - np.eye(2)) @ np.linalg.inv(K)[None]
    E = (P - Pn[None]) @ np.linalg.inv(Pn)[None]
    inset = np.linalg.svd(np.linalg.inv(w1)[None] @ E, compute_uv=False)[..., 0]
    return Curves(f, _curve("NP", ws), _curve("RS", wt), _curve("RP", ws + wt), _curve("in set", inset), P[0])


@dataclass(frozen=True)
class Certificate:
    """The design's own tests on the sampled nominal loop (up to Nyquist)."""

    stable: bool
    np_peak: float
    rp_peak: float
    rp_peak_hz: float


def design_certificate(
    nominal_plant: ct.StateSpace, controller: ct.StateSpace, We: ct.StateSpace, W1: ct.StateSpace
) -> Certificate:
    """NP and RP of the nominal sampled loop: the RP peak bounds sigma(W_e S) for
    every plant of the set, the NP peak is the nominal one."""
    dt = float(controller.dt)
    n = nominal_plant.noutputs
    eye = ct.ss([], [], [], np.eye(n), dt)
    S = ct.feedback(eye, nominal_plant * controller)
    if not bool(np.all(np.abs(np.linalg.eigvals(np.asarray(S.A))) < 1.0)):
        return Certificate(False, math.inf, math.inf, math.nan)
    Tm = eye - S

    def ws(w: np.ndarray) -> np.ndarray:
        return sigma_max(np.einsum("ijw,jkw->ikw", response(We, w), response(S, w)))

    def rp(w: np.ndarray) -> np.ndarray:
        return ws(w) + sigma_max(np.einsum("ijw,jkw->ikw", response(W1, w), response(Tm, w)))

    w_max = math.pi / dt
    np_peak, _ = maximize_on_grid(ws, 1e-2, w_max)
    rp_peak, rp_w = maximize_on_grid(rp, 1e-2, w_max)
    return Certificate(True, np_peak, rp_peak, rp_w / (2 * math.pi))


@dataclass(frozen=True)
class Band:
    """The band a measured grid must cover before its figures mean anything.

    The tests are maxima over the measured frequencies: a peak outside them
    is not seen, and a grid of one frequency passes any unit. The band
    reaches :data:`BAND_FACTOR` below the lowest and above the highest
    frequency where the design predicts a peak of NP, RS or RP (a unit's
    peaks move from the design's: within the band, the dense grid and the
    refinement find them), and asks :data:`POINTS_PER_DECADE` points per
    decade over it.
    """

    f_min_hz: float
    f_max_hz: float
    peaks_hz: Mapping[str, float]
    points_per_decade: float = POINTS_PER_DECADE

    @classmethod
    def around(cls, peaks_hz: Mapping[str, float], sample_rate_hz: float) -> Band:
        top = BAND_TOP_FRACTION * sample_rate_hz
        lo = min(peaks_hz.values()) / BAND_FACTOR
        hi = min(max(peaks_hz.values()) * BAND_FACTOR, top)
        return cls(min(lo, hi), hi, dict(peaks_hz))

    @property
    def points_needed(self) -> int:
        return max(2, math.ceil(self.points_per_decade * math.log10(self.f_max_hz / self.f_min_hz) - 1e-9))

    def text(self) -> str:
        peaks = ", ".join(f"{k} {f:.3g} Hz" for k, f in self.peaks_hz.items())
        return (
            f"{self.f_min_hz:.3g}..{self.f_max_hz:.4g} Hz with at least {self.points_needed} frequencies in it "
            f"(a factor {BAND_FACTOR:g} around the design's predicted peaks: {peaks})"
        )

    def shortfall(self, f_hz: np.ndarray) -> str:
        """'' when ``f_hz`` covers the band, else why (the band measured and the band required)."""
        f = np.sort(np.asarray(f_hz, dtype=float)[np.isfinite(f_hz)])
        if f.size == 0:
            return f"no frequency measured; required: {self.text()}"
        slack = 1e-3  # a frequency snapped to whole samples
        inside = int(np.sum((f >= self.f_min_hz * (1 - slack)) & (f <= self.f_max_hz * (1 + slack))))
        reaches = f[0] <= self.f_min_hz * (1 + slack) and f[-1] >= self.f_max_hz * (1 - slack)
        if reaches and inside >= self.points_needed:
            return ""
        return f"frequencies {f[0]:.3g}..{f[-1]:.4g} Hz ({inside} in the band) do not cover {self.text()}"


def predicted_peaks(
    model_sensitivity: Callable[[np.ndarray], np.ndarray], We: ct.StateSpace, W1: ct.StateSpace, sample_rate_hz: float
) -> dict[str, float]:
    """Where the design's loop puts the peaks of NP, RS and RP (Hz), on a dense grid to Nyquist."""
    f = np.geomspace(1e-2, 0.499 * sample_rate_hz, 20000)
    S = model_sensitivity(f)
    ws = np.linalg.svd(_at(We, f) @ S, compute_uv=False)[:, 0]
    wt = np.linalg.svd(_at(W1, f) @ (np.eye(2) - S), compute_uv=False)[:, 0]
    return {name: float(f[int(np.argmax(c))]) for name, c in (("NP", ws), ("RS", wt), ("RP", ws + wt))}


__all__ = [
    "Band",
    "Certificate",
    "Curve",
    "Curves",
    "Figure",
    "curves",
    "design_certificate",
    "predicted_peaks",
    "worst",
]
