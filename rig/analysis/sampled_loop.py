"""Analytic figures of the loop as it runs on the emulator.

The emulator's truth is eq 11 with an exact transport delay. Sampled with the
input held over each gyro period (the drives apply the current at SYNC and
hold it), one axis is the modified z-transform of the rational part with the
delay tau = m T + tau', 0 <= tau' < T (Åström & Wittenmark, §2.3)::

    x_{k+1} = Phi x_k + Gamma_0 u_{k-m} + Gamma_1 u_{k-m-1}
    Gamma_0 = int_0^{T - tau'} e^{A s} ds B,  Gamma_1 = e^{A (T - tau')} int_0^{tau'} e^{A s} ds B

and the loop closes as the rig does: the command computed from sample k is
held from sample k to k+1, so S_o = (I + G_d K_d)^{-1} on the sample grid.
A base-motion rate enters at the plant output, so the measured rate is
attenuated by exactly S_o(e^{jwT}) against the open loop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import control as ct
import numpy as np
import scipy.linalg as la

from controller.plant import AxisParameters
from controller.robustness import response
from rig.emulator.plant import AxisTruth


def rational_part(a: AxisTruth) -> ct.StateSpace:
    """K_a K_t / (J s + B_v) · gyro, without the delay (and no extras)."""
    s = ct.tf("s")
    g = a.K_a * a.K_t / (a.inertia_kgm2 * s + a.viscous_friction_Nms_per_rad) * a.w_g_rad_s**2 / (
        s**2 + 2 * a.xi_g * a.w_g_rad_s * s + a.w_g_rad_s**2
    )
    return ct.ss(g)


def nominal_axis(p: AxisParameters) -> AxisTruth:
    """The nominal model of one axis (eq 11) as a truth with the exact delay.

    The Padé factor of eq 11 is the synthesis' rational stand-in for the
    gyro delay; sampled, a delay is represented exactly (the modified
    z-transform below), so the nominal model discretized the way a unit's
    sampled response is measured keeps the delay exact.
    """
    return AxisTruth.of(p, gyro_quantization_deg_s=None)


def _held_delayed(
    a: AxisTruth, sample_time_s: float, extra_delay_samples: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Phi, Gamma0, Gamma1, C and m of the module docstring (delay + extra samples)."""
    sys = rational_part(a)
    A, B, C = np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)
    n = A.shape[0]
    T = sample_time_s
    delay_s = a.delay_s + extra_delay_samples * T
    m = math.floor(delay_s / T + 1e-9)
    tau1 = min(max(delay_s - m * T, 0.0), T)

    def phi_gamma(h: float) -> tuple[np.ndarray, np.ndarray]:
        M = la.expm(np.block([[A, B], [np.zeros((1, n + 1))]]) * h)
        return M[:n, :n], M[:n, n:]

    Phi, _ = phi_gamma(T)
    Phi_a, Gamma0 = phi_gamma(T - tau1)
    _, int_tau = phi_gamma(tau1)
    return Phi, Gamma0, Phi_a @ int_tau, C, m


def sampled_axis_system(a: AxisTruth, sample_time_s: float, extra_delay_samples: float = 0.0) -> ct.StateSpace:
    """G_d(z) of one axis as a discrete state-space: the held input, the exact
    delay plus ``extra_delay_samples`` sample periods (a computation delay,
    whole samples and a fraction), and a delay line ``u_{k-1} .. u_{k-m-1}``
    in the state."""
    Phi, Gamma0, Gamma1, C, m = _held_delayed(a, sample_time_s, extra_delay_samples)
    n, L = Phi.shape[0], m + 1
    A = np.zeros((n + L, n + L))
    B = np.zeros((n + L, 1))
    A[:n, :n] = Phi
    if m == 0:
        B[:n] = Gamma0
    else:
        A[:n, n + m - 1 : n + m] = Gamma0  # u_{k-m} is the m-th delay state
    A[:n, n + m : n + m + 1] = Gamma1
    B[n, 0] = 1.0
    for i in range(1, L):
        A[n + i, n + i - 1] = 1.0
    Cd = np.hstack([C, np.zeros((1, L))])
    return ct.ss(A, B, Cd, np.zeros((1, 1)), sample_time_s)


def sampled_truth_response(a: AxisTruth, sample_time_s: float, f_hz: np.ndarray) -> np.ndarray:
    """G_d(e^{jwT}) of one axis with its exact delay, input held over T."""
    Phi, Gamma0, Gamma1, C, m = _held_delayed(a, sample_time_s, 0)
    n = Phi.shape[0]
    T = sample_time_s
    z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) * T)
    out = np.empty(z.shape, complex)
    for i, zi in enumerate(z.ravel()):
        x = np.linalg.solve(zi * np.eye(n) - Phi, Gamma0 * zi ** (-m) + Gamma1 * zi ** (-m - 1))
        out.ravel()[i] = (C @ x).item()
    return out


def emulated_sensitivity(
    az: AxisTruth, el: AxisTruth, controller: ct.StateSpace, f_hz: np.ndarray
) -> np.ndarray:
    """S_o(e^{jwT}) of the loop on the emulator (no cross-coupling), shape (nf, 2, 2)."""
    T = float(controller.dt)
    f = np.asarray(f_hz, dtype=float)
    g = np.zeros((f.size, 2, 2), complex)
    g[:, 0, 0] = sampled_truth_response(az, T, f)
    g[:, 1, 1] = sampled_truth_response(el, T, f)
    k = np.moveaxis(response(controller, 2 * np.pi * f), -1, 0)
    return np.asarray(np.linalg.inv(np.eye(2) + g @ k))


def tone_amplitudes(signal: np.ndarray, freqs_hz: Sequence[float], sample_time_s: float) -> list[complex]:
    """Complex amplitudes of several tones at once (least squares on a
    constant plus a cosine and a sine per tone)."""
    t = np.arange(signal.size) * sample_time_s
    cols = [np.ones_like(t)]
    for f in freqs_hz:
        cols += [np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)]
    c, *_ = np.linalg.lstsq(np.column_stack(cols), signal, rcond=None)
    return [complex(c[1 + 2 * i], -c[2 + 2 * i]) for i in range(len(freqs_hz))]
