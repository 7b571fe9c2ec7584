"""Drive profiles of the emulator: which dictionary and which rules a drive has.

``lenient`` is the project's own drive (:mod:`rig.emulator.drive`, fast, on
the shared EDS): the loop tests run on it. The strict profiles
(:mod:`rig.emulator.strict_drive`) enforce CiA 301 / CiA 402 as real drives
do and differ as real dictionaries do; they are modelled on what the public
EDS files and manuals of such drives show, not on any one product:

``generic``
    everything optional present, 0x1006 from 250 µs, 0x60C2 with any index,
    heartbeat consumer, RPDO deadline, 0x6007; 0x6071 per-thousand of 0x6076.
``epos4``
    an EPOS4-like dictionary: 0x1005 const, no 0x1006 (the cycle is 0x60C2,
    index -3 only, so 1 ms or more), no 0x6072/0x6073/0x6075/0x6078; the motor
    data (nominal current, torque constant) in a vendor record 0x3001.
``guarding``
    node guarding only (0x100C/0x100D, no 0x1016), cycle from 1 ms.
``no-rtr``
    PDO COB-IDs with bit 30 ("no RTR") set by default and required, TPDO
    transmission types 252/253 refused, cycle from 1 ms.
``rated-current``
    a Nanotec-style drive: 0x6071 per-thousand of the rated current 0x6075;
    its 0x6076 (7986 mNm) is not K_t·0x6075 (10900 mNm), so a master that
    assumes the rated-torque basis sends 36.5 % too much current.
``interpolation``
    follows the target (statusword bit 12) only while 0x60C2 equals the SYNC
    period (out of the box it is 4 ms), and faults when the SYNC stops for 20
    periods; cycle from 1 ms.

Every strict profile's default PDO mapping is not the master's (RPDO1:
controlword only; TPDO1: statusword and position actual 0x6064, sent on
event), so a master that does not map gets nothing right.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = ["PROFILES", "DriveProfile", "OwnBasis", "profile_named"]


class OwnBasis(enum.Enum):
    """What the emulated drive itself takes one unit of 0x6071 to be."""

    RATED_TORQUE = "rated_torque"
    RATED_CURRENT = "rated_current"


@dataclass(frozen=True, slots=True)
class DriveProfile:
    """One strict drive's dictionary and rules (see the module docstring).

    Attributes
    ----------
    name, description : for the rig file and the docs
    vendor_id, product_code, revision : 0x1018
    device_type : 0x1000
    supported_modes : 0x6502
    has_cycle_period : 0x1006; min_cycle_us : its lower limit (and of 0x60C2)
    has_interpolation : 0x60C2; interpolation_indices : the indices it accepts;
        interpolation_default : its (value, index) out of the box
    sync_cob_id_const : 0x1005 is read-only
    heartbeat_consumer : 0x1016; node_guarding : 0x100C/0x100D
    rpdo_deadline : 0x1400:5 (event timer, deadline monitoring)
    abort_connection : 0x6007
    no_rtr : PDO COB-IDs must keep bit 30 set; TPDO types 252/253 refused
    max_torque, max_current, rated_current, rated_torque, torque_actual,
    current_actual : whether 0x6072, 0x6073, 0x6075, 0x6076, 0x6077, 0x6078 exist
    vendor_motor_data : the motor data record 0x3001 (sub 1 nominal current mA,
        sub 5 torque constant mNm/A)
    own_basis : how the drive reads 0x6071
    rated_current_mA, rated_torque_mNm : its motor data (0x6075, 0x6076 or 0x3001)
    motor_K_t_Nm_per_A : the torque constant the drive converts torque with
    max_current_permille, max_torque_permille : 0x6073, 0x6072
    follow_needs_interpolation_match : bit 12 only while 0x60C2 = SYNC period
    sync_timeout_periods : fault when no SYNC for this many 0x60C2 periods (0 = never)
    """

    name: str
    description: str
    vendor_id: int
    product_code: int
    revision: int = 0x0001_0000
    device_type: int = 0x0002_0192
    supported_modes: int = 0x0000_03AD  # pp, pv, tq, hm, csp, csv, cst
    has_cycle_period: bool = True
    min_cycle_us: int = 250
    has_interpolation: bool = True
    interpolation_indices: tuple[int, ...] = (-3, -4, -5, -6)
    interpolation_default: tuple[int, int] = (1, -3)
    sync_cob_id_const: bool = False
    heartbeat_consumer: bool = True
    node_guarding: bool = False
    rpdo_deadline: bool = True
    abort_connection: bool = True
    no_rtr: bool = False
    max_torque: bool = True
    max_current: bool = True
    rated_current: bool = True
    rated_torque: bool = True
    torque_actual: bool = True
    current_actual: bool = True
    vendor_motor_data: bool = False
    own_basis: OwnBasis = OwnBasis.RATED_TORQUE
    rated_current_mA: int = 5000
    rated_torque_mNm: int = 10900
    motor_K_t_Nm_per_A: float = 2.18
    max_current_permille: int = 2000
    max_torque_permille: int = 2000
    follow_needs_interpolation_match: bool = False
    sync_timeout_periods: int = 0


PROFILES: dict[str, DriveProfile] = {
    p.name: p
    for p in (
        DriveProfile("generic", "generic strict CiA 402 drive", 0x0000_0000, 0x0000_0402),
        DriveProfile(
            "epos4", "EPOS4-like: 0x1005 const, no 0x1006/0x6072/0x6073/0x6075/0x6078, "
            "cycle in 0x60C2 (ms)", 0x0000_00FB, 0x6150_0000,
            has_cycle_period=False, min_cycle_us=1000, interpolation_indices=(-3,),
            sync_cob_id_const=True, max_torque=False, max_current=False, rated_current=False,
            current_actual=False, vendor_motor_data=True,
        ),
        DriveProfile(
            "guarding", "node guarding only (no 0x1016), cycle from 1 ms", 0x0000_0000, 0x0000_0403,
            heartbeat_consumer=False, node_guarding=True, min_cycle_us=1000,
        ),
        DriveProfile(
            "no-rtr", "PDO COB-IDs keep bit 30 (no RTR), cycle from 1 ms", 0x0000_0000, 0x0000_0404,
            no_rtr=True, min_cycle_us=1000,
        ),
        DriveProfile(
            "rated-current", "Nanotec-style: 0x6071 per-thousand of the rated current 0x6075, "
            "0x6076 not K_t·0x6075", 0x0000_026C, 0x0000_0405,
            own_basis=OwnBasis.RATED_CURRENT, rated_torque_mNm=7986, min_cycle_us=1000,
        ),
        DriveProfile(
            "interpolation", "follows the target only while 0x60C2 is the SYNC period; "
            "SYNC watchdog of 20 periods", 0x0000_009A, 0x0000_0406,
            has_cycle_period=False, min_cycle_us=1000, interpolation_indices=(-3, -4),
            interpolation_default=(4, -3), follow_needs_interpolation_match=True,
            sync_timeout_periods=20,
        ),
    )
}

#: The name of the project's own (fast, not strict) drive.
LENIENT = "lenient"


def profile_named(name: str) -> DriveProfile | None:
    """The strict profile ``name``, or None for ``"lenient"``.

    Raises
    ------
    ValueError
        An unknown name (the message lists the known ones).
    """
    if name == LENIENT:
        return None
    try:
        return PROFILES[name]
    except KeyError:
        known = ", ".join([LENIENT, *PROFILES])
        raise ValueError(f"drive profile {name!r} is unknown; known: {known}") from None
