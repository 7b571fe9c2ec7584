"""The object dictionary of a strict emulated drive, built from its profile.

Written from CiA 301 / CiA 402 and the profiles' notes, independently of the
master (nothing here comes from :mod:`drivers`): the master is tested against
a dictionary it did not write.
"""

from __future__ import annotations

from canopen import ObjectDictionary
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.objectdictionary import datatypes as dt

from rig.emulator.profiles import DriveProfile

__all__ = ["DEFAULT_RPDO_MAPPING", "DEFAULT_TPDO_MAPPING", "MAX_MAPPED", "build_dictionary"]

#: Mapping entries a strict drive has out of the box: not the master's.
DEFAULT_RPDO_MAPPING = (0x6040_0010,)
DEFAULT_TPDO_MAPPING = (0x6041_0010, 0x6064_0020)
#: Mapping entries per PDO.
MAX_MAPPED = 8


def _var(
    name: str, index: int, subindex: int, data_type: int, access: str, default: int,
    mappable: bool = False,
) -> ODVariable:
    v = ODVariable(name, index, subindex)
    v.data_type = data_type
    v.access_type = access
    v.default = default
    v.pdo_mappable = mappable
    return v


def _record(od: ObjectDictionary, name: str, index: int, members: list[ODVariable]) -> None:
    rec = ODRecord(name, index)
    for m in members:
        rec.add_member(m)
    od.add_object(rec)


def build_dictionary(p: DriveProfile, node_id: int) -> ObjectDictionary:
    """The dictionary of a drive of profile ``p`` at ``node_id`` (defaults filled in)."""
    od = ObjectDictionary()
    add = od.add_object
    U8, U16, U32, I8, I16, I32 = (
        dt.UNSIGNED8, dt.UNSIGNED16, dt.UNSIGNED32, dt.INTEGER8, dt.INTEGER16, dt.INTEGER32,
    )
    add(_var("Device type", 0x1000, 0, U32, "ro", p.device_type))
    add(_var("Error register", 0x1001, 0, U8, "ro", 0, mappable=True))
    errors = ODArray("Pre-defined error field", 0x1003)
    errors.add_member(_var("Number of errors", 0x1003, 0, U8, "rw", 0))
    for sub in range(1, 9):
        errors.add_member(_var(f"Standard error field {sub}", 0x1003, sub, U32, "ro", 0))
    add(errors)
    add(_var("COB-ID SYNC", 0x1005, 0, U32, "const" if p.sync_cob_id_const else "rw", 0x80))
    if p.has_cycle_period:
        add(_var("Communication cycle period", 0x1006, 0, U32, "rw", 0))
    if p.node_guarding:
        add(_var("Guard time", 0x100C, 0, U16, "rw", 0))
        add(_var("Life time factor", 0x100D, 0, U8, "rw", 0))
    if p.heartbeat_consumer:
        _record(od, "Consumer heartbeat time", 0x1016, [
            _var("Number of entries", 0x1016, 0, U8, "ro", 1),
            _var("Consumer heartbeat time 1", 0x1016, 1, U32, "rw", 0),
        ])  # fmt: skip
    add(_var("Producer heartbeat time", 0x1017, 0, U16, "rw", 0))
    _record(od, "Identity object", 0x1018, [
        _var("Number of entries", 0x1018, 0, U8, "ro", 4),
        _var("Vendor-ID", 0x1018, 1, U32, "ro", p.vendor_id),
        _var("Product code", 0x1018, 2, U32, "ro", p.product_code),
        _var("Revision number", 0x1018, 3, U32, "ro", p.revision),
        _var("Serial number", 0x1018, 4, U32, "ro", 0x1000 + node_id),
    ])  # fmt: skip
    rtr = 0x4000_0000 if p.no_rtr else 0
    rpdo = [
        _var("Highest sub-index", 0x1400, 0, U8, "ro", 5 if p.rpdo_deadline else 2),
        _var("COB-ID used by RPDO", 0x1400, 1, U32, "rw", rtr | (0x200 + node_id)),
        _var("Transmission type", 0x1400, 2, U8, "rw", 255),
    ]
    if p.rpdo_deadline:
        rpdo.append(_var("Event timer", 0x1400, 5, U16, "rw", 0))
    _record(od, "RPDO1 communication parameter", 0x1400, rpdo)
    _record(od, "TPDO1 communication parameter", 0x1800, [
        _var("Highest sub-index", 0x1800, 0, U8, "ro", 5),
        _var("COB-ID used by TPDO", 0x1800, 1, U32, "rw", rtr | (0x180 + node_id)),
        _var("Transmission type", 0x1800, 2, U8, "rw", 255),
        _var("Inhibit time", 0x1800, 3, U16, "rw", 0),
        _var("Event timer", 0x1800, 5, U16, "rw", 0),
    ])  # fmt: skip
    for index, name, defaults in (
        (0x1600, "RPDO1 mapping parameter", DEFAULT_RPDO_MAPPING),
        (0x1A00, "TPDO1 mapping parameter", DEFAULT_TPDO_MAPPING),
    ):
        members = [_var("Number of mapped objects", index, 0, U8, "rw", len(defaults))]
        for sub in range(1, MAX_MAPPED + 1):
            default = defaults[sub - 1] if sub <= len(defaults) else 0
            members.append(_var(f"Mapping entry {sub}", index, sub, U32, "rw", default))
        _record(od, name, index, members)
    if p.vendor_motor_data:
        _record(od, "Motor data", 0x3001, [
            _var("Highest sub-index", 0x3001, 0, U8, "ro", 5),
            _var("Nominal current", 0x3001, 1, U32, "rw", p.rated_current_mA),
            _var("Output current limit", 0x3001, 2, U32, "rw", p.rated_current_mA * p.max_current_permille // 1000),
            _var("Torque constant", 0x3001, 5, U32, "rw", round(p.motor_K_t_Nm_per_A * 1000)),
        ])  # fmt: skip
    if p.abort_connection:
        add(_var("Abort connection option code", 0x6007, 0, I16, "rw", 1))
    add(_var("Error code", 0x603F, 0, U16, "ro", 0, mappable=True))  # CiA 402: the fault's code, 0 after a reset
    add(_var("Controlword", 0x6040, 0, U16, "rw", 0, mappable=True))
    add(_var("Statusword", 0x6041, 0, U16, "ro", 0x0250, mappable=True))
    add(_var("Modes of operation", 0x6060, 0, I8, "rw", 0, mappable=True))
    add(_var("Modes of operation display", 0x6061, 0, I8, "ro", 0, mappable=True))
    add(_var("Position actual value", 0x6064, 0, I32, "ro", 0, mappable=True))
    add(_var("Target torque", 0x6071, 0, I16, "rw", 0, mappable=True))
    if p.max_torque:
        add(_var("Max torque", 0x6072, 0, U16, "rw", p.max_torque_permille, mappable=True))
    if p.max_current:
        add(_var("Max current", 0x6073, 0, U16, "rw", p.max_current_permille))
    if p.rated_current:
        add(_var("Motor rated current", 0x6075, 0, U32, "rw", p.rated_current_mA))
    if p.rated_torque:
        add(_var("Motor rated torque", 0x6076, 0, U32, "rw", p.rated_torque_mNm))
    if p.torque_actual:
        add(_var("Torque actual value", 0x6077, 0, I16, "ro", 0, mappable=True))
    if p.current_actual:
        add(_var("Current actual value", 0x6078, 0, I16, "ro", 0, mappable=True))
    add(_var("Target position", 0x607A, 0, I32, "rw", 0, mappable=True))
    if p.has_interpolation:
        _record(od, "Interpolation time period", 0x60C2, [
            _var("Highest sub-index", 0x60C2, 0, U8, "ro", 2),
            _var("Interpolation time period value", 0x60C2, 1, U8, "rw", p.interpolation_default[0]),
            _var("Interpolation time index", 0x60C2, 2, I8, "rw", p.interpolation_default[1]),
        ])  # fmt: skip
    add(_var("Supported drive modes", 0x6502, 0, U32, "ro", p.supported_modes))
    return od
