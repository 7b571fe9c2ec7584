"""The loop the controller runs in: sample, compute, hold (paper §7).

The rig samples the gyro every T seconds; the command computed from sample k
reaches the drives after the computation delay and is held until the next
command. The delay is ``samples`` whole periods plus a ``fraction`` of one
(the measured latency from gyro datagram to SYNC, over T):

.. math::

    \\tau = (m + f) T, \\qquad m \\in \\{0, 1, \\dots\\}, \\quad 0 \\le f < 1.

Sampled at the gyro instants with the input held over each period, a
continuous plant (A, B, C, D) is exactly (modified z-transform, Åström &
Wittenmark §2.3)

.. math::

    x_{k+1} = \\Phi x_k + \\Gamma_0 u_{k-m} + \\Gamma_1 u_{k-m-1}, \\qquad
    \\Phi = e^{A T},\\quad
    \\Gamma_0 = \\int_0^{(1-f) T} e^{A s} ds\\, B,\\quad
    \\Gamma_1 = e^{A (1-f) T} \\int_0^{f T} e^{A s} ds\\, B

with the past commands kept in a delay line of m (f = 0) or m + 1 (f > 0)
samples. For m = f = 0 this is the ordinary zero-order-hold equivalent.

The continuous approximation used to put the hold and the delay into a
continuous design model: the hold's phase is that of a delay of T/2 (its
gain, sinc(w T/2), is within 1 % of 1 below a tenth of Nyquist), so the loop
sees about e^{-s (m + f + 1/2) T}, of which a Padé approximant of order n is
rational.
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg as la

from controller.errors import DesignError


@dataclass(frozen=True, slots=True)
class LoopDelay:
    """Computation delay of the sampled loop: ``samples`` + ``fraction`` periods.

    Raises
    ------
    DesignError
        If ``samples`` is negative or ``fraction`` is outside [0, 1).
    """

    samples: int = 1
    fraction: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) or self.samples < 0:
            raise DesignError(f"computation delay must be a whole number of samples >= 0, got {self.samples!r}")
        if not 0.0 <= self.fraction < 1.0:
            raise DesignError(f"computation delay fraction must be in [0, 1), got {self.fraction!r}")

    @property
    def periods(self) -> float:
        """m + f, the delay in sample periods."""
        return self.samples + self.fraction

    def seconds(self, sample_time_s: float) -> float:
        """(m + f) T."""
        return self.periods * sample_time_s

    def __str__(self) -> str:
        return f"{self.periods:g} sample(s)"


def _hold_integrals(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """e^{A h} and int_0^h e^{A s} ds B, from one matrix exponential (Van Loan)."""
    n, m = B.shape
    M = la.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * h)
    return M[:n, :n], M[:n, n:]


def held_plant(plant: ct.StateSpace, sample_time_s: float, delay: LoopDelay) -> ct.StateSpace:
    """The plant as the controller sees it: input held over T, delayed by ``delay``.

    Parameters
    ----------
    plant : continuous plant, m inputs, p outputs
    sample_time_s : T
    delay : computation delay (m + f) T

    Returns
    -------
    Discrete ``StateSpace`` (dt = T) from the command u_k to the sampled
    output y_k, with the states [x; u_{k-1}; ...; u_{k-q}], q = m (f = 0) or
    m + 1 (f > 0).

    Raises
    ------
    DesignError
        If ``plant`` is discrete or T is not positive.
    """
    if plant.isdtime():
        raise DesignError("held_plant takes a continuous plant, got a discrete one")
    if not sample_time_s > 0.0:
        raise DesignError(f"sample time must be > 0 s, got {sample_time_s!r}")
    A, B = np.asarray(plant.A, dtype=float), np.asarray(plant.B, dtype=float)
    C, D = np.asarray(plant.C, dtype=float), np.asarray(plant.D, dtype=float)
    n, m_in = B.shape
    p = C.shape[0]
    T, m, f = sample_time_s, delay.samples, delay.fraction
    Phi, _ = _hold_integrals(A, B, T)
    Phi_a, Gamma0 = _hold_integrals(A, B, (1.0 - f) * T)
    _, int_f = _hold_integrals(A, B, f * T)
    Gamma1 = Phi_a @ int_f
    q = m + 1 if f > 0.0 else m
    N = n + q * m_in

    def slot(j: int) -> slice:  # u_{k-j} in the delay line, j = 1..q
        return slice(n + (j - 1) * m_in, n + j * m_in)

    Ad = np.zeros((N, N))
    Bd = np.zeros((N, m_in))
    Cd = np.zeros((p, N))
    Dd = np.zeros((p, m_in))
    Ad[:n, :n] = Phi
    Cd[:, :n] = C
    # Gamma0 acts on u_{k-m}: the direct input if m = 0, else a line slot
    if m == 0:
        Bd[:n] = Gamma0
    else:
        Ad[:n, slot(m)] = Gamma0
    if f > 0.0:
        Ad[:n, slot(m + 1)] += Gamma1
    # what the plant's feedthrough sees at t_k: u_{k-m-1} while f > 0, else u_{k-m}
    j_now = m + 1 if f > 0.0 else m
    if j_now == 0:
        Dd[:] = D
    else:
        Cd[:, slot(j_now)] = D
    if q > 0:
        Bd[slot(1)] = np.eye(m_in)
        for j in range(2, q + 1):
            Ad[slot(j), slot(j - 1)] = np.eye(m_in)
    sys = ct.ss(Ad, Bd, Cd, Dd, T)
    sys.input_labels = list(plant.input_labels)
    sys.output_labels = list(plant.output_labels)
    return sys


def hold_and_delay_pade(sample_time_s: float, delay: LoopDelay, n_inputs: int, order: int = 2) -> ct.StateSpace:
    """Continuous approximation of hold plus delay, e^{-s (m + f + 1/2) T}, per input.

    A Padé approximant of ``order`` on each of ``n_inputs`` channels (the
    module docstring says why the hold counts as half a period).

    Raises
    ------
    DesignError
        If ``order`` is not in 1..4.
    """
    if not 1 <= order <= 4:
        raise DesignError(f"Padé order must be in 1..4, got {order!r}")
    tau = (delay.periods + 0.5) * sample_time_s
    num, den = ct.pade(tau, order)
    one = ct.ss(ct.tf(num, den))
    return ct.append(*([one] * n_inputs)) if n_inputs > 1 else one

