"""Controller order reduction and discretization (paper §7).

Balanced truncation is done on the continuous controller: python-control's
``balred`` is only right for continuous systems (on a discrete system it
treats the matrices as continuous). The 14th-order LQG/LTR controller is
stable, so plain balanced truncation applies; the Hankel singular values tell
what is thrown away (the truncation error is at most twice the sum of the
discarded ones). A controller synthesized in discrete time is truncated with
the discrete Gramians (SLICOT ab09ad, ``dico='D'``), where the same bound
holds; the bilinear map leaves the Hankel singular values unchanged, which
is how the tests check it.

Discretization is Tustin's bilinear transform s = (2/T)(z-1)/(z+1), with an
optional prewarp frequency w_p at which the discrete and continuous responses
agree exactly (s = (w_p / tan(w_p T/2)) (z-1)/(z+1)). Its inverse
(:func:`inverse_tustin`) gives the continuous controller that Tustin maps
exactly onto a discrete one: the continuous equivalent of a controller
designed in discrete time, which the artifact stores beside it.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
import slycot

from controller.errors import DesignError


def hankel_singular_values(sys: ct.StateSpace) -> np.ndarray:
    """Hankel singular values of a stable system, descending.

    Continuous: python-control's ``hsvd``. Discrete: from the Cholesky
    factors of the discrete Gramians (SLICOT ab09ad), which stay
    non-negative where the delay line of a discrete controller makes some of
    them vanish (``hsvd`` takes a square root of rounding noise there).
    """
    if not sys.isdtime():
        return np.asarray(ct.hsvd(sys))
    n, m, p = sys.nstates, sys.ninputs, sys.noutputs
    *_, hsv = slycot.ab09ad("D", "B", "N", n, m, p, sys.A, sys.B, sys.C, nr=n, tol=0.0)
    return np.asarray(hsv)


def balanced_truncation(sys: ct.StateSpace, order: int) -> ct.StateSpace:
    """Balanced truncation of a stable continuous system to ``order`` states.

    Raises
    ------
    DesignError
        If the system is discrete or unstable, or ``order`` is out of range.
    """
    if sys.isdtime():
        raise DesignError("balanced truncation is done on the continuous controller, got a discrete one")
    if not 0 < order <= sys.nstates:
        raise DesignError(f"reduced order must be in 1..{sys.nstates}, got {order}")
    if np.any(np.linalg.eigvals(sys.A).real >= 0.0):
        raise DesignError("balanced truncation needs a stable controller; this one has unstable poles")
    if order == sys.nstates:
        return sys
    reduced = ct.balred(sys, order, method="truncate")
    reduced.input_labels = sys.input_labels
    reduced.output_labels = sys.output_labels
    return reduced


def tustin(sys: ct.StateSpace, sample_time_s: float, prewarp_hz: float | None = None) -> ct.StateSpace:
    """Bilinear (Tustin) discretization, optionally prewarped at ``prewarp_hz``.

    Raises
    ------
    DesignError
        If the prewarp frequency is not below the Nyquist frequency.
    """
    if not sample_time_s > 0.0:
        raise DesignError(f"sample time must be > 0 s, got {sample_time_s!r}")
    w_p = None
    if prewarp_hz is not None:
        if not 0.0 < prewarp_hz < 0.5 / sample_time_s:
            raise DesignError(
                f"prewarp frequency must be in (0, {0.5 / sample_time_s:g}) Hz, got {prewarp_hz!r}"
            )
        w_p = 2.0 * math.pi * prewarp_hz
    d = ct.sample_system(sys, sample_time_s, method="tustin", prewarp_frequency=w_p)
    d.input_labels = sys.input_labels
    d.output_labels = sys.output_labels
    return d


def balanced_truncation_discrete(sys: ct.StateSpace, order: int) -> ct.StateSpace:
    """Balanced truncation of a stable discrete system to ``order`` states.

    Square-root balance and truncate with the discrete Gramians (SLICOT
    ab09ad); the feedthrough is kept. The error bound is that of the
    continuous case: at most twice the sum of the discarded Hankel singular
    values.

    Raises
    ------
    DesignError
        If the system is continuous or not stable, or ``order`` is out of range.
    """
    if not sys.isdtime():
        raise DesignError("balanced_truncation_discrete takes a discrete system, got a continuous one")
    if not 0 < order <= sys.nstates:
        raise DesignError(f"reduced order must be in 1..{sys.nstates}, got {order}")
    if np.any(np.abs(np.linalg.eigvals(sys.A)) >= 1.0):
        raise DesignError("balanced truncation needs a stable controller; this one has poles on or outside |z| = 1")
    if order == sys.nstates:
        return sys
    n, m, p = sys.nstates, sys.ninputs, sys.noutputs
    nr, Ar, Br, Cr, _ = slycot.ab09ad("D", "B", "N", n, m, p, sys.A, sys.B, sys.C, nr=order, tol=0.0)
    if nr != order:
        raise DesignError(f"balanced truncation kept {nr} states, not {order} (the system is not minimal)")
    reduced = ct.ss(Ar[:nr, :nr], Br[:nr], Cr[:, :nr], sys.D, sys.dt)
    reduced.input_labels = sys.input_labels
    reduced.output_labels = sys.output_labels
    return reduced


def inverse_tustin(sys: ct.StateSpace) -> ct.StateSpace:
    """The continuous system that :func:`tustin` (no prewarp) maps onto ``sys``.

    With F = (A_d + I)^{-1}: A = (2/T) F (A_d - I), B = (2/T) F B_d,
    C = 2 C_d F, D = D_d - C_d F B_d (the algebra of the bilinear map run
    backwards; python-control's ``sample_system`` with ``method='tustin'``
    takes it back to ``sys``).

    Raises
    ------
    DesignError
        If ``sys`` is continuous or has a pole at z = -1 (no continuous
        equivalent).
    """
    if not sys.isdtime():
        raise DesignError("inverse_tustin takes a discrete system, got a continuous one")
    T = float(sys.dt)
    A, B, C, D = (np.asarray(getattr(sys, k), dtype=float) for k in ("A", "B", "C", "D"))
    n = A.shape[0]
    if n and np.min(np.abs(np.linalg.eigvals(A) + 1.0)) < 1e-9:
        raise DesignError("a pole at z = -1 has no continuous equivalent under the bilinear map")
    F = np.linalg.inv(A + np.eye(n))
    c = ct.ss((2.0 / T) * F @ (A - np.eye(n)), (2.0 / T) * F @ B, 2.0 * C @ F, D - C @ F @ B)
    c.input_labels = sys.input_labels
    c.output_labels = sys.output_labels
    return c
