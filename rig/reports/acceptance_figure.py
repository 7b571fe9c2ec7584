"""The acceptance figure: the paper's Figure 9 with the phase beside the gain.

(a) |S_o11|, |S_o22| and sigma_max(S_o) measured, with their uncertainty,
against the predictions and W_e^{-1}; (b) the phase of S_o11 and S_o22
beside it; (c) the tests of eq 23–25 per frequency; (d) the unit's plant
deviation against the uncertainty set (1 is its edge).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

Curve = tuple[np.ndarray, np.ndarray]  # values, standard deviation


def _db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.asarray(20 * np.log10(np.abs(x)))


def acceptance_figure(
    path: Path,
    f_hz: np.ndarray,
    S_o: np.ndarray,
    std: np.ndarray,
    predicted: Mapping[str, tuple[np.ndarray, np.ndarray]],
    we_inverse: tuple[np.ndarray, np.ndarray],
    curves: Mapping[str, Curve],
    limits: Mapping[str, float],
    coverage: float,
    title: str,
) -> None:
    """Write the PNG. ``predicted``: name -> (f, S (n, 2, 2)); ``curves``: NP, RS, RP, in set."""
    fig = Figure(figsize=(12, 8))
    (a, b), (c, d) = fig.subplots(2, 2, sharex=True)
    colours = ("C0", "C1")
    for i, name in enumerate(("S_o11", "S_o22")):
        s = S_o[:, i, i]
        u = coverage * std[:, i, i]
        a.semilogx(f_hz, _db(s), "o", ms=3, color=colours[i], label=f"measured |{name}|")
        a.fill_between(f_hz, _db(np.abs(s) - u), _db(np.abs(s) + u), color=colours[i], alpha=0.25, lw=0)
        b.semilogx(f_hz, np.degrees(np.angle(s)), "o", ms=3, color=colours[i], label=f"measured {name}")
    a.semilogx(f_hz, _db(np.linalg.svd(S_o, compute_uv=False)[:, 0]), "k.", ms=2, label="measured sigma_max(S_o)")
    for k, (name, (fp, Sp)) in enumerate(predicted.items()):
        ls = ("--", ":")[k % 2]
        for i in range(2):
            a.semilogx(fp, _db(Sp[:, i, i]), ls, lw=1, color=colours[i], label=f"{name}" if i == 0 else None)
            b.semilogx(fp, np.degrees(np.angle(Sp[:, i, i])), ls, lw=1, color=colours[i], label=f"{name}" if i == 0 else None)
    fw, wi = we_inverse
    a.semilogx(fw, _db(wi), "k-.", lw=1, label="1 / |w_e|")
    a.set_title("a: gain of the sensitivity (band: the uncertainty)", fontsize=10)
    a.set_ylabel("dB")
    b.set_title("b: phase of the sensitivity", fontsize=10)
    b.set_ylabel("degrees")
    for name, marker in (("NP", "o-"), ("RS", "s-"), ("RP", "^-")):
        if name in curves:
            v, e = curves[name]
            c.semilogx(f_hz, v, marker, ms=3, label={"NP": "sigma(W_e S_o), eq 23", "RS": "sigma(W_1 T_o), eq 24",
                                                     "RP": "sum, eq 25"}[name])  # fmt: skip
            c.fill_between(f_hz, v - coverage * e, v + coverage * e, alpha=0.2, lw=0)
    for name in ("NP", "RP"):
        if name in limits:
            c.axhline(limits[name], color="r" if name == "RP" else "k", lw=0.8, ls="--", label=f"{name} limit {limits[name]:g}")
    c.set_title("c: the paper's tests on the measured S_o", fontsize=10)
    if "in set" in curves:
        v, e = curves["in set"]
        d.semilogx(f_hz, v, "o-", ms=3, label="sigma(W_1^-1 E_o), the unit's plant deviation")
        d.fill_between(f_hz, v - coverage * e, v + coverage * e, alpha=0.2, lw=0)
    d.axhline(1.0, color="k", lw=0.8, ls="--", label="edge of the uncertainty set")
    d.set_title("d: this unit against the uncertainty set (eq 20-21)", fontsize=10)
    for ax in (a, b, c, d):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    for ax in (c, d):
        ax.set_xlabel("frequency, Hz")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


__all__ = ["acceptance_figure"]
