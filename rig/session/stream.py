"""The loop's rows in shared memory, for a consumer in another process.

A :class:`SampleStream` is a recorder (the loop calls ``record(row)`` once
per sample, after the command has left) that writes each row into a block
of shared memory allocated (and touched) before the run, publishes the row
count after the row, and hands the row on to the session's own recorder.
A consumer in another process (:class:`StreamReader`, e.g. a live
identification's EKF) reads the rows the loop has passed, in blocks, at its
own pace: it shares no lock and no interpreter with the loop, so however
long it computes, the cycle never waits for it.

In lockstep (``hold_back_rows``), where the rig waits for the loop's SYNC
and its time is the sample count, the stream holds the loop back while the
consumer is more than that many rows behind (at most :data:`HOLD_MAX_S` a
sample, so that the cycles that carry the heartbeat go on): no sample is late in rig time,
and what the loop does on the consumer's word (stop on convergence) lands
where it would in real time with a consumer that keeps up. Never in real
time.

Layout: a header of int64 (``[count, ended, consumed]``), then ``capacity`` rows of
float64 in the order of :data:`rig.session.runlog.COLUMNS`. One writer (the
loop's thread), any readers; a row is written before the count that makes
it visible (x86-64 makes one thread's stores visible in program order).
"""

from __future__ import annotations

import contextlib
import time
from multiprocessing import shared_memory

import numpy as np

from rig.loop.cycle import Recorder
from rig.session.runlog import COLUMNS

__all__ = ["SampleStream", "StreamReader"]

_HEADER = 3  # int64: rows recorded, ended (1 when the loop is over), rows the consumer is done with
_HOLD_POLL_S = 2e-4
#: A held loop goes on after this long all the same, one sample at a time:
#: its cycles carry the master heartbeat, and the drives' consumers take the
#: torque away after 0.2 s without one.
HOLD_MAX_S = 0.005


class SampleStream:
    """Rows into shared memory, then on to ``downstream`` (see the module docstring).

    Parameters
    ----------
    capacity : rows kept; rows beyond are passed on but not kept (the count
        still says how many the loop recorded)
    hold_back_rows : lockstep only: the loop waits in :meth:`record` while
        the consumer is more than this many rows behind (None: never)
    """

    def __init__(self, capacity: int, hold_back_rows: int | None = None) -> None:
        self.capacity = max(int(capacity), 1)
        self.hold_back_rows = hold_back_rows
        self.width = len(COLUMNS)
        self._shm = shared_memory.SharedMemory(
            create=True, size=8 * (_HEADER + self.capacity * self.width)
        )
        self._header = np.ndarray((_HEADER,), np.int64, self._shm.buf)
        self._rows = np.ndarray(
            (self.capacity, self.width), np.float64, self._shm.buf, offset=8 * _HEADER
        )
        self._rows.fill(0.0)  # every page touched now, not on the cycle
        self._header[:] = 0
        self._downstream: Recorder | None = None
        self.count = 0

    @property
    def name(self) -> str:
        """The shared memory's name, for :class:`StreamReader`."""
        return self._shm.name

    def tee(self, downstream: Recorder) -> SampleStream:
        """This stream, handing each row on to ``downstream`` (the sample log)."""
        self._downstream = downstream
        return self

    def record(self, values: tuple[float, ...]) -> None:
        k = self.count
        if k < self.capacity:
            self._rows[k] = values
        self.count = k + 1
        self._header[0] = k + 1
        if self._downstream is not None:
            self._downstream.record(values)
        if self.hold_back_rows is not None:
            header = self._header
            give_up = time.monotonic() + HOLD_MAX_S
            while k - header[2] > self.hold_back_rows and time.monotonic() < give_up:
                time.sleep(_HOLD_POLL_S)  # lockstep: the rig waits for the SYNC

    def end(self) -> None:
        """The loop is over: no row will follow (a consumer then finishes what is there)."""
        self._header[1] = 1

    def release(self) -> None:
        """Hold the loop back no more (the consumer is done, or gone)."""
        self.hold_back_rows = None

    def close(self) -> None:
        """Release and remove the shared memory (the consumers must be done with it)."""
        # the views must go before the buffer can be released
        del self._header, self._rows
        with contextlib.suppress(BufferError):
            self._shm.close()
        with contextlib.suppress(FileNotFoundError):
            self._shm.unlink()


class StreamReader:
    """The consumer's side of a :class:`SampleStream`, in another process.

    Parameters
    ----------
    name : :attr:`SampleStream.name`
    capacity : :attr:`SampleStream.capacity`
    """

    def __init__(self, name: str, capacity: int) -> None:
        # (a child of the session's process shares its resource tracker: the
        # creator's unlink is the one that counts)
        self._shm = shared_memory.SharedMemory(name=name)
        self.capacity = int(capacity)
        self.width = len(COLUMNS)
        self._header = np.ndarray((_HEADER,), np.int64, self._shm.buf)
        self._rows = np.ndarray(
            (self.capacity, self.width), np.float64, self._shm.buf, offset=8 * _HEADER
        )

    @property
    def count(self) -> int:
        """Rows the loop has recorded so far."""
        return int(self._header[0])

    @property
    def ended(self) -> bool:
        """The loop is over (every row it will record is counted)."""
        return bool(self._header[1])

    def consumed(self, rows: int) -> None:
        """The consumer is done with the rows before ``rows`` (what a lockstep loop waits for)."""
        self._header[2] = rows

    def done(self) -> None:
        """The consumer needs no more rows: a lockstep loop waits for it no more."""
        self._header[2] = np.iinfo(np.int64).max // 2

    def rows(self, start: int, stop: int) -> np.ndarray:
        """A copy of rows ``start`` .. ``stop`` (exclusive; at most the capacity), shape (n, width)."""
        stop = min(stop, self.capacity, self.count)
        return np.array(self._rows[start:stop])

    def close(self) -> None:
        del self._header, self._rows
        with contextlib.suppress(BufferError):
            self._shm.close()
