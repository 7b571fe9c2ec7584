"""The paper's Figures 5, 6 and 8 as matplotlib Figures (and PNG files)."""

from __future__ import annotations

import math
from pathlib import Path

import control as ct
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from controller.design import DesignSpec
from controller.lqg_ltr import sweep_rho
from controller.robustness import output_sensitivities, response, sigma_max
from controller.weights import performance_weight, uncertainty_weight

W_RAD_S = np.logspace(-1, 4.5, 800)
RHOS_FIG5 = (1e-3, 1e-4, 1e-6, 1e-8)
RHOS_FIG8 = (1e-3, 1e-4)


def _sv(sys: ct.StateSpace, w: np.ndarray = W_RAD_S) -> np.ndarray:
    """All singular values (nw, k) of a MIMO frequency response."""
    r = response(sys, w)
    return np.linalg.svd(np.moveaxis(r, -1, 0), compute_uv=False)


def _db(x: np.ndarray) -> np.ndarray:
    return 20.0 * np.log10(np.maximum(x, 1e-300))


def _axes(ax: Axes, title: str, ylabel: str = "singular value, dB") -> None:
    ax.set_xscale("log")
    ax.set_xlabel("frequency, Hz")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)


def _open_loops(spec: DesignSpec, design: int, rhos: tuple[float, ...], ax: Axes) -> None:
    plant = spec.plant()
    shaping = performance_weight(spec.weights.shaping(design))
    designs = sweep_rho(plant, shaping, rhos, spec.measurement_intensity, spec.state_weight)
    hz = W_RAD_S / (2 * math.pi)
    kalman = _db(_sv(designs[0].kalman_loop))
    ax.semilogx(hz, kalman[:, 0], "k--", lw=1.5, label="Kalman filter loop")
    ax.semilogx(hz, kalman[:, 1], "k--", lw=1.5)
    for d in designs:
        sv = _db(_sv(plant * d.controller))
        lines = ax.semilogx(hz, sv[:, 0], lw=1, label=f"G K, rho = {d.rho:g}")
        ax.semilogx(hz, sv[:, 1], lw=1, color=lines[0].get_color())
    _axes(ax, f"design {design}: open loops and Kalman filter loop")
    ax.set_ylim(-80, 100)


def figure5(spec: DesignSpec) -> Figure:
    """Figure 5: open-loop singular values vs the Kalman loop, design 1."""
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    _open_loops(spec, 1, RHOS_FIG5, ax)
    fig.tight_layout()
    return fig


def figure6(spec: DesignSpec) -> Figure:
    """Figure 6: (a) Kalman loops of both designs and the design-2 weight,
    (b) open loops of design 2 vs its Kalman loop."""
    fig = Figure(figsize=(12, 4.5))
    a, b = fig.subplots(1, 2)
    hz = W_RAD_S / (2 * math.pi)
    plant = spec.plant()
    for design, style in ((1, "b-"), (2, "r-")):
        shaping = performance_weight(spec.weights.shaping(design))
        d = sweep_rho(plant, shaping, [spec.rho], spec.measurement_intensity, spec.state_weight)[0]
        a.semilogx(hz, _db(_sv(d.kalman_loop))[:, 0], style, label=f"Kalman filter loop, design {design}")
    a.semilogx(
        hz, _db(_sv(performance_weight(spec.weights.shaping(2))))[:, 0], "k--", label="W_e, design 2"
    )
    _axes(a, "(a) Kalman filter loops and the design-2 weight")
    _open_loops(spec, 2, RHOS_FIG5, b)
    b.set_title("(b) design 2: open loops and Kalman filter loop", fontsize=10)
    fig.tight_layout()
    return fig


def figure8(spec: DesignSpec) -> Figure:
    """Figure 8: (a) nominal performance, (b) robust stability and robust
    performance, design 2, for rho = 1e-3 and 1e-4."""
    plant = spec.plant()
    We = performance_weight(spec.weights.performance)
    W1 = uncertainty_weight(spec.weights)
    shaping = performance_weight(spec.weights.shaping(2))
    designs = sweep_rho(plant, shaping, RHOS_FIG8, spec.measurement_intensity, spec.state_weight)
    fig = Figure(figsize=(12, 4.5))
    a, b = fig.subplots(1, 2)
    hz = W_RAD_S / (2 * math.pi)
    for d in designs:
        S, T = output_sensitivities(plant, d.controller)
        ws = sigma_max(response(We * S, W_RAD_S))
        wt = sigma_max(response(W1 * T, W_RAD_S))
        a.semilogx(hz, ws, label=f"NP: sigma(W_e S_o), rho = {d.rho:g}")
        lines = b.semilogx(hz, wt, "--", label=f"RS: sigma(W_1 T_o), rho = {d.rho:g}")
        b.semilogx(hz, ws + wt, "-", color=lines[0].get_color(), label=f"RP: sum, rho = {d.rho:g}")
    for ax in (a, b):
        ax.axhline(1.0, color="k", lw=0.8)
    _axes(a, "(a) nominal performance", "magnitude")
    _axes(b, "(b) robust stability and robust performance", "magnitude")
    fig.tight_layout()
    return fig


def write_design_plots(spec: DesignSpec, out_dir: Path) -> list[Path]:
    """Write figure5.png, figure6.png and figure8.png to ``out_dir``."""
    paths = []
    for name, make in (("figure5", figure5), ("figure6", figure6), ("figure8", figure8)):
        path = out_dir / f"{name}.png"
        make(spec).savefig(path, dpi=110)
        paths.append(path)
    return paths
