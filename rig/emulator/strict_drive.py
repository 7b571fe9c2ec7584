"""A strict emulated CiA 402 drive: CiA 301 / CiA 402 enforced as real drives do.

Written from the standards and the profile, not from the master: no import of
:mod:`drivers` (no codec, no scaling helper), so a mistake the master makes is
not repeated here. What it enforces (SDO abort codes of CiA 301):

- PDO communication and mapping parameters are written only in NMT
  pre-operational (0x08000022); transmission type and inhibit time only while
  the PDO is disabled (bit 31 set); a mapping only while the PDO is disabled
  and its count is 0 (0x08000022); mapped objects must exist (0x06020000), be
  mappable (0x06040041) and fit 64 bits (0x06040042);
- COB-IDs: bits 0-30 not changed while the PDO is valid, no 29-bit
  identifiers, no restricted identifier (CiA 301 table 32), bit 30 kept set on
  a no-RTR device (all 0x06090030); transmission types: RPDO 0-240, 254, 255;
  TPDO 0-240, 252-255 (252/253 not on a no-RTR device);
- 0x1006 and 0x60C2 within the profile's range (0x06090032 too low); 0x60C2's
  index one of the profile's; 0x6060 only a supported mode;
- PDOs only in NMT operational and only while valid; an RPDO shorter than its
  mapping is not processed (EMCY 0x8210); TPDO content is built from its
  actual mapping; a reset (NMT reset node / communication) restores defaults
  and sends the boot-up frame;
- its own scaling from its own motor data; bit 12 of the statusword (target
  followed) only in CST while enabled (and, on the ``interpolation`` profile,
  only while 0x60C2 equals the SYNC period);
- watchdogs timed by the frames' timestamps: heartbeat consumer (0x1016, from
  the first heartbeat on), life guarding (0x100C x 0x100D, from the first
  guarding request), RPDO deadline (0x1400:5, from the first RPDO), SYNC loss
  (``sync_timeout_periods`` of 0x60C2); each reacts per 0x6007 (1 = fault)
  while enabled, with an EMCY, and zeroes the current.
"""

from __future__ import annotations

import struct
from typing import Any

import canopen
from canopen.sdo import SdoAbortedError

from rig.emulator.drive import S, cia402_transition
from rig.emulator.profiles import DriveProfile, OwnBasis
from rig.emulator.strict_dictionary import MAX_MAPPED, build_dictionary

__all__ = ["StrictDrive"]

# SDO abort codes (CiA 301)
_WRONG_STATE = 0x0800_0022
_INVALID_VALUE = 0x0609_0030
_TOO_HIGH = 0x0609_0031
_TOO_LOW = 0x0609_0032
_NO_OBJECT = 0x0602_0000
_NOT_MAPPABLE = 0x0604_0041
_PDO_TOO_LONG = 0x0604_0042

# EMCY codes and error-register bits (CiA 301 / 402)
EMCY_HEARTBEAT = 0x8130  # life guard or heartbeat error
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_PDO_LENGTH = 0x8210
EMCY_SYNC_LOSS = 0x8100  # communication
EMCY_NMT_LOSS = 0x8100
_REG_GENERIC, _REG_COMM = 0x01, 0x11

_INVALID = 0x8000_0000
_NO_RTR = 0x4000_0000
_EXTENDED = 0x2000_0000

#: State part of the statusword (CiA 402 table 30); bit 4 voltage enabled,
#: bit 5 quick stop (1 = not active) as drives report them.
_STATE_BITS = {
    S.NOT_READY_TO_SWITCH_ON: 0x0000,
    S.SWITCH_ON_DISABLED: 0x0040,
    S.READY_TO_SWITCH_ON: 0x0021,
    S.SWITCHED_ON: 0x0033,
    S.OPERATION_ENABLED: 0x0037,
    S.QUICK_STOP_ACTIVE: 0x0017,
    S.FAULT_REACTION_ACTIVE: 0x001F,
    S.FAULT: 0x0008,
}
_SW_REMOTE, _SW_TARGET_FOLLOWED, _SW_LIMIT = 0x0200, 0x1000, 0x0800

_NMT_STATE_CODE = {"INITIALISING": 0x00, "STOPPED": 0x04, "OPERATIONAL": 0x05, "PRE-OPERATIONAL": 0x7F}
_CST = 10


def _restricted(can_id: int) -> bool:
    """CiA 301 restricted CAN identifiers (NMT, SYNC/EMCY range, SDO, heartbeat, LSS)."""
    return (
        can_id <= 0x7F or 0x101 <= can_id <= 0x180 or 0x581 <= can_id <= 0x5FF
        or 0x601 <= can_id <= 0x67F or 0x6E0 <= can_id <= 0x6FF or can_id >= 0x701
    )  # fmt: skip


_FORMATS = {8: "b", 16: "h", 32: "i"}


class _Pdo:
    """One PDO's decoded mapping: struct and the (index, subindex) of each field."""

    __slots__ = ("fields", "fmt", "size")

    def __init__(self, fields: tuple[tuple[int, int], ...], fmt: struct.Struct) -> None:
        self.fields = fields
        self.fmt = fmt
        self.size = fmt.size


class StrictDrive:
    """One strict emulated drive (see the module docstring).

    Parameters
    ----------
    network : the emulator's canopen network
    node_id : its node id
    profile : its dictionary and rules
    truth_K_a : the truth amplifier gain: the plant gets motor current / K_a
    sync_period_s : the SYNC period the emulator runs at (one gyro sample)

    Attributes
    ----------
    state, current_ref_A, motor_current_A : as the lenient drive's
    torque_off_at : frame time [s] at which the current last went to zero from
        non-zero by a watchdog or fault (for the stall bounds)
    emcys : the EMCY codes sent (newest last)
    """

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        profile: DriveProfile,
        truth_K_a: float,
        sync_period_s: float,
    ) -> None:
        self.profile = profile
        self.node_id = node_id
        self._truth_K_a = truth_K_a
        self._sync_period_s = sync_period_s
        self.node = canopen.LocalNode(node_id, build_dictionary(profile, node_id))
        network.add_node(self.node)
        self._network = network
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self._nmt_on_command = self.node.nmt.on_command
        network.unsubscribe(0, self.node.nmt.on_command)
        network.subscribe(0, self._on_nmt)
        self._sdo_on_request = self.node.sdo.on_request
        network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        network.subscribe(self.node.sdo.rx_cobid, self._on_sdo)
        self.emcys: list[int] = []
        self.torque_off_at: float | None = None
        self._reset_application()
        self._reset_communication()

    # --- resets ---------------------------------------------------------------
    def _reset_application(self) -> None:
        self.node.data_store = {i: v for i, v in self.node.data_store.items() if i < 0x2000}
        self.state = S.SWITCH_ON_DISABLED
        self._controlword = 0
        self._mode = 0
        self._target = 0
        self.current_ref_A = 0.0
        self.motor_current_A = 0.0
        self._limited = False

    def _reset_communication(self) -> None:
        self.node.data_store = {i: v for i, v in self.node.data_store.items() if i >= 0x2000}
        self._consumer_master: int | None = None
        self._consumer_timeout_s = 0.0
        self._last_heartbeat: float | None = None
        self._last_guard: float | None = None
        self._guard_toggle = 0
        self._last_rpdo: float | None = None
        self._last_sync: float | None = None
        self._rpdo_latch: tuple[int, ...] | None = None
        self._sync_count = 0
        self._rpdo: _Pdo | None = None
        self._tpdo: _Pdo | None = None
        self._tpdo_last: bytes | None = None
        self._refresh_pdos()

    # --- object access (the stored value or the default) -----------------------
    def _obj(self, index: int, sub: int = 0) -> Any:
        obj = self.node.object_dictionary[index]
        return obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[sub]

    def _get(self, index: int, sub: int = 0) -> int:
        value: int = self._obj(index, sub).decode_raw(self.node.get_data(index, sub))
        return value

    def _has(self, index: int, sub: int = 0) -> bool:
        try:
            self._obj(index, sub)
        except KeyError:
            return False
        return True

    def _store(self, index: int, sub: int, value: int) -> None:
        self.node.data_store.setdefault(index, {})[sub] = self._obj(index, sub).encode_raw(value)

    # --- NMT and SDO -----------------------------------------------------------
    @property
    def nmt_state(self) -> str:
        """NMT state name as canopen spells it."""
        return str(self.node.nmt.state)

    @property
    def operational(self) -> bool:
        return self.nmt_state == "OPERATIONAL"

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2 or data[1] not in (0, self.node_id):
            return
        command = data[0]
        was_enabled = self.state is S.OPERATION_ENABLED
        if command == 0x81:  # reset node
            self.node.nmt.stop_heartbeat()
            self._reset_application()
            self._reset_communication()
            self.boot()
            return
        if command == 0x82:  # reset communication
            self.node.nmt.stop_heartbeat()
            self._reset_communication()
            self.boot()
            return
        self._nmt_on_command(can_id, data, timestamp)
        if was_enabled and not self.operational:
            self._loss_reaction(EMCY_NMT_LOSS, timestamp)

    def _on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.nmt_state == "STOPPED":
            return  # CiA 301: no SDO in stopped
        self._sdo_on_request(can_id, data, timestamp)
        self._refresh_pdos()  # a write may have changed a PDO (stored after the callbacks)

    def boot(self) -> None:
        """Boot-up frame, then pre-operational with the heartbeat of 0x1017."""
        self.node.nmt.send_command(0x81)
        self.node.nmt.send_command(0x80)

    def reboot(self) -> None:
        """A power cycle: every setting back to default, boot-up frame, pre-operational."""
        self.node.nmt.stop_heartbeat()
        self.node.data_store = {}
        self._reset_application()
        self._reset_communication()
        self.boot()

    def stop_heartbeat(self) -> None:
        self.node.nmt.stop_heartbeat()

    def restart_heartbeat(self) -> None:
        self.node.nmt.start_heartbeat(self._get(0x1017))

    # --- SDO write rules -------------------------------------------------------
    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        value = od.decode_raw(data)
        if 0x1400 <= index <= 0x1BFF:
            self._write_pdo_parameter(index, subindex, value)
        elif index == 0x1006:
            if value and value < self.profile.min_cycle_us:
                raise SdoAbortedError(_TOO_LOW)
        elif index == 0x60C2:
            self._write_interpolation(subindex, value)
        elif index == 0x6060:
            if value != 0 and (value < 1 or value > 31 or not self._get(0x6502) >> (value - 1) & 1):
                raise SdoAbortedError(_INVALID_VALUE)
            self._mode = value
        elif index == 0x6007:
            if value not in (0, 1, 2, 3):
                raise SdoAbortedError(_INVALID_VALUE)
        elif index in (0x100C, 0x100D):
            self._last_guard = None  # life guarding from the next guarding request on
        elif index == 0x1016 and subindex == 1:
            master = (value >> 16) & 0xFF
            self._consumer_master = master if value & 0xFFFF and 1 <= master <= 127 else None
            self._consumer_timeout_s = (value & 0xFFFF) / 1000.0
            self._last_heartbeat = None  # CiA 301: monitoring from the first heartbeat on
        elif index == 0x1003 and subindex == 0:
            if value != 0:
                raise SdoAbortedError(_INVALID_VALUE)
            for sub in range(1, 9):
                self.node.data_store.setdefault(0x1003, {}).pop(sub, None)
        elif index == 0x6040:
            self._apply_controlword(value)
        elif index == 0x6071:
            self._target = value

    def _write_interpolation(self, subindex: int, value: int) -> None:
        if subindex == 2:
            if value not in self.profile.interpolation_indices:
                raise SdoAbortedError(_INVALID_VALUE)
        elif subindex == 1:
            if value == 0:
                raise SdoAbortedError(_TOO_LOW)
            period_us = value * 10.0 ** (self._get(0x60C2, 2) + 6)
            if period_us < self.profile.min_cycle_us - 1e-6:
                raise SdoAbortedError(_TOO_LOW)

    def _write_pdo_parameter(self, index: int, subindex: int, value: int) -> None:
        if self.nmt_state != "PRE-OPERATIONAL":
            raise SdoAbortedError(_WRONG_STATE)
        if index not in (0x1400, 0x1600, 0x1800, 0x1A00):
            raise SdoAbortedError(_NO_OBJECT)
        receive = index in (0x1400, 0x1600)
        comm = 0x1400 if receive else 0x1800
        valid = not self._get(comm, 1) & _INVALID
        if index == comm:
            if subindex == 1:
                self._write_cob_id(comm, value, valid)
            elif subindex in (2, 3):
                if valid:
                    raise SdoAbortedError(_WRONG_STATE)
                if subindex == 2:
                    allowed = value <= 240 or value >= 254 or (
                        not receive and value >= 252 and not self.profile.no_rtr
                    )
                    if not allowed:
                        raise SdoAbortedError(_INVALID_VALUE)
            return
        # mapping parameter
        if valid:
            raise SdoAbortedError(_WRONG_STATE)
        if subindex == 0:
            if value > MAX_MAPPED:
                raise SdoAbortedError(_TOO_HIGH)
            entries = [self._get(index, sub) for sub in range(1, value + 1)]
            self._check_mapping(entries, receive)
        else:
            if self._get(index, 0) != 0:
                raise SdoAbortedError(_WRONG_STATE)
            if value:
                self._check_mapping([value], receive)

    def _write_cob_id(self, comm: int, value: int, valid: bool) -> None:
        old = self._get(comm, 1)
        if valid and value & ~_INVALID != old & ~_INVALID:
            raise SdoAbortedError(_INVALID_VALUE)  # bits 0-30 fixed while the PDO exists
        if value & _EXTENDED or (self.profile.no_rtr and not value & _NO_RTR):
            raise SdoAbortedError(_INVALID_VALUE)
        if not value & _INVALID:
            if _restricted(value & 0x7FF):
                raise SdoAbortedError(_INVALID_VALUE)
            mapping = comm + 0x200
            if self._get(mapping, 0) == 0:
                raise SdoAbortedError(_INVALID_VALUE)  # nothing mapped: no PDO to make valid

    def _check_mapping(self, entries: list[int], receive: bool) -> None:
        bits = 0
        for entry in entries:
            index, sub, length = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            if not self._has(index, sub):
                raise SdoAbortedError(_NO_OBJECT)
            obj = self._obj(index, sub)
            writable_ok = obj.writable if receive else obj.readable
            if not obj.pdo_mappable or not writable_ok or length != len(obj):
                raise SdoAbortedError(_NOT_MAPPABLE)
            bits += length
        if bits > 64:
            raise SdoAbortedError(_PDO_TOO_LONG)

    # --- reads -----------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        if index == 0x6041:
            return self.statusword
        if index == 0x6061:
            return self._mode
        if index == 0x6077:
            return self._torque_actual()
        if index == 0x6078:
            return self._current_actual()
        return None

    # --- after an SDO write: PDO layouts ----------------------------------------
    def _layout(self, mapping: int) -> _Pdo:
        fields = []
        fmt = "<"
        for sub in range(1, self._get(mapping, 0) + 1):
            entry = self._get(mapping, sub)
            index, s, length = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            code = _FORMATS[length]
            if self._obj(index, s).data_type in (0x05, 0x06, 0x07):
                code = code.upper()
            fields.append((index, s))
            fmt += code
        return _Pdo(tuple(fields), struct.Struct(fmt))

    def _refresh_pdos(self) -> None:
        """The PDOs' layouts (None where the PDO is disabled): read at SYNC and RPDO."""
        self._rpdo = None if self._get(0x1400, 1) & _INVALID else self._layout(0x1600)
        self._tpdo = None if self._get(0x1800, 1) & _INVALID else self._layout(0x1A00)

    @property
    def rpdo_cob_id(self) -> int:
        return self._get(0x1400, 1) & 0x7FF

    @property
    def tpdo_cob_id(self) -> int:
        return self._get(0x1800, 1) & 0x7FF

    # --- state machine and physics --------------------------------------------
    @property
    def statusword(self) -> int:
        sw = _STATE_BITS.get(self.state, 0) | _SW_REMOTE
        if self._following():
            sw |= _SW_TARGET_FOLLOWED
        if self._limited:
            sw |= _SW_LIMIT
        return sw

    def _interpolation_s(self) -> float | None:
        if not self._has(0x60C2, 1):
            return None
        return self._get(0x60C2, 1) * 10.0 ** self._get(0x60C2, 2)

    def _following(self) -> bool:
        if self.state is not S.OPERATION_ENABLED or self._mode != _CST:
            return False
        if self.profile.follow_needs_interpolation_match:
            period = self._interpolation_s()
            if period is None or abs(period - self._sync_period_s) > 0.01 * self._sync_period_s:
                return False
        return True

    def _apply_controlword(self, controlword: int) -> None:
        was = self.state
        self.state = cia402_transition(self.state, controlword, self._controlword)
        self._controlword = controlword
        if was is S.FAULT and self.state is not S.FAULT:  # fault reset: the error is gone, its history stays
            self._store(0x603F, 0, 0)
            self._store(0x1001, 0, 0)
        if self.state is not S.OPERATION_ENABLED:
            # the command watch restarts with the first RPDO / SYNC once enabled again
            self._last_rpdo = self._last_sync = None
        self._update_current()

    def _motor_current_for(self, target: int) -> float:
        """The drive's own reading of 0x6071: motor current [A]."""
        p = self.profile
        if p.own_basis is OwnBasis.RATED_CURRENT:
            return target / 1000.0 * self._rated_current_mA() / 1000.0
        torque_Nm = target / 1000.0 * self._rated_torque_mNm() / 1000.0
        return torque_Nm / self._motor_K_t()

    def _rated_current_mA(self) -> int:
        return self._get(0x6075) if self.profile.rated_current else self._get(0x3001, 1)

    def _rated_torque_mNm(self) -> int:
        return self._get(0x6076) if self.profile.rated_torque else self.profile.rated_torque_mNm

    def _motor_K_t(self) -> float:
        if self.profile.vendor_motor_data:
            return self._get(0x3001, 5) / 1000.0
        return self.profile.motor_K_t_Nm_per_A

    def _max_current_A(self) -> float:
        if self.profile.max_current:
            return self._get(0x6073) * self._rated_current_mA() / 1e6
        if self.profile.vendor_motor_data:
            return self._get(0x3001, 2) / 1000.0
        return float("inf")

    def _update_current(self) -> None:
        if not self._following():
            self.current_ref_A = self.motor_current_A = 0.0
            self._limited = False
            return
        current = self._motor_current_for(self._target)
        limit = self._max_current_A()
        if self.profile.max_torque:
            limit = min(limit, self._get(0x6072) / 1000.0 * self._rated_torque_mNm() / 1000.0 / self._motor_K_t())
        self._limited = abs(current) > limit
        if self._limited:
            current = limit if current > 0 else -limit
        self.motor_current_A = current
        self.current_ref_A = current / self._truth_K_a

    def _current_actual(self) -> int:
        return round(1e6 * self.motor_current_A / self._rated_current_mA())

    def _torque_actual(self) -> int:
        return round(1e6 * self.motor_current_A * self._motor_K_t() / self._rated_torque_mNm())

    def _value_of(self, index: int, sub: int) -> int:
        if index == 0x6041:
            return self.statusword
        if index == 0x6077:
            return self._torque_actual()
        if index == 0x6078:
            return self._current_actual()
        if index == 0x6061:
            return self._mode
        return self._get(index, sub)

    def _write_object(self, index: int, sub: int, value: int) -> None:
        if index == 0x6040:
            self._controlword_from_pdo(value)
        elif index == 0x6071:
            self._target = value
        elif index == 0x6060:
            self._mode = value
        else:
            self._store(index, sub, value)

    def _controlword_from_pdo(self, value: int) -> None:
        if value != self._controlword or self.state is not S.OPERATION_ENABLED:
            self._apply_controlword(value)

    # --- the cyclic frames (timestamps are the frames') -------------------------
    def on_rpdo(self, data: bytes | bytearray, t: float) -> None:
        """An RPDO1 frame: latched for the next SYNC (synchronous types) or applied."""
        pdo = self._rpdo
        if pdo is None or not self.operational:
            return
        if len(data) != pdo.size:
            self.send_emcy(EMCY_PDO_LENGTH, _REG_COMM)
            return
        self._last_rpdo = t
        values = pdo.fmt.unpack(data)
        if self._get(0x1400, 2) <= 240:
            self._rpdo_latch = values
        else:
            for (index, sub), value in zip(pdo.fields, values, strict=True):
                self._write_object(index, sub, value)
            self._update_current()

    def on_sync(self, t: float) -> bytes | None:
        """SYNC: apply the latched RPDO, update the current, and the TPDO1 when due."""
        if not self.operational:
            return None
        self._last_sync = t
        latch, self._rpdo_latch = self._rpdo_latch, None
        if latch is not None and self._rpdo is not None:
            for (index, sub), value in zip(self._rpdo.fields, latch, strict=True):
                self._write_object(index, sub, value)
        self._update_current()
        pdo = self._tpdo
        if pdo is None:
            return None
        ttype = self._get(0x1800, 2)
        if 1 <= ttype <= 240:
            self._sync_count += 1
            if self._sync_count < ttype:
                return None
            self._sync_count = 0
            return self._tpdo_data(pdo)
        if ttype == 0 or ttype >= 254:  # acyclic / event: on change
            data = self._tpdo_data(pdo)
            if data != self._tpdo_last:
                self._tpdo_last = data
                return data
        return None

    def _tpdo_data(self, pdo: _Pdo) -> bytes:
        return pdo.fmt.pack(*(self._value_of(i, s) for i, s in pdo.fields))

    # --- watchdogs ---------------------------------------------------------------
    @property
    def heartbeat_master(self) -> int | None:
        return self._consumer_master

    def on_master_heartbeat(self, t: float) -> None:
        self._last_heartbeat = t

    def on_guard_request(self, t: float) -> bytes | None:
        """A node-guarding RTR: the answer (toggle bit and NMT state), if the drive guards."""
        if not self.profile.node_guarding:
            return None
        self._last_guard = t
        answer = bytes([self._guard_toggle | _NMT_STATE_CODE.get(self.nmt_state, 0x7F)])
        self._guard_toggle ^= 0x80
        return answer

    def check_heartbeat(self, now: float) -> bool:
        """All watchdogs at ``now`` (frame-time base); True if one fired."""
        fired = False
        last_hb = self._last_heartbeat
        if self._consumer_master is not None and last_hb is not None and now - last_hb > self._consumer_timeout_s:
            self._last_heartbeat = None
            fired = self._loss_reaction(EMCY_HEARTBEAT, now) or True
        if self.profile.node_guarding and self._last_guard is not None:
            life_s = self._get(0x100C) * self._get(0x100D) / 1000.0
            if life_s > 0 and now - self._last_guard > life_s:
                self._last_guard = None
                fired = self._loss_reaction(EMCY_HEARTBEAT, now) or True
        if self.profile.rpdo_deadline and self._last_rpdo is not None:
            deadline_s = self._get(0x1400, 5) / 1000.0
            if deadline_s > 0 and now - self._last_rpdo > deadline_s:
                self._last_rpdo = None
                fired = self._loss_reaction(EMCY_RPDO_TIMEOUT, now) or True
        periods = self.profile.sync_timeout_periods
        period = self._interpolation_s()
        last_sync = self._last_sync
        enabled = self.state is S.OPERATION_ENABLED
        if periods and period and last_sync is not None and enabled and now - last_sync > periods * period:
            self._last_sync = None
            fired = self._loss_reaction(EMCY_SYNC_LOSS, now) or True
        return fired

    def _loss_reaction(self, code: int, t: float) -> bool:
        """A communication loss: EMCY, and per 0x6007 while enabled. True if the torque went.

        The heartbeat and guarding watch (CiA 301, NMT level) reports a loss in
        any state; the command watch (RPDO deadline, SYNC loss) only while enabled.
        """
        option = self._get(0x6007) if self.profile.abort_connection else 1
        enabled = self.state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE)
        if not enabled and code in (EMCY_RPDO_TIMEOUT, EMCY_SYNC_LOSS):
            return False
        if not enabled or option == 0:
            self.send_emcy(code, _REG_COMM)
            return False
        if option == 1:
            self.fault(code, _REG_COMM, t=t)
        else:
            self.send_emcy(code, _REG_COMM)
            self.state = S.SWITCH_ON_DISABLED if option == 2 else S.QUICK_STOP_ACTIVE
            self._torque_off(t)
        return True

    def _torque_off(self, t: float | None) -> None:
        if self.motor_current_A != 0.0 and t is not None:
            self.torque_off_at = t
        self.current_ref_A = self.motor_current_A = 0.0

    # --- faults --------------------------------------------------------------------
    def fault(self, error_code: int, register: int = _REG_GENERIC, emcy: bool = True, t: float | None = None) -> None:
        """Fault reaction: zero current, state FAULT, error register, and an EMCY."""
        self._torque_off(t)
        self.state = S.FAULT
        self._store(0x1001, 0, register)
        self._store(0x603F, 0, error_code)
        if emcy:
            self.send_emcy(error_code, register)

    def send_emcy(self, error_code: int, register: int = _REG_GENERIC, vendor: bytes = b"") -> None:
        """Send an EMCY and record it in 0x1003 (newest in sub 1)."""
        self.emcys.append(error_code)
        history = [self._get(0x1003, sub) for sub in range(1, self._get(0x1003, 0) + 1)]
        history = [error_code, *history][:8]
        for sub, code in enumerate(history, start=1):
            self._store(0x1003, sub, code)
        self._store(0x1003, 0, len(history))
        self.node.emcy.send(error_code, register, vendor)

    @property
    def max_current_A(self) -> float:
        return self._max_current_A()
