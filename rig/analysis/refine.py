"""Where a sweep should look closer: frequencies next to the peaks it found.

A figure sampled on a grid has its peak between grid points; where the
peak's neighbours are lower than the peak by more than a tolerance, the
true peak may be higher than the one measured, so the geometric midpoints
between the peak and its neighbours are measured too. A peak whose
neighbours lie within the tolerance is resolved already (a smooth peak
between two points within it cannot be much higher).
"""

from __future__ import annotations

from collections.abc import Sequence

import control as ct
import numpy as np

from controller.robustness import response

#: Two frequencies closer than this ratio are one.
SAME_RATIO = 1.01


def peak_figures(f_hz: np.ndarray, S: np.ndarray, We: ct.StateSpace, W1: ct.StateSpace) -> np.ndarray:
    """(4, nf): sigma_max of S_o, W_e S_o, W_1 T_o and the sum of the last two (eq 23-25)."""
    w = 2 * np.pi * np.asarray(f_hz, dtype=float)
    we = np.moveaxis(response(We, w), -1, 0)
    w1 = np.moveaxis(response(W1, w), -1, 0)
    s = np.linalg.svd(S, compute_uv=False)[:, 0]
    ws = np.linalg.svd(we @ S, compute_uv=False)[:, 0]
    wt = np.linalg.svd(w1 @ (np.eye(2) - S), compute_uv=False)[:, 0]
    return np.stack([s, ws, wt, ws + wt])


def refinement_frequencies(
    f_hz: Sequence[float] | np.ndarray,
    figures: np.ndarray,
    tolerance: float,
    existing: Sequence[float] = (),
    noise: np.ndarray | None = None,
) -> list[float]:
    """Midpoints next to the highest interior peak of each figure (rows of ``figures``)
    whose neighbours fall more than ``tolerance`` (relative) below it; sorted,
    none within ``SAME_RATIO`` of a grid point or of ``existing``.

    ``noise`` (nf,): the relative uncertainty of each point (a coverage
    interval); a drop within the two points' noise is no evidence of a
    sharper peak and is not refined.
    """
    f = np.asarray(f_hz, dtype=float)
    order = np.argsort(f)
    f, figures = f[order], np.asarray(figures)[:, order]
    rel = np.zeros(f.size) if noise is None else np.nan_to_num(np.asarray(noise, dtype=float)[order], nan=np.inf)
    taken = list(f) + list(existing)
    out: list[float] = []
    for y in figures:
        if f.size < 3 or not np.all(np.isfinite(y)):
            continue
        interior = np.flatnonzero((y[1:-1] >= y[:-2]) & (y[1:-1] >= y[2:])) + 1
        if interior.size == 0:
            continue
        i = int(interior[np.argmax(y[interior])])
        for j in (i - 1, i + 1):
            if y[j] < y[i] * (1.0 - tolerance - rel[i] - rel[j]):
                mid = float(np.sqrt(f[i] * f[j]))
                if all(max(mid, g) / min(mid, g) >= SAME_RATIO for g in taken):
                    out.append(mid)
                    taken.append(mid)
    return sorted(out)


__all__ = ["peak_figures", "refinement_frequencies"]
