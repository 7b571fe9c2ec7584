"""The loop as a process: SIGINT ends in the safe stop; kill -9 leaves the
drives to their heartbeat consumer and the run directory readable."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import can
import canopen
import numpy as np
import pytest
import tomli_w

from drivers.cia402 import eds_path
from rig.config.rigfile import DEFAULT, default_config_text
from rig.session.runlog import read_samples

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "rig.cli.main"]


def wait_for_blocks(runs: Path, n: int, timeout_s: float = 60.0) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        dirs = sorted(runs.glob("*-run"))
        if dirs and len(list((dirs[0] / "samples").glob("block-*.npy"))) >= n:
            return dirs[0]
        time.sleep(0.05)
    raise AssertionError(f"no {n} sample blocks under {runs} within {timeout_s} s")


def _sigint_as_at_a_terminal() -> None:
    # A shell starts background jobs with SIGINT ignored, and a child keeps
    # that (Python then installs no KeyboardInterrupt): a test run started in
    # the background would send its SIGINT into the void.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_sigint_to_gimbal_rig_run_ends_in_the_safe_stop(tmp_path):
    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        [*CLI, "run", "--duration", "120", "--runs", str(runs)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=_sigint_as_at_a_terminal,
    )
    try:
        run_dir = wait_for_blocks(runs, 2)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "interrupted"
    assert summary["safe_stop_ok"] is True
    for axis in ("az", "el"):
        drive = summary["emulated_drives_after_stop"][axis]
        assert drive["state"] != "OPERATION_ENABLED" and drive["current_ref_A"] == 0.0
    assert len(read_samples(run_dir)) == summary["samples"]
    assert "stopped: interrupted" in out


def statusword(node: canopen.RemoteNode) -> int:
    return int.from_bytes(node.sdo.upload(0x6041, 0), "little")


@pytest.mark.slow
def test_kill_9_of_the_loop_lets_the_emulated_drives_disable_themselves(tmp_path):
    emulator = subprocess.Popen(
        [*CLI, "emulate", "--transport", "slcan", "--lockstep"], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    run = None
    try:
        assert emulator.stdout is not None
        endpoints = json.loads(emulator.stdout.readline())
        rig = tomllib.loads(default_config_text())
        rig["can"]["interface"] = "slcan"
        rig["can"]["channel"] = endpoints["can"]["channel"]
        rig["gyro"]["port"] = endpoints["gyro"]
        rig_file = tmp_path / "rig.toml"
        rig_file.write_text(tomli_w.dumps(rig))
        runs = tmp_path / "runs"
        run = subprocess.Popen(
            [*CLI, "run", "--config", str(rig_file), "--duration", "120", "--runs", str(runs)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        run_dir = wait_for_blocks(runs, 2)
        run.kill()
        run.wait(timeout=10)
        killed_at = time.monotonic()
        # The test becomes a bus client on the same SLCAN adapter and watches
        # the drives leave "operation enabled" (statusword & 0x6F == 0x27).
        bus = can.Bus(
            interface="slcan", channel=endpoints["can"]["channel"], bitrate=1_000_000,
            sleep_after_open=0, ignore_config=True,
        )
        network = canopen.Network(bus)
        notifier = can.Notifier(bus, network.listeners, timeout=0.05)
        network.notifier = notifier
        try:
            nodes = [network.add_node(i, str(eds_path())) for i in (DEFAULT.axes.az.node_id, DEFAULT.axes.el.node_id)]
            disabled_after = {}
            while len(disabled_after) < 2 and time.monotonic() - killed_at < 2.0:
                for node in nodes:
                    if node.id not in disabled_after and statusword(node) & 0x6F != 0x27:
                        disabled_after[node.id] = time.monotonic() - killed_at
                time.sleep(0.01)
        finally:
            notifier.stop()
            bus.shutdown()
        assert len(disabled_after) == 2, "a drive stayed enabled after the master died"
        # within the consumer time (+ the polling and the consumer's check period)
        assert max(disabled_after.values()) <= DEFAULT.can.consumer_timeout_s + 0.1, disabled_after
        # every block written before the kill reads back, without the project's help
        data = read_samples(run_dir)
        assert len(data) >= 2000 and len(data) % 1000 == 0
        assert not (run_dir / "summary.json").exists()
        # no sample missing inside the blocks: the gyro counter steps by one
        assert np.all(np.diff(data["counter"]) % 256 == 1)
    finally:
        if run is not None and run.poll() is None:
            run.kill()
        emulator.send_signal(signal.SIGTERM)
        emulator.wait(timeout=10)
