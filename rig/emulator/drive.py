"""The drive side of CiA 402 for one axis, on a ``canopen.LocalNode`` from the drivers' EDS.

The object dictionary, SDO server, NMT slave and heartbeat producer are
``canopen``'s; the state machine (:func:`cia402_transition`), the SYNC latch,
TPDO1, the heartbeat consumer and EMCY are here. Cyclic frames use the codecs
of :mod:`drivers.cia402.codec`. The object is not thread-safe: the emulator
calls it from its one loop thread (fault injection goes through the emulator).
"""

from __future__ import annotations

import struct
import time
from typing import Any

import canopen
from canopen.sdo import SdoAbortedError

from drivers.cia402 import eds_path
from drivers.cia402.codec import (
    MODE_CST,
    RPDO1_COB_BASE,
    RPDO1_STRUCT,
    STATUSWORD_OF_STATE,
    TPDO1_COB_BASE,
    DriveState,
    TorqueScaling,
    encode_tpdo1,
    target_torque_to_current,
)
from rig.emulator.config import DriveEmulation

__all__ = ["EMCY_HEARTBEAT", "EMCY_OVER_CURRENT", "EmulatedDrive", "S", "cia402_transition"]

EMCY_OVER_CURRENT = 0x2310  # continuous over-current
EMCY_HEARTBEAT = 0x8130  # life guard / heartbeat error
_REG_GENERIC, _REG_CURRENT, _REG_COMM = 0x01, 0x03, 0x11

_U16 = struct.Struct("<H")
_I16 = struct.Struct("<h")
_U32 = struct.Struct("<I")
#: Entries of the pre-defined error field 0x1003 (the EDS has eight).
_HISTORY_LENGTH = 8
_INVALID_VALUE = 0x0609_0030  # SDO abort: invalid value for parameter

S = DriveState


def cia402_transition(state: DriveState, controlword: int, previous: int) -> DriveState:
    """Next state of the CiA 402 machine for a controlword (pure).

    Parameters
    ----------
    state : current state
    controlword : the new 0x6040
    previous : the previous 0x6040 (fault reset acts on the rising edge of bit 7)
    """
    cw = controlword
    if state is S.FAULT:
        return S.SWITCH_ON_DISABLED if cw & 0x80 and not previous & 0x80 else S.FAULT
    if state in (S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE, S.UNKNOWN):
        return state
    if cw & 0x80:
        return state  # fault reset outside fault: no effect
    if not cw & 0x02:  # disable voltage
        return S.SWITCH_ON_DISABLED
    if not cw & 0x04:  # quick stop
        if state is S.OPERATION_ENABLED:
            return S.QUICK_STOP_ACTIVE
        return S.QUICK_STOP_ACTIVE if state is S.QUICK_STOP_ACTIVE else S.SWITCH_ON_DISABLED
    low = cw & 0x0F
    if low == 0x06:  # shutdown
        return S.SWITCH_ON_DISABLED if state is S.QUICK_STOP_ACTIVE else S.READY_TO_SWITCH_ON
    if low == 0x07:  # switch on / disable operation
        if state in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED):
            return S.SWITCHED_ON
        return state
    if low == 0x0F:  # enable operation
        if state in (S.SWITCHED_ON, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE):
            return S.OPERATION_ENABLED
        if state is S.READY_TO_SWITCH_ON:
            return S.SWITCHED_ON
        return state
    return state


class EmulatedDrive:
    """One emulated current amplifier (CiA 402 drive, CST mode).

    Parameters
    ----------
    network : the emulator's ``canopen.Network`` (no notifier: frames are fed by the emulator)
    config : node id and the nominal gains of the current scaling
    master_node_id : default master id of the heartbeat consumer
    truth_K_a : the truth amplifier gain (for over-current detection on motor current)

    Attributes
    ----------
    state : DriveState
    current_ref_A : the amplifier reference i_ref applied to the plant (0 unless enabled)
    """

    def __init__(
        self,
        network: canopen.Network,
        config: DriveEmulation,
        master_node_id: int,
        truth_K_a: float,
    ) -> None:
        self.config = config
        self.node = canopen.LocalNode(config.node_id, str(eds_path()))
        network.add_node(self.node)
        self._network = network
        self.node_id = config.node_id
        self.state = S.SWITCH_ON_DISABLED
        self._controlword = 0
        # the latched RPDO1 (controlword, target torque), one attribute: see on_rpdo
        self._rpdo_latch: tuple[int, int] | None = None
        self._target_permille = 0
        self._mode = 0
        self._truth_K_a = truth_K_a
        self.current_ref_A = 0.0
        self.motor_current_A = 0.0
        self.torque_off_at: float | None = None
        self._sync_count = 0
        self._tpdo_every = 10
        self._consumer_master = master_node_id
        self._consumer_timeout_s = 0.0
        self._last_master_hb: float | None = None
        self._tpdo_cob = TPDO1_COB_BASE + config.node_id
        self._scaling = self._read_scaling()
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)

    # --- object dictionary hooks (SDO server, loop thread) ------------------
    def _od(self, index: int, subindex: int = 0) -> int:
        """An unsigned object of the dictionary (stored value or EDS default)."""
        return int.from_bytes(self.node.get_data(index, subindex), "little")

    def _read_scaling(self) -> TorqueScaling:
        self._rated_current_mA = self._od(0x6075)
        self._max_current_A = self._od(0x6073) * self._rated_current_mA / 1e6
        return TorqueScaling.from_drive(
            K_a=self.config.K_a_nominal,
            K_t=self.config.K_t_nominal,
            rated_current_mA=self._od(0x6075),
            rated_torque_mNm=self._od(0x6076),
            max_current_permille=self._od(0x6073),
            max_torque_permille=self._od(0x6072),
        )

    @property
    def max_current_A(self) -> float:
        """The drive's motor current limit (0x6073 ‰ of 0x6075)."""
        return self._max_current_A

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        if index == 0x6041:
            return self.statusword
        if index == 0x6061:
            return self._mode
        if index == 0x6077:
            return self._actual_permille()[0]
        if index == 0x6078:
            return self._actual_permille()[1]
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == 0x6040:
            self.apply_controlword(_U16.unpack(data)[0])
        elif index == 0x1003 and subindex == 0:
            if data[0] != 0:  # CiA 301: only 0 may be written (it clears the history)
                raise SdoAbortedError(_INVALID_VALUE)
            for sub in range(1, _HISTORY_LENGTH + 1):
                self.node.data_store.get(0x1003, {}).pop(sub, None)
        elif index == 0x6060:
            self._mode = struct.unpack("<b", data)[0]
        elif index == 0x6071:
            self._target_permille = value = _I16.unpack(data)[0]
            latch = self._rpdo_latch
            if latch is not None:  # the later write wins, as when RPDO1 set it at once
                self._rpdo_latch = (latch[0], value)
        elif index == 0x1016 and subindex == 1:
            value = _U32.unpack(data)[0]
            self._consumer_master = (value >> 16) & 0x7F
            self._consumer_timeout_s = (value & 0xFFFF) / 1000.0
            # monitoring starts now (stricter than CiA 301's "after the first heartbeat":
            # a master that dies right after configuring still stops the motor)
            self._last_master_hb = time.time()
        elif index == 0x1800 and subindex == 2:
            self._tpdo_every = max(1, data[0]) if data[0] <= 240 else 1
        elif index in (0x6072, 0x6073, 0x6075, 0x6076):
            self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
            self._scaling = self._read_scaling()

    # --- state --------------------------------------------------------------
    @property
    def statusword(self) -> int:
        """0x6041 of the current state, with bit 9 (remote) and, in CST while
        enabled, bit 12 (target followed)."""
        sw = STATUSWORD_OF_STATE.get(self.state, 0) | 0x0200
        if self.state is S.OPERATION_ENABLED and self._mode == MODE_CST:
            sw |= 0x1000
        return sw

    @property
    def operational(self) -> bool:
        """NMT state is OPERATIONAL (PDOs and SYNC are processed)."""
        return self.node.nmt.state == "OPERATIONAL"

    @property
    def heartbeat_master(self) -> int:
        """Node id whose heartbeat the consumer watches."""
        return self._consumer_master

    def apply_controlword(self, controlword: int) -> None:
        """Run the state machine on a controlword (SDO or RPDO)."""
        new = cia402_transition(self.state, controlword, self._controlword)
        self._controlword = controlword
        if new is not S.OPERATION_ENABLED:
            self.current_ref_A = 0.0
        if self.state is S.FAULT and new is not S.FAULT:  # fault reset: the error is gone, its history stays
            self.node.data_store.setdefault(0x603F, {})[0] = _U16.pack(0)
            self.node.data_store.setdefault(0x1001, {})[0] = bytes([0])
        self.state = new

    def fault(
        self, error_code: int, register: int = _REG_GENERIC, emcy: bool = True, t: float | None = None
    ) -> None:
        """Fault reaction: zero current, state FAULT, and (by default) an EMCY."""
        if self.current_ref_A != 0.0:
            self.torque_off_at = time.time() if t is None else t
        self.current_ref_A = 0.0
        self.state = S.FAULT
        self.node.data_store.setdefault(0x1001, {})[0] = bytes([register])
        self.node.data_store.setdefault(0x603F, {})[0] = _U16.pack(error_code)
        if emcy:
            self.send_emcy(error_code, register)
        else:
            self._remember(error_code)

    def send_emcy(self, error_code: int, register: int = _REG_GENERIC, vendor: bytes = b"") -> None:
        """Send an EMCY without changing the state (and record it in 0x1003)."""
        self._remember(error_code)
        self.node.emcy.send(error_code, register, vendor)

    def _remember(self, error_code: int) -> None:
        """0x1003: the newest error in sub 1, the count in sub 0 (CiA 301)."""
        store = self.node.data_store.setdefault(0x1003, {})
        count = self._od(0x1003, 0)
        codes = [self._od(0x1003, sub) for sub in range(1, count + 1)]
        codes = [error_code, *codes][:_HISTORY_LENGTH]
        for sub, code in enumerate(codes, start=1):
            store[sub] = _U32.pack(code)
        store[0] = bytes([len(codes)])

    # --- cyclic path (loop thread) ------------------------------------------
    def on_rpdo(self, data: bytes | bytearray, t: float = 0.0) -> None:
        """Latch RPDO1 (acted on at the next SYNC, transmission type 1).

        The latch is one attribute write of a tuple, atomic under the GIL, so
        the emulator's synchronous mode calls this without its lock: the SYNC
        that reads it sees either the previous frame or this one, never half.
        """
        if len(data) == RPDO1_STRUCT.size and self.operational:
            self._rpdo_latch = RPDO1_STRUCT.unpack(data)

    def on_sync(self, t: float = 0.0) -> bytes | None:
        """Apply the latched RPDO; return the TPDO1 payload when it is due."""
        if not self.operational:
            return None
        latch = self._rpdo_latch
        if latch is not None:
            self._rpdo_latch = None
            cw, self._target_permille = latch
            if cw != self._controlword or self.state is not S.OPERATION_ENABLED:
                self.apply_controlword(cw)
        if self.state is S.OPERATION_ENABLED and self._mode == MODE_CST:
            i_ref = target_torque_to_current(self._target_permille, self._scaling)
            self.motor_current_A = self._truth_K_a * i_ref
            if abs(self.motor_current_A) > self.max_current_A + 1e-9:
                self.fault(EMCY_OVER_CURRENT, _REG_CURRENT)
                self.motor_current_A = 0.0
            else:
                self.current_ref_A = i_ref
        else:
            self.current_ref_A = 0.0
            self.motor_current_A = 0.0
        self._sync_count += 1
        if self._sync_count >= self._tpdo_every:
            self._sync_count = 0
            torque, current = self._actual_permille()
            return encode_tpdo1(self.statusword, torque, current)
        return None

    def _actual_permille(self) -> tuple[int, int]:
        i_ref = self.current_ref_A
        torque = round(i_ref * self._scaling.gain_permille_per_A)
        current = round(1e6 * self._truth_K_a * i_ref / self._rated_current_mA) if i_ref else 0
        clamp = 32767
        return max(-clamp, min(clamp, torque)), max(-clamp, min(clamp, current))

    @property
    def tpdo_cob_id(self) -> int:
        """COB-ID of TPDO1."""
        return self._tpdo_cob

    @property
    def rpdo_cob_id(self) -> int:
        """COB-ID of RPDO1."""
        return RPDO1_COB_BASE + self.node_id

    def on_guard_request(self, t: float) -> bytes | None:
        """This drive has no node guarding: no answer."""
        return None

    # --- heartbeat consumer --------------------------------------------------
    def on_master_heartbeat(self, now_s: float) -> None:
        """The master's heartbeat arrived."""
        self._last_master_hb = now_s

    def check_heartbeat(self, now_s: float) -> bool:
        """Quick-stop and disable (FAULT, EMCY 0x8130) when the master is silent.

        Returns True if the consumer fired now.
        """
        last = self._last_master_hb
        if self._consumer_timeout_s <= 0.0 or last is None:
            return False
        if now_s - last <= self._consumer_timeout_s:
            return False
        self._last_master_hb = None  # fires once per loss; re-armed by the next heartbeat
        if self.state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE, S.SWITCHED_ON):
            self.fault(EMCY_HEARTBEAT, _REG_COMM, t=now_s)
        else:
            self.send_emcy(EMCY_HEARTBEAT, _REG_COMM)
        return True

    def reboot(self) -> None:
        """A power cycle: every setting back to the EDS default, boot-up frame, pre-operational."""
        self.node.nmt.stop_heartbeat()
        self.node.data_store.clear()
        self.state = S.SWITCH_ON_DISABLED
        self._controlword = 0
        self._rpdo_latch = None
        self._target_permille = 0
        self._mode = 0
        self.current_ref_A = 0.0
        self.motor_current_A = 0.0
        self._sync_count = 0
        self._tpdo_every = 10
        self._consumer_timeout_s = 0.0
        self._last_master_hb = None
        self._scaling = self._read_scaling()
        self.boot()

    def boot(self) -> None:
        """NMT boot-up: send the boot-up frame and enter PRE-OPERATIONAL."""
        self.node.nmt.send_command(0x81)  # reset node: initialising, boot-up frame
        self.node.nmt.send_command(0x80)  # pre-operational: heartbeat per 0x1017

    def stop_heartbeat(self) -> None:
        """Stop the heartbeat producer (bus silence)."""
        self.node.nmt.stop_heartbeat()

    def restart_heartbeat(self) -> None:
        """Restart the heartbeat producer with 0x1017."""
        self.node.nmt.start_heartbeat(self._od(0x1017))
