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
  time and the reason the loop stopped.

The control loop stores its row tuple into a preallocated float block (an
``array.array`` of doubles: one C-level conversion of 19 values, half of a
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
from pathlib import Path

import numpy as np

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
)
COLUMN = {name: i for i, name in enumerate(COLUMNS)}
DTYPE = np.dtype([(name, "<f8") for name in COLUMNS])


def new_run_directory(root: Path, label: str) -> Path:
    """Create and return a fresh run directory under ``root``."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    root.mkdir(parents=True, exist_ok=True)
    for n in range(1000):
        path = root / (f"{stamp}-{label}" + (f"-{n}" if n else ""))
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"cannot create a new run directory under {root}")


def sample_clock_s(samples: np.ndarray, sample_time_s: float) -> np.ndarray:
    """Each row's time on the rig's sample clock, s from the first row: the
    row index plus the gyro samples lost before it, times the sample time.
    (``time_s`` is when the row's datagram was read, on this computer's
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

    def __init__(self, run_dir: Path, block_rows: int = 1000, writer_cpus: frozenset[int] | None = None) -> None:
        self.dir = Path(run_dir) / "samples"
        self.dir.mkdir(parents=True, exist_ok=True)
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
        except OSError as exc:  # the writer process is gone: reported by close()
            self.error = self.error or exc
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
            except BaseException as exc:  # reported by close()
                self.error = exc
            finally:
                self._free.put(buf)

    def close(self) -> None:
        """Write the partial block and wait for the writer.

        Raises
        ------
        OSError
            If a block could not be written.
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
            self.error = self.error or exc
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
        # its interpreter's start is not the loop CPU's work either
        before = os.sched_getaffinity(0)
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cpus)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "rig.session.block_writer", path, str(directory), str(block_bytes),
                 ",".join(str(c) for c in sorted(cpus))],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            )  # fmt: skip
        finally:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, before)
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._to = self._proc.stdin.fileno()
        self._from = self._proc.stdout.fileno()
        os.set_blocking(self._from, False)
        self._pending = b""
        self.written = 0
        self.failed = 0

    def slot(self, i: int) -> memoryview[float]:
        """Slot ``i`` as doubles (the loop writes its rows there)."""
        b = self._block_bytes
        return memoryview(self._map)[i * b : (i + 1) * b].cast("d")

    def hand_over(self, slot: int, index: int, rows: int) -> None:
        """Slot ``slot`` holds block ``index`` of ``rows`` rows: write it (one small ``write``)."""
        os.write(self._to, _COMMAND.pack(slot, index, rows))

    def collect(self) -> None:
        """Take back the slots written so far (never blocks)."""
        try:
            data = os.read(self._from, 4096)
        except BlockingIOError:
            return
        self._take(data)

    def _take(self, data: bytes) -> None:
        data = self._pending + data
        n = len(data) - len(data) % _REPLY.size
        for slot, rows in _REPLY.iter_unpack(data[:n]):
            self.free.append(slot)
            if rows < 0:
                self.failed += 1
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
        text = err.decode(errors="replace").strip()
        if self._proc.returncode != 0 or self.failed or text:
            problem = problem or text or f"the sample writer exited with status {self._proc.returncode}"
        try:
            self._map.close()
        finally:
            with contextlib.suppress(OSError):
                os.unlink(self.path)
        return self.written, problem
