"""The controller layer's exception tree (design, analysis, artifact)."""

from __future__ import annotations


class ControllerError(Exception):
    """Root of every error raised by :mod:`controller`."""


class DesignError(ControllerError, ValueError):
    """The design inputs give no valid controller (e.g. a Riccati equation fails)."""


class ArtifactError(ControllerError, ValueError):
    """A controller artifact is malformed, of another schema, or does not fit."""


class ExportError(ControllerError, ValueError):
    """A controller cannot be exported as asked (a bad name, a non-finite coefficient)."""
