"""Controller order reduction and discretization (paper §7).

Balanced truncation is done on the continuous controller: python-control's
``balred`` is only right for continuous systems (on a discrete system it
treats the matrices as continuous). The 14th-order LQG/LTR controller is
stable, so plain balanced truncation applies; the Hankel singular values tell
what is thrown away (the truncation error is at most twice the sum of the
discarded ones).

Discretization is Tustin's bilinear transform s = (2/T)(z-1)/(z+1), with an
optional prewarp frequency w_p at which the discrete and continuous responses
agree exactly (s = (w_p / tan(w_p T/2)) (z-1)/(z+1)).
"""

from __future__ import annotations

import math

import control as ct
import numpy as np

from controller.errors import DesignError


def hankel_singular_values(sys: ct.StateSpace) -> np.ndarray:
    """Hankel singular values of a stable continuous system, descending."""
    return np.asarray(ct.hsvd(sys))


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
