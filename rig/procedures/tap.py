"""The loop's rows as a procedure may read them while the loop runs.

A :class:`SampleTap` is a recorder (the loop calls ``record(row)`` once per
sample, after the command has left) that keeps every row in memory, in a
buffer allocated before the run, and hands each row on to the session's own
recorder. A procedure reads back the rows of samples the loop has passed
(:class:`rig.procedures.scheduler.Collect`), e.g. to refine a sweep where
the first pass found a peak.

One writer (the loop's thread), any readers: a row is written before the
count that makes it visible is raised.
"""

from __future__ import annotations

import numpy as np

from rig.loop.cycle import Recorder


class SampleTap:
    """Rows in memory, then on to ``downstream``.

    Parameters
    ----------
    dtype : the structured dtype of a row (float fields, in the row's order)
    capacity : rows kept (allocated now, not in the loop); rows beyond are
        passed on but not kept
    downstream : the session's recorder (None: none)
    """

    def __init__(self, dtype: np.dtype, capacity: int, downstream: Recorder | None = None) -> None:
        self.dtype = np.dtype(dtype)
        self._buffer = np.zeros((max(int(capacity), 0), len(self.dtype.names or ())))
        self._downstream = downstream
        self.count = 0  # rows recorded (kept or not)

    @property
    def capacity(self) -> int:
        return int(self._buffer.shape[0])

    def record(self, values: tuple[float, ...]) -> None:
        k = self.count
        if k < self._buffer.shape[0]:
            self._buffer[k] = values
        self.count = k + 1
        if self._downstream is not None:
            self._downstream.record(values)

    def rows(self, start: int, stop: int) -> np.ndarray:
        """Rows ``start`` to ``stop`` (exclusive) as a structured array (a copy).

        Raises
        ------
        ValueError
            A row not recorded yet, or beyond the capacity.
        """
        if not 0 <= start <= stop:
            raise ValueError(f"rows {start}..{stop}: not a range")
        if stop > self.count:
            raise ValueError(f"rows {start}..{stop}: only {self.count} recorded so far")
        if stop > self.capacity:
            raise ValueError(f"rows {start}..{stop}: the tap keeps {self.capacity} rows")
        return np.ascontiguousarray(self._buffer[start:stop]).view(self.dtype).reshape(stop - start)


__all__ = ["SampleTap"]
