"""Configuration of the emulator: frozen dataclasses with the paper's defaults.

The rig file's ``[emulator]`` section is turned into these by ``rig.config.rigfile``;
the emulator never reads files or the environment itself.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from controller.plant import AZIMUTH
from drivers.stim300 import AxisMapping
from rig.emulator.faults import FaultKind, FaultSpec
from rig.emulator.plant import GimbalTruth
from rig.emulator.profiles import profile_named

__all__ = [
    "CanEndpoint",
    "DriveEmulation",
    "EmulatorConfig",
    "GyroEmulation",
    "TimeMode",
    "Transport",
    "Wiring",
]


class TimeMode(enum.Enum):
    """How the emulator's clock advances."""

    LOCKSTEP = "lockstep"  # one gyro sample per SYNC, as fast as the master goes
    REALTIME = "realtime"  # free-running gyro clock, next = start + k·T


class Transport(enum.Enum):
    """Where the emulated drives meet the master."""

    VIRTUAL = "virtual"  # python-can virtual bus, in this process
    SLCAN = "slcan"  # a LAWICEL serial CAN adapter on a pseudo-terminal
    SOCKETCAN = "socketcan"  # any python-can interface (vcan0 on a Linux bench)
    IN_PROCESS = "in-process"  # rig.emulator.inproc: bus pair and serial line, no kernel


class Wiring(enum.Enum):
    """How the drives' outputs reach the motors (a bench's wiring mistakes, to rehearse them)."""

    NORMAL = "normal"
    AZ_REVERSED = "az-reversed"  # the azimuth motor turns against its current (phases swapped)
    EL_REVERSED = "el-reversed"
    SWAPPED = "swapped"  # the azimuth drive's node turns the elevation motor and vice versa

    @classmethod
    def named(cls, text: str) -> Wiring:
        """The wiring called ``text``.

        Raises
        ------
        ValueError
            an unknown name (the message lists the known ones)
        """
        try:
            return cls(text)
        except ValueError:
            known = ", ".join(repr(w.value) for w in cls)
            raise ValueError(f"wiring = {text!r} must be one of {known}") from None


@dataclass(frozen=True, slots=True)
class CanEndpoint:
    """A python-can bus: interface, channel and bit rate."""

    interface: str = "virtual"
    channel: str = "gimbal-rig"
    bitrate: int = 1_000_000


@dataclass(frozen=True, slots=True)
class DriveEmulation:
    """One emulated CiA 402 drive.

    Attributes
    ----------
    node_id : CANopen node id
    K_a_nominal, K_t_nominal : the nominal gains the master scales with (the
        wire contract): i_ref = target_torque · T_rated / (1000 · K_a,nom · K_t,nom)
    """

    node_id: int
    K_a_nominal: float = AZIMUTH.amplifier_gain_A_per_A
    K_t_nominal: float = AZIMUTH.torque_constant_Nm_per_A


@dataclass(frozen=True, slots=True)
class GyroEmulation:
    """The emulated STIM300 on its serial line.

    Attributes
    ----------
    mapping : which channel (and sign) carries each axis (default az = +Z, el = +Y)
    latency_us : value of the datagram's latency field
    crlf : append CR LF to each datagram
    """

    mapping: AxisMapping = field(default_factory=AxisMapping)
    latency_us: int = 0
    crlf: bool = False


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Everything the emulator needs.

    Attributes
    ----------
    truth : the plant (defaults: the paper's Tables 1 and 2)
    sample_rate_Hz : the rig's sample rate (125..2000): the SYNC period the
        drives expect, and the gyro's rate unless ``gyro_rate_Hz`` says otherwise
    gyro_rate_Hz : real time only: the rate the free-running gyro sends at
        (125..2000; None: ``sample_rate_Hz``), to model a gyro set to another
        rate than the rig's; in lockstep the gyro answers each SYNC and this
        is ignored
    substeps : internal steps per gyro sample
    time_mode : lockstep (default) or real time
    transport : virtual (default), slcan, socketcan or in-process (in lockstep
        the frames are then handled synchronously in the master's thread)
    can : the bus for the virtual and socketcan transports
    az, el : the two drives; master_node_id : whose heartbeat the drives consume
    gyro : the serial side
    seed : seed of the gyro noise
    drive_profile : ``"lenient"`` (the project's own fast drive) or a strict
        profile of :data:`rig.emulator.profiles.PROFILES` (``"generic"``,
        ``"epos4"``, ...), for both drives
    realtime_spin_s : real time only: busy-wait this long before each deadline
        (precise, but it holds the GIL and a core: use it when the emulator is
        its own process; 0 = sleep only, the right choice in-process)
    faults : faults to inject, each at a sample after the master's first SYNC
        (see :mod:`rig.emulator.faults`)
    wiring : the drives to the motors as wired (:class:`Wiring`; a reversed
        motor or swapped drives, for the polarity check)
    """

    truth: GimbalTruth = field(default_factory=GimbalTruth)
    sample_rate_Hz: float = 2000.0
    gyro_rate_Hz: float | None = None
    substeps: int = 4
    time_mode: TimeMode = TimeMode.LOCKSTEP
    transport: Transport = Transport.VIRTUAL
    can: CanEndpoint = field(default_factory=CanEndpoint)
    az: DriveEmulation = field(default_factory=lambda: DriveEmulation(1))
    el: DriveEmulation = field(default_factory=lambda: DriveEmulation(2))
    master_node_id: int = 0x7F
    gyro: GyroEmulation = field(default_factory=GyroEmulation)
    seed: int = 0
    drive_profile: str = "lenient"
    realtime_spin_s: float = 0.0
    faults: tuple[FaultSpec, ...] = ()
    wiring: Wiring = Wiring.NORMAL

    def __post_init__(self) -> None:
        if not 125.0 <= self.sample_rate_Hz <= 2000.0:
            raise ValueError(f"sample_rate_Hz must be in 125..2000, got {self.sample_rate_Hz}")
        if self.gyro_rate_Hz is not None and not 125.0 <= self.gyro_rate_Hz <= 2000.0:
            raise ValueError(f"gyro_rate_Hz must be in 125..2000 (or None), got {self.gyro_rate_Hz}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        profile_named(self.drive_profile)  # raises ValueError naming the known ones
        ids = (self.az.node_id, self.el.node_id, self.master_node_id)
        if len(set(ids)) != 3 or not all(1 <= i <= 127 for i in ids):
            raise ValueError(f"node ids (az, el, master) must differ and be in 1..127, got {ids}")

    @property
    def sample_period_s(self) -> float:
        """The rig's sample period T (the SYNC period the drives expect)."""
        return 1.0 / self.sample_rate_Hz

    @property
    def gyro_period_s(self) -> float:
        """The period of the gyro's datagrams, and so of the plant's steps: T,
        except for a free-running gyro at its own ``gyro_rate_Hz``."""
        if self.gyro_rate_Hz is None or self.time_mode is TimeMode.LOCKSTEP:
            return self.sample_period_s
        return 1.0 / self.gyro_rate_Hz

    def check_faults(self) -> None:
        """Raise ValueError for a fault this transport cannot inject (an adapter loss needs SLCAN)."""
        lost = [f.text for f in self.faults if f.kind is FaultKind.ADAPTER_LOSS]
        if lost and self.transport is not Transport.SLCAN:
            raise ValueError(
                f"fault {lost[0]!r} needs the emulator as its own process on the SLCAN transport "
                f"(gimbal-rig emulate --transport slcan), not the {self.transport.value} transport"
            )
