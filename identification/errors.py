"""The identification layer's exception tree."""

from __future__ import annotations


class IdentificationError(ValueError):
    """Inputs the EKF cannot use (a non-positive initial guess, mismatched arrays, ...)."""


class FilterDivergedError(IdentificationError, ArithmeticError):
    """The filter diverged: a non-finite state or covariance, a non-positive
    inertia, a covariance that lost positive definiteness, or an estimate
    pinned at its plausibility bound. Never a result."""
