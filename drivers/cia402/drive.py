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
import math
import struct
import time
from array import array
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import NamedTuple

import can
import canopen

from drivers.cia402 import bringup
from drivers.cia402.bringup import DriveDictionary, PdoSetup
from drivers.cia402.codec import (
    EMCY_COB_BASE,
    EMCY_STRUCT,
    HEARTBEAT_COB_BASE,
    RPDO1_COB_BASE,
    RPDO1_STRUCT,
    TPDO1_COB_BASE,
    Controlword,
    DriveState,
    Emergency,
    TorqueScaling,
    current_to_target_torque,
    decode_state,
)
from drivers.cia402.config import AmplifierConfig, DriveAxisConfig
from drivers.cia402.scaling import build_scaling, check_current_limit, unverified_current
from drivers.cia402.sdo import (
    I16,
    U16,
    nmt_command,
    sdo_read,
    sdo_read_optional,
    sdo_write,
)
from drivers.errors import (
    AmplifierConfigError,
    AmplifierEmergencyError,
    AmplifierError,
    AmplifierFaultError,
    AmplifierInFaultError,
    AmplifierRebootError,
    AmplifierTimeoutError,
)

logger = logging.getLogger(__name__)


_RPDO1_MAPPING = (0x6040_0010, 0x6071_0010)
_STATUSWORD_ENTRY, _TORQUE_ACTUAL_ENTRY, _CURRENT_ACTUAL_ENTRY = 0x6041_0010, 0x6077_0010, 0x6078_0010
#: Statusword bits that CST needs once enabled: 9 remote, 12 target followed.
SW_REMOTE = 0x0200
SW_TARGET_FOLLOWED = 0x1000
#: Statusword bit 11: internal limit active (the drive limits its current or torque itself).
SW_INTERNAL_LIMIT = 0x0800
_SW_FAULT = 0x0008
#: NMT states in heartbeat / guarding frames.
_NMT_BOOT_UP, _NMT_STOPPED, _NMT_OPERATIONAL, _NMT_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
_NMT_NAMES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
#: The actual check judges a command only from this many units of 0x6071 on
#: (near zero, quantization and offsets dominate) and ...
_ACTUAL_JUDGE_MIN_UNITS = 20
#: ... stops after this many consecutive mismatches (one is noise).
_ACTUAL_MISMATCHES_TO_STOP = 3
#: Cycles of target torque kept for it.
_TARGET_HISTORY = 32
#: Bounded list of warning EMCYs kept for the report.
_MAX_WARNINGS = 32


class DriveCycleParameters(NamedTuple):
    """One drive as a compiled cycle packs and watches it (:meth:`Cia402Drive.cyclic_parameters`).

    The RPDO1 data (``rpdo_data``, 4 bytes: controlword 0x0F, target torque)
    is written in place; the target torque is
    :func:`~drivers.cia402.codec.current_to_target_torque` with ``gain`` and
    ``limit``. TPDO1: ``tpdo_bytes`` long, the statusword first, the torque
    and current actual values at 16-bit fields ``torque_at`` / ``current_at``
    (0: not mapped).
    """

    rpdo_data: bytearray
    tpdo_cob_id: int
    tpdo_bytes: int
    torque_at: int
    current_at: int
    every_n_sync: int
    gain: float
    limit: int
    tpdo_timeout_s: float
    #: ``[1.0]`` while the drive may not be driven (read each cycle; see :meth:`Cia402Drive.check`)
    blocked: array[float]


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
        (None again after the drive rebooted)
    found : what :meth:`configure` discovered (:class:`~drivers.cia402.bringup.DriveDictionary`)
    guarded : the drive watches the master by node guarding (the master sends
        the guarding requests from the cyclic path)
    setup_notes : what the bring-up set, for reports
    current_unverified : a warning when nothing the drive reports can show
        that it makes the current commanded (see
        :func:`~drivers.cia402.scaling.unverified_current`), else ""
    statusword, torque_actual_permille, current_actual_permille : latest TPDO1
        (the actual values stay 0 when the drive does not have the object)
    tpdo_count : TPDO1 frames received
    internal_limit : the latest TPDO1's statusword bit 11 ("internal limit
        active": the drive limits the current itself, e.g. at its own motor
        data's limit); the loop counts such a sample as saturated
    internal_limit_tpdos : TPDO1 frames with bit 11 set since :meth:`enable`
    emergency : the pending (not yet reset) EMCY, or None
    warnings : EMCYs judged warnings (no fault bit, error register bit 0 clear)
    nmt_state : last NMT state the node reported (heartbeat, guarding), or None
    actual_checks : commands whose actual current or torque agreed with them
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
        self.found: DriveDictionary | None = None
        self.guarded = False
        self.setup_notes: list[str] = []
        self.current_unverified = ""
        self.statusword = 0
        self.torque_actual_permille = 0
        self.current_actual_permille = 0
        self.tpdo_count = 0
        self.internal_limit = False
        self.internal_limit_tpdos = 0
        self.emergency: Emergency | None = None
        self.warnings: list[Emergency] = []
        self.nmt_state: int | None = None
        self.actual_checks = 0
        self._armed = False
        self._syncs_since_tpdo = 0
        # when the cyclic path first saw the SYNC that was due to bring the next TPDO1 (None: not due yet)
        self._tpdo_due_s: float | None = None
        # TPDO1 layout: statusword first, then what the drive has (see configure)
        self._tpdo_struct = struct.Struct("<Hhh")
        self._torque_at = 1
        self._current_at = 2
        self._tpdo_cob_id = TPDO1_COB_BASE + axis.node_id
        # the target torques of the last cycles (a ring): the actual check
        # judges a TPDO1 only against a command steady over the cycles it may answer
        self._recent_targets = [0] * _TARGET_HISTORY
        self._cycles_packed = 0
        self._tpdos_since_enable = 0
        self._follow_grace_tpdo = 1
        self._actual_tpdos_left = 0
        self._actual_mismatches = 0
        #: 1.0 while :meth:`check` raises (a compiled cycle reads it each cycle: a
        #: block set from another thread, the notifier's, is seen at once)
        self.cyclic_blocked = array("d", (1.0,))
        self._block: tuple[type[AmplifierError], str] | None = (
            AmplifierFaultError,
            f"node {self.node_id}: not enabled (call enable() first)",
        )
        self.rpdo = can.Message(
            arbitration_id=RPDO1_COB_BASE + axis.node_id,
            data=bytearray(RPDO1_STRUCT.size),
            is_extended_id=False,
        )
        network.subscribe(self._tpdo_cob_id, self._on_tpdo)
        network.subscribe(EMCY_COB_BASE + axis.node_id, self._on_emcy)
        network.subscribe(HEARTBEAT_COB_BASE + axis.node_id, self._on_nmt_state)

    # --- monitoring (notifier thread, or the cyclic path's receive) ----------
    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        fmt = self._tpdo_struct
        if len(data) != fmt.size:
            self._set_block((
                AmplifierFaultError,
                f"node {self.node_id}: TPDO1 of {len(data)} bytes, expected "
                f"{fmt.size} (check the 0x1A00 mapping)",
            ))
            return
        values = fmt.unpack(data)
        sw = values[0]
        self.statusword = sw
        if self._torque_at:
            self.torque_actual_permille = values[self._torque_at]
        if self._current_at:
            self.current_actual_permille = values[self._current_at]
        self.tpdo_count += 1
        syncs_before = self._syncs_since_tpdo
        self._syncs_since_tpdo = 0
        if not self._armed:
            return
        limited = self.internal_limit = sw & SW_INTERNAL_LIMIT != 0
        if limited:
            self.internal_limit_tpdos += 1
        if sw & 0x6F != 0x27:
            self._trip(
                f"node {self.node_id}: left 'operation enabled', statusword 0x{sw:04X} "
                f"({decode_state(sw).value})"
            )
            return
        self._tpdos_since_enable += 1
        if sw & (SW_REMOTE | SW_TARGET_FOLLOWED) != SW_REMOTE | SW_TARGET_FOLLOWED:
            self._check_cst_bits(sw)
            return  # not following: the actual values say nothing about the scaling
        if self._actual_tpdos_left and not limited:  # at its own limit: no word on the scaling
            self._actual_tpdos_left -= 1
            self._check_actual(syncs_before)

    def _set_block(self, block: tuple[type[AmplifierError], str] | None) -> None:
        self._block = block
        self.cyclic_blocked[0] = 0.0 if block is None else 1.0

    def _trip(self, text: str, cls: type[AmplifierError] = AmplifierFaultError) -> None:
        self._armed = False
        self._set_block((cls, text))

    def _check_cst_bits(self, sw: int) -> None:
        """Statusword bits 9 (remote) and 12 (target followed) in "operation enabled"."""
        if not sw & SW_REMOTE:
            self._trip(
                f"node {self.node_id}: statusword 0x{sw:04X} has bit 9 (remote) = 0: the drive "
                "does not take its controlword from the bus"
            )
        elif self._tpdos_since_enable > self._follow_grace_tpdo:
            self._trip(
                f"node {self.node_id}: enabled but ignoring the target torque: statusword "
                f"0x{sw:04X} has bit 12 (target followed) = 0 after "
                f"{self._config.follow_grace_sync} SYNCs; check that the interpolation period "
                f"0x60C2 matches the cycle ({round(self._config.cycle_period_s * 1e6)} µs)"
            )

    def _check_actual(self, syncs_before: int) -> None:
        """In the first cycles: does the drive make the current (torque) it is told?

        ``syncs_before``: the SYNCs sent between the previous TPDO1 and this one.
        """
        scaling = self.scaling
        if scaling is None:
            return
        if self._current_at and scaling.current_permille_per_unit is not None:
            per_unit, actual, what = (
                scaling.current_permille_per_unit, self.current_actual_permille,
                "current actual 0x6078 (per-thousand of 0x6075)",
            )  # fmt: skip
        elif self._torque_at and scaling.torque_permille_per_unit is not None:
            per_unit, actual, what = (
                scaling.torque_permille_per_unit, self.torque_actual_permille,
                "torque actual 0x6077 (per-thousand of 0x6076)",
            )  # fmt: skip
        else:
            self._actual_tpdos_left = 0  # nothing to compare with
            return
        # A TPDO1 on time (the cadence's SYNCs since the previous one, or one
        # more when it came in after the next cycle's send) answers one of the
        # last cadence + 2 cycles: it is judged only when the command was the
        # same, within 5 %, over all of them, so that which cycle the actual
        # value belongs to does not matter. A late TPDO1, or a backlog taken in
        # at once (after a stall, on a loaded machine), may answer a command
        # long gone: it is not judged (this is a scaling check, not a watchdog).
        every = self._config.tpdo_every_n_sync
        if syncs_before not in (every, every + 1):
            return
        n = min(every + 2, _TARGET_HISTORY, self._cycles_packed)
        ring, newest = self._recent_targets, self._cycles_packed - 1
        window = [ring[(newest - i) % _TARGET_HISTORY] for i in range(n)]
        target = window[0]
        band = 0.05 * abs(target)
        if abs(target) < _ACTUAL_JUDGE_MIN_UNITS or max(window) - min(window) > band:
            return  # too small, or changing: not a fair comparison
        expected = target * per_unit
        tolerance = 2 * self._config.scaling_tolerance * abs(expected) + 2.0
        if abs(actual - expected) <= tolerance:
            self.actual_checks += 1
            self._actual_mismatches = 0
            return
        self._actual_mismatches += 1
        if self._actual_mismatches >= _ACTUAL_MISMATCHES_TO_STOP:
            self._trip(
                f"node {self.node_id}: the drive reports {what} = {actual} for a target torque "
                f"of {target} (expected {expected:.0f}, {100 * (actual / expected - 1):+.1f} %): "
                f"the basis of 0x6071 (torque_basis = {scaling.basis.value!r}) or the motor "
                "data do not match the drive"
            )

    def _on_nmt_state(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """Heartbeat, boot-up and node-guarding answers of this node."""
        if not data:
            return
        state = data[0] & 0x7F
        previous, self.nmt_state = self.nmt_state, state
        if state == _NMT_BOOT_UP:
            if self.scaling is not None or self._armed:
                self.scaling = None  # its configuration is gone: bring it up again
                self._trip(
                    f"node {self.node_id} rebooted (boot-up frame on "
                    f"0x{can_id:03X}): its configuration is lost",
                    AmplifierRebootError,
                )
            return
        if self._armed and state != _NMT_OPERATIONAL:
            self._trip(
                f"node {self.node_id}: left NMT operational (now "
                f"{_NMT_NAMES.get(state, hex(state))}, was "
                f"{_NMT_NAMES.get(previous, '?') if previous is not None else '?'})"
            )

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != EMCY_STRUCT.size:
            self._set_block((
                AmplifierEmergencyError,
                f"node {self.node_id}: EMCY of {len(data)} bytes, expected {EMCY_STRUCT.size}",
            ))
            return
        emcy = Emergency(*EMCY_STRUCT.unpack(data))
        if emcy.is_reset:
            return
        # Judged by the error register's generic-error bit (CiA 301: set for
        # every error) and the statusword's fault bit: without either it is a
        # warning (a CAN error-passive report, a temperature warning).
        if not emcy.error_register & 0x01 and not self.statusword & _SW_FAULT:
            if len(self.warnings) < _MAX_WARNINGS:
                self.warnings.append(emcy)
            logger.warning("node %d: EMCY warning %s", self.node_id, emcy.text)
            return
        if self.emergency is not None:
            # the first error is the cause; what follows it is logged
            logger.info("node %d: further EMCY %s", self.node_id, emcy.text)
            return
        self.emergency = emcy
        self._trip(
            f"node {self.node_id}: EMCY {emcy.text}, error register "
            f"0x{emcy.error_register:02X} (class: {emcy.error_class}), vendor {emcy.vendor.hex()}, statusword "
            f"0x{self.statusword:04X} ({decode_state(self.statusword).value})",
            AmplifierEmergencyError,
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
            :meth:`watch_tpdo` found the TPDO1 overdue.
        """
        if self._block is not None:
            cls, text = self._block
            raise cls(text)

    def watch_tpdo(self, now_s: float) -> None:
        """The TPDO1-loss watchdog, in seconds; after each cycle's reception.

        The drive sends TPDO1 on every ``tpdo_every_n_sync``-th SYNC. Once that
        many were sent since the last TPDO1 came in, the next is due: the first
        call that finds it due notes ``now_s``, and a later one more than
        ``config.tpdo_timeout_s`` after that (the reception in between found
        nothing) blocks the cyclic path (:meth:`check` raises). Timed from the
        due SYNC and not from the last TPDO1, the bound is the same for every
        ``tpdo_every_n_sync``; and a stalled cycle sends no SYNC and receives
        before it looks, so a stall is not a silent drive.

        Parameters
        ----------
        now_s : ``time.monotonic()`` after the reception
        """
        if self._syncs_since_tpdo < self._config.tpdo_every_n_sync:
            self._tpdo_due_s = None
            return
        due = self._tpdo_due_s
        if due is None:
            self._tpdo_due_s = now_s
            return
        limit = self._config.tpdo_timeout_s
        if limit and self._armed and now_s - due > limit:
            cob_id = self._tpdo_cob_id
            self._trip(
                f"node {self.node_id}: no TPDO1 (0x{cob_id:03X}) for {1e3 * (now_s - due):.0f} ms after "
                f"the SYNC that was due to bring it ({self._syncs_since_tpdo} SYNCs since the last, "
                f"one expected every {self._config.tpdo_every_n_sync}; limit tpdo_timeout_s = {limit:g} s)",
                AmplifierTimeoutError,
            )

    # --- a compiled cycle's hand-over (rig.loop.fastcycle) ---------------------
    #: the fields of :meth:`cyclic_state`, in order; then the ring of the last
    #: ``_TARGET_HISTORY`` target torques
    CYCLIC_STATE = (
        "usable", "tpdo_in_python", "syncs_since_tpdo", "tpdo_due_s", "statusword", "torque_actual",
        "current_actual", "tpdo_count", "internal_limit", "internal_limit_tpdos", "tpdos_since_enable",
        "cycles_packed",
    )  # fmt: skip
    TARGET_HISTORY = _TARGET_HISTORY

    def cyclic_parameters(self) -> DriveCycleParameters | None:
        """What a compiled cycle needs to pack this drive's RPDO1 and take its
        TPDO1 as :meth:`pack_current` and the TPDO1 handler do; None before
        :meth:`configure` (no scaling)."""
        scaling = self.scaling
        if scaling is None:
            return None
        return DriveCycleParameters(
            self.rpdo.data, self._tpdo_cob_id, self._tpdo_struct.size, self._torque_at, self._current_at,
            self._config.tpdo_every_n_sync, scaling.gain_permille_per_A, scaling.limit_permille,
            self._config.tpdo_timeout_s, self.cyclic_blocked,
        )  # fmt: skip

    def cyclic_state(self, tpdo_elsewhere: bool) -> list[float]:
        """The state a compiled cycle carries on (:attr:`CYCLIC_STATE`, then the
        ring). ``usable``: armed and nothing blocks the cyclic path;
        ``tpdo_in_python``: a TPDO1 needs more than bookkeeping (the scaling
        check still runs) or ``tpdo_elsewhere`` (another listener on its
        identifier): the compiled cycle hands each TPDO1 back then."""
        due = self._tpdo_due_s
        return [
            float(self._armed and self._block is None),
            float(bool(self._actual_tpdos_left) or tpdo_elsewhere),
            float(self._syncs_since_tpdo), math.nan if due is None else due, float(self.statusword),
            float(self.torque_actual_permille), float(self.current_actual_permille), float(self.tpdo_count),
            float(self.internal_limit), float(self.internal_limit_tpdos), float(self._tpdos_since_enable),
            float(self._cycles_packed), *map(float, self._recent_targets),
        ]  # fmt: skip

    def restore_cyclic_state(self, state: list[float]) -> None:
        """Carry on after a compiled cycle packed the RPDO1 and took TPDO1s as this class does."""
        n = len(self.CYCLIC_STATE)
        due = state[3]
        self._syncs_since_tpdo = int(state[2])
        self._tpdo_due_s = None if math.isnan(due) else due
        self.statusword = int(state[4])
        self.torque_actual_permille = int(state[5])
        self.current_actual_permille = int(state[6])
        self.tpdo_count = int(state[7])
        self.internal_limit = state[8] != 0.0
        self.internal_limit_tpdos = int(state[9])
        self._tpdos_since_enable = int(state[10])
        self._cycles_packed = int(state[11])
        self._recent_targets = [int(v) for v in state[n : n + _TARGET_HISTORY]]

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
        k = self._cycles_packed
        self._recent_targets[k % _TARGET_HISTORY] = torque
        self._cycles_packed = k + 1
        return clamped

    # --- SDO helpers (bringup.SdoAccess) -------------------------------------
    def sdo_write(
        self, index: int, subindex: int, fmt: struct.Struct, value: int, hint: str | None = None
    ) -> None:
        """Write an object (see :func:`drivers.cia402.sdo.sdo_write`).

        Raises
        ------
        AmplifierTimeoutError, AmplifierSdoAbortError, BusError
        """
        with self._sdo_guard():
            sdo_write(self.node, index, subindex, fmt, value, self._config.sdo_timeout_s, hint)

    def sdo_read(self, index: int, subindex: int, fmt: struct.Struct) -> int:
        """Read an object (see :func:`drivers.cia402.sdo.sdo_read`).

        Raises
        ------
        AmplifierTimeoutError, AmplifierSdoAbortError, BusError
        """
        with self._sdo_guard():
            return sdo_read(self.node, index, subindex, fmt, self._config.sdo_timeout_s)

    def sdo_read_optional(self, index: int, subindex: int, fmt: struct.Struct) -> int | None:
        """Read an object that may not exist (None then).

        Raises
        ------
        AmplifierTimeoutError, AmplifierSdoAbortError, BusError
        """
        with self._sdo_guard():
            return sdo_read_optional(self.node, index, subindex, fmt, self._config.sdo_timeout_s)

    def _nmt(self, state: str) -> None:
        nmt_command(self.node, state)

    # --- bring-up -----------------------------------------------------------
    def discover(self) -> DriveDictionary:
        """Read what the drive has, changing nothing (see :func:`drivers.cia402.bringup.discover`).

        Raises
        ------
        AmplifierTimeoutError, AmplifierSdoAbortError, BusError
        """
        self.found = bringup.discover(self)
        return self.found

    def configure(self) -> TorqueScaling:
        """NMT pre-operational, then the bring-up of :mod:`drivers.cia402.bringup`.

        Discovers the drive, refuses one that is not CiA 402 or has no CST,
        sets 0x6060 = 10, the SYNC COB-ID (only if it differs), the cycle
        (0x1006 / 0x60C2), the master watch (0x1016 or node guarding, 0x1017,
        0x6007), RPDO1 (controlword, target torque; transmission type 1; its
        deadline 0x1400:5 where it exists) and TPDO1 (statusword, and torque /
        current actual where they exist; every N SYNCs), then builds and
        cross-checks :attr:`scaling` on the axis' torque basis.

        Returns
        -------
        TorqueScaling

        Raises
        ------
        AmplifierTimeoutError
            The drive does not answer an SDO.
        AmplifierConfigError
            The drive is not a CST-capable CiA 402 drive, refuses the cycle or
            another write (:class:`~drivers.errors.AmplifierSdoAbortError`: node,
            object, value, abort code and hint), its motor data do not fit
            the axis' torque basis, or its limits (0x6072, 0x6073) cannot make
            the rig's ``current_limit_A``.
        BusError
            A frame cannot be sent.
        """
        cfg = self._config
        nid = self.node_id
        self.scaling = None
        self._nmt("PRE-OPERATIONAL")
        found = self.discover()
        bringup.check_drive(found, nid)
        notes = [f"device type 0x{found.device_type:08X}, vendor 0x{found.identity.vendor_id:08X}"]
        bringup.check_mode(self)
        bringup.configure_sync_cob_id(self, found)
        notes.append(bringup.configure_cycle(self, found, cfg.cycle_period_s))
        self.guarded, watch = bringup.configure_supervision(self, found, cfg)
        notes.append(watch)
        deadline_ms = round(cfg.command_timeout_s * 1000) if found.rpdo_deadline else None
        rpdo_cob = bringup.configure_pdo(
            self, PdoSetup(0x1400, 0x1600, 1, _RPDO1_MAPPING, deadline_ms or None)
        )
        tpdo_entries = [_STATUSWORD_ENTRY]
        self._torque_at = self._current_at = 0
        if found.torque_actual:
            self._torque_at = len(tpdo_entries)
            tpdo_entries.append(_TORQUE_ACTUAL_ENTRY)
        if found.current_actual:
            self._current_at = len(tpdo_entries)
            tpdo_entries.append(_CURRENT_ACTUAL_ENTRY)
        tpdo_cob = bringup.configure_pdo(
            self, PdoSetup(0x1800, 0x1A00, cfg.tpdo_every_n_sync, tuple(tpdo_entries))
        )
        self._tpdo_struct = struct.Struct("<H" + "h" * (len(tpdo_entries) - 1))
        self._use_pdo_ids(rpdo_cob, tpdo_cob)
        notes.append(f"RPDO1 0x{rpdo_cob:03X}, TPDO1 0x{tpdo_cob:03X} ({len(tpdo_entries)} objects)")
        scaling = build_scaling(self._axis, found.rated, cfg.scaling_tolerance)
        check_current_limit(self._axis, found.rated, scaling, cfg.current_limit_A)
        self.scaling = scaling
        notes.append(f"0x6071 basis {self.scaling.basis.value}")
        self.current_unverified = unverified_current(self._axis, found.rated)
        if self.current_unverified:
            notes.append(self.current_unverified)
            logger.warning("node %d: %s", nid, self.current_unverified)
        self.setup_notes = notes
        return self.scaling

    @property
    def tpdo_cob_id(self) -> int:
        """The identifier TPDO1 is received on (the drive's own, from :meth:`configure` on)."""
        return self._tpdo_cob_id

    def _use_pdo_ids(self, rpdo_cob: int, tpdo_cob: int) -> None:
        """Send and listen on the identifiers the drive uses (its own, kept)."""
        self.rpdo.arbitration_id = rpdo_cob
        if tpdo_cob != self._tpdo_cob_id:
            with contextlib.suppress(KeyError, ValueError):
                self._network.unsubscribe(self._tpdo_cob_id, self._on_tpdo)
            self._tpdo_cob_id = tpdo_cob
            self._network.subscribe(tpdo_cob, self._on_tpdo)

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
        sw = self.sdo_read(0x6041, 0, U16)
        return sw, decode_state(sw)

    def _command(self, controlword: int) -> None:
        self.sdo_write(0x6040, 0, U16, controlword)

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
        AmplifierInFaultError
            The drive is in fault, or an EMCY is pending (:meth:`fault_reset`
            clears either; never called here).
        AmplifierFaultError
            The drive falls in fault during the sequence.
        AmplifierTimeoutError
            A state is not reached within ``config.state_timeout_s``, or no SDO answer.
        AmplifierConfigError, BusError
            As for any SDO access.
        """
        if self.emergency is not None:
            raise AmplifierInFaultError(
                f"node {self.node_id}: EMCY {self.emergency.text} pending; "
                "it needs a fault reset before it is enabled"
            )
        if self.scaling is None:
            raise AmplifierConfigError(f"node {self.node_id}: configure() before enable()")
        self._armed = False
        self._set_block((AmplifierFaultError, f"node {self.node_id}: enable() in progress"))
        RPDO1_STRUCT.pack_into(self.rpdo.data, 0, Controlword.SHUTDOWN, 0)
        self.sdo_write(0x6071, 0, I16, 0)
        sw, state = self.read_state()
        if state is DriveState.FAULT:
            raise AmplifierInFaultError(
                f"node {self.node_id}: in fault, statusword 0x{sw:04X}; "
                "it needs a fault reset before it is enabled"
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
        if not sw & SW_REMOTE:
            self._command(Controlword.DISABLE_VOLTAGE)
            raise AmplifierFaultError(
                f"node {self.node_id}: statusword 0x{sw:04X} has bit 9 (remote) = 0 after "
                "enabling: the drive does not take its controlword from the bus"
            )
        cfg = self._config
        self.statusword = sw
        self._syncs_since_tpdo = 0
        self._tpdo_due_s = None
        self._tpdos_since_enable = 0
        self._follow_grace_tpdo = -(-cfg.follow_grace_sync // cfg.tpdo_every_n_sync)
        self._actual_tpdos_left = -(-cfg.actual_check_sync // cfg.tpdo_every_n_sync)
        self._actual_mismatches = 0
        self._cycles_packed = 0
        self.internal_limit = False
        self.internal_limit_tpdos = 0
        self._set_block(None)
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

    def disable(self) -> int:
        """Zero torque and "disable voltage" by SDO; waits for "switch on disabled" (or "fault").

        Returns
        -------
        int
            The statusword read back (0x6041 by SDO) that shows it.

        Raises
        ------
        AmplifierTimeoutError, AmplifierFaultError, AmplifierConfigError, BusError
            As for the enable sequence.
        """
        self.disarm("disabled")
        self.sdo_write(0x6071, 0, I16, 0)
        self._command(Controlword.DISABLE_VOLTAGE)
        return self._wait_state(
            (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT), "controlword 0x00 (DISABLE_VOLTAGE)"
        )

    def disarm(self, why: str) -> None:
        """Block the cyclic path (with ``why`` as the reason) and set RPDO1 to
        "disable voltage, 0 torque"; a pending EMCY stays the reason. Never raises.
        """
        self._armed = False
        self.internal_limit = False
        RPDO1_STRUCT.pack_into(self.rpdo.data, 0, Controlword.DISABLE_VOLTAGE, 0)
        if self.emergency is None:
            self._set_block((AmplifierFaultError, f"node {self.node_id}: {why}"))

    def close(self) -> None:
        """Stop listening to this node's frames (does not touch the drive)."""
        self._armed = False
        self._set_block((AmplifierFaultError, f"node {self.node_id}: closed"))
        for cob_id, cb in (
            (self._tpdo_cob_id, self._on_tpdo),
            (EMCY_COB_BASE + self.node_id, self._on_emcy),
            (HEARTBEAT_COB_BASE + self.node_id, self._on_nmt_state),
        ):
            with contextlib.suppress(KeyError, ValueError):
                self._network.unsubscribe(cob_id, cb)
        self._network.nodes.pop(self.node_id, None)


__all__ = ["Cia402Drive"]
