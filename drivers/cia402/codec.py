"""CiA 402 wire formats: pure functions, no I/O (docs/wire-contract.md).

Frames of the cyclic path
-------------------------
RPDO1 (master -> drive, COB-ID 0x200 + id), 4 bytes ``"<Hh"``:
    controlword 0x6040 (u16), target torque 0x6071 (i16, per-thousand of 0x6076).
TPDO1 (drive -> master, COB-ID 0x180 + id), 6 bytes ``"<Hhh"``:
    statusword 0x6041 (u16), torque actual 0x6077 (i16, ‰), current actual
    0x6078 (i16, ‰ of 0x6075).
EMCY (COB-ID 0x80 + id), 8 bytes ``"<HB5s"``:
    error code (u16), error register 0x1001 (u8), 5 vendor bytes.

Scaling of the current reference
--------------------------------
The amplifier makes motor current ``K_a * i_ref``, the motor torque
``K_t * K_a * i_ref``; the wire carries torque in per-thousand of the rated
torque ``T_rated`` (0x6076, mNm)::

    target_torque = round_half_away(1e6 * K_a * K_t * i_ref / T_rated_mNm)

clamped to ``±min(max torque 0x6072, floor(1000 * K_t * I_max / T_rated), 32767)``
where ``I_max = 0x6073 / 1000 * 0x6075`` is the drive's maximum motor current.
Rounding is half away from zero (symmetric for ±i_ref, unlike Python's
``round``, which rounds half to even); the limit is rounded down so that a
clamped command never exceeds the physical limit.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import NamedTuple

# the EMCY codec lives in drivers.cia402.emcy; re-exported here
from drivers.cia402.emcy import EMCY_CODES as EMCY_CODES
from drivers.cia402.emcy import EMCY_STRUCT as EMCY_STRUCT
from drivers.cia402.emcy import Emergency as Emergency
from drivers.cia402.emcy import decode_emcy as decode_emcy
from drivers.cia402.emcy import emcy_text as emcy_text
from drivers.cia402.emcy import encode_emcy as encode_emcy
from drivers.errors import AmplifierCommandError, AmplifierConfigError, FrameError

# --- COB-IDs ----------------------------------------------------------------
SYNC_COB_ID = 0x080
EMCY_COB_BASE = 0x080
TPDO1_COB_BASE = 0x180
RPDO1_COB_BASE = 0x200
SDO_TX_COB_BASE = 0x580
SDO_RX_COB_BASE = 0x600
HEARTBEAT_COB_BASE = 0x700

#: NMT state byte of a heartbeat frame that means "operational".
NMT_OPERATIONAL = 0x05

#: Modes of operation (0x6060): cyclic synchronous torque.
MODE_CST = 10

RPDO1_STRUCT = struct.Struct("<Hh")
TPDO1_STRUCT = struct.Struct("<Hhh")

INT16_MAX = 32767


class Controlword(IntEnum):
    """Controlword (0x6040) commands of the CiA 402 state machine."""

    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    ENABLE_OPERATION = 0x0F
    FAULT_RESET = 0x80  # acts on the rising edge of bit 7


class DriveState(Enum):
    """States of the CiA 402 drive state machine, decoded from 0x6041."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"
    UNKNOWN = "unknown"


# (mask, value, state), checked in order (CiA 402 table of statusword bits).
_STATE_PATTERNS: tuple[tuple[int, int, DriveState], ...] = (
    (0x4F, 0x00, DriveState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, DriveState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, DriveState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, DriveState.SWITCHED_ON),
    (0x6F, 0x27, DriveState.OPERATION_ENABLED),
    (0x6F, 0x07, DriveState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, DriveState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, DriveState.FAULT),
)

#: Statusword of each state as a drive reports it (the emulator uses these).
STATUSWORD_OF_STATE: dict[DriveState, int] = {
    state: value for _mask, value, state in _STATE_PATTERNS
}


def decode_state(statusword: int) -> DriveState:
    """Decode the CiA 402 state from a statusword (0x6041).

    Parameters
    ----------
    statusword : u16 statusword; bits outside masks 0x4F/0x6F are ignored.

    Returns
    -------
    DriveState
        ``DriveState.UNKNOWN`` for a bit pattern that matches no state.
    """
    for mask, value, state in _STATE_PATTERNS:
        if statusword & mask == value:
            return state
    return DriveState.UNKNOWN


# --- PDOs -------------------------------------------------------------------
class Tpdo1(NamedTuple):
    """A decoded TPDO1: statusword, torque actual (‰), current actual (‰)."""

    statusword: int
    torque_actual_permille: int
    current_actual_permille: int


def encode_rpdo1(controlword: int, target_torque_permille: int) -> bytes:
    """Encode RPDO1 (controlword, target torque) into 4 bytes.

    Raises
    ------
    struct.error
        If a field is outside u16 / i16.
    """
    return RPDO1_STRUCT.pack(controlword, target_torque_permille)


def pack_rpdo1_into(
    buffer: bytearray, controlword: int, target_torque_permille: int
) -> None:
    """Write RPDO1 into a preallocated 4-byte buffer (the cyclic path).

    Raises
    ------
    struct.error
        If a field is outside u16 / i16 or the buffer is too short.
    """
    RPDO1_STRUCT.pack_into(buffer, 0, controlword, target_torque_permille)


def decode_rpdo1(data: bytes | bytearray) -> tuple[int, int]:
    """Decode RPDO1 into (controlword, target torque ‰) (the emulator's side).

    Raises
    ------
    FrameError
        If the frame is not 4 bytes long.
    """
    if len(data) != RPDO1_STRUCT.size:
        raise FrameError(f"RPDO1: expected {RPDO1_STRUCT.size} bytes, got {len(data)}")
    controlword, target = RPDO1_STRUCT.unpack(data)
    return controlword, target


def encode_tpdo1(
    statusword: int, torque_actual_permille: int, current_actual_permille: int
) -> bytes:
    """Encode TPDO1 into 6 bytes (the emulator's side).

    Raises
    ------
    struct.error
        If a field is outside u16 / i16.
    """
    return TPDO1_STRUCT.pack(statusword, torque_actual_permille, current_actual_permille)


def decode_tpdo1(data: bytes | bytearray) -> Tpdo1:
    """Decode a 6-byte TPDO1.

    Raises
    ------
    FrameError
        If the frame is not 6 bytes long.
    """
    if len(data) != TPDO1_STRUCT.size:
        raise FrameError(f"TPDO1: expected {TPDO1_STRUCT.size} bytes, got {len(data)}")
    return Tpdo1(*TPDO1_STRUCT.unpack(data))


# --- current scaling --------------------------------------------------------
class TorqueBasis(Enum):
    """What one unit of target torque 0x6071 is on a given drive."""

    RATED_TORQUE = "rated_torque"  # CiA 402: per-thousand of the motor rated torque 0x6076
    RATED_CURRENT = "rated_current"  # per-thousand of the motor rated current 0x6075
    VENDOR = "vendor"  # a vendor unit: a stated number of amperes of motor current


@dataclass(frozen=True, slots=True)
class TorqueScaling:
    """Conversion between a current reference [A] and target torque 0x6071 [drive units].

    Attributes
    ----------
    gain_permille_per_A : target-torque units per ampere of current reference
        (the name keeps the CiA 402 unit, per-thousand of rated torque;
        on another basis it is that basis' unit)
    limit_permille : symmetric clamp of the target torque (≤ 32767)
    basis : what one unit is (see :class:`TorqueBasis`)
    current_permille_per_unit : current actual 0x6078 [‰ of 0x6075] a drive
        reports per unit of target torque, or None where it cannot be known
    torque_permille_per_unit : torque actual 0x6077 [‰ of 0x6076] per unit of
        target torque, or None
    """

    gain_permille_per_A: float
    limit_permille: int
    basis: TorqueBasis = TorqueBasis.RATED_TORQUE
    current_permille_per_unit: float | None = None
    torque_permille_per_unit: float | None = 1.0

    @classmethod
    def from_drive(
        cls,
        *,
        K_a: float,
        K_t: float,
        rated_current_mA: int,
        rated_torque_mNm: int,
        max_current_permille: int,
        max_torque_permille: int,
    ) -> TorqueScaling:
        """Build the scaling from the nominal gains and the drive's objects.

        Parameters
        ----------
        K_a : amplifier gain [A/A]; K_t : motor torque constant [Nm/A]
        rated_current_mA : 0x6075; rated_torque_mNm : 0x6076
        max_current_permille : 0x6073; max_torque_permille : 0x6072

        Raises
        ------
        AmplifierConfigError
            If a gain or a rated value is not positive, or a limit negative.
        """
        if not (K_a > 0 and K_t > 0 and math.isfinite(K_a * K_t)):
            raise AmplifierConfigError(f"K_a and K_t must be positive, got {K_a}, {K_t}")
        if rated_current_mA <= 0 or rated_torque_mNm <= 0:
            raise AmplifierConfigError(
                "rated current 0x6075 and rated torque 0x6076 must be positive, got "
                f"{rated_current_mA} mA, {rated_torque_mNm} mNm"
            )
        if max_current_permille < 0 or max_torque_permille < 0:
            raise AmplifierConfigError(
                "max current 0x6073 and max torque 0x6072 must be >= 0, got "
                f"{max_current_permille}, {max_torque_permille}"
            )
        # motor current limit [mA] -> torque [mNm] -> ‰ of rated torque
        max_current_mA = max_current_permille * rated_current_mA / 1000.0
        by_current = 1000.0 * K_t * max_current_mA / rated_torque_mNm
        limit = min(max_torque_permille, math.floor(by_current + 1e-9), INT16_MAX)
        gain = 1e6 * K_a * K_t / rated_torque_mNm
        return cls(
            gain_permille_per_A=gain,
            limit_permille=int(limit),
            current_permille_per_unit=rated_torque_mNm / (K_t * rated_current_mA),
        )

    @property
    def max_current_A(self) -> float:
        """Largest current reference [A] that is sent without clamping."""
        return self.limit_permille / self.gain_permille_per_A


def current_to_target_torque(current_A: float, scaling: TorqueScaling) -> tuple[int, bool]:
    """Scale a current reference [A] to target torque [‰ of 0x6076].

    Rounds half away from zero, then clamps to ``±scaling.limit_permille``.

    Returns
    -------
    (target_torque_permille, clamped)

    Raises
    ------
    AmplifierCommandError
        If the current is NaN (±inf clamps).
    """
    x = current_A * scaling.gain_permille_per_A
    limit = scaling.limit_permille
    if x >= limit:
        return limit, x > limit
    if x <= -limit:
        return -limit, x < -limit
    if x >= 0.0:
        return int(x + 0.5), False
    if x < 0.0:
        return -int(0.5 - x), False
    raise AmplifierCommandError(f"current reference is not a number: {current_A!r}")


def target_torque_to_current(target_torque_permille: int, scaling: TorqueScaling) -> float:
    """Inverse scaling (the emulated drive's side): target torque [‰] to i_ref [A]."""
    return target_torque_permille / scaling.gain_permille_per_A
