"""A run that cannot be recorded is not run blind: the writer's error is a safety stop."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rig.config.rigfile import DEFAULT
from rig.errors import RecordError
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import StopReason
from rig.session.runlog import read_samples
from rig.session.session import RealtimePolicy, Session
from tests.rig.loop_helpers import T_S
from tests.rig.test_loop_processes import wait_for_blocks

#: the writer a thread (the default), or a process of its own on the other CPUs (a real-time
#: session's: pinned, at normal priority here)
WRITERS = {
    "thread": RealtimePolicy(),
    "process": RealtimePolicy(True, priority=0, cpu=min(os.sched_getaffinity(0)), lock_memory=False),
}


@pytest.mark.slow
@pytest.mark.parametrize("writer", list(WRITERS))
def test_a_full_disk_is_a_safety_stop_with_the_summary_written(tmp_path: Path, writer: str) -> None:
    if writer == "process" and len(os.sched_getaffinity(0)) < 2:
        pytest.skip("a writer process needs a CPU other than the loop's")

    def prepare(loop, hw):  # type: ignore[no-untyped-def]
        # the second block of samples goes to a device that is always full (ENOSPC)
        samples = loop.recorder.dir
        os.symlink("/dev/full", samples / ".block-000001.npy.tmp")
        process = loop.recorder._process
        assert (process is not None) == (writer == "process")
        if process is not None:
            # lockstep makes a block in about 40 ms, less than the writer's start (an
            # interpreter, numpy): it is up once it has unlinked its shared file
            deadline = time.monotonic() + 30.0
            while os.path.exists(process.path) and time.monotonic() < deadline:
                time.sleep(0.01)

    session = Session(DEFAULT, tmp_path, realtime=WRITERS[writer])
    out = session.run(open_loop_controller(T_S), duration_s=5.0, prepare=prepare)
    r = out.result
    assert r.reason is StopReason.RECORD_FAILED
    assert "No space left on device" in r.detail and str(out.run_dir / "samples") in r.detail
    assert r.safe_stop_ok
    if writer == "thread":
        # the block was handed over at row 2000: the loop stops at the writer's failure, before the next block
        # is due (a few samples on an idle machine; lockstep outruns a writer thread held up by other load)
        assert 2000 <= r.samples < 3000
    else:
        # the loop reads the process's answers every 50 rows while a block is out, and stops at the
        # look that finds the failure; lockstep (a block in 40 ms) outruns a writer process at normal
        # priority on a loaded CPU, so the bound here is the shared file's 16 slots, not the next block
        assert 2000 <= r.samples < 2000 + 16 * 1000 and r.samples % 50 == 0, r.samples
    summary = json.loads((out.run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "sample log could not be written"
    assert "No space left on device" in summary["record_error"]
    for drive in summary["emulated_drives_after_stop"].values():
        assert drive["state"] != "OPERATION_ENABLED" and drive["current_ref_A"] == 0.0
    # the blocks written before the failure and after it are there
    assert summary["rows_written"] == r.samples - 1000
    assert np.array_equal(read_samples(out.run_dir)["counter"][:1000] % 256, np.arange(1000) % 256)


@pytest.mark.slow
def test_a_run_directory_removed_mid_run_stops_the_loop_and_names_where_it_tried(tmp_path: Path) -> None:
    def prepare(loop, hw):  # type: ignore[no-untyped-def]
        loop.at_sample(500, lambda: shutil.rmtree(loop.recorder.dir.parent))

    with pytest.raises(RecordError) as info:
        Session(DEFAULT, tmp_path).run(open_loop_controller(T_S), label="gone", duration_s=5.0, prepare=prepare)
    message = str(info.value)
    assert not any(tmp_path.iterdir())  # the directory is gone
    assert "summary.json could not be written to " in message and "-gone" in message
    assert "No such file or directory" in message
    assert "the loop stopped: sample log could not be written" in message and "safe stop confirmed" in message
    assert "\n" not in message


@pytest.mark.slow
def test_the_command_line_says_so_in_one_line(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "run", "--duration", "60", "--runs", str(runs)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        run_dir = wait_for_blocks(runs, 1)
        # the run keeps writing (sample blocks, its CAN trace) while the tree
        # is removed: a file made between rmtree's listing and its rmdir
        # leaves the directory; remove again until it is gone
        deadline = time.monotonic() + 10.0
        while run_dir.exists() and time.monotonic() < deadline:
            shutil.rmtree(run_dir, ignore_errors=True)
        assert not run_dir.exists()
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 2, err
    assert err.startswith(f"gimbal-rig run: summary.json could not be written to {run_dir}: ")
    assert err.count("\n") == 1 and "Traceback" not in err
