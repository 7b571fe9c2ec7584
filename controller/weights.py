"""Frequency weights of the design (paper §4).

Performance weight (eq 17–19). The inverse of the desired output sensitivity,

.. math::

    w_e(s) = \\frac{s^2/M_s + 2 \\xi w_b s / \\sqrt{M_s} + w_b^2}
                  {s^2 + 2 \\xi w_b s \\sqrt{\\epsilon} + w_b^2 \\epsilon}

has high-frequency gain 1/M_s and low-frequency gain 1/epsilon; eq 17 is the
target with M_s = 1, eq 18 the weight with M_s = 3.162 (10 dB peak), both
with epsilon = 0.01, xi = 0.5, w_b = 2 pi 10.

Design 2 (§5.2) shapes the Kalman filter with a modified weight: "the
bandwidth is enlarged to 15 Hz from 10 Hz, and 2.5 multiples of the dc gain
is used". We read "dc gain" as the low-frequency gain 1/epsilon, so design 2
uses epsilon/2.5 and w_b = 2 pi 15 with the same M_s and xi. This reading
reproduces the paper's results (NP < 1 for rho = 1e-3 and 1e-4, RP just under
1 for rho = 1e-4); scaling the whole weight by 2.5 does not (NP > 1). The
performance test (eq 23, 25) always uses the eq 18 weight: design 2 changes
only the loop that is recovered, not the objective.

Uncertainty weights (eq 20–22): output multiplicative uncertainty bounds of
the azimuth and elevation axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import control as ct
import numpy as np


@dataclass(frozen=True, slots=True)
class SensitivityWeight:
    """Parameters of w_e, eq 18.

    Attributes
    ----------
    peak_M_s : M_s, allowed sensitivity peak (1/high-frequency gain)
    epsilon : low-frequency sensitivity (1/dc gain)
    damping_xi : xi
    bandwidth_hz : w_b / (2 pi)
    """

    peak_M_s: float = 3.162
    epsilon: float = 0.01
    damping_xi: float = 0.5
    bandwidth_hz: float = 10.0

    def tf(self) -> ct.TransferFunction:
        """w_e(s) of eq 18 as a ``TransferFunction``."""
        Ms, eps, xi = self.peak_M_s, self.epsilon, self.damping_xi
        wb = 2.0 * math.pi * self.bandwidth_hz
        num = [1.0 / Ms, 2.0 * xi * wb / math.sqrt(Ms), wb**2]
        den = [1.0, 2.0 * xi * wb * math.sqrt(eps), wb**2 * eps]
        return ct.tf(num, den)


@dataclass(frozen=True, slots=True)
class Design2Modification:
    """How design 2 changes the shaping weight (§5.2)."""

    bandwidth_hz: float = 15.0
    dc_gain_factor: float = 2.5

    def apply(self, w: SensitivityWeight) -> SensitivityWeight:
        """The design-2 weight: new bandwidth, dc gain times the factor."""
        return replace(w, bandwidth_hz=self.bandwidth_hz, epsilon=w.epsilon / self.dc_gain_factor)


@dataclass(frozen=True, slots=True)
class UncertaintyWeight:
    """Second-order multiplicative-uncertainty bound of one axis, eq 20–21.

    Coefficients in descending powers of s.
    """

    numerator: tuple[float, ...]
    denominator: tuple[float, ...]

    def tf(self) -> ct.TransferFunction:
        return ct.tf(list(self.numerator), list(self.denominator))

    def is_stable(self) -> bool:
        return bool(np.all(np.roots(self.denominator).real < 0.0))


AZIMUTH_UNCERTAINTY = UncertaintyWeight((1.87, 792.65, 90750.0), (1.0, 650.35, 572624.0))
ELEVATION_UNCERTAINTY = UncertaintyWeight((1.12, 2564.28, 289957.0), (1.0, 2059.65, 2375266.0))


@dataclass(frozen=True, slots=True)
class Weights:
    """All weights of one design."""

    performance: SensitivityWeight = field(default_factory=SensitivityWeight)
    design2: Design2Modification = field(default_factory=Design2Modification)
    uncertainty_az: UncertaintyWeight = AZIMUTH_UNCERTAINTY
    uncertainty_el: UncertaintyWeight = ELEVATION_UNCERTAINTY

    def shaping(self, design: int) -> SensitivityWeight:
        """The weight the Kalman filter is shaped with: eq 18 for design 1,
        the design-2 modification of it for design 2."""
        if design == 1:
            return self.performance
        if design == 2:
            return self.design2.apply(self.performance)
        raise ValueError(f"design must be 1 or 2, got {design!r}")


def diagonal(*blocks: ct.TransferFunction) -> ct.StateSpace:
    """Block-diagonal MIMO weight (eq 19, eq 22) as a ``StateSpace``."""
    return ct.append(*(ct.ss(b) for b in blocks))


def performance_weight(w: SensitivityWeight) -> ct.StateSpace:
    """W_e = diag(w_e, w_e), eq 19 (4 states)."""
    t = w.tf()
    return diagonal(t, t)


def uncertainty_weight(weights: Weights) -> ct.StateSpace:
    """W_1 = diag(w_1a, w_1e), eq 22 (which the paper also calls W_e)."""
    return diagonal(weights.uncertainty_az.tf(), weights.uncertainty_el.tf())
