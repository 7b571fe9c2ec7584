"""One CiA 402 drive (one CANopen node) on a shared ``canopen.Network``.

Set-up (NMT, SDO) goes through :mod:`canopen`; the cyclic path only packs the
node's preallocated RPDO1 frame (:meth:`Cia402Drive.pack_current`), which
:class:`drivers.cia402.pair.CurrentAmplifierPair` sends with the SYNC.
Monitoring runs in the network's notifier thread: every TPDO1 and EMCY of the
node updates the latest statusword, actual values and pending emergency, which
:meth:`Cia402Drive.check` turns into an exception on the next cyclic call.
"""

from __future__ import annotations

import contextlib
import logging
import struct
import time
from collections.abc import Callable
from contextlib import AbstractContextManager

import can
import canopen

from drivers.cia402.codec import (
    EMCY_COB_BASE,
    EMCY_STRUCT,
    MODE_CST,
    RPDO1_COB_BASE,
    RPDO1_STRUCT,
    SYNC_COB_ID,
    TPDO1_COB_BASE,
    TPDO1_STRUCT,
    Controlword,
    DriveState,
    Emergency,
    TorqueScaling,
    current_to_target_torque,
    decode_state,
)
from drivers.cia402.config import AmplifierConfig, DriveAxisConfig
from drivers.cia402.sdo import I8, I16, U8, U16, U32, nmt_command, sdo_read, sdo_write
from drivers.errors import (
    AmplifierConfigError,
    AmplifierEmergencyError,
    AmplifierError,
    AmplifierFaultError,
    AmplifierTimeoutError,
)

logger = logging.getLogger(__name__)


_PDO_INVALID = 0x8000_0000
_RPDO1_MAPPING = (0x6040_0010, 0x6071_0010)
_TPDO1_MAPPING = (0x6041_0010, 0x6077_0010, 0x6078_0010)


class Cia402Drive:
    """Master side of one CiA 402 drive in cyclic synchronous torque mode.

    Parameters
    ----------
    network : the ``canopen.Network`` on the injected bus (its notifier must
        run for SDO answers to arrive)
    axis : node id and nominal K_a, K_t of this drive
    config : timing and heartbeat settings shared by both drives
    sdo_guard : a context manager factory each SDO request runs inside; an
        owner that stops the notifier in the cyclic phase
        (``CurrentAmplifierPair``) starts it again there and keeps it running
        until the answer is in

    Attributes
    ----------
    node_id : int
    scaling : TorqueScaling or None until :meth:`configure` has read the drive
    statusword, torque_actual_permille, current_actual_permille : latest TPDO1
    tpdo_count : TPDO1 frames received
    emergency : the pending (not yet reset) EMCY, or None
    rpdo : the preallocated RPDO1 frame
    """

    def __init__(
        self,
        network: canopen.Network,
        axis: DriveAxisConfig,
        config: AmplifierConfig,
        sdo_guard: Callable[[], AbstractContextManager[object]] = contextlib.nullcontext,
    ) -> None:
        self.node_id = axis.node_id
        self._sdo_guard = sdo_guard
        self._axis = axis
        self._config = config
        self._network = network
        self.node = canopen.RemoteNode(axis.node_id, canopen.ObjectDictionary())
        network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = config.sdo_timeout_s
        self.node.sdo.MAX_RETRIES = 1  # canopen counts attempts: 1 = no retry
        self.scaling: TorqueScaling | None = None
        self.statusword = 0
        self.torque_actual_permille = 0
        self.current_actual_permille = 0
        self.tpdo_count = 0
        self.emergency: Emergency | None = None
        self._armed = False
        self._syncs_since_tpdo = 0
        self._block: tuple[type[AmplifierError], str] | None = (
            AmplifierFaultError,
            f"node {self.node_id}: not enabled (call enable() first)",
        )
        self.rpdo = can.Message(
            arbitration_id=RPDO1_COB_BASE + axis.node_id,
            data=bytearray(RPDO1_STRUCT.size),
            is_extended_id=False,
        )
        network.subscribe(TPDO1_COB_BASE + axis.node_id, self._on_tpdo)
        network.subscribe(EMCY_COB_BASE + axis.node_id, self._on_emcy)

    # --- monitoring (notifier thread) ---------------------------------------
    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != TPDO1_STRUCT.size:
            self._block = (
                AmplifierFaultError,
                f"node {self.node_id}: TPDO1 of {len(data)} bytes, expected "
                f"{TPDO1_STRUCT.size} (check the 0x1A00 mapping)",
            )
            return
        sw, torque, current = TPDO1_STRUCT.unpack(data)
        self.statusword = sw
        self.torque_actual_permille = torque
        self.current_actual_permille = current
        self.tpdo_count += 1
        self._syncs_since_tpdo = 0
        if self._armed and sw & 0x6F != 0x27:
            self._armed = False
            self._block = (
                AmplifierFaultError,
                f"node {self.node_id}: left 'operation enabled', statusword 0x{sw:04X} "
                f"({decode_state(sw).value})",
            )

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != EMCY_STRUCT.size:
            self._block = (
                AmplifierEmergencyError,
                f"node {self.node_id}: EMCY of {len(data)} bytes, expected {EMCY_STRUCT.size}",
            )
            return
        emcy = Emergency(*EMCY_STRUCT.unpack(data))
        if emcy.is_reset:
            return
        self.emergency = emcy
        self._armed = False
        self._block = (
            AmplifierEmergencyError,
            f"node {self.node_id}: EMCY {emcy.text}, error register "
            f"0x{emcy.error_register:02X}, vendor {emcy.vendor.hex()}, statusword "
            f"0x{self.statusword:04X} ({decode_state(self.statusword).value})",
        )

    # --- cyclic path ---------------------------------------------------------
    def check(self) -> None:
        """Raise if the drive may not be driven (the cyclic path's check).

        Raises
        ------
        AmplifierFaultError
            Not enabled, or a TPDO1 showed a state other than "operation enabled".
        AmplifierEmergencyError
            An EMCY arrived since the last :meth:`fault_reset`.
        AmplifierTimeoutError
            No TPDO1 for more than ``config.tpdo_loss_limit_sync`` SYNCs.
        """
        if self._block is not None:
            cls, text = self._block
            raise cls(text)
        limit = self._config.tpdo_loss_limit_sync
        if limit and self._syncs_since_tpdo > limit:
            raise AmplifierTimeoutError(
                f"node {self.node_id}: no TPDO1 (0x{TPDO1_COB_BASE + self.node_id:03X}) "
                f"for {self._syncs_since_tpdo} SYNCs, expected one every "
                f"{self._config.tpdo_every_n_sync}"
            )

    def pack_current(self, current_A: float) -> bool:
        """Write controlword "enable operation" and the scaled current into :attr:`rpdo`.

        Returns
        -------
        bool
            True if the target torque was clamped.

        Raises
        ------
        AmplifierConfigError
            If the drive was never configured (no scaling).
        AmplifierCommandError
            If the current is NaN.
        """
        scaling = self.scaling
        if scaling is None:
            raise AmplifierConfigError(f"node {self.node_id}: not configured")
        torque, clamped = current_to_target_torque(current_A, scaling)
        RPDO1_STRUCT.pack_into(self.rpdo.data, 0, 0x0F, torque)
        self._syncs_since_tpdo += 1
        return clamped

    # --- SDO helpers ---------------------------------------------------------
    def _sdo_write(self, index: int, subindex: int, fmt: struct.Struct, value: int) -> None:
        with self._sdo_guard():
            sdo_write(self.node, index, subindex, fmt, value, self._config.sdo_timeout_s)

    def _sdo_read(self, index: int, subindex: int, fmt: struct.Struct) -> int:
        with self._sdo_guard():
            return sdo_read(self.node, index, subindex, fmt, self._config.sdo_timeout_s)

    def _nmt(self, state: str) -> None:
        nmt_command(self.node, state)

    # --- bring-up -----------------------------------------------------------
    def configure(self) -> TorqueScaling:
        """NMT pre-operational, SDO configuration and read-back of the limits.

        Writes 0x6060 = 10 (CST), 0x1005/0x1006 (SYNC), 0x1016 sub 1 (consumer
        of the master's heartbeat), 0x1017, RPDO1 0x1400/0x1600 (transmission
        type 1) and TPDO1 0x1800/0x1A00 (every N SYNCs); reads 0x6061, 0x6075,
        0x6076, 0x6073, 0x6072 and builds :attr:`scaling`.

        Returns
        -------
        TorqueScaling

        Raises
        ------
        AmplifierTimeoutError
            The drive does not answer an SDO.
        AmplifierConfigError
            An SDO is refused, 0x6061 is not 10, or the read-back limits are unusable.
        BusError
            A frame cannot be sent.
        """
        cfg = self._config
        nid = self.node_id
        self._nmt("PRE-OPERATIONAL")
        w = self._sdo_write
        w(0x6060, 0, I8, MODE_CST)
        w(0x1005, 0, U32, SYNC_COB_ID)
        w(0x1006, 0, U32, round(cfg.cycle_period_s * 1e6))
        consumer_ms = round(cfg.heartbeat_consumer_timeout_s * 1000)
        w(0x1016, 1, U32, (cfg.master_node_id << 16) | consumer_ms)
        w(0x1017, 0, U16, round(cfg.drive_heartbeat_period_s * 1000))
        for comm, mapping, cob_id, ttype, entries in (
            (0x1400, 0x1600, RPDO1_COB_BASE + nid, 1, _RPDO1_MAPPING),
            (0x1800, 0x1A00, TPDO1_COB_BASE + nid, cfg.tpdo_every_n_sync, _TPDO1_MAPPING),
        ):
            w(comm, 1, U32, _PDO_INVALID | cob_id)
            w(comm, 2, U8, ttype)
            w(mapping, 0, U8, 0)
            for sub, entry in enumerate(entries, start=1):
                w(mapping, sub, U32, entry)
            w(mapping, 0, U8, len(entries))
            w(comm, 1, U32, cob_id)
        mode = self._sdo_read(0x6061, 0, I8)
        if mode != MODE_CST:
            raise AmplifierConfigError(
                f"node {nid}: modes of operation display 0x6061 = {mode}, expected {MODE_CST}"
            )
        self.scaling = TorqueScaling.from_drive(
            K_a=self._axis.K_a,
            K_t=self._axis.K_t,
            rated_current_mA=self._sdo_read(0x6075, 0, U32),
            rated_torque_mNm=self._sdo_read(0x6076, 0, U32),
            max_current_permille=self._sdo_read(0x6073, 0, U16),
            max_torque_permille=self._sdo_read(0x6072, 0, U16),
        )
        if self.scaling.limit_permille == 0:
            raise AmplifierConfigError(f"node {nid}: max current or max torque is 0")
        return self.scaling

    def start(self) -> None:
        """NMT start (operational): the drive acts on SYNC and PDOs.

        Raises
        ------
        BusError
            The NMT frame cannot be sent.
        """
        self._nmt("OPERATIONAL")

    # --- state machine ------------------------------------------------------
    def read_state(self) -> tuple[int, DriveState]:
        """Read the statusword by SDO.

        Returns
        -------
        (statusword, DriveState)

        Raises
        ------
        AmplifierTimeoutError, AmplifierConfigError, BusError
            As for any SDO read.
        """
        sw = self._sdo_read(0x6041, 0, U16)
        return sw, decode_state(sw)

    def _command(self, controlword: int) -> None:
        self._sdo_write(0x6040, 0, U16, controlword)

    def _wait_state(self, expected: tuple[DriveState, ...], after: str) -> int:
        cfg = self._config
        deadline = time.monotonic() + cfg.state_timeout_s
        while True:
            sw, state = self.read_state()
            if state in expected:
                return sw
            if state is DriveState.FAULT and DriveState.FAULT not in expected:
                raise AmplifierFaultError(
                    f"node {self.node_id}: fault after {after}, statusword 0x{sw:04X}, "
                    f"expected {' or '.join(repr(s.value) for s in expected)}"
                )
            if time.monotonic() >= deadline:
                raise AmplifierTimeoutError(
                    f"node {self.node_id}: expected state "
                    f"{' or '.join(repr(s.value) for s in expected)} within "
                    f"{cfg.state_timeout_s} s after {after}; last statusword 0x{sw:04X} "
                    f"({state.value})"
                )
            time.sleep(cfg.state_poll_period_s)

    def enable(self) -> None:
        """Shutdown -> switch on -> enable operation, waiting for each state.

        The drive must be configured and operational (:meth:`configure`,
        :meth:`start`). The target torque is zeroed first.

        Raises
        ------
        AmplifierEmergencyError
            An EMCY is pending (clear it with :meth:`fault_reset`).
        AmplifierFaultError
            The drive is (or falls) in fault.
        AmplifierTimeoutError
            A state is not reached within ``config.state_timeout_s``, or no SDO answer.
        AmplifierConfigError, BusError
            As for any SDO access.
        """
        if self.emergency is not None:
            raise AmplifierEmergencyError(
                f"node {self.node_id}: EMCY {self.emergency.text} pending; "
                "call fault_reset() before enable()"
            )
        if self.scaling is None:
            raise AmplifierConfigError(f"node {self.node_id}: configure() before enable()")
        self._armed = False
        self._block = (AmplifierFaultError, f"node {self.node_id}: enable() in progress")
        RPDO1_STRUCT.pack_into(self.rpdo.data, 0, Controlword.SHUTDOWN, 0)
        self._sdo_write(0x6071, 0, I16, 0)
        sw, state = self.read_state()
        if state is DriveState.FAULT:
            raise AmplifierFaultError(
                f"node {self.node_id}: in fault, statusword 0x{sw:04X}; "
                "call fault_reset() before enable()"
            )
        if state is DriveState.QUICK_STOP_ACTIVE:
            self._command(Controlword.DISABLE_VOLTAGE)
        if state is not DriveState.SWITCH_ON_DISABLED:
            self._wait_state(
                (DriveState.SWITCH_ON_DISABLED, DriveState.READY_TO_SWITCH_ON,
                 DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED),
                "start of the enable sequence",
            )
        for cw, target in (
            (Controlword.SHUTDOWN, DriveState.READY_TO_SWITCH_ON),
            (Controlword.SWITCH_ON, DriveState.SWITCHED_ON),
            (Controlword.ENABLE_OPERATION, DriveState.OPERATION_ENABLED),
        ):
            self._command(cw)
            sw = self._wait_state((target,), f"controlword 0x{cw:02X} ({cw.name})")
        self.statusword = sw
        self._syncs_since_tpdo = 0
        self._block = None
        self._armed = True

    def fault_reset(self) -> None:
        """Fault reset (rising edge of controlword bit 7), clearing the pending EMCY.

        Raises
        ------
        AmplifierTimeoutError
            "switch on disabled" not reached within ``config.state_timeout_s``.
        AmplifierFaultError
            The drive stays in fault.
        AmplifierConfigError, BusError
            As for any SDO access.
        """
        self.disarm("fault reset in progress")
        self._command(Controlword.DISABLE_VOLTAGE)
        self._command(Controlword.FAULT_RESET)
        deadline = time.monotonic() + self._config.state_timeout_s
        while True:
            sw, state = self.read_state()
            if state is DriveState.SWITCH_ON_DISABLED:
                break
            if time.monotonic() >= deadline:
                cls = AmplifierFaultError if state is DriveState.FAULT else AmplifierTimeoutError
                raise cls(
                    f"node {self.node_id}: expected 'switch on disabled' within "
                    f"{self._config.state_timeout_s} s after fault reset; statusword "
                    f"0x{sw:04X} ({state.value})"
                )
            time.sleep(self._config.state_poll_period_s)
        self.emergency = None
        self.node.emcy.reset()
        self.disarm("not enabled after fault reset (call enable())")

    def quick_stop(self) -> None:
        """Quick stop; waits for "quick stop active" or "switch on disabled".

        Raises
        ------
        AmplifierTimeoutError, AmplifierFaultError, AmplifierConfigError, BusError
            As for the enable sequence.
        """
        self.disarm("quick stop")
        self._command(Controlword.QUICK_STOP)
        self._wait_state(
            (DriveState.QUICK_STOP_ACTIVE, DriveState.SWITCH_ON_DISABLED),
            "controlword 0x02 (QUICK_STOP)",
        )

    def disable(self) -> None:
        """Zero torque and "disable voltage" by SDO; waits for "switch on disabled".

        Raises
        ------
        AmplifierTimeoutError, AmplifierFaultError, AmplifierConfigError, BusError
            As for the enable sequence.
        """
        self.disarm("disabled")
        self._sdo_write(0x6071, 0, I16, 0)
        self._command(Controlword.DISABLE_VOLTAGE)
        self._wait_state(
            (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT), "controlword 0x00 (DISABLE_VOLTAGE)"
        )

    def disarm(self, why: str) -> None:
        """Block the cyclic path (with ``why`` as the reason) and set RPDO1 to
        "disable voltage, 0 torque"; a pending EMCY stays the reason. Never raises.
        """
        self._armed = False
        RPDO1_STRUCT.pack_into(self.rpdo.data, 0, Controlword.DISABLE_VOLTAGE, 0)
        if self.emergency is None:
            self._block = (AmplifierFaultError, f"node {self.node_id}: {why}")

    def close(self) -> None:
        """Stop listening to this node's frames (does not touch the drive)."""
        self._armed = False
        self._block = (AmplifierFaultError, f"node {self.node_id}: closed")
        for cob_id, cb in (
            (TPDO1_COB_BASE + self.node_id, self._on_tpdo),
            (EMCY_COB_BASE + self.node_id, self._on_emcy),
        ):
            with contextlib.suppress(KeyError, ValueError):
                self._network.unsubscribe(cob_id, cb)
        self._network.nodes.pop(self.node_id, None)


__all__ = ["Cia402Drive"]
