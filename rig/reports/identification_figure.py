"""The identification figure: the paper's Figure 4, readable at both ends.

One row per axis and parameter (J, B_v, and F_c with the Coulomb term):
the estimate over the time of the data with its ±2σ band (the filter's
σ), the total stated uncertainty at the end (grey band), the initial guess,
the final value and, where known (the built-in emulator), the truth. A
split view: on the left the whole run on a logarithmic time axis, so that
the first tens of milliseconds (the approach from the guess) and the
seconds after share the width; on the right the settled part (from where
the estimate stays within 5 % of its final value) on a linear axis, zoomed
so that the final value, its uncertainty and the truth can be told apart.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from identification.online import IdentificationResult

__all__ = ["AxisPanel", "identification_figure"]

_PARAMETERS = (
    ("J_kgm2", "J, kg m²", "inertia"),
    ("B_v_Nms_per_rad", "B_v, N m s/rad", "viscous friction"),
    ("F_c_Nm", "F_c, N m", "Coulomb friction"),
)


@dataclass(frozen=True)
class AxisPanel:
    """What one row of the figure shows."""

    axis: str
    result: IdentificationResult
    initial_guess: Mapping[str, float]
    truth: Mapping[str, float] | None = None


def _series(r: IdentificationResult, name: str) -> tuple[np.ndarray, np.ndarray] | None:
    if name == "J_kgm2":
        return r.inertia_kgm2, r.inertia_std_kgm2
    if name == "B_v_Nms_per_rad":
        return r.viscous_friction_Nms_per_rad, r.viscous_friction_std_Nms_per_rad
    if r.coulomb_friction_Nm is None or r.coulomb_friction_std_Nm is None:
        return None
    return r.coulomb_friction_Nm, r.coulomb_friction_std_Nm


def identification_figure(panels: Sequence[AxisPanel]) -> Figure:
    """Figure 4 of the session's axes (see the module docstring)."""
    rows = [(panel, spec) for panel in panels for spec in _PARAMETERS if _series(panel.result, spec[0]) is not None]
    fig = Figure(figsize=(11.0, 2.7 * len(rows)))
    axes = fig.subplots(len(rows), 2, squeeze=False, gridspec_kw={"width_ratios": (1.0, 1.3)})
    for (panel, (name, label, title)), (whole, settled) in zip(rows, axes, strict=True):
        r = panel.result
        t = r.time_s + r.sample_period_s  # the estimate after sample k's update: at (k + 1) T
        series = _series(r, name)
        assert series is not None
        est, std = series
        p = {q.name: q for q in r.parameters}[name]
        guess = panel.initial_guess.get(name)
        truth = None if panel.truth is None else panel.truth.get(name)
        conv = "" if r.converged_at_s is None else f", converged at {r.converged_at_s:.2f} s"
        for ax in (whole, settled):
            ax.fill_between(t, est - 2 * std, est + 2 * std, alpha=0.25, color="C0", lw=0, label="±2σ (filter)")
            ax.plot(t, est, lw=1.1, color="C0", label="estimate")
            ax.axhline(p.value, color="k", lw=0.7, ls="--", label=f"final {p.value:.5g} ± {p.total_uncertainty:.2g}")
            ax.axhspan(p.value - p.total_uncertainty, p.value + p.total_uncertainty, color="k", alpha=0.07, lw=0)
            if guess is not None:
                ax.axhline(guess, color="C3", lw=0.9, ls=":", label=f"guess {guess:.4g}")
            if truth is not None:
                ax.axhline(truth, color="C2", lw=1.0, label=f"truth {truth:.5g}")
            if r.converged_at_s is not None:
                ax.axvline(r.converged_at_s, color="0.5", lw=0.6, ls="-.")
            ax.grid(True, which="both", alpha=0.25)
            ax.set_ylabel(label)
        # left: the whole run on a log time axis, the guess and the approach in view
        whole.set_xscale("log")
        whole.set_xlim(t[0], t[-1])
        marks = [p.value, *(v for v in (guess, truth) if v is not None)]
        span = max(marks) - min(marks)
        pad = max(0.5 * abs(p.value), span)
        whole.set_ylim(min(marks) - pad, max(marks) + pad)
        whole.set_xlabel("time of data, s (log)")
        whole.set_title(f"{panel.axis}: {title} ({r.structure.label}{conv})", fontsize=9)
        # right: the settled part (from where it stays within 5 % of the final value), zoomed
        far = np.nonzero(np.abs(est - p.value) > 0.05 * abs(p.value))[0]
        start = int(far[-1]) + 1 if far.size else 0
        start = min(start, max(t.size - 2, 0))
        tail = est[start:]
        half = max(
            float(np.max(np.abs(tail - p.value))) if tail.size else 0.0, 1.5 * p.total_uncertainty,
            3 * float(std[-1]), 0.0 if truth is None else 1.5 * abs(truth - p.value), 1e-4 * abs(p.value),
        )  # fmt: skip
        settled.set_xlim(t[start], t[-1])
        settled.set_ylim(p.value - 1.2 * half, p.value + 1.2 * half)
        settled.set_xlabel("time of data, s")
        settled.set_title(f"{panel.axis}: {title}, settled (zoomed)", fontsize=9)
        settled.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig
