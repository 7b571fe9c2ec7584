"""The CAN trace of a run: every frame the master sent and received.

The real-time thread only packs each frame into a preallocated ring
(``struct.pack_into``, no allocation, no lock); a writer thread appends the
filled part of the ring to ``can-trace.raw`` with one ``os.write`` (the GIL
is released while the kernel copies); and a converter in its own process,
at a lower priority and off the loop's CPU, turns the raw records into the
format asked for with python-can's writers (BLF by default, ASC, or
candump's text log). So the formatting, compression and Python objects of
python-can never run in the loop's process while it cycles. If the
converter fails, the raw file stays and ``python -m rig.session.can_trace
RAW OUT`` converts it again.

The raw file: the 16-byte header ``b"GRCANTR1"`` + the float64 epoch time of
monotonic zero, then 24-byte records ``<d I B B 2x 8s``: the monotonic time
(s), the identifier, flags (bit 0 received, bit 1 remote, bit 2 error), the
length and the data (zero-padded).
"""

from __future__ import annotations

import contextlib
import os
import struct
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from rig.config.run_records import TraceFormat

MAGIC = b"GRCANTR1"
HEADER = struct.Struct("<8sd")
RECORD = struct.Struct("<dIBB2x8s")
RX, REMOTE, ERROR = 1, 2, 4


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
        self._head = 0  # frames recorded; written by the real-time thread only
        self._tail = 0  # frames written to the file; by the writer only
        self.frames_dropped = 0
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
        head = self._head
        if head - self._tail >= self._capacity:
            self.frames_dropped += 1
            return
        self._pack(self._ring, (head % self._capacity) * RECORD.size, timestamp_s, can_id, flags, len(data), data)
        self._head = head + 1

    @property
    def frames(self) -> int:
        return self._head

    def _flush(self) -> None:
        head, tail = self._head, self._tail
        if head == tail:
            return
        view = memoryview(self._ring)
        start, end = (tail % self._capacity) * RECORD.size, (head % self._capacity) * RECORD.size
        chunks = [view[start:end]] if start < end else [view[start:], view[:end]]
        for chunk in chunks:
            while chunk:
                chunk = chunk[os.write(self._fd, chunk) :]
        self._tail = head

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
            self._head,
            self.frames_dropped,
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
    """The epoch offset and every complete record of a raw trace file."""
    epoch_offset_s = _read_header(fh)
    frames = []
    while len(rec := fh.read(RECORD.size)) == RECORD.size:
        t, can_id, flags, dlc, data = RECORD.unpack(rec)
        frames.append((t, can_id, flags, data[:dlc]))
    return epoch_offset_s, frames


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
            while True:
                last_pass = done or stdin_done.is_set()
                chunk = fh.read(1 << 20)
                pending += chunk
                n = len(pending) // RECORD.size
                for i in range(n):
                    t, can_id, flags, dlc, data = RECORD.unpack_from(pending, i * RECORD.size)
                    writer.on_message_received(
                        can.Message(
                            timestamp=t + offset_s,
                            arbitration_id=can_id,
                            is_extended_id=can_id > 0x7FF,
                            is_remote_frame=bool(flags & REMOTE),
                            is_error_frame=bool(flags & ERROR),
                            is_rx=bool(flags & RX),
                            dlc=dlc,
                            data=data[:dlc],
                            channel=0,
                        )
                    )
                count += n
                pending = pending[n * RECORD.size :]
                if not chunk:
                    if last_pass:
                        return count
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
