"""The identification layer's exception tree."""

from __future__ import annotations


class IdentificationError(ValueError):
    """Inputs the EKF cannot use (a non-positive initial guess, mismatched arrays, ...)."""
