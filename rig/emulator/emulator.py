"""The clocked device around the truth model: two CiA 402 drives and a STIM300.

One loop thread owns the bus, the drives and the model. Lockstep: each SYNC
applies the latched RPDOs, advances the plant by exactly one gyro sample and
writes the datagram. On the in-process transport in lockstep there is no loop
thread: the master's ``send`` runs the frame handler in the caller's thread
(under one lock), and a small timer thread keeps the heartbeat consumer and
injected faults going while the master sends nothing. Real time: the gyro free-runs on a monotonic clock with
drift-free deadlines ``start + k·T`` (a late sample is sent at once, a
stall of more than 20 periods is skipped and counted in ``overruns``); SYNC
only latches the currents. The same
model, drive and wire code run in both.
"""

from __future__ import annotations

import logging
import math
import queue
import select
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

import can
import canopen
import numpy as np

from drivers.cia402.codec import HEARTBEAT_COB_BASE, SYNC_COB_ID
from rig.emulator.config import DriveEmulation, EmulatorConfig, TimeMode, Transport, Wiring
from rig.emulator.drive import EmulatedDrive
from rig.emulator.faults import FaultKind, FaultSpec
from rig.emulator.gyro import GyroLine
from rig.emulator.inproc import InProcessLink
from rig.emulator.plant import DiscreteTruth, PlantState
from rig.emulator.profiles import profile_named
from rig.emulator.slcan import SlcanAdapter
from rig.emulator.strict_drive import StrictDrive

__all__ = ["Axis", "Emulator"]

logger = logging.getLogger(__name__)

Axis = str  # "az" or "el"
Drive = EmulatedDrive | StrictDrive

#: Real time: the plant step and the datagram's encoding start this long
#: before its deadline, so that only the write happens on it (the step took
#: 70 µs, 180 µs at p99, on a 2-core VM); frames arriving later apply to the
#: next sample, as they would on a bus whose SYNC came too late.
_PREPARE_LEAD_S = 200e-6

# Housekeeping period of the synchronous in-process mode when the master is
# quiet: well inside any heartbeat consumer time (0.2 s by default).
_HOUSEKEEPING_PERIOD_S = 0.005


class _Network(canopen.Network):
    """A canopen network whose transmissions can be silenced (fault injection)."""

    silent = False

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if not self.silent:
            super().send_message(can_id, data, remote)


class Emulator:
    """The gimbal, its two amplifiers and its gyro, on the other side of the wire.

    Parameters
    ----------
    config : see :class:`~rig.emulator.config.EmulatorConfig`
    bus : an open python-can bus to serve on (overrides ``config.transport``;
        the emulator does not shut it down)

    Raises
    ------
    ValueError
        A fault the transport cannot inject (see :meth:`EmulatorConfig.check_faults`).

    Use as a context manager, or :meth:`start` / :meth:`stop`. The endpoints
    the master opens are :attr:`can_endpoint` and :attr:`gyro_port`; on the
    in-process transport they are the objects of :attr:`link`
    (``link.master``, ``link.serial``).
    """

    def __init__(self, config: EmulatorConfig | None = None, bus: can.BusABC | None = None) -> None:
        self.config = cfg = config if config is not None else EmulatorConfig()
        cfg.check_faults()
        self._own_bus = bus is None
        self._slcan: SlcanAdapter | None = None
        self.link: InProcessLink | None = None
        if bus is not None:
            self.bus = bus
            self.can_endpoint = {"interface": "injected", "channel": str(bus.channel_info)}
        elif cfg.transport is Transport.SLCAN:
            channel = f"gimbal-rig-slcan-{id(self):x}"
            self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
            self._slcan = SlcanAdapter(channel)
            self.can_endpoint = {"interface": "slcan", "channel": self._slcan.path}
        elif cfg.transport is Transport.IN_PROCESS:
            self.link = InProcessLink(f"gimbal-rig-{id(self):x}")
            self._own_bus = False  # the link shuts its device end down
            self.bus = self.link.device
            self.can_endpoint = {"interface": "in-process", "channel": self.link.name}
        else:
            c = cfg.can
            kwargs: dict[str, Any] = {} if c.interface == "virtual" else {"bitrate": c.bitrate}
            self.bus = can.Bus(
                interface=c.interface, channel=c.channel, ignore_config=True, **kwargs
            )
            self.can_endpoint = {"interface": c.interface, "channel": c.channel}
        self.network = _Network(self.bus)
        self.az: Drive = self._make_drive(cfg.az, cfg.truth.az.K_a)
        self.el: Drive = self._make_drive(cfg.el, cfg.truth.el.K_a)
        self._drives: dict[int, Drive] = {cfg.az.node_id: self.az, cfg.el.node_id: self.el}
        # RPDO1 routes: the lenient drives' are taken without the lock in the
        # synchronous mode (see _serve); the strict drives' go through the
        # locked path with the frame's timestamp, and follow their COB-IDs.
        self._rpdo: dict[int, EmulatedDrive] = {
            d.rpdo_cob_id: d for d in (self.az, self.el) if isinstance(d, EmulatedDrive)
        }
        self._strict = tuple(d for d in (self.az, self.el) if isinstance(d, StrictDrive))
        self._rpdo_strict: dict[int, StrictDrive] = {}
        self._route_strict()
        self.model = DiscreteTruth(cfg.truth, cfg.gyro_period_s, cfg.substeps)
        self._plant = self.model.stepper()  # stepped in place, one product per sample
        self._rng = np.random.default_rng(cfg.seed)
        self._noisy = bool(np.any(self.model.noise_std_rad_s > 0))
        self._miswired = cfg.wiring is not Wiring.NORMAL
        self.gyro = GyroLine(cfg.gyro, None if self.link is None else self.link.serial)
        self._synchronous = self.link is not None and cfg.time_mode is TimeMode.LOCKSTEP
        self._lockstep = cfg.time_mode is TimeMode.LOCKSTEP
        self._lock = threading.Lock()  # the synchronous mode's callers are several threads
        self._last_rate = (0.0, 0.0)
        self.overruns = 0
        self._calls: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._stopping = False  # _stop as a plain bool for the per-frame check
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.gyro_times_s: list[float] | None = None  # set to [] to record emission times
        self.heartbeat_times_s: list[float] | None = None  # set to [] to record the master's heartbeats
        # Fault injection on the sample clock: sample n counts from the master's first SYNC.
        period = cfg.gyro_period_s
        self._faults: list[tuple[int, FaultSpec]] = sorted(
            ((f.sample_index(period), f) for f in cfg.faults), key=lambda item: item[0]
        )
        self._next_fault: float = self._faults[0][0] if self._faults else math.inf
        self._clock_k = 0  # the emulator's sample clock (lockstep: samples advanced; real time: deadlines)
        self._first_sync_k: int | None = None
        #: what the injected faults did: one entry per fault (text, sample, monotonic time)
        self.fault_log: list[dict[str, object]] = []
        #: monotonic time at which both drives' currents were zero after the first fault (None: not yet)
        self.torque_zero_at_s: float | None = None
        self._heartbeat_grace_until = 0.0

    def _make_drive(self, axis: DriveEmulation, truth_K_a: float) -> Drive:
        profile = profile_named(self.config.drive_profile)
        if profile is None:
            return EmulatedDrive(self.network, axis, self.config.master_node_id, truth_K_a)
        return StrictDrive(self.network, axis.node_id, profile, truth_K_a, self.config.sample_period_s)

    def _route_strict(self) -> None:
        self._rpdo_strict = {d.rpdo_cob_id: d for d in self._strict}

    @property
    def state(self) -> PlantState:
        """The plant's state after the samples stepped so far (a snapshot)."""
        return self._plant.state()

    @property
    def last_rate_rad_s(self) -> np.ndarray:
        """The gyro rates (az, el) of the last sample [rad/s]."""
        return np.array(self._last_rate)

    # --- endpoints ------------------------------------------------------------
    @property
    def gyro_port(self) -> str:
        """The tty the gyro driver opens."""
        return self.gyro.path

    # --- life cycle -------------------------------------------------------------
    def start(self) -> Emulator:
        """Boot the drives (NMT boot-up, pre-operational) and start the loop thread."""
        if self._thread is not None:
            return self
        if self._slcan is not None:
            # Real time serves the pty from the clock's own thread (see _run_realtime).
            self._slcan.start(threads=self.config.time_mode is not TimeMode.REALTIME)
        for d in (self.az, self.el):
            d.boot()
        if self._synchronous:
            assert self.link is not None
            self.link.device.set_handler(self._serve)
            run = self._run_housekeeping
        elif self.config.time_mode is TimeMode.REALTIME:
            run = self._run_realtime
        else:
            run = self._run_lockstep
        self._thread = threading.Thread(target=self._guard(run), name="emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the loop, the heartbeats and the adapter; close the pty and our bus."""
        self._stopping = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for d in (self.az, self.el):
            d.stop_heartbeat()
        if self._slcan is not None:
            self._slcan.stop()
        self.gyro.close()
        if self.link is not None:
            with self._lock:  # a frame being handled in another thread finishes first
                self.link.close()
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        """True while the loop thread (synchronous mode: the housekeeping timer) runs."""
        return self._thread is not None and self._thread.is_alive()

    def _guard(self, run: Callable[[], None]) -> Callable[[], None]:
        def target() -> None:
            try:
                run()
            except BaseException as exc:  # recorded for the owner; the thread must not die silently
                self.error = exc
                logger.exception("emulator loop failed")

        return target

    # --- fault injection (any thread) -------------------------------------------
    def drop_datagrams(self, n: int) -> None:
        """Skip the next ``n`` gyro datagrams (the driver sees a counter gap)."""
        self.gyro.drop(n)

    def corrupt_datagrams(self, n: int) -> None:
        """Corrupt one byte in each of the next ``n`` datagrams (CRC errors)."""
        self.gyro.corrupt(n)

    def stop_gyro(self) -> None:
        """The gyro goes quiet (the driver times out)."""
        self.gyro.stopped = True

    def resume_gyro(self) -> None:
        """The gyro sends again."""
        self.gyro.stopped = False

    def set_gyro_status(self, status: int) -> None:
        """The status byte of the following datagrams (0 = OK)."""
        self.gyro.status = status

    def inject_drive_fault(self, axis: Axis, error_code: int = 0x5000, emcy: bool = True) -> None:
        """Put a drive in FAULT (zero current), with an EMCY unless ``emcy`` is False."""
        drive = self._axis(axis)
        self._calls.put(lambda: drive.fault(error_code, emcy=emcy))

    def inject_emcy(self, axis: Axis, error_code: int = 0x4210, vendor: bytes = b"") -> None:
        """Send an EMCY from a drive without changing its state."""
        drive = self._axis(axis)
        self._calls.put(lambda: drive.send_emcy(error_code, vendor=vendor))

    def set_bus_silent(self, silent: bool) -> None:
        """The drives stop (or resume) transmitting anything: TPDO, SDO, EMCY, heartbeat."""
        self._calls.put(lambda: self._set_silent(silent))

    def _set_silent(self, silent: bool) -> None:
        self.network.silent = silent
        for d in (self.az, self.el):
            if silent:
                d.stop_heartbeat()
            else:
                d.restart_heartbeat()

    def inject_reboot(self, axis: Axis) -> None:
        """The drive reboots (a power glitch): defaults back, boot-up frame, pre-operational."""
        drive = self._axis(axis)
        self._calls.put(drive.reboot)

    def _axis(self, axis: Axis) -> Drive:
        if axis == "az":
            return self.az
        if axis == "el":
            return self.el
        raise ValueError(f"axis must be 'az' or 'el', got {axis!r}")

    # --- the loop -----------------------------------------------------------------
    def process_message(self, msg: can.Message) -> None:
        """Handle one received frame (the loop calls this; public for benchmarks)."""
        can_id = msg.arbitration_id
        if can_id == SYNC_COB_ID:
            self._on_sync((msg.timestamp or time.time()) if self._strict else 0.0)
            if self._lockstep:
                self.advance()
            return
        drive = self._rpdo.get(can_id)
        if drive is not None:
            drive.on_rpdo(msg.data)
            return
        strict = self._rpdo_strict.get(can_id)
        if strict is not None:
            strict.on_rpdo(msg.data, msg.timestamp or time.time())
            return
        if can_id & 0x780 == HEARTBEAT_COB_BASE:
            now = msg.timestamp or time.time()
            node = can_id - HEARTBEAT_COB_BASE
            if msg.is_remote_frame:  # node guarding request
                guarded = self._drives.get(node)
                answer = guarded.on_guard_request(now) if guarded is not None else None
                if answer is not None and not self.network.silent:
                    self.bus.send(can.Message(arbitration_id=can_id, data=answer, is_extended_id=False))
                return
            if self.heartbeat_times_s is not None and node == self.config.master_node_id:
                self.heartbeat_times_s.append(time.monotonic())  # the master's clock, for --events-out
            for d in (self.az, self.el):
                if d.heartbeat_master == node:
                    d.on_master_heartbeat(now)
            return
        self.network.notify(can_id, msg.data, msg.timestamp)
        if self._strict:
            self._route_strict()  # an SDO may have changed a COB-ID

    def _on_sync(self, t: float) -> None:
        if self._first_sync_k is None:
            self._first_sync_k = self._clock_k  # sample 0 of the fault schedule is the next one
        for d in (self.az, self.el):
            tpdo = d.on_sync(t)
            if tpdo is not None and not self.network.silent:
                self.bus.send(
                    can.Message(arbitration_id=d.tpdo_cob_id, data=tpdo, is_extended_id=False)
                )

    def advance(self) -> None:
        """Advance the plant by one gyro sample and write its datagram (lockstep).

        A datagram dropped or corrupted on the line is followed at once by the
        next sample's (up to 256): the master sees the counter gap or the CRC
        errors, not a silence it would wait out for a SYNC nobody sends.
        """
        gyro = self.gyro
        for _ in range(256):
            self._sample_due()
            rate_az, rate_el = self._step_plant()
            gyro.emit(rate_az, rate_el)
            if self.gyro_times_s is not None:
                self.gyro_times_s.append(time.monotonic())
            self._clock_k += 1
            if gyro.last_valid or gyro.stopped:
                break

    # --- injected faults (the loop thread) -------------------------------------
    def _sample_due(self) -> None:
        """Before sample ``_clock_k``: the faults due at it, and the zero-torque watch."""
        first = self._first_sync_k
        if first is None:
            return
        if self._clock_k - first >= self._next_fault:
            self._apply_faults(self._clock_k - first)
        if self.fault_log and self.torque_zero_at_s is None:
            self._watch_torque()

    def _watch_torque(self) -> None:
        if self.az.current_ref_A == 0.0 and self.el.current_ref_A == 0.0:
            self.torque_zero_at_s = time.monotonic()

    def _apply_faults(self, n: int) -> None:
        while self._faults and self._faults[0][0] <= n:
            _, fault = self._faults.pop(0)
            self.fault_log.append({"fault": fault.text, "sample": n, "time_s": time.monotonic()})
            logger.info("injecting fault %s at sample %d", fault.text, n)
            self._inject(fault)
        self._next_fault = self._faults[0][0] if self._faults else math.inf

    def _inject(self, fault: FaultSpec) -> None:
        kind, value = fault.kind, fault.value
        if kind is FaultKind.GYRO_CORRUPT:
            self.gyro.corrupt(int(value or 1))
        elif kind is FaultKind.GYRO_DROP:
            self.gyro.drop(int(value or 1))
        elif kind is FaultKind.GYRO_STOP:
            self.gyro.stopped = True
        elif kind is FaultKind.GYRO_STATUS:
            self.gyro.status = int(value or 0)
        elif kind is FaultKind.BUS_SILENCE:
            self._set_silent(True)
        elif kind is FaultKind.ADAPTER_LOSS:
            if self._slcan is not None:
                self._slcan.lose()
        elif kind is FaultKind.STALL:
            time.sleep(float(value or 0.0))  # everything waits: frames, gyro, heartbeat consumer
            # the master's heartbeats that queued up meanwhile are taken in
            # before the consumer looks again: the drive stalled, not the master
            self._heartbeat_grace_until = time.monotonic() + 4 * _HOUSEKEEPING_PERIOD_S
        elif kind is FaultKind.DRIVE_FAULT:
            self._axis(str(value)).fault(0x5000, emcy=True)
        elif kind is FaultKind.EMCY:
            self._axis(str(value)).send_emcy(fault.code)

    def _step_plant(self) -> tuple[float, float]:
        """One gyro sample of the plant at the latched currents; the rates (az, el) [rad/s]."""
        noise = None
        if self._noisy:
            noise = self._rng.standard_normal(2) * self.model.noise_std_rad_s
        i_az, i_el = self.az.current_ref_A, self.el.current_ref_A
        if self._miswired:
            i_az, i_el = self._motor_currents(i_az, i_el)
        rate = self._plant.step(i_az, i_el, noise)
        self._last_rate = rate
        return rate

    def _motor_currents(self, i_az_A: float, i_el_A: float) -> tuple[float, float]:
        """The drives' currents (az node, el node) as the motors (az, el) get them, per the wiring."""
        w = self.config.wiring
        if w is Wiring.SWAPPED:
            return i_el_A, i_az_A
        if w is Wiring.AZ_REVERSED:
            return -i_az_A, i_el_A
        if w is Wiring.EL_REVERSED:
            return i_az_A, -i_el_A
        return i_az_A, i_el_A

    def _housekeeping(self) -> None:
        self._run_calls()
        self._check_heartbeats()
        if self.fault_log and self.torque_zero_at_s is None:
            self._watch_torque()

    def _run_calls(self) -> None:
        calls = self._calls
        while not calls.empty():  # one consumer at a time: no race between empty and get
            calls.get_nowait()()

    def _check_heartbeats(self) -> None:
        if time.monotonic() < self._heartbeat_grace_until:
            return
        now = time.time()  # the frames' timestamps are on this clock
        for d in (self.az, self.el):
            d.check_heartbeat(now)

    def _serve(self, msg: can.Message) -> None:
        """Synchronous lockstep: handle a frame in the sender's thread.

        Injected calls are run at every SYNC, so an injection takes effect at
        the next cycle whatever the scheduler does; the heartbeat consumer is
        the timer thread's (see :meth:`_run_housekeeping`).
        An exception is recorded as the loop thread's would be, and the
        emulator stops answering (a dead device, not a bus error of the master).
        """
        can_id = msg.arbitration_id
        drive = self._rpdo.get(can_id)
        if drive is not None:
            # No lock: the latch is one attribute write that only SYNC reads
            # (EmulatedDrive.on_rpdo), and the lock is taken once per cycle, at SYNC.
            if self.error is None and not self._stopping:
                try:
                    drive.on_rpdo(msg.data)
                except Exception as exc:
                    self.error = exc
                    logger.exception("emulator frame handler failed")
            return
        if can_id != SYNC_COB_ID:
            # the sender's frame is ours for the call only: keep a copy of the
            # rare ones (SDO, NMT, heartbeat); SYNC and RPDO1 are used at once
            msg = self.link.master.copy_frame(msg) if self.link is not None else msg
        # The lock: the housekeeping timer and the master's heartbeat thread
        # call in here too, besides the loop.
        with self._lock:
            if self.error is not None or self._stopping:
                return
            try:
                if can_id == SYNC_COB_ID:
                    self._run_calls()
                    self._on_sync(time.time() if self._strict else 0.0)
                    self.advance()  # synchronous mode is lockstep
                else:
                    self.process_message(msg)
            except Exception as exc:
                self.error = exc
                logger.exception("emulator frame handler failed")

    def _run_housekeeping(self) -> None:
        """Synchronous lockstep: the heartbeat consumer, and injected calls while the master is quiet.

        The emulated drives share the process, and its GIL, with the master: a
        stall of the whole process (a long garbage collection, the machine
        busy) also holds back the master's heartbeat thread, which a real
        drive would not see as silence of a master still sending SYNCs. So
        the consumer is checked here, not at SYNC, and not in the round
        right after this thread was itself held back, so that a heartbeat
        that was due during the stall can be sent first.
        """
        period = _HOUSEKEEPING_PERIOD_S
        clock = time.monotonic
        last = clock()
        while not self._stop.wait(period):
            now = clock()
            stalled = now - last > 4 * period
            last = now
            with self._lock:
                if self.error is None:
                    self._run_calls()
                    if not stalled:
                        self._check_heartbeats()
                    if self.fault_log and self.torque_zero_at_s is None:
                        self._watch_torque()

    def _run_lockstep(self) -> None:
        recv = self.bus.recv
        while not self._stop.is_set():
            msg = recv(0.01)
            if msg is not None:
                self.process_message(msg)
            self._housekeeping()

    def _run_realtime(self) -> None:
        """Free-running gyro clock: datagram k at start + k·T (no accumulated drift).

        Frames are waited for until ``realtime_spin_s`` before each deadline;
        the rest is a busy wait (a sleep wakes tens to hundreds of µs late on
        a general-purpose kernel) that keeps polling until
        ``_PREPARE_LEAD_S`` before it; then the plant steps and the datagram
        is encoded, and only its write waits for the deadline. With SLCAN this
        thread serves the pty itself: no bridge thread competes with the
        clock for the GIL or the core.
        """
        T = self.config.gyro_period_s
        spin_s = self.config.realtime_spin_s
        recv = self.bus.recv
        process = self.process_message
        clock = time.monotonic
        slcan = self._slcan
        fds = [slcan.fileno()] if slcan is not None else []
        gyro = self.gyro
        times = self.gyro_times_s

        def poll() -> None:
            if slcan is not None:
                slcan.service()
            msg = recv(0.0)
            while msg is not None:
                process(msg)
                msg = recv(0.0)

        start = clock()
        k = 1
        while not self._stop.is_set():
            deadline = start + k * T
            self._clock_k = k  # the next datagram's sample (a SYNC meanwhile makes it sample 0)
            while True:
                remaining = deadline - clock() - spin_s
                if remaining <= 0.0:
                    break
                if slcan is not None:
                    select.select(fds, [], [], remaining)
                    poll()
                else:
                    msg = recv(remaining)
                    if msg is not None:
                        process(msg)
            prepare_at = deadline - _PREPARE_LEAD_S
            while clock() < prepare_at:
                poll()
            self._sample_due()
            if slcan is not None and slcan.lost:  # unplugged: nothing to serve any more
                slcan, fds = None, []
            rate = self._step_plant()
            data = gyro.encode(rate[0], rate[1])
            while clock() < deadline:
                pass
            if times is not None:  # the write's time: stamped as it starts (a fast reader may decode before it ends)
                times.append(clock())
            if data is not None:
                gyro.write(data)
            k += 1
            late = clock() - (start + k * T)
            if late > 20 * T:  # a stall: skip (counted) rather than burst for long
                skipped = int(late // T) + 1
                self.overruns += skipped
                k += skipped
            poll()
            self._housekeeping()
