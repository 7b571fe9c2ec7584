"""The CAN trace of a run: every frame the master sent and received.

Two ways in. The cyclic path's frames, from the real-time thread, are only
packed into a preallocated ring (:meth:`CanTrace.record`: ``struct.pack_into``,
no allocation, no lock). Everything else - the bring-up's and the safe stop's
SDOs, NMT, heartbeats, EMCY, the disable frames, from whichever thread sends
or receives them, in any phase - goes through :meth:`CanTrace.record_shared`,
a list under a lock that the ring's thread never takes. A writer thread
appends the filled part of the ring to ``can-trace.raw`` with one
``os.write`` (the GIL is released while the kernel copies), and the shared
frames after it; and a converter in its own process,
at a lower priority and off the loop's CPU, turns the raw records into the
format asked for with python-can's writers (BLF by default, ASC, or
candump's text log). So the formatting, compression and Python objects of
python-can never run in the loop's process while it cycles. The two ways in
interleave in the raw file chunk by chunk; the converter writes the frames
in time order (it holds the last :data:`REORDER_S` back to sort them). If the
converter fails, the raw file stays and ``python -m rig.session.can_trace
RAW OUT`` converts it again.

The raw file: the 16-byte header ``b"GRCANTR1"`` + the float64 epoch time of
monotonic zero, then 24-byte records ``<d I B B 2x 8s``: the monotonic time
(s), the identifier, flags (bit 0 received, bit 1 remote, bit 2 error, bit 3 a 29-bit identifier), the
length and the data (zero-padded).
"""

from __future__ import annotations

import bisect
import contextlib
import os
import struct
import sys
import threading
import time
from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from rig.config.run_records import TraceFormat

MAGIC = b"GRCANTR1"
HEADER = struct.Struct("<8sd")
RECORD = struct.Struct("<dIBB2x8s")
RX, REMOTE, ERROR, EXTENDED = 1, 2, 4, 8
#: The converter writes a frame once it has read one this much later: a
#: shared frame is in the file at most a flush interval (50 ms) plus its
#: ``send`` after its time, far less than this.
REORDER_S = 2.0


@dataclass(frozen=True)
class TraceSummary:
    """What the trace holds, for summary.json."""

    path: str | None
    raw_path: str
    frames: int
    frames_dropped: int
    converted: bool
    error: str | None

    def document(self) -> dict[str, object]:
        return {
            "path": self.path,
            "raw_path": self.raw_path,
            "frames": self.frames,
            "frames_dropped": self.frames_dropped,
            "converted": self.converted,
            "error": self.error,
        }


class CanTrace:
    """Records frames from the real-time thread, writes them off it.

    Parameters
    ----------
    run_dir : the run directory; the trace is ``can-trace.<format>`` there.
    trace_format : the file format of the finished trace.
    capacity_frames : ring size; at 2 kHz a cycle has about five frames, so
        the default holds 6.5 s of traffic, far beyond the writer's period.
    flush_interval_s : how often the writer thread empties the ring.
    converter_cpus : CPUs the converter process may use (None: any).
    writer_cpu : the CPU of the writer thread (None: any). In real time, the
        loop's: at normal priority there it runs only while the loop waits,
        and when it holds the GIL the loop takes it back within microseconds;
        on another CPU a real-time process (an emulator) can preempt it
        holding the GIL, and the loop then waits for that process.
    """

    def __init__(
        self,
        run_dir: Path,
        trace_format: TraceFormat = TraceFormat.BLF,
        capacity_frames: int = 65536,
        flush_interval_s: float = 0.05,
        converter_cpus: set[int] | None = None,
        writer_cpu: int | None = None,
    ) -> None:
        if trace_format is TraceFormat.OFF:
            raise ValueError("a trace that is off is no CanTrace; do not create one")
        self.format = trace_format
        self.raw_path = Path(run_dir) / "can-trace.raw"
        self.path = Path(run_dir) / f"can-trace{trace_format.suffix}"
        self._capacity = int(capacity_frames)
        self._ring = bytearray(self._capacity * RECORD.size)
        self._pack = RECORD.pack_into
        # [frames recorded (by the real-time thread only), frames written to
        # the file (by the writer only), frames dropped on a full ring]: an
        # array, so that a compiled cycle records into the ring as record() does
        self._positions = array("q", bytes(8 * 3))
        # the frames off the cycle, from any thread (at most capacity_frames between two flushes)
        self._shared: list[bytes] = []
        self._shared_lock = threading.Lock()
        self._shared_frames = 0
        self._shared_dropped = 0
        self._closed = False
        self._error: str | None = None
        self.summary: TraceSummary | None = None  # what close() found
        self._fd = os.open(self.raw_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.write(self._fd, HEADER.pack(MAGIC, time.time() - time.monotonic()))
        self._stop = threading.Event()
        self._interval_s = float(flush_interval_s)
        self._writer_cpu = writer_cpu
        self._converter = _Converter(self.raw_path, self.path, converter_cpus)
        self._writer = threading.Thread(target=self._write_loop, name="can-trace-writer", daemon=True)
        self._writer.start()

    def record(self, timestamp_s: float, can_id: int, data: bytes | bytearray, flags: int = 0) -> None:
        """One frame (real-time thread): a pack into the ring, or a count if it is full."""
        positions = self._positions
        head = positions[0]
        if head - positions[1] >= self._capacity:
            positions[2] += 1
            return
        self._pack(self._ring, (head % self._capacity) * RECORD.size, timestamp_s, can_id, flags, len(data), data)
        positions[0] = head + 1

    def cyclic_ring(self) -> tuple[bytearray, int, array[int], str]:
        """For a compiled cycle that records its frames into the ring itself,
        as :meth:`record` does: the ring, its capacity in frames, the positions
        (frames recorded, frames written, frames dropped: the cycle advances
        the first and counts the third) and the record's layout (a
        :mod:`struct` format: time, identifier, flags, length, data)."""
        return self._ring, self._capacity, self._positions, RECORD.format

    @property
    def frames_dropped(self) -> int:
        """Frames the real-time thread found no room for in the ring."""
        return self._positions[2]

    def record_shared(self, timestamp_s: float, can_id: int, data: bytes | bytearray, flags: int = 0) -> None:
        """One frame from any thread but the cycle's (off-cycle traffic); after :meth:`close`, ignored."""
        rec = RECORD.pack(timestamp_s, can_id, flags, len(data), data)
        with self._shared_lock:
            if self._closed:
                return
            if len(self._shared) >= self._capacity:
                self._shared_dropped += 1
                return
            self._shared.append(rec)
            self._shared_frames += 1

    @property
    def frames(self) -> int:
        """Frames recorded so far, both ways in."""
        return self._positions[0] + self._shared_frames

    def _flush(self) -> None:
        self._flush_ring()
        self._flush_shared()

    def _flush_ring(self) -> None:
        positions = self._positions
        head, tail = positions[0], positions[1]
        if head == tail:
            return
        view = memoryview(self._ring)
        start, end = (tail % self._capacity) * RECORD.size, (head % self._capacity) * RECORD.size
        chunks = [view[start:end]] if start < end else [view[start:], view[:end]]
        for chunk in chunks:
            while chunk:
                chunk = chunk[os.write(self._fd, chunk) :]
        positions[1] = head

    def _flush_shared(self) -> None:
        with self._shared_lock:
            shared, self._shared = self._shared, []
        if shared:
            chunk = memoryview(b"".join(shared))
            while chunk:
                chunk = chunk[os.write(self._fd, chunk) :]

    def _write_loop(self) -> None:
        if self._writer_cpu is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, {self._writer_cpu})  # this thread only
        while not self._stop.wait(self._interval_s):
            try:
                self._flush()
            except OSError as exc:
                # Losing the trace is no reason to stop the gimbal; it is said
                # in the summary, and the ring keeps counting what it drops.
                self._error = f"writing {self.raw_path}: {exc.strerror or exc}"
                return

    def close(self, timeout_s: float = 600.0) -> TraceSummary:
        """Write what is left and wait for the converter (after the drives are safe)."""
        self._stop.set()
        self._writer.join()
        with self._shared_lock:
            self._closed = True  # what comes now (a late answer) is no part of this run's file
        if self._error is None:
            try:
                self._flush()
            except OSError as exc:
                self._error = f"writing {self.raw_path}: {exc.strerror or exc}"
        os.close(self._fd)
        converted, problem = self._converter.finish(timeout_s)
        if not converted and self._error is None:
            self._error = f"converting to {self.path.name} failed ({problem})"
        self.summary = TraceSummary(
            str(self.path) if converted else None,
            str(self.raw_path),
            self.frames,
            self.frames_dropped + self._shared_dropped,
            converted,
            self._error,
        )
        return self.summary


class _Converter:
    """The converter process: spawned at normal scheduling (posix_spawn sets
    it, so it never runs at the loop's SCHED_FIFO priority, not even while
    Python starts); it ends when its standard input closes."""

    def __init__(self, raw: Path, out: Path, cpus: set[int] | None) -> None:
        argv = [sys.executable, "-m", "rig.session.can_trace", str(raw), str(out), "--follow"]
        if cpus:
            argv += ["--cpus", ",".join(str(c) for c in sorted(cpus))]
        stdin_r, self._stdin_w = os.pipe()
        self._stderr_r, stderr_w = os.pipe()
        actions = [
            (os.POSIX_SPAWN_DUP2, stdin_r, 0),
            (os.POSIX_SPAWN_OPEN, 1, os.devnull, os.O_WRONLY, 0),
            (os.POSIX_SPAWN_DUP2, stderr_w, 2),
        ]
        try:
            self._pid = os.posix_spawn(
                sys.executable,
                argv,
                dict(os.environ),
                file_actions=actions,
                scheduler=(os.SCHED_OTHER, os.sched_param(0)),
            )
        finally:
            os.close(stdin_r)
            os.close(stderr_w)

    def finish(self, timeout_s: float) -> tuple[bool, str]:
        """Close its input and wait for it to drain the file: (converted, why not)."""
        os.close(self._stdin_w)
        deadline = time.monotonic() + timeout_s
        while True:
            pid, raw_status = os.waitpid(self._pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() > deadline:
                os.kill(self._pid, 9)
                os.waitpid(self._pid, 0)
                os.close(self._stderr_r)
                return False, f"still running after {timeout_s:g} s, killed"
            time.sleep(0.02)
        status = os.waitstatus_to_exitcode(raw_status)
        with os.fdopen(self._stderr_r, "rb") as fh:
            lines = fh.read().decode(errors="replace").strip().splitlines()
        return status == 0, (lines[-1] if lines else f"exit status {status}")


def read_raw(fh: BinaryIO) -> tuple[float, list[tuple[float, int, int, bytes]]]:
    """The epoch offset and every complete record of a raw trace file, in time order."""
    epoch_offset_s = _read_header(fh)
    frames = []
    while len(rec := fh.read(RECORD.size)) == RECORD.size:
        t, can_id, flags, dlc, data = RECORD.unpack(rec)
        frames.append((t, can_id, flags, data[:dlc]))
    frames.sort(key=_time)  # stable: frames of one time stay as recorded
    return epoch_offset_s, frames


def _time(frame: tuple[float, int, int, bytes]) -> float:
    return frame[0]


def _read_header(fh: BinaryIO) -> float:
    head = fh.read(HEADER.size)
    if len(head) != HEADER.size or head[:8] != MAGIC:
        raise ValueError(f"{getattr(fh, 'name', 'trace')}: not a gimbal-rig raw CAN trace")
    return float(HEADER.unpack(head)[1])


def _writer_for(out: Path):  # type: ignore[no-untyped-def]
    import can

    suffix = out.suffix.lower()
    if suffix == ".blf":
        return can.BLFWriter(out)
    if suffix == ".asc":
        return can.ASCWriter(out)
    if suffix == ".log":
        return can.CanutilsLogWriter(out, channel="can0")
    raise ValueError(f"{out}: unknown trace format {suffix!r} (allowed: .blf, .asc, .log)")


def convert(raw: Path, out: Path, follow_stdin: bool = False) -> int:
    """Convert ``raw`` into ``out``; with ``follow_stdin`` keep reading the
    growing file until standard input closes. Returns the frame count."""
    import can

    writer = _writer_for(out)
    count = 0
    try:
        with open(raw, "rb") as fh:
            while True:
                try:
                    offset_s = _read_header(fh)
                    break
                except ValueError:
                    if not follow_stdin:
                        raise
                    fh.seek(0)
                    time.sleep(0.05)
            done = not follow_stdin
            stdin_done = threading.Event()
            if follow_stdin:

                def wait_for_end_of_input() -> None:
                    sys.stdin.buffer.read()
                    stdin_done.set()

                threading.Thread(target=wait_for_end_of_input, daemon=True).start()
            pending = b""
            held: list[
                tuple[float, int, int, bytes]
            ] = []  # read, not yet written (sorted on the way out)
            newest_s = float("-inf")
            while True:
                last_pass = done or stdin_done.is_set()
                chunk = fh.read(1 << 20)
                pending += chunk
                n = len(pending) // RECORD.size
                for i in range(n):
                    t, can_id, flags, dlc, data = RECORD.unpack_from(pending, i * RECORD.size)
                    newest_s = max(newest_s, t)
                    held.append((t, can_id, flags, data[:dlc]))
                pending = pending[n * RECORD.size :]
                at_end = not chunk and last_pass
                held.sort(key=_time)  # stable, and linear on the runs already in order
                # what is REORDER_S older than the newest frame read cannot be overtaken any more
                ready = (
                    len(held)
                    if at_end
                    else bisect.bisect_right(held, newest_s - REORDER_S, key=_time)
                )
                for t, can_id, flags, data in held[:ready]:
                    writer.on_message_received(
                        can.Message(
                            timestamp=t + offset_s,
                            arbitration_id=can_id,
                            # a 29-bit frame may have a small number (0x081 is not node 1's EMCY then)
                            is_extended_id=bool(flags & EXTENDED) or can_id > 0x7FF,
                            is_remote_frame=bool(flags & REMOTE),
                            is_error_frame=bool(flags & ERROR),
                            is_rx=bool(flags & RX),
                            dlc=len(data),
                            data=data,
                            channel=0,
                        )
                    )
                count += ready
                del held[:ready]
                if at_end:
                    return count
                if not chunk:
                    time.sleep(0.05)
    finally:
        writer.stop()


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m rig.session.can_trace", description="convert a raw CAN trace")
    p.add_argument("raw", type=Path)
    p.add_argument("out", type=Path, help="the trace to write: .blf, .asc or .log (candump)")
    p.add_argument("--follow", action="store_true", help="follow the growing file until stdin closes")
    p.add_argument("--cpus", default="", help="CPUs to run on, e.g. 1 or 0,1")
    args = p.parse_args(argv)
    try:
        os.nice(10)
        if args.cpus and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {int(c) for c in args.cpus.split(",")})
        if hasattr(os, "sched_setscheduler"):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        n = convert(args.raw, args.out, follow_stdin=args.follow)
    except (OSError, ValueError) as exc:
        print(f"can_trace: {exc}", file=sys.stderr)
        return 1
    print(f"{n} frames -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
