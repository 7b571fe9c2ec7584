"""The compiled steady-state cycle against the Python cycle, its reference.

Each case runs the same input through the loop twice, once with the Python
cycle only (``compiled_cycle=False``) and once with the compiled one: a real
:class:`~drivers.cia402.CurrentAmplifierPair` brought up on an SLCAN
pseudo-terminal against the emulator's drives (then stopped: the test holds
the adapter's end, reads what the master sends and writes what the drives
would), and a :class:`~drivers.stim300.Stim300Gyro` on a ``SOCK_SEQPACKET``
socket pair filled with the datagrams beforehand (each message is one read).
The recorded rows (every column but the times), the CAN frames sent, the
controller's state and every counter must be the same, bit for bit; so must
the result of every case in which the compiled cycle hands back (lost
sample, status flag, CRC error, two datagrams at once, a partial one, an
EMCY, a statusword change, a scheduled call, a stop, a saturation trip, a
block full).
"""

from __future__ import annotations

import contextlib
import functools
import os
import select
import signal
import socket
import threading
import time
import tty
from array import array
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import can
import numpy as np
import pytest

from controller.runtime import RuntimeController, StepForm
from drivers.cia402 import CurrentAmplifierPair, open_bus
from drivers.stim300 import Stim300Gyro
from drivers.stim300.codec import encode_rate_datagram
from rig.config.rigfile import DEFAULT
from rig.emulator.config import EmulatorConfig
from rig.emulator.emulator import Emulator
from rig.emulator.slcan import SlcanAdapter
from rig.loop import fastcycle
from rig.loop.cycle import ControlLoop, LoopResult, StopReason
from rig.session.can_trace import RECORD
from rig.session.hardware import amplifier_config
from rig.session.runlog import COLUMNS, SampleRecorder, read_samples
from rig.session.session import REALTIME_SPIN_S, loop_settings

pytestmark = pytest.mark.skipif(bool(fastcycle.UNAVAILABLE), reason=fastcycle.UNAVAILABLE or "built")

T_S = DEFAULT.rig.sample_time_s
#: columns compared exactly (the times and the latency are the machine's)
EXACT = [c for c in COLUMNS if c not in ("time_s", "latency_s", "age_s")]
BLOCK_ROWS = 50
#: datagrams in the gyro's socket before the run (the rest come from a thread)
PREFILL = 100
#: the default rig's node ids (rig.config.rigfile.AXIS_DEFAULTS)
AZ_NODE, EL_NODE = DEFAULT.axes.az.node_id, DEFAULT.axes.el.node_id


class _FdPort:
    """A descriptor as the gyro's port (what Stim300Gyro uses of a pyserial
    port): a socket end ("seqpacket": one message a read) or the slave end of a
    raw pseudo-terminal ("pty": a tty, where no input reads as 0 bytes)."""

    def __init__(self, fd: int, name: str, close: Callable[[], None]) -> None:
        self.fd = fd
        self.timeout: float | None = None
        self.port = name
        self._close = close

    @property
    def in_waiting(self) -> int:
        return 0

    def read(self, size: int = 1) -> bytes:
        return os.read(self.fd, size)

    def reset_input_buffer(self) -> None:
        pass

    def close(self) -> None:
        self._close()


class _Enabled:
    """The pair enabled once, outside the run (as the cycle benchmark has it)."""

    def __init__(self, pair: CurrentAmplifierPair) -> None:
        self.pair = pair
        self.az, self.el = pair.az, pair.el

    def cyclic_pair(self) -> CurrentAmplifierPair:
        return self.pair

    def enable(self) -> None:
        pass

    def send_currents(self, current_az_A: float, current_el_A: float) -> None:
        self.pair.send_currents(current_az_A, current_el_A)

    def receive(self) -> None:
        self.pair.receive()

    def disable(self) -> None:
        pass

    def stop_heartbeat(self) -> None:
        pass


class _CanEnd:
    """The adapter's end of the pty: what the master sends is collected (a thread
    reads it, so that the line never fills), what the drives send is written."""

    def __init__(
        self,
        fd: int,
        delay_s: float = 0.0,
        lockstep: tuple[int, list[bytes]] | None = None,
        gyro_delays_s: dict[int, float] | None = None,
    ) -> None:
        self.fd = fd
        self._delay_s = delay_s
        self._gyro_delays_s = gyro_delays_s or {}
        # lockstep: (the gyro pty's master, its datagrams): datagram i is written once SYNC i is seen
        self._lockstep = lockstep
        self._syncs = 0
        os.set_blocking(fd, False)
        self.sent = bytearray()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        time.sleep(self._delay_s)  # meanwhile the line fills
        while not self._stop.is_set():
            ready, _, _ = select.select([self.fd], [], [], 0.01)
            if ready:
                try:
                    self.sent += os.read(self.fd, 65536)
                except BlockingIOError:
                    pass
                except OSError:  # the master closed its end
                    return
                if self._lockstep is not None:
                    gyro_fd, stream = self._lockstep
                    syncs = self.sent.count(b"t0800\r")
                    for i in range(self._syncs, min(syncs, len(stream))):
                        time.sleep(self._gyro_delays_s.get(i, 0.0))  # a late delivery
                        os.write(gyro_fd, stream[i])
                    self._syncs = syncs

    def write(self, data: bytes) -> None:
        os.write(self.fd, data)

    def close(self) -> bytes:
        self._stop.set()
        self._thread.join()
        with contextlib.suppress(OSError):  # nothing left, or the master's end closed
            self.sent += os.read(self.fd, 65536)
        os.close(self.fd)
        return bytes(self.sent)


class _Recorder(SampleRecorder):
    """The sample recorder, which writes the drives' frames of block j into the
    CAN line when block j is full: in the same cycle in either run, before its
    reception."""

    def __init__(
        self, run_dir: Path, can_end: _CanEnd, frames: dict[int, bytes], calls: dict[int, Callable[[], None]]
    ) -> None:
        super().__init__(run_dir, BLOCK_ROWS)
        self._can_end, self._frames, self._calls = can_end, frames, calls

    def _hand_over(self) -> None:
        frames = self._frames.get(self._block_index)
        call = self._calls.get(self._block_index)
        super()._hand_over()
        if frames:
            self._can_end.write(frames)
        if call is not None:
            call()


def _controller() -> RuntimeController:
    """A 6-state 2 x 2 controller with strong gains (its clamp, slew limit and anti-windup act)."""
    rng = np.random.default_rng(15)
    n = 6
    A = rng.normal(size=(n, n))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(n, 2))
    C = rng.normal(size=(2, n)) * 3.0
    D = rng.normal(size=(2, 2)) * 20.0
    lim = DEFAULT.rig.limits
    return RuntimeController(A, B, C, D, T_S, lim.current_limit_A, lim.slew_limit_A_per_s)


def datagrams(n: int, seed: int = 1, start: int = 0) -> list[bytes]:
    """``n`` rate datagrams with the next counters and rates up to about +-6 deg/s."""
    rng = np.random.default_rng(seed)
    raw = rng.integers(-100_000, 100_000, size=(n, 3))
    return [
        encode_rate_datagram(tuple(int(v) for v in raw[i]), counter=(start + i) & 0xFF) for i in range(n)
    ]  # fmt: skip


@dataclass
class Outcome:
    result: LoopResult
    rows: np.ndarray
    can_lines: list[bytes]
    heartbeats: int
    controller: list[float]
    drives: list[tuple[object, ...]]
    gyro: tuple[object, ...]
    stats: tuple[object, ...]
    handbacks: dict[str, int] = field(default_factory=dict)
    trace: list[tuple[int, bytes, int]] = field(default_factory=list)
    trace_dropped: int = 0


def _feed(w: socket.socket, stream: list[bytes]) -> None:
    with contextlib.suppress(OSError):
        for message in stream:
            w.send(message)


class _Trace:
    """A CAN trace whose ring a compiled cycle writes, as the run's trace's
    (its records, its positions); kept whole, for comparison. The frames off
    the cycle are kept apart."""

    def __init__(self, capacity_frames: int) -> None:
        self.capacity = capacity_frames
        self.ring = bytearray(capacity_frames * RECORD.size)
        self.positions = array("q", bytes(8 * 3))  # recorded, written (by flush), dropped
        self.shared: list[tuple[int, bytes, int]] = []
        self.written: list[tuple[int, bytes, int]] = []

    def record(self, timestamp_s: float, can_id: int, data: bytes | bytearray, flags: int = 0) -> None:
        positions = self.positions
        head = positions[0]
        if head - positions[1] >= self.capacity:
            positions[2] += 1
            return
        RECORD.pack_into(self.ring, (head % self.capacity) * RECORD.size, timestamp_s, can_id, flags, len(data), data)
        positions[0] = head + 1

    def flush(self) -> None:
        """What the run's writer thread does: the records up to the head taken out of the ring."""
        head = self.positions[0]
        for i in range(self.positions[1], head):
            _, can_id, flags, length, data = RECORD.unpack_from(self.ring, (i % self.capacity) * RECORD.size)
            self.written.append((can_id, data[:length], flags))
        self.positions[1] = head

    def record_shared(self, timestamp_s: float, can_id: int, data: bytes | bytearray, flags: int = 0) -> None:
        self.shared.append((can_id, bytes(data), flags))

    def cyclic_ring(self) -> tuple[bytearray, int, array[int], str]:
        return self.ring, self.capacity, self.positions, RECORD.format

    def clear(self) -> None:
        self.flush()
        self.written.clear()
        self.shared.clear()

    @property
    def frames(self) -> list[tuple[int, bytes, int]]:
        """The cycle's frames since :meth:`clear`: (identifier, data, flags)."""
        self.flush()
        return self.written


def _flushing(
    trace: _Trace, then: Callable[[CurrentAmplifierPair], None] | None
) -> Callable[[CurrentAmplifierPair], None]:
    def flush(pair: CurrentAmplifierPair) -> None:
        trace.flush()
        if then is not None:
            then(pair)

    return flush


def _open_pair(
    name: str, tpdo_timeout_s: float, trace: _Trace | None = None
) -> tuple[CurrentAmplifierPair, can.BusABC, int]:
    cfg = DEFAULT
    # the scaling check on the first two TPDO1s only (the compiled cycle leaves those to Python)
    amp_cfg = replace(amplifier_config(cfg), tpdo_timeout_s=tpdo_timeout_s, actual_check_sync=2)
    adapter = SlcanAdapter(name)
    adapter.start()
    virtual = can.Bus(interface="virtual", channel=name, ignore_config=True)
    emu = Emulator(EmulatorConfig(), bus=virtual)
    emu.start()
    try:
        bus = open_bus("slcan", adapter.path, cfg.can.bitrate)
        pair = CurrentAmplifierPair(bus, amp_cfg, trace)
        pair.enable()
        end = os.dup(adapter.fileno())  # keeps the pty open once the adapter stops
    finally:
        adapter.stop()
        emu.stop()
        virtual.shutdown()
    return pair, bus, end


def run_case(
    tmp_path: Path,
    compiled: bool,
    stream: list[bytes],
    n_samples: int | None = None,
    *,
    can_frames: dict[int, bytes] | None = None,
    prepare: Callable[[ControlLoop], None] | None = None,
    spin_s: float = 0.0,
    tpdo_timeout_s: float = 0.0,
    max_saturation_s: float = 10.0,
    gyro_timeout_s: float = 1.0,
    controller: RuntimeController | None = None,
    can_delay_s: float = 0.0,
    on_write_rest: Callable[[int], None] | None = None,
    trace: bool = False,
    trace_capacity: int = 1 << 16,
    block_calls: dict[int, Callable[[CurrentAmplifierPair], None]] | None = None,
    gyro_pty: bool = False,
    gyro_delays_s: dict[int, float] | None = None,
    max_sample_age_s: float | None = None,
    trace_flush_blocks: tuple[int, ...] = (),
) -> Outcome:
    """The loop on ``stream`` (one message each, filled beforehand), the compiled cycle on or off."""
    name = f"fast-{'c' if compiled else 'p'}-{os.getpid()}-{id(stream)}"
    frame_trace = _Trace(trace_capacity) if trace else None
    pair, bus, end = _open_pair(name, tpdo_timeout_s, frame_trace)
    pair.stop_heartbeat()  # no background heartbeat frame at a random time: the cycle's are counted
    pair._frames_hb = (*pair._frames, pair._heartbeat_msg)  # but the cycle still sends its own
    # what the emulated drives sent before they stopped (their heartbeats) is dropped unread
    quiet_since = time.monotonic()
    while time.monotonic() - quiet_since < 0.05:
        if bus.take_frame_lines():  # type: ignore[attr-defined]
            quiet_since = time.monotonic()
        time.sleep(0.005)
    if frame_trace is not None:
        frame_trace.clear()  # the bring-up's, and the background heartbeat's
        for j in trace_flush_blocks:  # the trace's writer empties the ring there
            calls_before = block_calls.get(j) if block_calls else None
            block_calls = {**(block_calls or {}), j: _flushing(frame_trace, calls_before)}
    os.set_blocking(end, False)
    with contextlib.suppress(BlockingIOError):
        while os.read(end, 65536):
            pass
    if on_write_rest is not None:
        write_rest = pair._write_rest

        def counted(written: int, heartbeat: bool, errno: int) -> None:
            on_write_rest(written)
            write_rest(written, heartbeat, errno)

        pair._write_rest = counted  # type: ignore[method-assign]
    w, r = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    if gyro_pty:  # lockstep: each datagram once the SYNC before it is out (the reads wait for it)
        master, slave = os.openpty()
        for fd in (master, slave):
            tty.setraw(fd)
        can_end = _CanEnd(end, can_delay_s, (master, stream), gyro_delays_s)
        gyro = Stim300Gyro(_FdPort(slave, "pty", functools.partial(os.close, slave)), DEFAULT.gyro_mapping())
        feeder = threading.Thread(target=lambda: None)
    else:
        can_end = _CanEnd(end, can_delay_s)
        # the socket holds a few hundred messages: the first go in now, a thread sends the rest in order
        for message in stream[:PREFILL]:
            w.send(message)
        feeder = threading.Thread(target=_feed, args=(w, stream[PREFILL:]), daemon=True)
        gyro = Stim300Gyro(_FdPort(r.fileno(), "seqpacket", r.close), DEFAULT.gyro_mapping())
    feeder.start()
    controller = controller if controller is not None else _controller()
    settings = replace(
        loop_settings(DEFAULT), spin_before_sample_s=spin_s, compiled_cycle=compiled, status_stop=frozenset(),
        max_saturation_s=max_saturation_s, gyro_timeout_s=gyro_timeout_s,
    )  # fmt: skip
    if max_sample_age_s is not None:
        settings = replace(settings, max_sample_age_s=max_sample_age_s)
    run_dir = tmp_path / ("compiled" if compiled else "python")
    calls = {j: (lambda f=f: f(pair)) for j, f in (block_calls or {}).items()}
    rec = _Recorder(run_dir, can_end, can_frames or {}, calls)
    try:
        loop = ControlLoop(gyro, _Enabled(pair), controller, settings, rec, None, gyro.wait_for_input)
        if prepare is not None:
            prepare(loop)
        n = n_samples if n_samples is not None else len(stream)
        result = loop.run(n * T_S)
        rec.close()
        rows = read_samples(run_dir)
        drives = [
            (d.statusword, d.tpdo_count, d.internal_limit, d.internal_limit_tpdos, d._syncs_since_tpdo,
             d._tpdo_due_s is None, d._tpdos_since_enable, d._cycles_packed, tuple(d._recent_targets),
             bytes(d.rpdo.data), d._block)
            for d in (pair.az, pair.el)
        ]  # fmt: skip
        stats = loop.stats
        outcome = Outcome(
            result,
            rows,
            [],
            pair._cyclic_heartbeats,
            controller.cyclic_state(),
            drives,
            (gyro.stats(), gyro.queued),
            (stats.samples, stats.lost_samples, stats.saturated_samples, stats.drive_limited_samples,
             stats.drive_limited_samples_az, stats.drive_limited_samples_el,
             stats.stale_samples, stats.sum_sq_error_rad_s.tolist(), stats.last_rate_rad_s.tolist(),
             pair._hb_countdown, pair.clamped_az, pair.clamped_el),
            dict(loop.cycle_handbacks),
        )  # fmt: skip
    finally:
        r.close()  # a feeder still sending (the run ended early) fails and ends
        feeder.join()
        pair.close()
        bus.shutdown()
        sent = can_end.close()
        if gyro_pty:
            os.close(master)
        w.close()
        gyro.close()
    outcome.can_lines = sent.split(b"\r")
    if frame_trace is not None:
        outcome.trace = frame_trace.frames
        outcome.trace_dropped = frame_trace.positions[2]
    return outcome


def assert_same(python: Outcome, compiled: Outcome, timed_rows: tuple[int, ...] = ()) -> None:
    """Every recorded value but the times, every frame, every counter: equal
    (``timed_rows``: rows whose age is a matter of timing in either run)."""
    assert compiled.result.cycle == "compiled", compiled.result.cycle_note
    assert python.result.cycle == "python"
    rp, rc = python.result, compiled.result
    assert (rc.reason, rc.detail, rc.samples, rc.lost_samples, rc.stale_samples) == (
        rp.reason, rp.detail, rp.samples, rp.lost_samples, rp.stale_samples,
    )  # fmt: skip
    assert rc.saturated_time_s == rp.saturated_time_s
    assert (rc.drive_limited_time_s, rc.drive_limited_time_by_axis_s) == (
        rp.drive_limited_time_s, rp.drive_limited_time_by_axis_s,
    )  # fmt: skip
    assert rc.rms_error_rad_s == rp.rms_error_rad_s
    assert rc.gyro_status == rp.gyro_status
    assert len(compiled.rows) == len(python.rows)
    for column in EXACT:  # bit for bit: the doubles' bytes (a -0.0 is no 0.0 here)
        np.testing.assert_array_equal(
            np.ascontiguousarray(compiled.rows[column]).view(np.uint64),
            np.ascontiguousarray(python.rows[column]).view(np.uint64),
            err_msg=column,
        )
    # a sample's age: one of periods in a backlog, or (stale after a scheduled call) the machine's time
    fresh = python.rows["stale"] == 0.0
    fresh[list(timed_rows)] = False
    np.testing.assert_allclose(compiled.rows["age_s"][fresh], python.rows["age_s"][fresh], rtol=0, atol=1e-9)
    assert compiled.can_lines == python.can_lines
    assert compiled.heartbeats == python.heartbeats
    assert np.array(compiled.controller).view(np.uint64).tolist() == np.array(python.controller).view(np.uint64).tolist()
    assert compiled.drives == python.drives
    assert compiled.gyro == python.gyro
    assert compiled.stats == python.stats
    assert (compiled.trace, compiled.trace_dropped) == (python.trace, python.trace_dropped)


@pytest.fixture
def both(tmp_path: Path) -> Iterator[Callable[..., tuple[Outcome, Outcome]]]:
    def run(
        stream: list[bytes], n: int | None = None, timed_rows: tuple[int, ...] = (), **kw: object
    ) -> tuple[Outcome, Outcome]:
        python = run_case(tmp_path, False, stream, n, **kw)  # type: ignore[arg-type]
        compiled = run_case(tmp_path, True, stream, n, **kw)  # type: ignore[arg-type]
        assert_same(python, compiled, timed_rows)
        return python, compiled

    yield run


def test_steady_state_is_the_python_cycle_bit_for_bit(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    python, compiled = both(datagrams(420))
    assert python.result.reason is StopReason.COMPLETED
    assert len(python.rows) == 420
    # the case exercises what it is meant to: the clamp and the slew limit acted
    assert 0 < python.result.saturated_time_s < 420 * T_S
    # every RPDO pair and SYNC went out: 421 cycles (the prime's included)
    assert sum(1 for line in python.can_lines if line == b"t0800") == 421
    assert python.heartbeats >= 2
    # and the compiled cycle ran every cycle but the first: one hand-back, at the end
    assert compiled.handbacks == {**dict.fromkeys(fastcycle.CODES, 0), "boundary": 1}


@pytest.mark.parametrize("case", ["steady", "lost", "status", "crc"])
def test_a_gyro_on_a_tty_in_lockstep(case: str, both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """A raw tty reads no input as 0 bytes (not EAGAIN): the compiled read waits for the datagram then."""
    stream = datagrams(260)
    if case == "lost":
        stream = stream[:60] + datagrams(200, seed=2, start=61)
    elif case == "status":
        stream[70] = encode_rate_datagram((1000, 2000, 3000), status=0x02, counter=70)
    elif case == "crc":
        bad = bytearray(stream[80])
        bad[5] ^= 0x10
        stream[80] = bytes(bad)
    python, compiled = both(stream, gyro_pty=True, gyro_timeout_s=0.2)
    if case == "crc":  # no sample, so no SYNC for the next datagram: lockstep waits in vain
        assert (python.result.reason, python.result.samples) == (StopReason.GYRO_TIMEOUT, 80)
        assert "1 CRC errors" in python.result.detail
    else:
        assert python.result.reason is StopReason.COMPLETED
    expected = {"steady": 0, "lost": 1, "status": 1, "crc": 1}[case]
    assert compiled.handbacks["gyro"] == expected


def test_the_heartbeat_watch_sees_the_cycles(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """The pair's heartbeat thread reads its countdown while the cycle runs: kept up to date in C too."""
    seen: list[tuple[int, int]] = []

    def look(pair: CurrentAmplifierPair) -> None:
        seen.append((pair._hb_countdown, pair._cyclic_heartbeats))

    both(datagrams(300), block_calls=dict.fromkeys(range(6), look))
    assert seen[:6] == seen[6:]  # the Python run's looks, then the compiled run's
    assert len({c for c, _ in seen}) > 1 and seen[5][1] > seen[0][1]


def test_with_the_real_time_spin(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    both(datagrams(120), spin_s=REALTIME_SPIN_S)


@pytest.mark.parametrize(
    "case",
    ["lost", "status", "crc", "two_at_once", "split", "crlf_after"],
)
def test_gyro_hand_backs(case: str, both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    stream = datagrams(160)
    if case == "lost":
        stream = stream[:60] + datagrams(100, seed=2, start=61)  # counter 60 never came
    elif case == "status":
        stream[70] = encode_rate_datagram((1000, 2000, 3000), status=0x02, counter=70)
    elif case == "crc":
        bad = bytearray(stream[80])
        bad[5] ^= 0x10
        stream[80] = bytes(bad)
    elif case == "two_at_once":
        stream[90:92] = [stream[90] + stream[91]]
    elif case == "split":
        stream[90:91] = [stream[90][:7], stream[90][7:]]
    elif case == "crlf_after":
        stream[90] = stream[90] + b"\r\n"
    python, compiled = both(stream, 150)
    rows = python.rows
    if case == "lost":
        assert rows["lost_samples"][60] == 1
    elif case == "status":
        assert rows["gyro_status"][70] == 2
    elif case == "crc":
        assert python.gyro[0].crc_errors >= 1
        assert 80 not in rows["counter"].tolist()[:149]
    elif case == "two_at_once":
        assert python.result.samples == 150
        assert compiled.handbacks["gyro"] == 0  # a backlog of whole datagrams stays compiled


def test_a_backlog_is_acted_on_datagram_by_datagram_in_the_compiled_cycle(
    both: Callable[..., tuple[Outcome, Outcome]],
) -> None:
    """Two datagrams read at once (a late delivery, neither older than the
    stale limit of 2 T): each acted on, a period apart before the read."""
    stream = datagrams(200)
    stream[120:122] = [stream[120] + stream[121]]
    stream[90:92] = [stream[90] + stream[91]]
    python, compiled = both(stream, 190)
    rows = python.rows
    assert python.result.samples == 190 and python.result.stale_samples == 0
    # the first of a pair is a period old at the read, its second arrived then
    for first in (90, 120):
        assert rows["age_s"][first] == pytest.approx(T_S, abs=1e-9)
        assert rows["age_s"][first + 1] == pytest.approx(0.0, abs=1e-9)
    assert compiled.handbacks["gyro"] == 0  # neither went to the Python cycle


def test_a_late_pair_is_timed_a_period_after_the_previous_sample(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """Lockstep, datagrams 120 and 121 delivered together 3 T after the SYNC of
    119: each sample's arrival is no later than a period after the previous one
    (the bound applies, the read came later), its age the rest. The stale limit
    is set far off, so that the machine's timing cannot make them stale."""
    stream = datagrams(200)
    stream[120:122] = [stream[120] + stream[121], b""]  # b"": nothing more after SYNC 120
    python, compiled = both(
        stream, gyro_pty=True, gyro_timeout_s=0.5, gyro_delays_s={120: 3 * T_S}, max_sample_age_s=0.05,
        timed_rows=(120, 121),
    )  # fmt: skip
    for run in (python, compiled):
        t, age = run.rows["time_s"], run.rows["age_s"]
        assert run.result.reason is StopReason.COMPLETED and run.result.stale_samples == 0
        assert (t[120], t[121]) == (t[119] + T_S, t[120] + T_S)
        assert t[120] + age[120] == pytest.approx(t[121] + age[121], abs=1e-12)  # one read
        assert age[120] > T_S and age[121] > 0.0
    assert compiled.handbacks["gyro"] == 0


def test_a_backlog_cut_short_by_a_reception_keeps_its_read_time(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """Samples 149 and 150 read at once; a drive's heartbeat comes in the cycle
    of 149 (the Python reception takes it): 150 goes back to the gyro's queue
    with the read's time, so it is as old (a fresh sample: no age) as it is in
    the Python cycle, which took it from the same queue."""
    stream = datagrams(200)
    stream[149:151] = [stream[149] + stream[150]]
    frames = {2: b"t%03X105\r" % (0x700 + AZ_NODE)}  # written when block 2 (rows 100-149) is full
    python, compiled = both(stream, 190, can_frames=frames)
    for run in (python, compiled):
        t, age = run.rows["time_s"], run.rows["age_s"]
        assert run.rows["stale"][149:151].tolist() == [0.0, 0.0]
        assert age[149] == pytest.approx(T_S, abs=1e-9) and age[150] == pytest.approx(0.0, abs=1e-9)
        assert t[150] - t[149] == pytest.approx(T_S, abs=1e-9)
    assert (compiled.handbacks["gyro"], compiled.handbacks["receive"]) == (0, 1)


def test_a_backlog_with_a_stale_sample_goes_to_the_python_cycle(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """Five at once: the oldest are beyond the stale limit, the stall's bookkeeping is the Python cycle's."""
    stream = datagrams(200)
    stream[100:105] = [b"".join(stream[100:105])]
    python, compiled = both(stream, 190)
    assert python.result.stale_samples >= 2 and python.rows["stale"][100] == 1.0
    assert compiled.handbacks["gyro"] == 1


def test_a_backlog_cut_short_by_a_scheduled_call(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """A call due at the second sample of a pair read at once: the second goes
    back to the gyro's queue with its read's time, and the Python cycle takes it."""

    def prepare(loop: ControlLoop) -> None:
        from rig.loop.injection import Constant

        loop.at_sample(91, lambda: loop.az.set_disturbance(Constant(0.01)))

    stream = datagrams(200)
    stream[90:92] = [stream[90] + stream[91]]
    python, compiled = both(stream, 190, prepare=prepare)
    rows = python.rows
    assert rows["disturbance_az_rad_s"][90] == 0.0 and rows["disturbance_az_rad_s"][91] == 0.01
    # (the call ran before sample 91 and newer datagrams wait in the socket: 91 is
    # outdated, as in any cycle; 90 was acted on in the compiled one)
    assert rows["stale"][90:92].tolist() == [0.0, 1.0]
    # read by the compiled cycle (no "gyro"), left at 91 (the one "boundary"; the
    # disturbance then keeps the rest of the run in the Python cycle)
    assert (compiled.handbacks["gyro"], compiled.handbacks["boundary"]) == (0, 1)


def _tpdo(node: int, statusword: int, torque: int = 0, current: int = 0) -> bytes:
    data = statusword.to_bytes(2, "little") + torque.to_bytes(2, "little", signed=True)
    data += current.to_bytes(2, "little", signed=True)
    return b"t%03X6%s\r" % (0x180 + node, data.hex().upper().encode())


def test_tpdos_acks_and_other_nodes(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    az, el = AZ_NODE, EL_NODE
    frames = {
        j: b"z\rz\rz\r" + _tpdo(az, 0x1237, 100, 90) + _tpdo(el, 0x1237, -5, -4) + b"t1236112233445566\r"
        for j in range(7)
    }
    frames[3] += _tpdo(az, 0x1A37, 300, 250)  # bit 11: the drive limits its current itself
    python, compiled = both(datagrams(400), can_frames=frames)
    assert python.drives[0][1] == 8 and python.drives[1][1] == 7
    assert python.drives[0][3] == 1  # one TPDO1 with the internal limit
    assert python.stats[4:6] == (BLOCK_ROWS, 0)  # az limited itself until block 4's TPDO1, el never
    # the first TPDO1s after the enable go to the drive's scaling check (Python), the rest are bookkeeping
    assert compiled.handbacks["receive"] == 1  # block 0: one TPDO1 of each drive checked


def test_a_traced_run(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """The CAN trace holds the same frames, sent and received, in the same order."""
    frames = {j: b"z\rz\rz\r" + _tpdo(AZ_NODE, 0x1237, 100, 90) + _tpdo(EL_NODE, 0x1237, -5, -4) for j in range(7)}
    frames[4] += b"t%03X8%s\r" % (0x80 + EL_NODE, b"1023110000000000")
    python, compiled = both(datagrams(400), can_frames=frames, trace=True)
    assert python.result.reason is StopReason.EMERGENCY
    sent = [f for f in python.trace if f[2] == 0]
    assert len(sent) >= 3 * 5 * BLOCK_ROWS  # two RPDOs and a SYNC per cycle
    assert sum(1 for f in python.trace if f[2] == 1) == 11  # the TPDO1s of blocks 0-4 and the EMCY
    assert compiled.handbacks["receive"] == 2  # block 0 (the scaling check), block 4 (the EMCY)


def test_a_full_trace_ring_drops_and_counts_the_same_frames(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """The ring holds 100 frames and is never emptied: the rest are counted, in both cycles alike."""
    python, compiled = both(datagrams(300), trace=True, trace_capacity=100)
    assert python.result.reason is StopReason.COMPLETED
    assert 0 < len(python.trace) <= 100
    assert python.trace_dropped > 3 * 250  # three frames a cycle
    assert (compiled.trace, compiled.trace_dropped) == (python.trace, python.trace_dropped)


def test_the_trace_ring_wraps_with_its_writer_behind(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """A ring of 64 frames emptied once a block (50 cycles, some 150 frames): it
    wraps many times, fills between the writer's turns and drops the same frames."""
    python, _ = both(datagrams(420), trace=True, trace_capacity=64, trace_flush_blocks=tuple(range(8)))
    assert python.result.reason is StopReason.COMPLETED
    assert len(python.trace) > 8 * 64 and python.trace_dropped > 8 * 50
    assert sum(1 for f in python.trace if f[0] == 0x080) > 8 * 20  # SYNCs from every turn


def test_the_drives_heartbeats_go_to_python(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """A drive's heartbeat has canopen's own listener besides the drive's: the Python reception's."""
    frames = {j: b"t%03X105\rz\rt%03X105\r" % (0x700 + AZ_NODE, 0x700 + EL_NODE) for j in range(5)}
    frames[5] = b"t%03X17F\r" % (0x700 + EL_NODE)
    python, compiled = both(datagrams(400), can_frames=frames)
    assert python.result.reason is StopReason.DRIVE_FAULT
    assert python.result.detail == f"node {EL_NODE}: left NMT operational (now pre-operational, was operational)"
    assert compiled.handbacks["receive"] == 6


def test_an_emcy_ends_the_run_as_in_python(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    az = AZ_NODE
    frames = {2: b"z\r" + b"t%03X8%s\r" % (0x80 + az, b"1023110000000000")}
    python, _ = both(datagrams(300), can_frames=frames)
    assert python.result.reason is StopReason.EMERGENCY
    assert python.result.samples == 3 * BLOCK_ROWS


def test_a_statusword_change_and_a_partial_line(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    el = EL_NODE
    frames = {1: b"z\r" + _tpdo(el, 0x1237)[:6], 2: _tpdo(el, 0x1237)[6:] + _tpdo(el, 0x0040)}
    python, _ = both(datagrams(300), can_frames=frames)
    assert python.result.reason is StopReason.DRIVE_FAULT
    assert "left 'operation enabled'" in python.result.detail


def test_a_drive_blocked_by_another_thread_is_not_driven(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """A block set outside the cycle (here inside it, as the notifier's thread could): the next send raises."""
    python, compiled = both(datagrams(300), block_calls={2: lambda pair: pair.el.disarm("blocked by the test")})
    assert python.result.reason is StopReason.DRIVE_FAULT
    assert python.result.detail == f"node {EL_NODE}: blocked by the test"
    assert python.result.samples == 3 * BLOCK_ROWS
    assert compiled.handbacks["watch"] == 1  # the compiled cycle saw it and handed over


def test_the_tpdo_watchdog(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    python, compiled = both(datagrams(300), tpdo_timeout_s=1e-6)
    assert python.result.reason is StopReason.DRIVE_FAULT
    assert "no TPDO1" in python.result.detail
    assert compiled.handbacks["watch"] == 1


def test_a_scheduled_call_and_a_stop(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    def prepare(loop: ControlLoop) -> None:
        from rig.loop.injection import Constant

        loop.at_sample(57, lambda: loop.az.set_disturbance(Constant(0.01)))
        loop.at_sample(90, lambda: loop.az.set_disturbance(loop.az.reference))  # zero again
        loop.at_sample(233, loop.stop)

    python, _ = both(datagrams(300), prepare=prepare)
    assert python.result.reason is StopReason.REQUESTED
    assert python.result.samples == 234  # the stop is seen at the boundary after sample 233
    assert python.rows["disturbance_az_rad_s"][57] == 0.01
    assert python.rows["disturbance_az_rad_s"][90] == 0.0


def test_a_saturation_trip(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    stream = [encode_rate_datagram((2_000_000, 2_000_000, 2_000_000), counter=i & 0xFF) for i in range(300)]
    python, compiled = both(stream, max_saturation_s=0.05)
    assert python.result.reason is StopReason.SATURATION
    assert python.result.samples == 100  # 0.05 s of 2 kHz samples
    assert compiled.handbacks["saturated"] == 1


def test_a_gyro_timeout(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    python, compiled = both(datagrams(130), 200, gyro_timeout_s=0.1)
    assert python.result.reason is StopReason.GYRO_TIMEOUT
    assert python.result.samples == 130
    assert compiled.handbacks["timeout"] == 1


def test_an_interrupt_in_the_recorders_hand_over_leaves_the_log_and_the_count_equal(
    both: Callable[..., tuple[Outcome, Outcome]],
) -> None:
    """Ctrl-C lands in whatever Python code runs: here the recorder's hand-over of
    its second block, after that block's last row is in. Both cycles count a
    sample before the recorder's code runs, so the log and the count agree (a
    run ended in a SIGINT logged 3000 rows for 2999 samples)."""

    def interrupt(pair: CurrentAmplifierPair) -> None:
        raise KeyboardInterrupt

    python, compiled = both(datagrams(300), block_calls={1: interrupt})
    for out in (python, compiled):
        assert out.result.reason is StopReason.INTERRUPTED
        assert out.result.samples == len(out.rows) == 2 * BLOCK_ROWS


def test_ctrl_c_while_the_compiled_cycle_waits_stops_at_once(both: Callable[..., tuple[Outcome, Outcome]]) -> None:
    """No CAN trace, so no Python code runs in the compiled cycles: a SIGINT's
    handler runs only because the cycle checks for signals (and its wait ends
    on one). 150 datagrams, then the gyro waits (timeout 5 s); Ctrl-C 0.3 s
    later stops the run then, with every row recorded and the figures counted
    by the compiled cycles in the result (the clamp acted: saturated time)."""
    def prepare(loop: ControlLoop) -> None:
        threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()

    # Python's own Ctrl-C handler, whatever an earlier test of the session left installed
    handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        python, compiled = both(datagrams(150), 10_000, gyro_timeout_s=5.0, prepare=prepare)
    finally:
        signal.signal(signal.SIGINT, handler)
    for out in (python, compiled):
        assert out.result.reason is StopReason.INTERRUPTED
        assert out.result.samples == 150 and len(out.rows) == 150
        assert out.result.wall_time_s < 2.0  # not the gyro's 5 s timeout
        assert out.result.saturated_time_s > 0.0
    assert compiled.handbacks == dict.fromkeys(fastcycle.CODES, 0)  # it ended inside the compiled cycle


def test_the_python_cycle_where_the_compiled_one_does_not_apply(tmp_path: Path) -> None:
    """An array-form controller, a gyro without a descriptor, no extension: the Python cycle, and why."""
    ctrl = _controller()
    arrays = RuntimeController(ctrl.A, ctrl.B, ctrl.C, ctrl.D, T_S, ctrl.limit_A, ctrl.max_step_A / T_S, form=StepForm.ARRAYS)
    kw = dict(
        stats=object(), control=array("d", (0.0, 0.0)), injections=(object(), object()),
        buffers=(array("d", (0.0, 0.0)), array("d", (0.0, 0.0)), array("d", (0.0,))),
        sample_time_s=T_S, gyro_timeout_s=0.05, stale_after_s=2 * T_S, spin_s=0.0, use_wait=False, max_saturation_samples=10,
    )  # fmt: skip
    fast, why = fastcycle.prepare(object(), object(), ctrl, None, **kw)  # type: ignore[arg-type]
    assert fast is None
    assert why == "the gyro (object) is not read on a file descriptor by the compiled cycle"
    python = run_case(tmp_path, True, datagrams(60), controller=arrays)
    assert python.result.cycle == "python"
    assert python.result.cycle_note == "the controller (RuntimeController) has no 2 x 2 scalar form"
    assert python.result.summary()["cycle"] == "python"


def test_no_extension_runs_the_python_cycle(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(fastcycle, "_ext", None)
    monkeypatch.setattr(fastcycle, "UNAVAILABLE", "the compiled cycle is not built (no compiler)")
    python = run_case(tmp_path, True, datagrams(60))
    assert python.result.reason is StopReason.COMPLETED
    assert (python.result.cycle, python.result.cycle_note) == ("python", "the compiled cycle is not built (no compiler)")


def test_a_full_line_hands_the_rest_of_the_write_to_the_bus(tmp_path: Path) -> None:
    """The CAN end is not read for a while: writes come back short and the bus sends the rest."""
    calls: list[int] = []
    python = run_case(tmp_path, False, datagrams(3000), can_delay_s=0.3)
    compiled = run_case(tmp_path, True, datagrams(3000), can_delay_s=0.3, on_write_rest=calls.append)
    assert_same(python, compiled)
    assert calls  # the compiled cycle's write did come back short
