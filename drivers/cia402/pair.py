"""The two axes' current amplifiers on one injected bus (``drivers.roles.CurrentAmplifiers``)."""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from typing import NamedTuple

import can
import canopen

from drivers.cia402.bringup import check_pdo_ids
from drivers.cia402.codec import (
    HEARTBEAT_COB_BASE,
    NMT_OPERATIONAL,
    SYNC_COB_ID,
    DriveState,
    decode_state,
)
from drivers.cia402.config import AmplifierConfig
from drivers.cia402.cyclic import (
    CyclicLink,
    CyclicTrace,
    FrameTrace,
    GenericCyclic,
    SlcanCyclic,
    TracedLink,
    cyclic_link,
)
from drivers.cia402.drive import Cia402Drive, DriveCycleParameters
from drivers.cia402.offcycle import OffCycleRecorder, SharedFrameTrace
from drivers.cia402.slcan import SlcanBus
from drivers.errors import AmplifierConfigError, AmplifierError, BusError
from drivers.roles import DriveStop, StopReport

logger = logging.getLogger(__name__)

#: How long the notifier thread blocks in one receive, and so how long
#: stopping it at the start of the cyclic phase may take.
_NOTIFIER_POLL_S = 0.01
#: After enable(), the background heartbeat hands over to the cyclic path; if
#: no cycle comes within this time it stops anyway (the drives then time out).
#: The loop's start (a collection of the whole heap, stale gyro input dropped)
#: took over a second on a loaded machine; the drives hold zero torque meanwhile.
HANDOVER_S = 5.0
#: The states a disable is confirmed by: the power stage off.
_NO_TORQUE = (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT)
#: How often the background heartbeat looks whether the cycle still runs: after
#: a stall it sends at most one more heartbeat, within this time.
WATCH_PERIOD_S = 0.01


class PairCycleParameters(NamedTuple):
    """The pair's cyclic path for a compiled cycle (:meth:`CurrentAmplifierPair.cyclic_parameters`).

    Sending: both drives' RPDO1 data hex-encoded into ``text`` at ``slots``
    (az, el), then one write of its first ``n_plain`` bytes, or all of it on
    a heartbeat cycle (every ``hb_every``-th); a rest or an error goes to
    ``write_rest(written, heartbeat, errno)``. Receiving: ``fd`` read under
    ``rx_lock``; acknowledgements and identifiers not in ``subscribers`` are
    skipped, a drive's bookkeeping TPDO1 taken; what is not handled goes to
    ``unread`` and the pair's :meth:`~CurrentAmplifierPair.receive` runs.
    In a traced run what is sent and taken goes into the trace as the traced
    link records it.
    """

    az: DriveCycleParameters
    el: DriveCycleParameters
    fd: int
    text: bytearray
    slots: tuple[int, ...]
    n_plain: int
    hb_every: int
    subscribers: Mapping[int, object]
    rx_lock: object
    unread: Callable[[bytes], None]
    write_rest: Callable[[int, bool, int], None]
    #: a traced run (else None): the frames sent and the TPDO1s taken, into the trace's ring
    trace: CyclicTrace | None = None
    #: ``(owner, countdown, heartbeats)``: the attributes of ``owner`` that the
    #: pair's heartbeat watch reads from its own thread, to be kept up to date
    #: each cycle (the countdown to the next heartbeat, the heartbeats sent)
    live: tuple[object, str, str] | None = None


class _StandardFramesOnly(can.Listener):
    """canopen's listener, handed 11-bit frames only.

    canopen dispatches by the identifier's number alone (it drops remote and
    error frames, not 29-bit ones): another protocol's 29-bit frame numbered
    0x081 or 0x581 on a shared bus (J1939 is the common one) would be taken
    for a drive's EMCY or SDO answer. The cyclic path drops them itself.
    """

    def __init__(self, inner: can.Listener) -> None:
        self._inner = inner

    def on_message_received(self, msg: can.Message) -> None:
        if not msg.is_extended_id:
            self._inner.on_message_received(msg)

    def stop(self) -> None:
        self._inner.stop()


class _StopOnError(can.Listener):
    """Ends the notifier's thread at the bus's first receive error (a dead adapter).

    python-can's notifier otherwise either re-raises in its thread (a
    traceback on stderr) or, when a listener handles the error, goes on
    receiving, which on a bus that fails at once is a busy loop at the
    session's real-time priority. The error stays in ``notifier.exception``:
    canopen's next send raises it (``Network.check``), so an SDO fails at once.
    """

    def __init__(self) -> None:
        self.notifier: can.Notifier | None = None

    def on_message_received(self, msg: can.Message) -> None:
        pass

    def on_error(self, exc: Exception) -> None:
        logger.warning("CAN reception stopped: %s", exc)
        if self.notifier is not None:
            self.notifier.stop(timeout=0.0)  # from its own thread: sets the flag, joins nothing


class CurrentAmplifierPair:
    """Azimuth and elevation CiA 402 drives driven cyclically on one bus.

    The bus is injected and stays the caller's: :meth:`close` stops the
    notifier and the heartbeat but does not shut the bus down.

    Reception has two phases. For set-up and shut-down (NMT, SDO) a notifier
    thread dispatches what arrives. Once :meth:`enable` has brought the
    drives up, the cyclic phase begins: the notifier is stopped and the
    cyclic path's :meth:`receive` is the bus's only reader, until
    :meth:`disable` (or another non-cyclic call) starts it again. A notifier
    woken by every TPDO took the GIL, and the bus's receive lock, from the
    real-time loop at random points of its cycle (2 kHz over SLCAN: latency
    p99 230 µs with it, 160 µs without; ``benchmarks/bench_loop.py``).

    Supervision is tied to the cyclic path. In the cyclic phase the master's
    heartbeat (and the node-guarding requests to drives that have no
    heartbeat consumer) is one more frame of :meth:`send_currents`, every
    ``round(master_heartbeat_period_s / cycle_period_s)`` cycles. A
    background thread looks every :data:`WATCH_PERIOD_S`: outside the cyclic
    phase (bring-up, shut-down) it produces the heartbeat every period; in
    it, it sends one when a period has passed without one and cycles ran
    since its last look (so that a loop slower than its nominal rate, a test
    stepping by hand or a loaded machine's lockstep run, keeps its drives).
    When the cycle stalls, at most one more heartbeat goes out, within
    :data:`WATCH_PERIOD_S`: each drive's consumer (or life
    guarding) takes the torque away at most ``heartbeat_consumer_timeout_s +
    WATCH_PERIOD_S`` after the last cycle, and a drive with an
    RPDO deadline ``command_timeout_s`` after it. If no cycle comes after
    :meth:`enable`, the thread stops after :data:`HANDOVER_S`.

    Parameters
    ----------
    bus : an open python-can bus (see :func:`drivers.cia402.bus.open_bus`)
    config : node ids, gains and timing
    trace : where every frame is copied (the run's CAN trace), from the
        first one the notifier takes in; see :meth:`record_frames`

    Attributes
    ----------
    az, el : the two :class:`Cia402Drive`
    network : the ``canopen.Network`` on the bus
    clamped_az, clamped_el : whether the last :meth:`send_currents` clamped
        (never at the drive's own limit: the bring-up refuses a drive that
        cannot make the rig's ``current_limit_A``)

    The drives' own current limiting (statusword bit 11, "internal limit
    active", from each TPDO1) is ``az.internal_limit`` / ``el.internal_limit``
    (the latest TPDO1's) and :attr:`internal_limit_tpdos` (counted since
    :meth:`enable`).
    """

    def __init__(self, bus: can.BusABC, config: AmplifierConfig, trace: SharedFrameTrace | None = None) -> None:
        self._bus = bus
        self._trace: FrameTrace | None = None
        self._offcycle: OffCycleRecorder | None = None
        self._config = config
        self._channel = str(getattr(bus, "channel_info", bus))
        self.network = canopen.Network(bus)
        self._closed = False
        self._notifier: can.Notifier | None = None
        # Phase changes and SDO exchanges exclude each other: an SDO from
        # another thread (disable()) keeps the notifier running until its answer is in.
        self._reception_lock = threading.RLock()
        # Any SDO of a drive (the pair's or a caller's own) restarts the notifier.
        self.az = Cia402Drive(self.network, config.az, config, self._sdo_in_background)
        self.el = Cia402Drive(self.network, config.el, config, self._sdo_in_background)
        self.record_frames(trace)
        self._receive_in_background()
        self._sync = can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False)
        self._heartbeat_msg = can.Message(
            arbitration_id=HEARTBEAT_COB_BASE + config.master_node_id,
            data=bytes([NMT_OPERATIONAL]),
            is_extended_id=False,
        )
        self._heartbeat: threading.Thread | None = None
        self._heartbeat_stop = threading.Event()
        self._heartbeat_error: str | None = None
        # the cyclic path's heartbeat: every N cycles (the first cycle sends one)
        self._hb_every = max(1, round(config.master_heartbeat_period_s / config.cycle_period_s))
        self._hb_countdown = 1
        self._cyclic_heartbeats = 0  # heartbeats the cyclic path sent (the thread watches it)
        self._heartbeats_at_enable = 0
        self._enabled_at: float | None = None  # set while in the cyclic phase
        self._frames: tuple[can.Message, ...] = (self.az.rpdo, self.el.rpdo, self._sync)
        self._frames_hb: tuple[can.Message, ...] = (*self._frames, self._heartbeat_msg)
        # The cyclic frames on this bus's transport (drivers.cia402.cyclic):
        # built when the cyclic phase begins, once the drives' COB-IDs are known.
        self._link: CyclicLink = GenericCyclic(
            bus, self._frames, self._frames_hb[3:], self.network.notify, self.network.subscribers
        )
        self.clamped_az = False
        self.clamped_el = False
        self._stop_report: StopReport | None = None  # the last disable's, until the next enable

    def record_frames(self, trace: SharedFrameTrace | None) -> None:
        """Copy every frame into ``trace`` (the run's CAN trace); None: no more.

        From now on, what canopen sends (SDO, NMT, the scan's requests), what
        the pair sends itself (the master heartbeat and guarding requests in
        the background, the disable frames) and whatever the notifier takes in
        go to ``trace.record_shared`` (:mod:`drivers.cia402.offcycle`); from the
        next :meth:`enable` on, the cyclic phase's frames (sent, and those
        handed on) go to ``trace.record`` from the cycle's thread. A frame is
        recorded once: the cyclic path neither uses canopen's send nor the
        notifier.
        """
        with self._reception_lock:
            running = self._notifier is not None
            self._stop_notifier()  # restarted below with the recorder first among its listeners
            self.network.__dict__.pop("send_message", None)
            self._trace = trace
            self._offcycle = None if trace is None else OffCycleRecorder(trace)
            if self._offcycle is not None:
                # an attribute of this network only; canopen's objects call it through the network
                wrapped = self._offcycle.send_message(self.network.send_message)
                self.network.send_message = wrapped  # type: ignore[method-assign]
            if running:
                self._receive_in_background()

    @property
    def internal_limit_tpdos(self) -> tuple[int, int]:
        """TPDO1 frames of (az, el) since :meth:`enable` whose statusword showed bit 11
        ("internal limit active": the drive limited its current itself)."""
        return self.az.internal_limit_tpdos, self.el.internal_limit_tpdos

    @property
    def config(self) -> AmplifierConfig:
        """The configuration the pair was made with."""
        return self._config

    def probe(self, node_id: int) -> Cia402Drive:
        """A drive object for another node on the bus (``scan``); :meth:`forget` it after.

        Raises
        ------
        AmplifierConfigError
            The node id is not in 1..127.
        """
        from drivers.cia402.config import DriveAxisConfig

        if not 1 <= node_id <= 127:
            raise AmplifierConfigError(f"node id must be in 1..127, got {node_id}")
        return Cia402Drive(self.network, DriveAxisConfig(node_id), self._config, self._sdo_in_background)

    def forget(self, drive: Cia402Drive) -> None:
        """Drop a drive made by :meth:`probe` (never one of the axes)."""
        if drive is not self.az and drive is not self.el:
            drive.close()

    def sdo_phase(self) -> contextlib.AbstractContextManager[None]:
        """A block in which the notifier dispatches what arrives (set-up traffic)."""
        return self._sdo_in_background()

    # --- reception ----------------------------------------------------------
    @contextlib.contextmanager
    def _sdo_in_background(self) -> Iterator[None]:
        """One SDO exchange: the notifier runs, and stays running until it is over."""
        with self._reception_lock:
            self._receive_in_background()
            yield

    def _receive_in_background(self) -> None:
        """Set-up and shut-down phase: a notifier thread dispatches what arrives."""
        if self._notifier is not None or self._closed:
            return
        with self._reception_lock:
            if self._notifier is None and not self._closed:
                stop_on_error = _StopOnError()
                # The bus is added (its thread started) only once the listener
                # knows the notifier: on a dead adapter the thread's first recv
                # fails at once, and at the session's SCHED_FIFO priority on its
                # CPU it never yields to this thread to be told which notifier to
                # stop; it spun until something else blocked it (up to 30 s).
                # the recorder ahead of canopen's listener: an answer is recorded
                # before the request it unblocks sends the next one
                first = [] if self._offcycle is None else [self._offcycle]
                canopens = [_StandardFramesOnly(listener) for listener in self.network.listeners]
                listeners = [*first, *canopens, stop_on_error]
                notifier = can.Notifier([], listeners, timeout=_NOTIFIER_POLL_S)
                stop_on_error.notifier = notifier
                notifier.add_bus(self._bus)
                self._notifier = notifier
                self.network.notifier = notifier

    def _receive_in_cycle(self) -> None:
        """Cyclic phase: stop the notifier; :meth:`receive` reads the bus from now on."""
        self._stop_notifier()

    def _stop_notifier(self) -> None:
        with self._reception_lock:
            notifier, self._notifier = self._notifier, None
            if notifier is not None:
                notifier.stop(timeout=1.0)
                self.network.notifier = None

    @property
    def cyclic(self) -> bool:
        """True in the cyclic phase (after :meth:`enable`, before :meth:`disable`)."""
        return self._notifier is None and not self._closed

    def _send(self, msg: can.Message) -> None:
        """A frame of the pair's own off the cycle (heartbeat, guarding, disable), recorded if traced.

        Raises
        ------
        can.CanError
            From the bus.
        """
        recorder = self._offcycle
        if recorder is None:
            self._bus.send(msg)
            return
        t = time.monotonic()
        self._bus.send(msg)
        recorder.sent(t, msg)

    # --- heartbeat -----------------------------------------------------------
    @property
    def heartbeat_running(self) -> bool:
        """True while the master's heartbeat is produced (background or cyclic)."""
        return self._heartbeat is not None

    def _guard_frames(self) -> tuple[can.Message, ...]:
        """Node-guarding requests (RTR on 0x700 + id) for the drives that need them."""
        return tuple(
            can.Message(
                arbitration_id=HEARTBEAT_COB_BASE + d.node_id, is_remote_frame=True, dlc=1,
                is_extended_id=False,
            )
            for d in (self.az, self.el)
            if d.guarded
        )  # fmt: skip

    def start_heartbeat(self) -> None:
        """Produce the master's heartbeat (0x700 + master id, 0x05) and the guarding
        requests: in the background now, from the cyclic path once it runs.

        Raises
        ------
        BusError
            The first heartbeat cannot be sent or the thread cannot be started.
        """
        if self._heartbeat is not None:
            return
        self._heartbeat_stop.clear()
        self._heartbeat_error = None
        # The first one now, in the caller's thread: a drive whose consumer starts
        # when it is configured (right after this) hears the master at once.
        try:
            self._send(self._heartbeat_msg)
        except can.CanError as exc:
            raise BusError(f"{self._channel}: master heartbeat not sent: {exc}") from exc
        thread = threading.Thread(target=self._background_heartbeat, name="master-heartbeat", daemon=True)
        self._heartbeat = thread
        try:
            thread.start()
        except RuntimeError as exc:
            self._heartbeat = None
            raise BusError(f"{self._channel}: cannot start the master heartbeat: {exc}") from exc

    def _background_heartbeat(self) -> None:
        period = self._config.master_heartbeat_period_s
        watch = min(WATCH_PERIOD_S, period)
        stop = self._heartbeat_stop
        clock = time.monotonic
        seen = (self._hb_countdown, self._cyclic_heartbeats)
        last_sent = clock()  # start_heartbeat sent the first one
        while not stop.wait(watch):
            now = clock()
            now_seen = (self._hb_countdown, self._cyclic_heartbeats)
            if now_seen[1] != seen[1]:
                last_sent = now  # the cyclic path sent one since the last look
            due = now - last_sent >= period and self._due_from_background(now_seen, seen)
            seen = now_seen
            if not due:
                continue
            last_sent = now
            try:
                send = self._send
                send(self._heartbeat_msg)
                for frame in self._guard_frames():
                    send(frame)
            except can.CanError as exc:
                self._heartbeat_error = str(exc)
                logger.warning("%s: master heartbeat not sent: %s", self._channel, exc)

    def _due_from_background(self, now_seen: tuple[int, int], seen: tuple[int, int]) -> bool:
        """Whether the background thread may send the heartbeat at this look."""
        enabled_at = self._enabled_at
        if enabled_at is None:
            return True  # bring-up or shut-down: the thread is the producer
        if now_seen[1] == self._heartbeats_at_enable:
            # enabled, no cycle yet: keep the drives alive for the hand-over only
            return time.monotonic() - enabled_at <= HANDOVER_S
        # cycles ran within the last WATCH_PERIOD_S (none: the cycle stalled)
        return now_seen != seen

    def stop_heartbeat(self) -> None:
        """Stop the master's heartbeat, background and cyclic (the drives' consumers
        will time out)."""
        thread, self._heartbeat = self._heartbeat, None
        self._heartbeat_stop.set()
        self._frames_hb = self._frames  # no heartbeat from the cyclic path either
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=1.0)

    # --- role: CurrentAmplifiers -------------------------------------------
    def configure(self) -> None:
        """Bring-up of both drives (NMT pre-operational, SDO set-up, read-back).

        Raises
        ------
        AmplifierTimeoutError, AmplifierConfigError, BusError
            From :meth:`Cia402Drive.configure`.
        """
        self.az.configure()
        self.el.configure()
        self._check_pdo_ids()

    def _check_pdo_ids(self) -> None:
        """Refuse two drives on one PDO identifier (see :func:`~drivers.cia402.bringup.check_pdo_ids`).

        Raises
        ------
        AmplifierConfigError
            The identifiers coincide; both drives are left to be configured again.
        """
        try:
            check_pdo_ids(
                tuple((d.node_id, d.rpdo.arbitration_id, d.tpdo_cob_id) for d in (self.az, self.el)),
                self._config.master_node_id,
            )
        except AmplifierConfigError:
            self.az.scaling = self.el.scaling = None  # a fixed drive is read again next time
            raise

    def enable(self) -> None:
        """Configure if needed, start the heartbeat, NMT start, enable both drives;
        then the cyclic phase begins (see the class).

        Raises
        ------
        AmplifierTimeoutError, AmplifierFaultError, AmplifierEmergencyError,
        AmplifierConfigError, BusError
            From the bring-up and the enable sequence of either drive.
        """
        self._enabled_at = None
        self._stop_report = None
        self.start_heartbeat()
        # every bring-up first, then the enable sequences back to back: a drive
        # enabled early does not wait through another's configuration
        for drive in (self.az, self.el):
            if drive.scaling is None:
                drive.configure()
        self._check_pdo_ids()
        for drive in (self.az, self.el):
            drive.start()
            drive.enable()
        self._frames_hb = (*self._frames, self._heartbeat_msg, *self._guard_frames())
        self._link = cyclic_link(
            self._bus, self._frames, self._frames_hb[3:], (0, 1), self.network.notify, self.network.subscribers,
            self._trace,
        )  # fmt: skip
        self._hb_countdown = 1
        self._heartbeats_at_enable = self._cyclic_heartbeats
        self._enabled_at = time.monotonic()
        self._receive_in_cycle()

    def send_currents(self, current_az_A: float, current_el_A: float) -> None:
        """Send both RPDO1 frames and one SYNC, if what was received so far allows.

        Nothing is read from the bus here, so that the command leaves at once:
        :meth:`receive`, called after it in each cycle, dispatches what arrived
        and raises for it.

        Parameters
        ----------
        current_az_A, current_el_A : current references i_ref [A] (eq 11),
            scaled and clamped per :func:`drivers.cia402.codec.current_to_target_torque`

        Raises
        ------
        AmplifierFaultError
            A drive is not enabled or left "operation enabled".
        AmplifierEmergencyError
            A drive sent an EMCY.
        AmplifierTimeoutError
            A drive's TPDO1 stopped (:meth:`Cia402Drive.watch_tpdo`).
        AmplifierCommandError
            A current is NaN.
        BusError
            A frame cannot be sent.
        """
        az = self.az
        el = self.el
        az.check()
        el.check()
        self.clamped_az = az.pack_current(current_az_A)
        self.clamped_el = el.pack_current(current_el_A)
        countdown = self._hb_countdown - 1
        try:
            if countdown:
                self._hb_countdown = countdown
                self._link.send(False)
            else:
                # this cycle also carries the master heartbeat (and guarding requests)
                self._hb_countdown = self._hb_every
                self._cyclic_heartbeats += 1
                self._link.send(self._frames_hb is not self._frames)
        except can.CanError as exc:
            raise BusError(f"{self._channel}: cyclic frames not sent: {exc}") from exc

    def receive(self) -> None:
        """Dispatch the frames received so far (TPDO1, EMCY) and check both drives.

        The cyclic path's reception, after :meth:`send_currents` in each cycle.

        Raises
        ------
        AmplifierFaultError, AmplifierEmergencyError, AmplifierTimeoutError
            As :meth:`send_currents`, for what just arrived.
        BusError
            The bus cannot be read.
        """
        try:
            self._link.receive()
        except can.CanError as exc:
            raise BusError(f"{self._channel}: cannot receive: {exc}") from exc
        self.watch(time.monotonic())

    def watch(self, now_s: float) -> None:
        """The end of :meth:`receive`: both drives' TPDO1 watchdog at ``now_s``, then their checks.

        Raises
        ------
        AmplifierFaultError, AmplifierEmergencyError, AmplifierTimeoutError
            As :meth:`receive`.
        """
        self.az.watch_tpdo(now_s)
        self.el.watch_tpdo(now_s)
        self.az.check()
        self.el.check()

    # --- a compiled cycle's hand-over (rig.loop.fastcycle) -------------------
    #: the fields of :meth:`cyclic_state`, in order
    CYCLIC_STATE = (
        "hb_countdown", "cyclic_heartbeats", "heartbeat_on", "clamped_az", "clamped_el", "hangups",
        "empty_reads", "rx_clean",
    )  # fmt: skip

    def cyclic_parameters(self) -> PairCycleParameters | None:
        """What a compiled cycle needs to do :meth:`send_currents` and
        :meth:`receive` itself, in the cyclic phase on an SLCAN link (traced
        or not); None otherwise (SocketCAN, python-can's generic path, a drive
        not configured): the Python cycle then runs."""
        traced = self._link if isinstance(self._link, TracedLink) else None
        link = traced.inner if traced is not None else self._link
        if type(link) is not SlcanCyclic or not self.cyclic:
            return None
        bus = self._bus
        assert isinstance(bus, SlcanBus)  # SlcanCyclic is made on one only
        az, el = self.az.cyclic_parameters(), self.el.cyclic_parameters()
        if az is None or el is None:
            return None
        trace = None
        if traced is not None:
            trace = traced.cyclic_trace()
            if trace is None:
                return None  # a trace only its record() writes: the Python cycle's
        text, slots, n_plain, fd = link.cyclic_text()
        lock, unread = bus.cyclic_reception()
        return PairCycleParameters(
            az, el, fd, text, slots, n_plain, self._hb_every, self.network.subscribers, lock, unread,
            self._write_rest, trace,
            # the heartbeat watch looks whether cycles run (see _background_heartbeat)
            (self, "_hb_countdown", "_cyclic_heartbeats"),
        )  # fmt: skip

    def _tpdo_elsewhere(self, drive: Cia402Drive) -> bool:
        """Whether a TPDO1 of ``drive`` does more than its own handler (another
        listener, or canopen's scanner not knowing the node yet)."""
        callbacks = self.network.subscribers.get(drive.tpdo_cob_id, [])
        ours = len(callbacks) == 1 and callbacks[0] == drive._on_tpdo
        return not ours or drive.node_id not in self.network.scanner.nodes

    def cyclic_state(self) -> list[float]:
        """The pair's part of the state a compiled cycle carries on (:attr:`CYCLIC_STATE`)."""
        bus = self._bus
        assert isinstance(bus, SlcanBus)
        hangups, empty_reads, clean = bus.cyclic_state()
        return [
            float(self._hb_countdown), float(self._cyclic_heartbeats), float(self._frames_hb is not self._frames),
            float(self.clamped_az), float(self.clamped_el), hangups, empty_reads, clean,
        ]  # fmt: skip

    def drive_states(self) -> tuple[list[float], list[float]]:
        """Both drives' :meth:`Cia402Drive.cyclic_state`."""
        return (
            self.az.cyclic_state(self._tpdo_elsewhere(self.az)),
            self.el.cyclic_state(self._tpdo_elsewhere(self.el)),
        )

    def restore_cyclic_state(self, state: list[float], az: list[float], el: list[float]) -> None:
        """Carry on after a compiled cycle sent and received as :meth:`send_currents`
        and :meth:`receive` do."""
        self._hb_countdown = int(state[0])
        self._cyclic_heartbeats = int(state[1])
        self.clamped_az = state[3] != 0.0
        self.clamped_el = state[4] != 0.0
        bus = self._bus
        assert isinstance(bus, SlcanBus)
        bus.restore_cyclic_state(state[5], state[6])
        self.az.restore_cyclic_state(az)
        self.el.restore_cyclic_state(el)

    def _write_rest(self, written: int, heartbeat: bool, errno: int) -> None:
        """A compiled cycle's write that did not take all: the rest as :class:`SlcanCyclic`
        sends it, or its error as :meth:`send_currents` raises it."""
        link = self._link.inner if isinstance(self._link, TracedLink) else self._link
        assert isinstance(link, SlcanCyclic)
        text, _, n_plain, _ = link.cyclic_text()
        out = memoryview(text)[: len(text) if heartbeat else n_plain]
        try:
            if errno:
                error = OSError(errno, os.strerror(errno))
                raise can.CanOperationError(f"Could not write to serial device: {error}") from error
            bus = self._bus
            assert isinstance(bus, SlcanBus)
            bus.send_encoded(out[written:])
        except can.CanError as exc:
            raise BusError(f"{self._channel}: cyclic frames not sent: {exc}") from exc

    def quick_stop(self) -> None:
        """Quick stop both drives (each is attempted even if the other fails).

        Raises
        ------
        AmplifierError, BusError
            The first failure, after both were attempted.
        """
        first: Exception | None = None
        for drive in (self.az, self.el):
            try:
                drive.quick_stop()
            except (AmplifierError, BusError) as exc:
                first = first or exc
        if first is not None:
            raise first

    def fault_reset(self) -> None:
        """Fault reset both drives.

        Raises
        ------
        AmplifierTimeoutError, AmplifierFaultError, AmplifierConfigError, BusError
            From :meth:`Cia402Drive.fault_reset`.
        """
        self.az.fault_reset()
        self.el.fault_reset()

    def disable(self) -> StopReport:
        """Zero current and disable both drives; never raises.

        Sends RPDO1 "disable voltage, 0 torque" and a SYNC, then "disable
        voltage" by SDO to each drive and reads its statusword back. A drive
        whose SDO fails is confirmed by a TPDO1 received after the disable
        frames that shows no torque ("switch on disabled" or "fault"): the
        frames go out again each cycle for up to ``tpdo_every_n_sync + 2``
        cycles while the notifier takes the TPDO1s in. Failures (dead bus,
        silent drive) are in the report, not raised. A second call with no
        :meth:`enable` between returns the first one's report. The heartbeat
        keeps running (see :meth:`close`).

        Returns
        -------
        StopReport
            Which drives confirmed the disable, how, and what failed.
        """
        if self._stop_report is not None:
            return self._stop_report
        drives = {f"az (node {self.az.node_id})": self.az, f"el (node {self.el.node_id})": self.el}
        tpdos_before = {name: d.tpdo_count for name, d in drives.items()}
        for drive in drives.values():
            drive.disarm("disabled")
        self._enabled_at = None  # the background heartbeat (if running) resumes
        frames_failed = self._send_disable_frames()
        by_sdo: dict[str, int] = {}
        sdo_failed: dict[str, str] = {}
        for name, drive in drives.items():
            try:
                by_sdo[name] = drive.disable()
            except Exception as exc:  # a safe-stop path: each drive is attempted, nothing raised
                sdo_failed[name] = f"disable by SDO: {exc}"
                logger.warning("disable: %s", exc)
        if sdo_failed and not frames_failed:
            self._await_disabled_tpdo({n: drives[n] for n in sdo_failed}, tpdos_before)
        stops = []
        for name, drive in drives.items():
            if name in by_sdo:
                stops.append(DriveStop(name, True, by_sdo[name], "SDO"))
                continue
            sw = drive.statusword
            if drive.tpdo_count > tpdos_before[name] and decode_state(sw) in _NO_TORQUE:
                stops.append(DriveStop(name, True, sw, "TPDO", sdo_failed[name]))
            else:
                stops.append(
                    DriveStop(name, False, None, "", f"not confirmed: {sdo_failed[name]}; no TPDO1 since")
                )
        self._stop_report = StopReport(tuple(stops), frames_failed)
        return self._stop_report

    def _send_disable_frames(self) -> str:
        """RPDO1 "disable voltage, 0 torque" to both drives and a SYNC; why not, or ""."""
        try:
            self._send(self.az.rpdo)
            self._send(self.el.rpdo)
            self._send(self._sync)
        except can.CanError as exc:
            logger.warning("%s: disable frames not sent: %s", self._channel, exc)
            return str(exc)
        return ""

    def _await_disabled_tpdo(self, drives: dict[str, Cia402Drive], tpdos_before: dict[str, int]) -> None:
        """Repeat the disable frames each cycle until each drive's TPDO1 shows no torque (or N + 2 cycles)."""
        self._receive_in_background()
        period = self._config.cycle_period_s
        for _ in range(self._config.tpdo_every_n_sync + 2):
            if all(
                d.tpdo_count > tpdos_before[n] and decode_state(d.statusword) in _NO_TORQUE
                for n, d in drives.items()
            ):
                return
            if self._send_disable_frames():
                return
            time.sleep(period)
        time.sleep(min(0.05, 10 * period))  # the last TPDO1 on its way

    def close(self) -> None:
        """Stop the heartbeat and the notifier; the injected bus stays open."""
        if self._closed:
            return
        self.stop_heartbeat()
        self._receive_in_cycle()  # i.e. stop the notifier
        self._closed = True
        self.az.close()
        self.el.close()


__all__ = ["CurrentAmplifierPair", "PairCycleParameters"]
