"""The drivers' exception tree.

Every leaf also subclasses the builtin that fits (``TimeoutError``,
``ValueError``, ``OSError``), as python-can and python-control do, so callers
may catch either. Every message names the device (node id or port) and what
was expected.
"""

from __future__ import annotations


class DriverError(Exception):
    """Root of every error raised by :mod:`drivers`."""


# --- wire formats -----------------------------------------------------------
class FrameError(DriverError, ValueError):
    """A frame or datagram that cannot be decoded (length, identifier, range)."""


class CrcError(FrameError):
    """A datagram whose CRC does not match its content."""


# --- rate gyro --------------------------------------------------------------
class GyroError(DriverError):
    """Root of the rate-gyro errors."""


class GyroTimeoutError(GyroError, TimeoutError):
    """No valid datagram arrived within the timeout."""


class GyroPortError(GyroError, OSError):
    """The serial port could not be opened, read or configured."""


class GyroConfigError(GyroError, ValueError):
    """A gyro setting (axis mapping, timeout, identifiers) is not usable."""


# --- current amplifiers (CiA 402) -------------------------------------------
class AmplifierError(DriverError):
    """Root of the current-amplifier errors."""


class AmplifierTimeoutError(AmplifierError, TimeoutError):
    """A drive did not reach the expected state (or answer) in time."""


class AmplifierFaultError(AmplifierError, RuntimeError):
    """A drive is in fault, or left "operation enabled" while it was driven."""


class AmplifierInFaultError(AmplifierFaultError):
    """A drive asked to enable is in fault, or reported an error (EMCY) since:
    it needs a fault reset first, which the master never does on its own."""


class AmplifierEmergencyError(AmplifierError, RuntimeError):
    """A drive sent an EMCY message."""


class AmplifierConfigError(AmplifierError, ValueError):
    """A drive's configuration (SDO read back, limits, scaling) is unusable."""


class AmplifierSdoAbortError(AmplifierConfigError):
    """A drive refused an SDO transfer; the message names node, object, value and a hint.

    Attributes
    ----------
    node_id, index, subindex : the object
    code : the CiA 301 abort code
    value : the value written (None for a read)
    """

    def __init__(
        self,
        message: str,
        *,
        node_id: int,
        index: int,
        subindex: int,
        code: int,
        value: int | None,
    ) -> None:
        super().__init__(message)
        self.node_id = node_id
        self.index = index
        self.subindex = subindex
        self.code = code
        self.value = value


class AmplifierRebootError(AmplifierFaultError):
    """A drive sent its boot-up frame while it was driven: it rebooted."""


class AmplifierCommandError(AmplifierError, ValueError):
    """A current reference that cannot be sent (not a number)."""


class BusError(DriverError, OSError):
    """The CAN bus could not be opened or a frame could not be sent."""
