"""Run directories and the sample log.

One directory per session, ``<root>/<YYYYmmdd-HHMMSS>-<label>``, holding

- ``rig.toml``: the resolved rig file (every key, as it ran);
- ``controller.json``: a copy of the artifact that ran;
- ``samples/block-NNNNNN.npy``: the time series, one structured numpy array
  per block of ``block_rows`` samples, each written atomically (temporary
  file + rename) by a writer thread, so a kill -9 loses at most the block in
  memory. Read them without this project::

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
meanwhile waited for it. A real-time session starts the writer on the CPUs
other than the loop's (``writer_cpus``).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import os
import queue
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


class SampleRecorder:
    """Preallocated double-buffered sample log with a writer thread.

    The loop calls ``record(values)`` once per sample with a tuple in the
    order of ``COLUMNS``; when a block fills it is handed to the writer and
    the loop continues in the other buffer.
    """

    def __init__(self, run_dir: Path, block_rows: int = 1000, writer_cpus: frozenset[int] | None = None) -> None:
        self.dir = Path(run_dir) / "samples"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.block_rows = int(block_rows)
        self._width = len(COLUMNS)
        self._free: queue.Queue[array[float]] = queue.Queue()
        for _ in range(2):
            self._free.put(self._new_block())
        self._current = self._new_block()
        self._row = 0
        self._at = 0  # the current row's first value in the block
        self._block_index = 0
        self.rows_written = 0
        self.extra_buffers = 0  # the writer fell behind this many times
        self._full: queue.Queue[tuple[int, array[float], int] | None] = queue.Queue()
        self._headers: dict[int, bytes] = {}
        self._writer_cpus = writer_cpus
        self.error: BaseException | None = None
        self._writer = threading.Thread(target=self._write_loop, name="sample-writer", daemon=True)
        self._writer.start()

    def _header(self, rows: int) -> bytes:
        """What ``np.save`` writes before the data of a block of ``rows`` rows."""
        header = self._headers.get(rows)
        if header is None:
            out = io.BytesIO()
            np.save(out, np.zeros(rows, DTYPE))
            header = out.getvalue()[: -rows * DTYPE.itemsize]
            self._headers[rows] = header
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
        self._full.put((self._block_index, self._current, self._row))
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

    def _write_loop(self) -> None:
        if self._writer_cpus is not None:
            with contextlib.suppress(OSError):  # this thread only (Linux): off the real-time loop's CPU
                os.sched_setaffinity(0, self._writer_cpus)
        while True:
            item = self._full.get()
            if item is None:
                return
            index, buf, rows = item
            try:
                # the float columns of a C-ordered row are DTYPE's fields: the
                # block's bytes are the .npy data of its structured view
                path = self.dir / f"block-{index:06d}.npy"
                tmp = self.dir / f".block-{index:06d}.npy.tmp"
                with open(tmp, "wb", buffering=0) as fh:
                    _write_all(fh, memoryview(self._header(rows)))
                    _write_all(fh, memoryview(buf).cast("B")[: rows * DTYPE.itemsize])
                    os.fsync(fh.fileno())
                os.replace(tmp, path)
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
        if self._row:
            self._full.put((self._block_index, self._current, self._row))
            self._block_index += 1
            self._row = 0
            self._at = 0
        self._full.put(None)
        self._writer.join()
        if self.error is not None:
            raise OSError(f"sample log in {self.dir}: {self.error}") from self.error


def _write_all(fh: io.RawIOBase, data: memoryview) -> None:
    while data:
        n = fh.write(data)
        data = data[n or 0 :]
