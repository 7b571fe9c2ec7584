r"""Does the model explain the data? Consistency tests on the EKF's innovations.

If the model and the noise model are right, the innovations
:math:`\nu_k = y_k - \hat y_k^-` are zero-mean, white, with the variance the
filter predicts, :math:`S_k = H P_k^- H^T + R` (Bar-Shalom, Li and
Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
§5.4). Two tests, over the data after the start-up transient (``skip_s``):

- normalized innovation squared, :math:`\epsilon_k = \nu_k^2 / S_k`: its mean
  over N samples is :math:`\chi^2_N / N`; over the whole span, and per window
  of W samples (:math:`\chi^2_W / W`), against the two-sided bounds at
  ``confidence``. R is rarely known to a few percent, so the bounds are
  widened by ``1 + noise_variance_tolerance`` (upper) and divided by it
  (lower). Unmodelled dynamics (Coulomb friction, a resonance, saturation)
  make the innovations larger than predicted.
- whiteness: the normalized autocorrelation of :math:`e_k = \nu_k /
  \sqrt{S_k}`, :math:`\rho_j = \sum_k e_k e_{k+j} / \sum_k e_k^2` at lags
  j = 1 .. L, against the band :math:`\pm z / \sqrt{N}` (z = 1.96 at 95 %).
  For white innovations each lag is outside with probability 1 − confidence;
  more lags outside than that binomial count's quantile at 1 −
  ``whiteness_false_alarm`` fail, and so does a Ljung–Box statistic
  :math:`Q = N (N + 2) \sum_j \rho_j^2 / (N - j)` above the same quantile
  of :math:`\chi^2_L` (the count alone misses a correlation concentrated at
  a few lags). At the default 0.1 % a clean run is called inadequate about
  once in 500; unmodelled dynamics give Q of 10^3 to 10^5 against a limit of
  45. A model error leaves a correlated
  trace; the test is scale-free, so it holds at the data's actual noise
  level whatever R says.

The verdict (:class:`Adequacy`), in this order:

1. fewer than ``min_samples`` samples after ``skip_s``: inconclusive;
2. the mean NIS above its upper bound, or more than ``max_window_fraction``
   of the windows above theirs: inadequate (the innovations are larger than
   the model predicts);
3. correlated innovations while the mean NIS is below its lower bound:
   inconclusive (a misfit that is smaller than the stated noise: R
   overstates the gyro's noise, and the tests cannot say whether that misfit
   matters at the stated R);
4. correlated innovations: inadequate;
5. otherwise adequate (with a note when R overstates the noise).

Pure math: no I/O, no threads, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from functools import lru_cache
from typing import Any

import numpy as np
from scipy import stats

from identification.errors import IdentificationError

__all__ = ["Adequacy", "ConsistencyReport", "ConsistencySettings", "innovation_consistency"]


class Adequacy(Enum):
    """The model-adequacy verdict of :func:`innovation_consistency`."""

    ADEQUATE = "adequate"
    """The innovations are as small and as white as the model predicts."""
    INADEQUATE = "inadequate"
    """They are larger than predicted, or correlated: the model does not explain the data."""
    INCONCLUSIVE = "inconclusive"
    """Too few samples, or a misfit below the stated noise level."""


@dataclass(frozen=True, slots=True)
class ConsistencySettings:
    """The tests' parameters (see the module docstring).

    Attributes
    ----------
    skip_s : the start of the data left out (the filter's transient; short
        enough that a session stopped on convergence, at 0.5 s at the
        earliest, leaves 0.3 s to test)
    window_s : length of a NIS window
    max_lag : L, the whiteness test's lags 1 .. L
    confidence : two-sided confidence of the NIS bounds and of the band
    noise_variance_tolerance : how far R may be off, relative (0.5: +-50 %)
    max_window_fraction : more windows than this above their bound: inadequate
    min_samples : fewer evaluated samples than this: inconclusive
    whiteness_false_alarm : the probability with which each whiteness test
        (the count of lags outside the band, Ljung-Box) fails white innovations
    """

    skip_s: float = 0.2
    window_s: float = 0.1
    max_lag: int = 20
    confidence: float = 0.95
    noise_variance_tolerance: float = 0.5
    max_window_fraction: float = 0.1
    min_samples: int = 400
    whiteness_false_alarm: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("skip_s", "noise_variance_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise IdentificationError(f"ConsistencySettings.{name} must be finite and >= 0, got {value!r}")
        if not (math.isfinite(self.window_s) and self.window_s > 0.0):
            raise IdentificationError(f"ConsistencySettings.window_s must be finite and > 0, got {self.window_s!r}")
        if not (0.5 < self.confidence < 1.0):
            raise IdentificationError(f"ConsistencySettings.confidence must be in (0.5, 1), got {self.confidence!r}")
        if not (0.0 < self.whiteness_false_alarm < 0.5):
            raise IdentificationError(
                f"ConsistencySettings.whiteness_false_alarm must be in (0, 0.5), got {self.whiteness_false_alarm!r}"
            )
        if not (0.0 <= self.max_window_fraction < 1.0):
            raise IdentificationError(
                f"ConsistencySettings.max_window_fraction must be in [0, 1), got {self.max_window_fraction!r}"
            )
        if self.max_lag < 1 or self.min_samples <= self.max_lag:
            raise IdentificationError(
                f"ConsistencySettings needs max_lag >= 1 and min_samples > max_lag, got {self.max_lag!r} and {self.min_samples!r}"
            )


@dataclass(frozen=True)
class ConsistencyReport:
    """The evidence and the verdict.

    Attributes
    ----------
    verdict : :class:`Adequacy`
    reasons : one sentence per finding, in the verdict's order
    start_index, samples : the evaluated span (sample indices start_index ..)
    nis_mean : mean normalized innovation squared over the span (1 if consistent)
    nis_bounds : its (widened) bounds
    window_samples : W
    window_nis : mean NIS per window, shape (n_windows,)
    window_bounds : the (widened) bounds of a window's mean
    windows_above, windows_below : windows outside them
    autocorrelation : rho_1 .. rho_L, shape (L,)
    autocorrelation_band : z / sqrt(N)
    lags_outside : lags with |rho_j| above the band
    lags_outside_limit : more than this fail the whiteness test
    ljung_box : Q over lags 1 .. L
    ljung_box_limit : the quantile of chi^2_L at 1 - whiteness_false_alarm; above it the whiteness test fails
    innovation_rms_rad_s : RMS of the innovations over the span
    predicted_rms_rad_s : sqrt of the mean predicted variance S
    """

    verdict: Adequacy
    reasons: tuple[str, ...]
    start_index: int
    samples: int
    nis_mean: float
    nis_bounds: tuple[float, float]
    window_samples: int
    window_nis: np.ndarray
    window_bounds: tuple[float, float]
    windows_above: int
    windows_below: int
    autocorrelation: np.ndarray
    autocorrelation_band: float
    lags_outside: int
    lags_outside_limit: int
    ljung_box: float
    ljung_box_limit: float
    innovation_rms_rad_s: float
    predicted_rms_rad_s: float

    @property
    def white(self) -> bool:
        """The whiteness test passed."""
        return self.lags_outside <= self.lags_outside_limit and not self.ljung_box > self.ljung_box_limit

    def document(self) -> dict[str, Any]:
        """The report as JSON-ready values (the per-window NIS summarized)."""
        return {
            "verdict": self.verdict.value,
            "reasons": list(self.reasons),
            "evaluated_samples": self.samples,
            "start_index": self.start_index,
            "nis_mean": self.nis_mean,
            "nis_bounds": list(self.nis_bounds),
            "window_samples": self.window_samples,
            "windows": int(self.window_nis.size),
            "windows_above_bound": self.windows_above,
            "windows_below_bound": self.windows_below,
            "window_bounds": list(self.window_bounds),
            "window_nis_max": float(self.window_nis.max()) if self.window_nis.size else math.nan,
            "autocorrelation": [float(r) for r in self.autocorrelation],
            "autocorrelation_band": self.autocorrelation_band,
            "lags_outside_band": self.lags_outside,
            "lags_outside_limit": self.lags_outside_limit,
            "ljung_box": self.ljung_box,
            "ljung_box_limit": self.ljung_box_limit,
            "innovation_rms_rad_s": self.innovation_rms_rad_s,
            "predicted_rms_rad_s": self.predicted_rms_rad_s,
        }


@lru_cache(maxsize=256)
def _chi2_mean_bounds(dof: int, confidence: float, tolerance: float) -> tuple[float, float]:
    alpha = 1.0 - confidence
    lo, hi = stats.chi2.ppf([alpha / 2.0, 1.0 - alpha / 2.0], dof) / dof
    return float(lo) / (1.0 + tolerance), float(hi) * (1.0 + tolerance)


@lru_cache(maxsize=64)
def _whiteness_limits(max_lag: int, confidence: float, false_alarm: float) -> tuple[float, int, float]:
    """(z of the band, the count's limit, Ljung-Box's limit)."""
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    lags = int(stats.binom.ppf(1.0 - false_alarm, max_lag, 1.0 - confidence))
    return z, lags, float(stats.chi2.ppf(1.0 - false_alarm, max_lag))


def innovation_consistency(
    innovation_rad_s: np.ndarray,
    innovation_variance_rad2_s2: np.ndarray,
    sample_period_s: float,
    settings: ConsistencySettings | None = None,
) -> ConsistencyReport:
    """The consistency tests and the verdict on one filter's innovations.

    Parameters
    ----------
    innovation_rad_s : nu_k, shape (N,)
    innovation_variance_rad2_s2 : S_k, the filter's predicted variance of nu_k, shape (N,)
    sample_period_s : T (to turn ``skip_s`` and ``window_s`` into samples)
    settings : see :class:`ConsistencySettings`

    Raises
    ------
    IdentificationError
        Arrays of different shapes, not finite, or S not > 0.
    """
    cfg = ConsistencySettings() if settings is None else settings
    nu = np.asarray(innovation_rad_s, dtype=float)
    S = np.asarray(innovation_variance_rad2_s2, dtype=float)
    if nu.ndim != 1 or nu.shape != S.shape:
        raise IdentificationError(f"innovations and their variances must be 1-D of one length, got {nu.shape} and {S.shape}")
    if not (np.isfinite(nu).all() and np.isfinite(S).all() and np.all(S > 0.0)):
        raise IdentificationError("innovations must be finite and their variances finite and > 0")
    start = min(nu.size, round(cfg.skip_s / sample_period_s))
    nu, S = nu[start:], S[start:]
    N = nu.size
    W = max(1, round(cfg.window_s / sample_period_s))
    z, lag_limit, q_limit = _whiteness_limits(cfg.max_lag, cfg.confidence, cfg.whiteness_false_alarm)
    tol = cfg.noise_variance_tolerance
    if cfg.min_samples > N:
        return ConsistencyReport(
            Adequacy.INCONCLUSIVE,
            (f"only {N} samples after the first {cfg.skip_s:g} s (at least {cfg.min_samples} are needed)",),
            start, N, math.nan, (math.nan, math.nan), W, np.zeros(0), (math.nan, math.nan), 0, 0,
            np.zeros(0), math.nan, 0, lag_limit, math.nan, q_limit,
            float(np.sqrt(np.mean(nu**2))) if N else math.nan, float(np.sqrt(np.mean(S))) if N else math.nan,
        )  # fmt: skip
    eps = nu * nu / S
    nis = float(eps.mean())
    nis_lo, nis_hi = _chi2_mean_bounds(N, cfg.confidence, tol)
    n_win = N // W
    win = eps[: n_win * W].reshape(n_win, W).mean(axis=1)
    w_lo, w_hi = _chi2_mean_bounds(W, cfg.confidence, tol)
    above = int(np.count_nonzero(win > w_hi))
    below = int(np.count_nonzero(win < w_lo))
    e = nu / np.sqrt(S)
    energy = float(e @ e)
    L = cfg.max_lag
    rho = np.array([float(e[:-j] @ e[j:]) / energy for j in range(1, L + 1)])
    band = z / math.sqrt(N)
    outside = int(np.count_nonzero(np.abs(rho) > band))
    lags = np.arange(1, L + 1)
    q = float(N * (N + 2) * np.sum(rho**2 / (N - lags)))
    rms = float(np.sqrt(np.mean(nu**2)))
    pred = float(np.sqrt(np.mean(S)))
    white = outside <= lag_limit and q <= q_limit
    j_max = int(np.argmax(np.abs(rho))) + 1
    colour = (
        f"{outside} of {L} autocorrelation lags outside +-{band:.3g} (at most {lag_limit} for white innovations; "
        f"largest {rho[j_max - 1]:+.3f} at lag {j_max}), Ljung-Box Q {q:.3g} (at most {q_limit:.3g})"
    )
    size = f"mean NIS {nis:.3g} (bounds {nis_lo:.3g} .. {nis_hi:.3g}), {above} of {n_win} windows of {W} samples above {w_hi:.3g}"
    reasons: list[str] = []
    if nis > nis_hi or above > cfg.max_window_fraction * n_win:
        verdict = Adequacy.INADEQUATE
        reasons.append(f"innovations larger than the model predicts: {size}; RMS {rms:.3g} rad/s against {pred:.3g} predicted")
        if not white:
            reasons.append(f"and correlated: {colour}")
    elif not white and nis < nis_lo:
        verdict = Adequacy.INCONCLUSIVE
        reasons.append(
            f"innovations correlated ({colour}) but below the stated noise: RMS {rms:.3g} rad/s against "
            f"{pred:.3g} predicted (mean NIS {nis:.3g}); the stated measurement noise is larger than the gyro's, "
            "and the tests cannot say whether this misfit matters at it"
        )
    elif not white:
        verdict = Adequacy.INADEQUATE
        reasons.append(f"innovations correlated: {colour}; {size}")
    else:
        verdict = Adequacy.ADEQUATE
        reasons.append(f"innovations consistent: {size}; {colour}")
        if nis < nis_lo:
            reasons.append(
                f"the stated measurement noise overstates the gyro's: RMS {rms:.3g} rad/s against {pred:.3g} predicted"
            )
    return ConsistencyReport(
        verdict, tuple(reasons), start, N, nis, (nis_lo, nis_hi), W, win, (w_lo, w_hi), above, below,
        rho, band, outside, lag_limit, q, q_limit, rms, pred,
    )  # fmt: skip
