"""Singular-value robustness tests (paper §6, eq 23–25).

With output multiplicative uncertainty and performance measured at the plant
output (Figure 7), the tests are

- nominal performance (eq 23):  || W_e S_o ||_inf < 1
- robust stability (eq 24):     || W_1 T_o ||_inf < 1
- robust performance (eq 25):   sigma_max(W_e S_o) + sigma_max(W_1 T_o) < 1 for all w

with S_o = (I + G K)^{-1} and T_o = I - S_o. Closed-loop stability is checked
first: an unstable loop is reported as unstable and its peaks as infinite,
never as the finite peak of a frequency response.

Continuous-time peaks of eq 23–24 come from SLICOT's ab13dd (via slycot), an
exact H-infinity norm. The pointwise sum of eq 25 (and every peak of the
sampled-data loop, where a continuous weight multiplies a discrete
sensitivity) is maximized on a logarithmic grid, refined around the largest
local maxima with a bounded scalar search.

The sampled-data loop is the zero-order-hold plant, a configurable
computation delay of k samples plus a fraction f of one, and the discrete
controller (:func:`controller.sampled_data.held_plant`, exact for any f); its
S_o(e^{jwT}) is weighed with W(jw) up to the Nyquist frequency. Whatever model
a controller was designed on, it is verified on this loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import control as ct
import numpy as np
import scipy.optimize as so
import slycot

from controller.sampled_data import LoopDelay, held_plant

GRID_POINTS = 600
REFINE_PEAKS = 3


@dataclass(frozen=True, slots=True)
class RobustnessFigures:
    """Peaks of the three tests with the frequency of each.

    Peaks are ``math.inf`` (and frequencies ``math.nan``) for an unstable
    closed loop.
    """

    closed_loop_stable: bool
    nominal_performance_peak: float
    nominal_performance_peak_hz: float
    robust_stability_peak: float
    robust_stability_peak_hz: float
    robust_performance_peak: float
    robust_performance_peak_hz: float

    @property
    def passes(self) -> bool:
        """All three tests hold (eq 23–25)."""
        return self.closed_loop_stable and self.robust_performance_peak < 1.0

    def to_json(self) -> dict[str, float | bool | None]:
        """JSON-ready: infinities and NaNs become ``None``."""
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in asdict(self).items()
        }

    @staticmethod
    def unstable() -> RobustnessFigures:
        inf, nan = math.inf, math.nan
        return RobustnessFigures(False, inf, nan, inf, nan, inf, nan)


def identity(n: int, dt: float | None = None) -> ct.StateSpace:
    """Static identity gain of size n (dt=None: continuous)."""
    return ct.ss([], [], [], np.eye(n), dt=0 if dt is None else dt)


def output_sensitivities(
    plant: ct.StateSpace, controller: ct.StateSpace
) -> tuple[ct.StateSpace, ct.StateSpace]:
    """S_o = (I + G K)^{-1} and T_o = I - S_o, broken at the plant output."""
    n = plant.noutputs
    S = ct.feedback(identity(n, plant.dt), plant * controller)
    T = identity(n, plant.dt) - S
    return S, T


def is_stable(sys: ct.StateSpace) -> bool:
    """All poles strictly inside the stability region (a margin of 1e-9)."""
    if sys.nstates == 0:
        return True
    poles = np.linalg.eigvals(sys.A)
    if sys.isdtime():
        return bool(np.all(np.abs(poles) < 1.0 - 1e-9))
    return bool(np.all(poles.real < -1e-9))


def hinf_norm(sys: ct.StateSpace) -> tuple[float, float]:
    """H-infinity norm of a stable system and its peak frequency [rad/s].

    SLICOT ab13dd (Bruinsma–Steinbuch), continuous or discrete.
    """
    if sys.nstates == 0:
        return float(np.linalg.norm(sys.D, 2)), 0.0
    n, m, p = sys.nstates, sys.ninputs, sys.noutputs
    dico = "D" if sys.isdtime() else "C"
    gpeak, fpeak = slycot.ab13dd(
        dico, "I", "S", "D", n, m, p, sys.A, np.eye(n), sys.B, sys.C, sys.D
    )
    peak, freq = float(gpeak), float(fpeak)
    if sys.isdtime():
        freq /= sys.dt
    return peak, freq


def sigma_max(response: np.ndarray) -> np.ndarray:
    """Largest singular value of a frequency response of shape (p, m, nw)."""
    return np.linalg.svd(np.moveaxis(response, -1, 0), compute_uv=False)[:, 0]


def maximize_on_grid(
    f: Callable[[np.ndarray], np.ndarray], w_min: float, w_max: float
) -> tuple[float, float]:
    """Maximum of f(w) over [w_min, w_max] rad/s: log grid + local refinement.

    ``f`` maps an array of frequencies to an array of values.
    """
    w = np.logspace(math.log10(w_min), math.log10(w_max), GRID_POINTS)
    y = f(w)
    is_peak = np.r_[y[0] > y[1], (y[1:-1] >= y[:-2]) & (y[1:-1] >= y[2:]), y[-1] > y[-2]]
    candidates = np.flatnonzero(is_peak)
    candidates = candidates[np.argsort(y[candidates])[::-1][:REFINE_PEAKS]]
    best_w, best_y = float(w[np.argmax(y)]), float(np.max(y))
    logw = np.log10(w)
    for i in candidates.tolist():
        lo, hi = logw[max(i - 1, 0)], logw[min(i + 1, len(w) - 1)]
        res = so.minimize_scalar(
            lambda lw: -float(f(np.array([10.0**lw]))[0]),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-7},
        )
        if -res.fun > best_y:
            best_y, best_w = float(-res.fun), float(10.0**res.x)
    return best_y, best_w


def response(sys: ct.StateSpace, w: np.ndarray) -> np.ndarray:
    """Frequency response (p, m, nw) at ``w`` [rad/s], in the order of ``w``;
    discrete systems at z = e^{jwT}.

    python-control returns its response on the sorted frequencies; they are
    put back in the caller's order here, so that a response always lines up
    with the data it is combined with (a descending or unsorted grid).
    """
    w = np.atleast_1d(np.asarray(w, dtype=float))
    order = np.argsort(w, kind="stable")
    sorted_resp = np.asarray(sys.frequency_response(w[order]).complex).reshape(sys.noutputs, sys.ninputs, -1)
    out = np.empty_like(sorted_resp)
    out[..., order] = sorted_resp
    return out


def robustness_continuous(
    plant: ct.StateSpace,
    controller: ct.StateSpace,
    performance_weight: ct.StateSpace,
    uncertainty_weight: ct.StateSpace,
    w_range_rad_s: tuple[float, float] = (1e-2, 1e5),
) -> RobustnessFigures:
    """The tests of eq 23–25 on the continuous loop."""
    S, T = output_sensitivities(plant, controller)
    if not is_stable(S):
        return RobustnessFigures.unstable()
    WS, WT = performance_weight * S, uncertainty_weight * T
    np_peak, np_w = hinf_norm(WS)
    rs_peak, rs_w = hinf_norm(WT)

    def rp(w: np.ndarray) -> np.ndarray:
        return sigma_max(response(WS, w)) + sigma_max(response(WT, w))

    rp_peak, rp_w = maximize_on_grid(rp, *w_range_rad_s)
    hz = 1.0 / (2.0 * math.pi)
    return RobustnessFigures(True, np_peak, np_w * hz, rs_peak, rs_w * hz, rp_peak, rp_w * hz)


def delay(samples: int, n_channels: int, dt: float) -> ct.StateSpace:
    """z^{-k} on each of n channels, k = ``samples``."""
    if samples == 0:
        return identity(n_channels, dt)
    k = samples * n_channels
    A = np.eye(k, k, -n_channels)
    B = np.vstack([np.eye(n_channels), np.zeros((k - n_channels, n_channels))])
    C = np.hstack([np.zeros((n_channels, k - n_channels)), np.eye(n_channels)])
    return ct.ss(A, B, C, np.zeros((n_channels, n_channels)), dt)


def sampled_loop_sensitivities(
    plant: ct.StateSpace, discrete_controller: ct.StateSpace, delay_samples: int, delay_fraction: float = 0.0
) -> tuple[ct.StateSpace, ct.StateSpace]:
    """S_o and T_o of the sampled-data loop: held plant, delay of
    ``delay_samples + delay_fraction`` periods, controller."""
    dt = float(discrete_controller.dt)
    loop_plant = held_plant(plant, dt, LoopDelay(delay_samples, delay_fraction))
    return output_sensitivities(loop_plant, discrete_controller)


def robustness_sampled(
    plant: ct.StateSpace,
    discrete_controller: ct.StateSpace,
    delay_samples: int,
    performance_weight: ct.StateSpace,
    uncertainty_weight: ct.StateSpace,
    w_min_rad_s: float = 1e-2,
    delay_fraction: float = 0.0,
) -> RobustnessFigures:
    """The tests of eq 23–25 on the sampled-data loop, up to Nyquist.

    The weights are continuous and evaluated at s = jw; the loop at
    z = e^{jwT}. The computation delay is ``delay_samples + delay_fraction``
    sample periods.
    """
    S, T = sampled_loop_sensitivities(plant, discrete_controller, delay_samples, delay_fraction)
    if not is_stable(S):
        return RobustnessFigures.unstable()
    w_nyquist = math.pi / float(discrete_controller.dt)

    def ws(w: np.ndarray) -> np.ndarray:
        return sigma_max(np.einsum("ijw,jkw->ikw", response(performance_weight, w), response(S, w)))

    def wt(w: np.ndarray) -> np.ndarray:
        return sigma_max(np.einsum("ijw,jkw->ikw", response(uncertainty_weight, w), response(T, w)))

    hz = 1.0 / (2.0 * math.pi)
    np_peak, np_w = maximize_on_grid(ws, w_min_rad_s, w_nyquist)
    rs_peak, rs_w = maximize_on_grid(wt, w_min_rad_s, w_nyquist)
    rp_peak, rp_w = maximize_on_grid(lambda w: ws(w) + wt(w), w_min_rad_s, w_nyquist)
    return RobustnessFigures(True, np_peak, np_w * hz, rs_peak, rs_w * hz, rp_peak, rp_w * hz)
