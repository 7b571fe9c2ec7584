"""Run directories and the sample log.

One directory per session, ``<root>/<YYYYmmdd-HHMMSS>-<label>``, holding

- ``rig.toml``: the resolved rig file (every key, as it ran);
- ``controller.json``: a copy of the artifact that ran;
- ``samples/block-NNNNNN.npy``: the time series, one structured numpy array
  per block of ``block_rows`` samples, each written atomically (temporary
  file + rename) by a writer thread (a writer process in a real-time
  session), so a kill -9 loses at most the blocks in memory. Read them without this project::

      import glob, numpy as np
      data = np.concatenate([np.load(f) for f in sorted(glob.glob("samples/*.npy"))])
      data["rate_az_rad_s"]            # or pandas.DataFrame(data)

- ``summary.json``: RMS rate error per axis, latency statistics, saturation
  time, stalls, gyro status flags and the reason the loop stopped.

One row per gyro sample. ``time_s`` is the sample's arrival (monotonic; in a
backlog read in one go, estimated from the counter, see ``rig.loop.cycle``),
``latency_s`` from it to the SYNC that carried the command (NaN when nothing
was sent), ``age_s`` how old the sample was when the loop took it, and
``stale`` 1 for a sample too old to act on: it was dropped (a stall), the
command columns then hold what the drives were last sent.

The control loop stores its row tuple into a preallocated float block (an
``array.array`` of doubles: one C-level conversion of 21 values, half of a
numpy row assignment, after the command has left);
the writer thread only writes a full block: the ``.npy`` header (made once
per block length) and the block's bytes, which are the named fields' rows
as they lie in memory, so that it holds the GIL for microseconds (the
writes and the fsync release it). Converting a block of tuples there
instead held the GIL for 0.5-3 ms per block, and a real-time loop waking
meanwhile waited for it. A real-time session's writer is a process on the
CPUs other than the loop's (``writer_cpus``, :mod:`rig.session.block_writer`).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import mmap
import os
import queue
import struct
import subprocess
import sys
import tempfile
import threading
from array import array
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rig.config.files import make_directory
from rig.errors import RecordError

COLUMNS: tuple[str, ...] = (
    "time_s",
    "counter",
    "rate_az_rad_s",
    "rate_el_rad_s",
    "disturbance_az_rad_s",
    "disturbance_el_rad_s",
    "reference_az_rad_s",
    "reference_el_rad_s",
    "error_az_rad_s",
    "error_el_rad_s",
    "command_az_A",
    "command_el_A",
    "applied_az_A",
    "applied_el_A",
    "saturated_az",
    "saturated_el",
    "latency_s",
    "lost_samples",
    "gyro_status",
    "age_s",
    "stale",
)
COLUMN = {name: i for i, name in enumerate(COLUMNS)}
DTYPE = np.dtype([(name, "<f8") for name in COLUMNS])


def new_run_directory(root: Path, label: str) -> Path:
    """Create and return a fresh run directory under ``root``.

    Raises
    ------
    RecordError
        ``root`` cannot be made or written (a file in the way, no permission).
    """
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    make_directory(root, "runs folder")
    for n in range(1000):
        path = root / (f"{stamp}-{label}" + (f"-{n}" if n else ""))
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
        except OSError as exc:
            raise RecordError(f"runs folder {root}: a run directory cannot be made ({exc.strerror or exc})") from None
    raise RecordError(f"runs folder {root}: no new run directory name is free for {stamp}-{label}")


def sample_clock_s(samples: np.ndarray, sample_time_s: float) -> np.ndarray:
    """Each row's time on the rig's sample clock, s from the first row: the
    row index plus the gyro samples lost before it, times the sample time.
    (``time_s`` is when the row's datagram arrived, on this computer's
    monotonic clock: in lockstep it runs faster than the rig.)"""
    lost = np.cumsum(np.asarray(samples["lost_samples"], dtype=float))
    lost -= lost[0] if lost.size else 0.0
    return (np.arange(samples.size) + lost) * sample_time_s


def read_samples(run_dir: Path) -> np.ndarray:
    """All complete blocks of a run, in order, as one structured array."""
    blocks = sorted((Path(run_dir) / "samples").glob("block-*.npy"))
    if not blocks:
        return np.zeros(0, dtype=DTYPE)
    return np.concatenate([np.load(b) for b in blocks])


def npy_header(rows: int) -> bytes:
    """What ``np.save`` writes before the data of a block of ``rows`` rows."""
    out = io.BytesIO()
    np.save(out, np.zeros(rows, DTYPE))
    return out.getvalue()[: -rows * DTYPE.itemsize]


def write_block(directory: Path, index: int, header: bytes, data: memoryview | bytes) -> None:
    """Block ``index`` as ``directory/block-NNNNNN.npy``, atomically (temporary file, fsync, rename).

    Raises
    ------
    OSError
        The file cannot be written.
    """
    path = directory / f"block-{index:06d}.npy"
    tmp = directory / f".block-{index:06d}.npy.tmp"
    with open(tmp, "wb", buffering=0) as fh:
        _write_all(fh, memoryview(header))
        _write_all(fh, memoryview(data).cast("B"))
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class SampleRecorder:
    """Preallocated double-buffered sample log with a writer.

    The loop calls ``record(values)`` once per sample with a tuple in the
    order of ``COLUMNS``; when a block fills it is handed to the writer and
    the loop continues in another buffer.

    The writer is a thread of this process, or with ``writer_cpus`` (a
    real-time session) a process of its own on those CPUs
    (:mod:`rig.session.block_writer`): the blocks then lie in a shared file
    in memory and the loop hands one over by writing its slot number into a
    pipe. A thread of the loop's process on a CPU where other real-time
    processes run (an emulator) can be preempted while it holds the GIL, and
    the loop then waits for it: for tens of milliseconds on a crowded machine.
    """

    def __init__(
        self,
        run_dir: Path,
        block_rows: int = 1000,
        on_error: Callable[[BaseException], None] | None = None,
        writer_cpus: frozenset[int] | None = None,
    ) -> None:
        self.dir = Path(run_dir) / "samples"
        self.dir.mkdir(parents=True, exist_ok=True)
        #: called once with the first write error (the session stops the loop
        #: with it: a run that cannot be recorded is not run blind): in the
        #: writer thread, or for a writer process on the loop's thread, in
        #: :meth:`record`, once the process has answered
        self.on_error = on_error
        self.block_rows = int(block_rows)
        self._width = len(COLUMNS)
        self._row = 0
        self._at = 0  # the current row's first value in the block
        self._block_index = 0
        self.rows_written = 0
        self.extra_buffers = 0  # the writer fell behind this many times
        self._headers: dict[int, bytes] = {}
        self.error: BaseException | None = None
        self._process: _WriterProcess | None = None
        self._look_at_row = -1  # a writer process: the row of the block at which its answers are read
        if writer_cpus is not None:
            self._process = _WriterProcess(self.dir, self.block_rows * DTYPE.itemsize, _PROCESS_SLOTS, writer_cpus)
            self._slot = self._process.free.pop()
            self._current: array[float] | memoryview[float] = self._process.slot(self._slot)
            return
        self._free: queue.Queue[array[float]] = queue.Queue()
        for _ in range(2):
            self._free.put(self._new_block())
        self._current = self._new_block()
        self._full: queue.Queue[tuple[int, array[float], int] | None] = queue.Queue()
        self._writer = threading.Thread(target=self._write_loop, name="sample-writer", daemon=True)
        self._writer.start()

    def _header(self, rows: int) -> bytes:
        header = self._headers.get(rows)
        if header is None:
            header = self._headers[rows] = npy_header(rows)
        return header

    def _new_block(self) -> array[float]:
        return array("d", bytes(8 * self.block_rows * len(COLUMNS)))

    def record(self, values: tuple[float, ...]) -> None:
        at = self._at
        end = at + self._width
        self._current[at:end] = array("d", values)
        self._at = end
        self._row = row = self._row + 1
        if row == self.block_rows:
            self._hand_over()
        elif row == self._look_at_row:
            self._look_at_writer()

    def cyclic_room(self) -> tuple[object, int, int]:
        """For a compiled cycle that writes the rows itself: the current block
        (a writable buffer of doubles), the index of the next row's first
        value, and how many rows may go in before :meth:`cyclic_written` must
        be told (the block's end, or the row at which :meth:`record` would
        look at the writer process)."""
        row = self._row
        stop = self.block_rows
        if row < self._look_at_row < stop:
            stop = self._look_at_row
        return self._current, self._at, stop - row

    def cyclic_written(self, rows: int) -> None:
        """``rows`` rows were written in place (at most :meth:`cyclic_room`'s):
        what :meth:`record` does after as many."""
        self._at += rows * self._width
        self._row = row = self._row + rows
        if row == self.block_rows:
            self._hand_over()
        elif row == self._look_at_row:
            self._look_at_writer()

    def _hand_over(self) -> None:
        if self._process is not None:
            self._hand_over_to_process()
            return
        self._full.put((self._block_index, self._current, self._row))  # type: ignore[arg-type]
        self._block_index += 1
        try:
            self._current = self._free.get_nowait()
        except queue.Empty:
            # The writer is behind: keep going in a fresh buffer rather than
            # block the loop (counted in the summary, never silent).
            self._current = self._new_block()
            self.extra_buffers += 1
        self._row = 0
        self._at = 0

    def _hand_over_to_process(self) -> None:
        proc = self._process
        assert proc is not None
        try:
            if self._slot >= 0:
                proc.hand_over(self._slot, self._block_index, self._row)
            else:  # a block of the fallback (see below)
                data = memoryview(self._current).cast("B")[: self._row * DTYPE.itemsize]
                write_block(self.dir, self._block_index, self._header(self._row), data)
                self.rows_written += self._row
            proc.collect()
        except OSError as exc:  # the writer process is gone
            self._failed(exc)
        self._check_process()
        self._look_at_row = _LOOK_EVERY_ROWS  # until the blocks handed over are answered
        self._block_index += 1
        if proc.free:
            self._slot = proc.free.pop()
            self._current = proc.slot(self._slot)
        else:
            # The writer is far behind (every slot waiting): this block is
            # written here, on the loop's thread, rather than lost (counted).
            self.extra_buffers += 1
            self._slot = -1
            self._current = self._new_block()
        self._row = 0
        self._at = 0

    def _look_at_writer(self) -> None:
        """A writer process with blocks to answer for: take its answers (one read,
        never blocking), so that its failure stops the loop before the next block
        is due."""
        proc = self._process
        assert proc is not None
        try:
            proc.collect()
        except OSError as exc:
            self._failed(exc)
        self._check_process()
        self._look_at_row = self._row + _LOOK_EVERY_ROWS if proc.outstanding else -1

    def _check_process(self) -> None:
        proc = self._process
        if proc is not None and proc.failure and self.error is None:
            self._failed(OSError(proc.failure))

    def _failed(self, exc: BaseException) -> None:
        """A block not written: kept for :meth:`close`, the first one to ``on_error`` at once."""
        if self.error is not None:
            return
        self.error = exc
        if self.on_error is not None:
            self.on_error(exc)

    def _write_loop(self) -> None:
        while True:
            item = self._full.get()
            if item is None:
                return
            index, buf, rows = item
            try:
                # the float columns of a C-ordered row are DTYPE's fields: the
                # block's bytes are the .npy data of its structured view
                write_block(self.dir, index, self._header(rows), memoryview(buf).cast("B")[: rows * DTYPE.itemsize])
                self.rows_written += rows
            except BaseException as exc:  # reported by close(), and to on_error at once
                self._failed(exc)
            finally:
                self._free.put(buf)

    def close(self) -> None:
        """Write the partial block and wait for the writer.

        Raises
        ------
        OSError
            If a block could not be written (naming the directory and the error).
        """
        if self._process is not None:
            self._close_process()
        else:
            if self._row:
                self._full.put((self._block_index, self._current, self._row))  # type: ignore[arg-type]
                self._block_index += 1
                self._row = 0
                self._at = 0
            self._full.put(None)
            self._writer.join()
        if self.error is not None:
            raise OSError(f"sample log in {self.dir}: {self.error}") from self.error

    def _close_process(self) -> None:
        proc = self._process
        assert proc is not None
        try:
            if self._row and self._slot >= 0:
                proc.hand_over(self._slot, self._block_index, self._row)
            elif self._row:  # a block of the fallback: written here
                data = memoryview(self._current).cast("B")[: self._row * DTYPE.itemsize]
                write_block(self.dir, self._block_index, self._header(self._row), data)
                self.rows_written += self._row
            self._row = 0
        except OSError as exc:
            self._failed(exc)
        self._current = array("d")  # the last view of the shared file, released
        written, problem = proc.close()
        self.rows_written += written
        if problem and self.error is None:
            self.error = OSError(problem)


def _write_all(fh: io.RawIOBase, data: memoryview) -> None:
    while data:
        n = fh.write(data)
        data = data[n or 0 :]


#: Blocks in the writer process's shared file (8 s of samples at 2 kHz in 1000-row blocks).
_PROCESS_SLOTS = 16
#: While a writer process has blocks to answer for, its answers are read every
#: this many rows (one non-blocking read; 25 ms at 2 kHz)
_LOOK_EVERY_ROWS = 50
_COMMAND = struct.Struct("<iii")  # slot, block index, rows; slot -1: no more
_REPLY = struct.Struct("<ii")  # slot, rows written (-1: failed; the reason on its stderr)


class _WriterProcess:
    """The parent's side of :mod:`rig.session.block_writer`."""

    def __init__(self, directory: Path, block_bytes: int, n_slots: int, cpus: frozenset[int]) -> None:
        shm = "/dev/shm" if os.path.isdir("/dev/shm") else None
        fd, path = tempfile.mkstemp(prefix="gimbal-rig-samples-", dir=shm)
        try:
            os.ftruncate(fd, block_bytes * n_slots)
            self._map = mmap.mmap(fd, block_bytes * n_slots)
        finally:
            os.close(fd)
        self.path = path
        self._block_bytes = block_bytes
        self.free = list(range(n_slots - 1, -1, -1))
        # started from this thread on the writer's CPUs (a child inherits them):
        # its interpreter's start is not the loop CPU's work either; and at
        # normal priority (the session's thread may be at SCHED_FIFO already,
        # which a child inherits too)
        before = os.sched_getaffinity(0)
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cpus)
        if policy != os.SCHED_OTHER:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "rig.session.block_writer", path, str(directory), str(block_bytes),
                 ",".join(str(c) for c in sorted(cpus))],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            )  # fmt: skip
        finally:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, before)
            if policy != os.SCHED_OTHER:
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(0, policy, param)
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._to = self._proc.stdin.fileno()
        self._from = self._proc.stdout.fileno()
        os.set_blocking(self._from, False)
        assert self._proc.stderr is not None
        self._err = self._proc.stderr.fileno()
        os.set_blocking(self._err, False)
        self._err_text = b""  # what its stderr said, read during the run
        self._pending = b""
        self.written = 0
        self.failed = 0
        #: blocks handed over and not answered yet
        self.outstanding = 0
        #: the first failure it reported (its stderr line), "" while none
        self.failure = ""

    def slot(self, i: int) -> memoryview[float]:
        """Slot ``i`` as doubles (the loop writes its rows there)."""
        b = self._block_bytes
        return memoryview(self._map)[i * b : (i + 1) * b].cast("d")

    def hand_over(self, slot: int, index: int, rows: int) -> None:
        """Slot ``slot`` holds block ``index`` of ``rows`` rows: write it (one small ``write``)."""
        os.write(self._to, _COMMAND.pack(slot, index, rows))
        self.outstanding += 1

    def collect(self) -> None:
        """Take back the slots written so far (never blocks).

        Raises
        ------
        OSError
            The writer process is gone (its answers ended).
        """
        try:
            data = os.read(self._from, 4096)
        except BlockingIOError:
            return
        if not data:
            raise OSError(f"the sample writer process ended (exit status {self._proc.poll()})")
        self._take(data)

    def _take(self, data: bytes) -> None:
        data = self._pending + data
        n = len(data) - len(data) % _REPLY.size
        for slot, rows in _REPLY.iter_unpack(data[:n]):
            self.free.append(slot)
            self.outstanding -= 1
            if rows < 0:
                self.failed += 1
                if not self.failure:
                    # its reason went to stderr before the answer (a line: flushed)
                    with contextlib.suppress(OSError):
                        self._err_text += os.read(self._err, 65536)
                    lines = self._err_text.decode(errors="replace").strip().splitlines()
                    self.failure = lines[-1] if lines else f"the sample writer could not write slot {slot}"
            else:
                self.written += rows
        self._pending = data[n:]

    def close(self) -> tuple[int, str]:
        """No more blocks: wait for the writer; (rows written, the failure or "")."""
        problem = ""
        with contextlib.suppress(OSError):
            os.write(self._to, _COMMAND.pack(-1, 0, 0))
        try:
            out, err = self._proc.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            out, err = self._proc.communicate()
            problem = "the sample writer did not finish within 30 s"
        self._take(out)  # the replies still on its stdout
        text = (self._err_text + err).decode(errors="replace").strip()
        if self._proc.returncode != 0 or self.failed or text:
            problem = problem or text or f"the sample writer exited with status {self._proc.returncode}"
        try:
            self._map.close()
        finally:
            with contextlib.suppress(OSError):
                os.unlink(self.path)
        return self.written, problem
