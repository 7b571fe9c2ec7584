"""The rig layer's exception tree.

The layers below keep their own roots (``drivers.errors.DriverError``,
``controller.errors.ControllerError``) because the layering forbids them to
import from here; ``RIG_ERRORS`` is the tuple the CLI catches to turn any of
them into one clear line and a non-zero exit.
"""

from __future__ import annotations

from controller.errors import ControllerError
from drivers.errors import DriverError


class RigError(Exception):
    """Root of the errors raised by :mod:`rig`."""


class ConfigError(RigError, ValueError):
    """A user's file (rig file, controller artifact, plant-parameters file) that cannot be used;
    the message names the file, the key, the value and what is allowed."""


class RigInUseError(RigError, BlockingIOError):
    """Another session holds a device of the rig (the message names it and the holder)."""


class RecordError(RigError, OSError):
    """A run's record (sample log, summary) could not be written; the message says where."""


class SafetyStopError(RigError, RuntimeError):
    """The loop stopped for a safety reason (the reason is in the message)."""


class IdentificationFailedError(RigError, RuntimeError):
    """An identification gave no result (a filter diverged, the live consumer failed); the message says which axis and why."""


class CompilerError(RigError, RuntimeError):
    """The C compiler refused the exported controller (its messages are in the message)."""


RIG_ERRORS: tuple[type[Exception], ...] = (RigError, DriverError, ControllerError)
