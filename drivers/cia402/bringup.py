"""Bring-up of one CiA 402 drive that discovers instead of assuming.

What a drive has is read, not presumed: identity and device type, the
supported modes (0x6502), which optional objects exist (0x1006, 0x60C2,
0x1016 or node guarding, the RPDO deadline 0x1400:5, 0x6007, the motor data
0x6072/0x6073/0x6075/0x6076, the actual values 0x6077/0x6078). Then only what
exists is written, each write checked:

- 0x1005 is read and written only if it is not 0x080 already;
- the cycle goes to 0x1006 (µs) where it exists and to 0x60C2 (value, index)
  where that exists; a refused cycle is reported with the shortest one the
  drive accepts (probed) or "try 1 ms";
- PDO COB-IDs are read, then written back with bit 31 toggled only (bit 30,
  "no RTR", and the drive's own identifier are kept); mappings are written
  while the PDO is disabled and its count is 0;
- the drive watches the master by heartbeat (0x1016) or, without it, by node
  guarding (0x100C/0x100D), and where it can, by an RPDO deadline with 0x6007
  set to "fault".

The functions take a :class:`SdoAccess` (the drive class implements it), so
the same discovery serves the bring-up and ``scan``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from drivers.cia402.codec import (
    EMCY_COB_BASE,
    HEARTBEAT_COB_BASE,
    MODE_CST,
    RPDO1_COB_BASE,
    SDO_RX_COB_BASE,
    SDO_TX_COB_BASE,
    SYNC_COB_ID,
    TPDO1_COB_BASE,
)
from drivers.cia402.config import AmplifierConfig
from drivers.cia402.scaling import RatedValues
from drivers.cia402.sdo import I8, I16, U8, U16, U32
from drivers.errors import AmplifierConfigError, AmplifierSdoAbortError

__all__ = [
    "CIA402_PROFILE",
    "DriveDictionary",
    "Identity",
    "PdoSetup",
    "SdoAccess",
    "check_drive",
    "check_mode",
    "check_pdo_ids",
    "configure_cycle",
    "configure_pdo",
    "configure_supervision",
    "configure_sync_cob_id",
    "discover",
    "interpolation_period",
    "mode_names",
]

#: Device profile number of CiA 402 drives (low 16 bits of 0x1000).
CIA402_PROFILE = 402

PDO_INVALID = 0x8000_0000
PDO_EXTENDED = 0x2000_0000
#: Supported drive modes 0x6502: bit 9 is cyclic synchronous torque.
CST_SUPPORTED_BIT = 1 << 9
#: 0x6007 abort connection option code: 1 = fault (the drive's fault reaction).
ABORT_CONNECTION_FAULT = 1

_MODE_BITS = (
    (0, "pp"), (1, "vl"), (2, "pv"), (3, "tq"), (5, "hm"), (6, "ip"),
    (7, "csp"), (8, "csv"), (9, "cst"),
)
#: Cycles probed when the drive refuses the rig's, to name the shortest it takes [µs].
_PROBE_CYCLES_US = (250, 500, 1000, 2000, 2500, 4000, 5000, 10000)


class SdoAccess(Protocol):
    """SDO access to one node (``Cia402Drive`` implements it)."""

    node_id: int

    def sdo_read(self, index: int, subindex: int, fmt: struct.Struct) -> int: ...

    def sdo_read_optional(self, index: int, subindex: int, fmt: struct.Struct) -> int | None: ...

    def sdo_write(
        self, index: int, subindex: int, fmt: struct.Struct, value: int, hint: str | None = None
    ) -> None: ...


def mode_names(supported: int) -> str:
    """``"pp, pv, csp, cst"``: the CiA 402 modes set in 0x6502."""
    names = [name for bit, name in _MODE_BITS if supported >> bit & 1]
    if supported >> 16:
        names.append(f"vendor 0x{supported >> 16:04X}")
    return ", ".join(names) or "none"


@dataclass(frozen=True, slots=True)
class Identity:
    """The identity object 0x1018 (sub-indices 2..4 are optional)."""

    vendor_id: int
    product_code: int | None = None
    revision: int | None = None
    serial: int | None = None


@dataclass(frozen=True, slots=True)
class DriveDictionary:
    """What a drive has, as read at bring-up (None / False: not in its dictionary).

    Attributes
    ----------
    device_type : 0x1000; identity : 0x1018
    supported_modes : 0x6502
    sync_cob_id : 0x1005
    cycle_period_us : 0x1006 as found
    interpolation : 0x60C2 (value, index) as found
    heartbeat_consumers : number of 0x1016 entries (0: none)
    producer_heartbeat : 0x1017 exists
    node_guarding : 0x100C and 0x100D exist
    rpdo_deadline : 0x1400:5 (event timer) exists
    abort_connection : 0x6007 exists
    rated : motor data 0x6072/0x6073/0x6075/0x6076
    torque_actual, current_actual : 0x6077 / 0x6078 exist
    error_register : 0x1001
    """

    device_type: int
    identity: Identity
    supported_modes: int | None
    sync_cob_id: int | None
    cycle_period_us: int | None
    interpolation: tuple[int, int] | None
    heartbeat_consumers: int
    producer_heartbeat: bool
    node_guarding: bool
    rpdo_deadline: bool
    abort_connection: bool
    rated: RatedValues
    torque_actual: bool
    current_actual: bool
    error_register: int | None

    @property
    def profile(self) -> int:
        """Device profile number (402 for a drive)."""
        return self.device_type & 0xFFFF

    @property
    def supports_cst(self) -> bool | None:
        """Whether 0x6502 lists CST (None: the drive has no 0x6502)."""
        if self.supported_modes is None:
            return None
        return bool(self.supported_modes & CST_SUPPORTED_BIT)


def _exists(sdo: SdoAccess, index: int, subindex: int, fmt: struct.Struct) -> int | None:
    return sdo.sdo_read_optional(index, subindex, fmt)


def discover(sdo: SdoAccess) -> DriveDictionary:
    """Read what the drive has (reads only: nothing is changed).

    Raises
    ------
    AmplifierTimeoutError
        The node does not answer (it is not on the bus, or not at this id).
    AmplifierSdoAbortError
        A mandatory object (0x1000, 0x1018 sub 1) is refused.
    BusError
        A request cannot be sent.
    """
    opt = sdo.sdo_read_optional
    device_type = sdo.sdo_read(0x1000, 0, U32)
    identity = Identity(
        sdo.sdo_read(0x1018, 1, U32), opt(0x1018, 2, U32), opt(0x1018, 3, U32), opt(0x1018, 4, U32)
    )
    value = opt(0x60C2, 1, U8)
    index = opt(0x60C2, 2, I8) if value is not None else None
    consumers = opt(0x1016, 0, U8)
    guard = opt(0x100C, 0, U16)
    factor = opt(0x100D, 0, U8) if guard is not None else None
    return DriveDictionary(
        device_type=device_type,
        identity=identity,
        supported_modes=opt(0x6502, 0, U32),
        sync_cob_id=opt(0x1005, 0, U32),
        cycle_period_us=opt(0x1006, 0, U32),
        interpolation=None if value is None or index is None else (value, index),
        heartbeat_consumers=consumers or 0,
        producer_heartbeat=opt(0x1017, 0, U16) is not None,
        node_guarding=guard is not None and factor is not None,
        rpdo_deadline=opt(0x1400, 5, U16) is not None,
        abort_connection=opt(0x6007, 0, I16) is not None,
        rated=RatedValues(
            rated_current_mA=opt(0x6075, 0, U32),
            rated_torque_mNm=opt(0x6076, 0, U32),
            max_current_permille=opt(0x6073, 0, U16),
            max_torque_permille=opt(0x6072, 0, U16),
        ),
        torque_actual=opt(0x6077, 0, I16) is not None,
        current_actual=opt(0x6078, 0, I16) is not None,
        error_register=opt(0x1001, 0, U8),
    )


def check_drive(found: DriveDictionary, node_id: int) -> None:
    """Refuse a device that is not a CiA 402 drive, or one without CST.

    Raises
    ------
    AmplifierConfigError
        Naming the device type or the supported modes.
    """
    if found.profile != CIA402_PROFILE:
        raise AmplifierConfigError(
            f"node {node_id}: device type 0x1000 = 0x{found.device_type:08X} is profile "
            f"{found.profile}, not a CiA 402 drive (402)"
        )
    if found.supports_cst is False:
        assert found.supported_modes is not None
        raise AmplifierConfigError(
            f"node {node_id}: the drive does not support cyclic synchronous torque: supported "
            f"drive modes 0x6502 = 0x{found.supported_modes:08X} ({mode_names(found.supported_modes)}); "
            "the rig needs CST (bit 9)"
        )


def configure_sync_cob_id(sdo: SdoAccess, found: DriveDictionary) -> None:
    """0x1005: written only if it is not a consumer of 0x080 already.

    Raises
    ------
    AmplifierSdoAbortError
        The drive refuses (its fixed SYNC COB-ID is not 0x080).
    """
    current = found.sync_cob_id
    if current is None or current & 0x7FFF_FFFF == SYNC_COB_ID:
        return
    sdo.sdo_write(
        0x1005, 0, U32, (current & 0x8000_0000) | SYNC_COB_ID,
        hint=f"the drive's SYNC COB-ID is 0x{current:08X}, fixed, and the master's SYNC is 0x080",
    )  # fmt: skip


def interpolation_period(cycle_us: int) -> list[tuple[int, int]]:
    """The (value, index) pairs of 0x60C2 that mean ``cycle_us``, coarsest unit first.

    0x60C2 is value (u8) times 10^index s; a 1 ms cycle is (1, -3) or (10, -4).
    """
    pairs = []
    for index in (-3, -4, -5, -6):
        unit_us = 10 ** (index + 6)
        if cycle_us % unit_us == 0 and 1 <= cycle_us // unit_us <= 255:
            pairs.append((cycle_us // unit_us, index))
    return pairs


def _try_interpolation(sdo: SdoAccess, cycle_us: int, current: tuple[int, int]) -> bool:
    """Write 0x60C2 for ``cycle_us``: the drive's own index first. True if accepted."""
    pairs = sorted(interpolation_period(cycle_us), key=lambda p: p[1] != current[1])
    for value, index in pairs:
        try:
            if index != current[1]:
                sdo.sdo_write(0x60C2, 2, I8, index)
            sdo.sdo_write(0x60C2, 1, U8, value)
        except AmplifierSdoAbortError:
            continue
        return True
    return False


def _try_cycle_period(sdo: SdoAccess, cycle_us: int) -> bool:
    try:
        sdo.sdo_write(0x1006, 0, U32, cycle_us)
    except AmplifierSdoAbortError:
        return False
    return True


def configure_cycle(sdo: SdoAccess, found: DriveDictionary, cycle_period_s: float) -> str:
    """Set the cycle in 0x1006 and 0x60C2 where they exist; refuse a cycle the drive refuses.

    Returns
    -------
    str
        What was set (``"0x1006 = 1000 µs, 0x60C2 = 1 x 10^-3 s"``).

    Raises
    ------
    AmplifierConfigError
        The drive refuses the cycle; the message names the object, the value
        and the shortest cycle it accepts (probed), or says to try 1 ms.
    """
    cycle_us = round(cycle_period_s * 1e6)
    done = []
    attempts: list[tuple[str, Callable[[int], bool]]] = []
    if found.cycle_period_us is not None:
        attempts.append(("0x1006", lambda us: _try_cycle_period(sdo, us)))
    if found.interpolation is not None:
        interp = found.interpolation
        attempts.append(("0x60C2", lambda us: _try_interpolation(sdo, us, interp)))
    for name, attempt in attempts:
        if attempt(cycle_us):
            done.append(name)
            continue
        shortest = next((us for us in _PROBE_CYCLES_US if us > cycle_us and attempt(us)), None)
        advice = (
            f"the shortest it accepts is {shortest} µs: set [rig] sample_rate_hz = "
            f"{1e6 / shortest:g}" if shortest is not None else "try 1 ms ([rig] sample_rate_hz = 1000)"
        )
        raise AmplifierConfigError(
            f"node {sdo.node_id}: the drive refuses a cycle of {cycle_us} µs in {name} "
            f"({'communication cycle period' if name == '0x1006' else 'interpolation time period'}); "
            f"{advice}"
        )
    if not done:
        return "no 0x1006 or 0x60C2: the drive follows the SYNC as it comes"
    return " and ".join(done) + f" set to {cycle_us} µs"


def configure_supervision(
    sdo: SdoAccess, found: DriveDictionary, config: AmplifierConfig
) -> tuple[bool, str]:
    """The drive's watch on the master: heartbeat consumer, else node guarding; the
    RPDO deadline and 0x6007 are set in :func:`configure_pdo` and here.

    Returns
    -------
    (guarded, description)
        ``guarded``: the master must send node-guarding requests to this drive.

    Raises
    ------
    AmplifierConfigError
        The drive can watch the master in no way at all (no 0x1016, no node
        guarding, no RPDO deadline), or a write is refused.
    """
    nid = sdo.node_id
    notes = []
    guarded = False
    timeout_ms = round(config.heartbeat_consumer_timeout_s * 1000)
    if found.heartbeat_consumers >= 1 and timeout_ms > 0:
        sdo.sdo_write(0x1016, 1, U32, (config.master_node_id << 16) | timeout_ms)
        notes.append(f"heartbeat consumer {timeout_ms} ms")
    elif found.node_guarding and timeout_ms > 0:
        guard_ms = max(1, round(config.master_heartbeat_period_s * 1000))
        factor = max(2, math.ceil(timeout_ms / guard_ms))
        if factor > 255:
            raise AmplifierConfigError(
                f"node {nid}: life time factor {factor} > 255 (consumer timeout "
                f"{timeout_ms} ms / guard time {guard_ms} ms)"
            )
        sdo.sdo_write(0x100C, 0, U16, guard_ms)
        sdo.sdo_write(0x100D, 0, U8, factor)
        guarded = True
        notes.append(f"node guarding {guard_ms} ms x {factor}")
    if found.producer_heartbeat:
        sdo.sdo_write(0x1017, 0, U16, round(config.drive_heartbeat_period_s * 1000))
    deadline = found.rpdo_deadline and config.command_timeout_s > 0
    if deadline:
        notes.append(f"RPDO1 deadline {round(config.command_timeout_s * 1000)} ms")
    if found.abort_connection:
        sdo.sdo_write(0x6007, 0, I16, ABORT_CONNECTION_FAULT)
        notes.append("0x6007 = 1 (fault)")
    if not notes or (len(notes) == 1 and notes[0].startswith("0x6007")):
        raise AmplifierConfigError(
            f"node {nid}: the drive cannot watch the master: it has no heartbeat consumer "
            "(0x1016), no node guarding (0x100C/0x100D) and no RPDO deadline (0x1400:5); "
            "a stalled master would leave it holding the last torque"
        )
    return guarded, ", ".join(notes)


@dataclass(frozen=True, slots=True)
class PdoSetup:
    """One PDO to configure.

    Attributes
    ----------
    comm, mapping : the communication and mapping parameter indices (0x1400/0x1600, ...)
    transmission_type : sub 2
    entries : mapping entries (index << 16 | sub << 8 | bits)
    event_timer_ms : sub 5, if the drive has it (None: not written)
    """

    comm: int
    mapping: int
    transmission_type: int
    entries: tuple[int, ...]
    event_timer_ms: int | None = None


def configure_pdo(sdo: SdoAccess, pdo: PdoSetup) -> int:
    """Disable, set up and re-enable one PDO, toggling bit 31 of its COB-ID only.

    Returns
    -------
    int
        The 11-bit CAN identifier the PDO uses (the drive's own).

    Raises
    ------
    AmplifierConfigError
        The PDO uses a 29-bit identifier, or a write is refused (the message
        names the object, value and abort code).
    """
    nid = sdo.node_id
    cob_id = sdo.sdo_read(pdo.comm, 1, U32)
    if cob_id & PDO_EXTENDED:
        raise AmplifierConfigError(
            f"node {nid}: 0x{pdo.comm:04X} sub 1 = 0x{cob_id:08X} is a 29-bit COB-ID; "
            "the master uses 11-bit identifiers"
        )
    if not cob_id & PDO_INVALID:
        sdo.sdo_write(pdo.comm, 1, U32, cob_id | PDO_INVALID)
    sdo.sdo_write(pdo.comm, 2, U8, pdo.transmission_type)
    if pdo.event_timer_ms is not None:
        sdo.sdo_write(pdo.comm, 5, U16, pdo.event_timer_ms)
    sdo.sdo_write(pdo.mapping, 0, U8, 0)
    for sub, entry in enumerate(pdo.entries, start=1):
        sdo.sdo_write(pdo.mapping, sub, U32, entry)
    sdo.sdo_write(pdo.mapping, 0, U8, len(pdo.entries))
    sdo.sdo_write(pdo.comm, 1, U32, cob_id & ~PDO_INVALID)
    return cob_id & 0x7FF


def _reserved_ids(node_ids: tuple[int, ...], master_node_id: int) -> dict[int, str]:
    """The identifiers of the services other than PDOs on a bus with these nodes (CiA 301)."""
    ids = {0x000: "NMT", SYNC_COB_ID: "SYNC"}
    for nid in node_ids:
        ids[EMCY_COB_BASE + nid] = f"node {nid}'s EMCY"
        ids[SDO_TX_COB_BASE + nid] = f"node {nid}'s SDO answers"
        ids[SDO_RX_COB_BASE + nid] = f"node {nid}'s SDO requests"
        ids[HEARTBEAT_COB_BASE + nid] = f"node {nid}'s heartbeat"
    ids[HEARTBEAT_COB_BASE + master_node_id] = "the master's heartbeat"
    return ids


def check_pdo_ids(pdos: tuple[tuple[int, int, int], ...], master_node_id: int) -> None:
    """Refuse PDO identifiers that two drives share, or that another service uses.

    A drive keeps its own PDO COB-IDs (:func:`configure_pdo`); one stored
    under an earlier node id (parameters saved, node id changed by DIP switch
    or LSS) can be the other drive's: both would then act on one axis'
    command, or the master would read one drive's statusword as the other's.

    Parameters
    ----------
    pdos : (node id, RPDO1 identifier, TPDO1 identifier) of each drive
    master_node_id : the master's heartbeat is 0x700 + this

    Raises
    ------
    AmplifierConfigError
        Naming the node, the object, the identifier, what else uses it and
        the predefined identifier to set instead.
    """
    reserved = _reserved_ids(tuple(nid for nid, _, _ in pdos), master_node_id)
    taken: dict[int, str] = {}
    for nid, rpdo, tpdo in pdos:
        for what, comm, base, cob in (
            ("RPDO1", 0x1400, RPDO1_COB_BASE, rpdo), ("TPDO1", 0x1800, TPDO1_COB_BASE, tpdo)
        ):
            name = f"node {nid}'s {what} (0x{comm:04X}:1)"
            other = reserved.get(cob) or taken.get(cob)
            if other is not None:
                raise AmplifierConfigError(
                    f"node {nid}: {what} COB-ID 0x{comm:04X}:1 = 0x{cob:03X} is also {other} (a COB-ID "
                    f"stored under an earlier node id?): one frame would be taken for another; set "
                    f"0x{comm:04X}:1 of node {nid} to 0x{base + nid:03X} (0x{base:03X} + node id) with the "
                    "drive's tool and store it (0x1010), or restore its defaults (0x1011)"
                )
            taken[cob] = name


def check_mode(sdo: SdoAccess) -> None:
    """Write 0x6060 = 10 and read 0x6061 back.

    Raises
    ------
    AmplifierConfigError
        The write is refused or 0x6061 does not show 10.
    """
    sdo.sdo_write(0x6060, 0, I8, MODE_CST)
    mode = sdo.sdo_read(0x6061, 0, I8)
    if mode != MODE_CST:
        raise AmplifierConfigError(
            f"node {sdo.node_id}: modes of operation display 0x6061 = {mode} after writing "
            f"0x6060 = {MODE_CST} (CST)"
        )
