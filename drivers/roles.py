"""Hardware roles as small protocols.

The control loop is written against these, so a real driver, the emulator or
a test double can stand behind them (the Bluesky protocol style).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol


class RateSample(NamedTuple):
    """One gyro sample mapped to the gimbal axes.

    A named tuple: made once per sample on the cycle, it costs a third of a
    frozen dataclass's construction.

    Attributes
    ----------
    time_s : monotonic time at which the datagram was decoded
    rate_az_rad_s, rate_el_rad_s : inertial rates about azimuth and elevation
    counter : the datagram counter (u8, wraps)
    status : the gyro status byte (0 = OK)
    latency_s : the gyro's own latency field
    lost_before : samples lost (counter gap) since the previous valid one
    """

    time_s: float
    rate_az_rad_s: float
    rate_el_rad_s: float
    counter: int
    status: int
    latency_s: float
    lost_before: int


class RateGyro(Protocol):
    """A two-axis rate source paced by its own sample clock."""

    def read(self, timeout_s: float) -> RateSample:
        """Block until the next valid sample; raise ``GyroTimeoutError``."""
        ...

    def close(self) -> None: ...


class CurrentAmplifiers(Protocol):
    """The two axes' current amplifiers on one bus, driven cyclically."""

    def enable(self) -> None:
        """Bring both drives to "operation enabled" in current (torque) mode."""
        ...

    def send_currents(self, current_az_A: float, current_el_A: float) -> None:
        """Send both current references and one SYNC; raise on a drive fault seen so far."""
        ...

    def receive(self) -> None:
        """Take in what the drives sent (status, emergencies); raise on a drive fault."""
        ...

    def disable(self) -> None:
        """Zero current and disable both drives; never raises for a dead bus."""
        ...

    def close(self) -> None: ...
