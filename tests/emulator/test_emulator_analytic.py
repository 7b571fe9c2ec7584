"""Independent analytic references for the emulator tests (and a check of them).

The sampled response of a continuous G(s) with a zero-order hold at its input,
sampled at its output every T, computed in the frequency domain from the alias
sum (no state space, no matrix exponential):

    H(e^{jωT}) = (1 - e^{-jωT}) / T · Σ_k G(jω_k) / (jω_k),   ω_k = ω + 2πk/T
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.signal

K_A, K_T, W_G, XI_G, DELAY_S = 2.0, 2.18, 1646.0, 0.8, 4.5e-3
AZ = (0.1736, 1.15)
EL = (0.063, 0.61)


def truth_continuous(s: np.ndarray, J: float, B_v: float, delay_s: float = DELAY_S) -> np.ndarray:
    """eq 11 with the exact delay e^{-sd} instead of its Padé approximation."""
    return (
        K_A
        * K_T
        / (J * s + B_v)
        * W_G**2
        / (s**2 + 2 * XI_G * W_G * s + W_G**2)
        * np.exp(-s * delay_s)
    )


def nominal_eq11(s: np.ndarray, J: float, B_v: float, delay_s: float = DELAY_S) -> np.ndarray:
    """eq 11 as printed: the delay by its second-order Padé approximation."""
    d = delay_s
    pade = ((d * d / 12) * s**2 - (d / 2) * s + 1) / ((d * d / 12) * s**2 + (d / 2) * s + 1)
    return K_A * K_T / (J * s + B_v) * W_G**2 / (s**2 + 2 * XI_G * W_G * s + W_G**2) * pade


def zoh_sampled_of(
    G: Callable[[np.ndarray], np.ndarray], f_Hz: np.ndarray, T_s: float, terms: int = 4000
) -> np.ndarray:
    """ZOH-sampled response of G at f_Hz by the alias sum (|k| <= terms)."""
    w = 2 * np.pi * np.asarray(f_Hz, dtype=float)
    k = np.arange(-terms, terms + 1)
    s = 1j * (w[:, None] + 2 * np.pi * k[None, :] / T_s)
    return (1 - np.exp(-1j * w * T_s)) / T_s * np.sum(G(s) / s, axis=1)


def zoh_sampled(
    f_Hz: np.ndarray, J: float, B_v: float, T_s: float, delay_s: float = DELAY_S
) -> np.ndarray:
    """ZOH-sampled truth response (exact delay)."""
    return zoh_sampled_of(lambda s: truth_continuous(s, J, B_v, delay_s), f_Hz, T_s)


def zoh_sampled_nominal(f_Hz: np.ndarray, J: float, B_v: float, T_s: float) -> np.ndarray:
    """ZOH-sampled nominal model of eq 11 (Padé delay)."""
    return zoh_sampled_of(lambda s: nominal_eq11(s, J, B_v), f_Hz, T_s)


def test_alias_sum_matches_scipy_zoh_when_the_delay_is_whole_samples() -> None:
    # delay of 9 samples: the sampled response is z^-9 times the ZOH discretization
    T = 1 / 2000
    J, B_v = AZ
    num = np.polymul([K_A * K_T], [W_G**2])
    den = np.polymul([J, B_v], [1, 2 * XI_G * W_G, W_G**2])
    numd, dend, _ = scipy.signal.cont2discrete((num, den), T, method="zoh")
    f = np.array([0.5, 7.0, 100.0, 400.0, 900.0])
    _, h = scipy.signal.freqz(numd.ravel(), dend, worN=2 * np.pi * f * T)
    h = h * np.exp(-1j * 2 * np.pi * f * T * 9)
    ref = zoh_sampled(f, J, B_v, T, delay_s=9 * T)
    assert np.max(np.abs(ref / h - 1)) < 1e-6
