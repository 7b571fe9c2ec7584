"""Hardware roles as small protocols.

The control loop is written against these, so a real driver, the emulator or
a test double can stand behind them (the Bluesky protocol style).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol


class Arrival(enum.IntEnum):
    """How well ``RateSample.time_s`` knows when the sample arrived.

    A reader stamps a sample when it decodes it. A backlog (the reader was
    busy while samples queued up, then read them in one go) gets one stamp
    for all of them, long after most arrived: only the counter and the
    sample period tell their real age.
    """

    #: the reader was waiting for input when the sample's last byte came:
    #: ``time_s`` is its arrival time
    WAITED = 0
    #: the sample was waiting, alone (nothing before or after it): it
    #: arrived before ``time_s``, by at most a sample period unless the
    #: source paused meanwhile
    WAITING = 1
    #: read together with other samples, or more input was waiting behind
    #: it: ``time_s`` is only an upper bound of its arrival
    BACKLOG = 2


@dataclass(frozen=True, slots=True)
class RateSample:
    """One gyro sample mapped to the gimbal axes.

    Attributes
    ----------
    time_s : monotonic time at which the datagram was decoded
    rate_az_rad_s, rate_el_rad_s : inertial rates about azimuth and elevation
    counter : the datagram counter (u8, wraps)
    status : the gyro status byte (0 = OK)
    latency_s : the gyro's own latency field
    lost_before : samples lost (counter gap) since the previous valid one
    arrival : how ``time_s`` relates to the arrival (an :class:`Arrival` value)
    behind : samples read in the same go after this one (a backlog): the
        source sends one a period, so this one arrived at least ``behind``
        periods before ``time_s``
    """

    time_s: float
    rate_az_rad_s: float
    rate_el_rad_s: float
    counter: int
    status: int
    latency_s: float
    lost_before: int
    arrival: int = Arrival.WAITED
    behind: int = 0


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
