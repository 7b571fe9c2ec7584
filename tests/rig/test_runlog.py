"""rig.session.runlog: the sample log, block by block, read back with plain numpy."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rig.session.runlog import COLUMNS, DTYPE, SampleRecorder, read_samples


def row(k: int) -> tuple[float, ...]:
    """Row k: column j holds k + j/100, except the flag and count columns."""
    values = [k + j / 100 for j in range(len(COLUMNS))]
    values[COLUMNS.index("saturated_az")] = k % 2 == 0  # a bool, as the loop passes it
    values[COLUMNS.index("counter")] = k % 256  # an int
    return tuple(values)


def test_rows_come_back_in_order_with_named_fields_in_blocks(tmp_path: Path) -> None:
    rec = SampleRecorder(tmp_path, block_rows=4)
    for k in range(10):
        rec.record(row(k))
    rec.close()
    files = sorted(p.name for p in (tmp_path / "samples").iterdir())
    assert files == ["block-000000.npy", "block-000001.npy", "block-000002.npy"]  # 4 + 4 + 2
    assert [np.load(tmp_path / "samples" / f).shape for f in files] == [(4,), (4,), (2,)]
    data = read_samples(tmp_path)
    assert data.dtype == DTYPE and data.shape == (10,)
    assert rec.rows_written == 10
    for k in range(10):
        assert data[k].tolist() == tuple(float(v) for v in row(k))  # exact: float64 all the way
    assert data["saturated_az"].tolist() == [1.0, 0.0] * 5
    assert data["time_s"][3] == 3.0 and data["rate_az_rad_s"][3] == 3.02


def test_a_block_is_on_disk_as_soon_as_it_is_full(tmp_path: Path) -> None:
    rec = SampleRecorder(tmp_path, block_rows=5)
    for k in range(7):
        rec.record(row(k))
    for _ in range(200):  # the writer thread writes the full block; the partial one waits
        if rec.rows_written == 5:
            break
        threading.Event().wait(0.01)
    assert read_samples(tmp_path)["time_s"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    rec.close()
    assert read_samples(tmp_path).shape == (7,)


def test_a_writer_behind_costs_a_fresh_buffer_not_a_lost_row(tmp_path: Path) -> None:
    rec = SampleRecorder(tmp_path, block_rows=2)
    blocked = threading.Lock()
    blocked.acquire()
    real_put = rec._free.put

    def slow_return(buf: np.ndarray) -> None:  # the writer hands buffers back only when let
        with blocked:
            real_put(buf)

    rec._free.put = slow_return  # type: ignore[method-assign]
    for k in range(12):
        rec.record(row(k))
    assert rec.extra_buffers > 0
    blocked.release()
    rec.close()
    assert read_samples(tmp_path)["time_s"].tolist() == [float(k) for k in range(12)]


def test_a_block_file_is_byte_for_byte_what_np_save_writes(tmp_path: Path) -> None:
    """The writer writes the header and the rows' bytes itself (the GIL held for
    microseconds): the file is the .npy np.save makes of the same rows."""
    import io

    rec = SampleRecorder(tmp_path, block_rows=5)
    for k in range(7):
        rec.record(row(k))
    rec.close()
    expected = np.array([row(k) for k in range(7)], dtype=float).view(DTYPE).reshape(7)
    for name, part in (("block-000000.npy", expected[:5]), ("block-000001.npy", expected[5:])):
        out = io.BytesIO()
        np.save(out, part)
        assert (tmp_path / "samples" / name).read_bytes() == out.getvalue()


@pytest.mark.slow
def test_a_real_time_sessions_writer_process_writes_the_same_files(tmp_path: Path) -> None:
    """With writer_cpus the blocks go through a shared file to a writer process:
    the same files, every row, in order (more blocks than the shared slots)."""
    import io

    rec = SampleRecorder(tmp_path / "p", block_rows=5, writer_cpus=frozenset(os.sched_getaffinity(0)))
    threads = set(threading.enumerate())
    time.sleep(1.0)  # the writer's start (an interpreter)
    for k in range(103):  # 21 blocks: beyond the 16 slots, so slots come back and are reused
        rec.record(row(k))
        if k % 5 == 4:
            time.sleep(0.02)  # a block every 20 ms: the writer keeps up
    assert set(threading.enumerate()) == threads  # no thread: a process
    rec.close()
    assert rec.rows_written == 103 and rec.extra_buffers == 0
    expected = np.array([row(k) for k in range(103)], dtype=float).view(DTYPE).reshape(103)
    assert np.array_equal(read_samples(tmp_path / "p"), expected)
    out = io.BytesIO()
    np.save(out, expected[100:])
    assert (tmp_path / "p" / "samples" / "block-000020.npy").read_bytes() == out.getvalue()


def test_the_writer_process_failing_is_reported_by_close(tmp_path: Path) -> None:
    import shutil

    import pytest

    rec = SampleRecorder(tmp_path / "q", block_rows=2, writer_cpus=frozenset(os.sched_getaffinity(0)))
    shutil.rmtree(tmp_path / "q" / "samples")  # nowhere to write
    for k in range(4):
        rec.record(row(k))
    with pytest.raises(OSError, match="sample log in"):
        rec.close()


def test_rows_the_writer_process_is_too_far_behind_for_are_written_by_the_loop_and_counted(tmp_path: Path) -> None:
    rec = SampleRecorder(tmp_path, block_rows=2, writer_cpus=frozenset(os.sched_getaffinity(0)))
    for k in range(60):  # 30 blocks at once: more than the 16 slots before the writer has started
        rec.record(row(k))
    rec.close()
    assert rec.extra_buffers > 0 and rec.rows_written == 60
    expected = np.array([row(k) for k in range(60)], dtype=float).view(DTYPE).reshape(60)
    assert np.array_equal(read_samples(tmp_path), expected)


@pytest.mark.slow
def test_the_writer_processs_failure_reaches_on_error_before_the_next_block_is_due(tmp_path: Path) -> None:
    """A real-time session's writer process answers a block it could not write with a
    failure: the recorder reads its answers every few rows while a block is out, so
    the loop hears of it (``on_error``, the session's safety stop) within the next block."""
    import shutil

    errors: list[BaseException] = []
    rec = SampleRecorder(tmp_path / "w", block_rows=200, on_error=errors.append,
                         writer_cpus=frozenset(os.sched_getaffinity(0)))  # fmt: skip
    time.sleep(1.0)  # the writer's start (an interpreter)
    shutil.rmtree(tmp_path / "w" / "samples")  # nowhere to write
    for k in range(200):  # the first block, handed over at its last row
        rec.record(row(k))
    time.sleep(0.5)  # its failure answered
    k = 200
    while not errors and k < 400:
        rec.record(row(k))
        k += 1
    assert len(errors) == 1 and k == 250, (errors, k)  # at the first look, 50 rows into the next block
    assert "No such file or directory" in str(errors[0]) and "block 0" in str(errors[0])
    with pytest.raises(OSError, match=r"sample log in .*No such file or directory"):
        rec.close()
    assert len(errors) == 1  # once


def test_the_writer_process_runs_at_normal_priority_when_started_from_a_real_time_thread(tmp_path: Path) -> None:
    """A session's thread is at SCHED_FIFO before the rig (and its recorder) opens; the
    writer process is started at normal priority all the same, and the thread keeps its own."""
    from rig.realtime import apply_realtime

    seen: list[tuple[int, int, int]] = []

    def start() -> None:
        if apply_realtime(10).fifo_priority is None:
            return  # SCHED_FIFO refused here: nothing to inherit
        rec = SampleRecorder(tmp_path, block_rows=5, writer_cpus=frozenset(os.sched_getaffinity(0)))
        assert rec._process is not None
        seen.append((os.sched_getscheduler(rec._process._proc.pid), os.sched_getscheduler(0),
                     os.sched_getparam(0).sched_priority))  # fmt: skip
        rec.close()

    t = threading.Thread(target=start)
    t.start()
    t.join()
    if not seen:
        pytest.skip("SCHED_FIFO is not allowed here")
    assert seen == [(os.SCHED_OTHER, os.SCHED_FIFO, 10)]
