"""Hardware roles as small protocols.

The control loop is written against these, so a real driver, the emulator or
a test double can stand behind them (the Bluesky protocol style).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple, Protocol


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


@dataclass(frozen=True, slots=True)
class DriveStop:
    """What one drive confirmed of a disable.

    Attributes
    ----------
    name : which drive (``"az (node 1)"``)
    confirmed : its statusword, read back after the disable, shows no torque
        ("switch on disabled", or "fault")
    statusword : that statusword (None: none read back)
    via : how it was read back: ``"SDO"`` (0x6041) or ``"TPDO"`` (TPDO1)
    failed : what failed on the way, one line (empty: nothing)
    """

    name: str
    confirmed: bool
    statusword: int | None = None
    via: str = ""
    failed: str = ""


@dataclass(frozen=True, slots=True)
class StopReport:
    """What a disable of the amplifiers confirmed (``CurrentAmplifiers.disable``).

    Attributes
    ----------
    drives : one entry per drive
    frames_failed : why the zero-torque frames could not be sent (empty: they were)
    """

    drives: tuple[DriveStop, ...]
    frames_failed: str = ""

    @property
    def confirmed(self) -> bool:
        """Every drive confirmed the disable."""
        return bool(self.drives) and all(d.confirmed for d in self.drives)

    @property
    def failed(self) -> str:
        """What failed, one line naming each drive (empty when nothing did)."""
        parts = [f"{d.name}: {d.failed}" for d in self.drives if d.failed]
        if self.frames_failed:
            parts.insert(0, f"zero-torque frames: {self.frames_failed}")
        return "; ".join(parts)

    def summary(self) -> dict[str, object]:
        """For ``summary.json``."""
        return {
            "confirmed": self.confirmed,
            "drives": {
                d.name: {
                    "confirmed": d.confirmed,
                    "statusword": None if d.statusword is None else f"0x{d.statusword:04X}",
                    "via": d.via,
                    "failed": d.failed,
                }
                for d in self.drives
            },
            "failed": self.failed,
        }


class RateGyro(Protocol):
    """A two-axis rate source paced by its own sample clock."""

    def read(self, timeout_s: float) -> RateSample:
        """Block until the next valid sample; raise ``GyroTimeoutError``."""
        ...

    def close(self) -> None: ...


class DriveLimitFlag(Protocol):
    """One drive as the loop reads it each cycle."""

    @property
    def internal_limit(self) -> bool:
        """The drive limits its current itself (CiA 402 statusword bit 11,
        "internal limit active", from its latest TPDO1): saturation the
        controller does not see. A drive that cannot tell says False."""
        ...


class CurrentAmplifiers(Protocol):
    """The two axes' current amplifiers on one bus, driven cyclically.

    ``az`` and ``el`` are the two drives; the loop reads their
    ``internal_limit`` after each command.
    """

    @property
    def az(self) -> DriveLimitFlag: ...

    @property
    def el(self) -> DriveLimitFlag: ...

    def enable(self) -> None:
        """Bring both drives to "operation enabled" in current (torque) mode."""
        ...

    def send_currents(self, current_az_A: float, current_el_A: float) -> None:
        """Send both current references and one SYNC; raise on a drive fault seen so far."""
        ...

    def receive(self) -> None:
        """Take in what the drives sent (status, emergencies); raise on a drive fault."""
        ...

    def disable(self) -> StopReport:
        """Zero current and disable both drives; never raises for a dead bus.
        The report says which drives confirmed it (statusword read back)."""
        ...

    def close(self) -> None: ...
