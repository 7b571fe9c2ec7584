"""Figures of a finished run, from its sample log: what a person looks at first.

Each function takes the sample log (the structured array of
``rig.session.runlog``) and each row's time on the rig's sample clock
(``rig.session.runlog.sample_clock_s``), and returns a matplotlib ``Figure``. Long runs are
drawn as a min/max envelope per pixel column, so that a spike survives the
decimation and a one-hour run plots in a second.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

__all__ = ["currents_figure", "latency_figure", "rates_figure", "saturation_figure"]

#: Points per trace before the envelope kicks in (about two per pixel column).
MAX_POINTS = 4000

AXES = ("az", "el")


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` thinned to at most ``max_points`` points keeping each bin's
    minimum and maximum, in time order (a spike is never averaged away)."""
    n = y.size
    if n <= max_points:
        return t, y
    bins = max_points // 2
    size = n // bins
    m = bins * size
    yb = y[:m].reshape(bins, size)
    lo, hi = yb.argmin(axis=1), yb.argmax(axis=1)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    base = np.arange(bins) * size
    idx = np.empty(2 * bins, dtype=int)
    idx[0::2], idx[1::2] = base + first, base + second
    return t[idx], y[idx]


def rates_figure(samples: np.ndarray, t: np.ndarray) -> Figure:
    """Line-of-sight rate, injected disturbance and reference per axis, mrad/s."""
    fig = Figure(figsize=(11, 6))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, axis in zip(axes, AXES, strict=True):
        for column, label in ((f"rate_{axis}_rad_s", "measured rate"), (f"disturbance_{axis}_rad_s", "injected d"),
                              (f"reference_{axis}_rad_s", "reference r")):  # fmt: skip
            y = 1e3 * np.asarray(samples[column], dtype=float)
            if column != f"rate_{axis}_rad_s" and not y.any():
                continue
            ax.plot(*envelope(t, y), lw=0.7, label=label)
        ax.set_ylabel(f"{axis}, mrad/s")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time, s")
    fig.suptitle("rates", fontsize=10)
    fig.tight_layout()
    return fig


def currents_figure(samples: np.ndarray, t: np.ndarray, current_limit_A: float | None = None) -> Figure:
    """Computed command and applied (clamped, slew-limited) current per axis, A."""
    fig = Figure(figsize=(11, 6))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, axis in zip(axes, AXES, strict=True):
        ax.plot(*envelope(t, np.asarray(samples[f"command_{axis}_A"], dtype=float)), lw=0.7, label="controller output")
        ax.plot(*envelope(t, np.asarray(samples[f"applied_{axis}_A"], dtype=float)), lw=0.7, label="applied (limited)")
        if current_limit_A is not None:
            for sign in (1, -1):
                ax.axhline(sign * current_limit_A, color="r", lw=0.8, ls="--")
        ax.set_ylabel(f"{axis}, A")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time, s")
    fig.suptitle("current references", fontsize=10)
    fig.tight_layout()
    return fig


def latency_figure(samples: np.ndarray, sample_time_s: float | None = None) -> Figure:
    """Histogram of the loop's latency (datagram in to SYNC out), µs, log counts."""
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    lat_us = 1e6 * np.asarray(samples["latency_s"], dtype=float)
    lat_us = lat_us[np.isfinite(lat_us)]  # a stale sample (dropped in a stall) sent nothing: NaN
    if lat_us.size:
        ax.hist(lat_us, bins=200, log=True)
        p50, p99, p999 = np.percentile(lat_us, [50, 99, 99.9])
        for value, name in ((p50, "p50"), (p99, "p99"), (p999, "p99.9")):
            ax.axvline(value, color="k", lw=0.8, ls=":")
            ax.text(value, ax.get_ylim()[1], f" {name} {value:.0f}", rotation=90, va="top", fontsize=7)
    if sample_time_s is not None:
        ax.axvline(1e6 * sample_time_s, color="r", lw=1.0, label="one sample period")
        ax.legend(fontsize=8)
    ax.set_xlabel("latency, µs")
    ax.set_ylabel("samples")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"loop latency, {lat_us.size} samples", fontsize=10)
    fig.tight_layout()
    return fig


def saturation_figure(samples: np.ndarray, t: np.ndarray) -> Figure:
    """Where the current was limited, per axis, and lost or stale gyro samples, over time."""
    fig = Figure(figsize=(11, 3))
    ax = fig.subplots()
    for k, axis in enumerate(AXES):
        sat = np.asarray(samples[f"saturated_{axis}"], dtype=float) > 0
        ax.fill_between(t, k, k + 0.8 * sat, step="post", alpha=0.6, label=f"{axis} saturated")
    lost = np.asarray(samples["lost_samples"], dtype=float)
    if lost.any():
        ax.vlines(t[lost > 0], 2.0, 2.8, color="r", lw=0.8, label="lost gyro samples")
    stale = np.asarray(samples["stale"], dtype=float) > 0 if "stale" in (samples.dtype.names or ()) else None
    if stale is not None and stale.any():
        ax.vlines(t[stale], 2.0, 2.8, color="m", lw=0.8, label="stale, dropped (a stall)")
    ax.set_yticks([0.4, 1.4, 2.4], ["az", "el", "gyro"])
    ax.set_xlabel("time, s")
    ax.set_ylim(-0.1, 3.0)
    share = [float(np.mean(np.asarray(samples[f"saturated_{a}"]) > 0)) if samples.size else 0.0 for a in AXES]
    ax.set_title(f"saturation: az {100 * share[0]:.1f} %, el {100 * share[1]:.1f} % of the run", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return fig
