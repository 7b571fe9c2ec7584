"""The safe stop is confirmed only by the drives, and a dead link ends the session at once.

Against the emulator as its own process (SLCAN and gyro ptys, real time):
killed with SIGKILL mid-run, nothing can confirm the disable, and the
summary says so per drive; its SLCAN adapter lost (the pty closed), the
session ends within a second of it and leaves no thread behind. The
confirmed case (statusword read back by SDO) is in every other run's
summary, e.g. ``tests/emulator/test_faults.py``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from rig.config.emulator import on_separate_emulator
from rig.config.rigfile import DEFAULT, RigConfig, default_config_text
from rig.emulator.process import separate_emulator
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import StopReason
from rig.session.runlog import read_samples
from rig.session.session import Session
from tests.rig.loop_helpers import T_S

#: From the adapter's loss to the end of Session.run (detection at the next cycle, a
#: safe stop whose frames and SDOs fail at once, the threads joined): the bound docs/safety.md states.
ADAPTER_LOSS_END_S = 1.0


def _emulator_rig(tmp_path: Path) -> Path:
    rig = tmp_path / "emulator.toml"
    rig.write_text(default_config_text())
    return rig


def _on(emu_can: dict[str, str], gyro_port: str) -> RigConfig:
    cfg = on_separate_emulator(DEFAULT, emu_can["interface"], emu_can["channel"], gyro_port)
    # an emulator at normal priority on a shared machine: slack for its answers until the fault
    limits = dataclasses.replace(cfg.rig.limits, gyro_timeout_s=0.1275)
    return dataclasses.replace(cfg, rig=dataclasses.replace(cfg.rig, limits=limits))


def _session_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.name.startswith(("Notifier", "master-heartbeat", "sample-"))}


@pytest.mark.slow
def test_a_killed_emulator_leaves_the_safe_stop_unconfirmed_and_named(tmp_path: Path) -> None:
    with separate_emulator(["--transport", "slcan", "--realtime", "--rt-priority", "0", "--config", str(_emulator_rig(tmp_path))]) as emu:
        cfg = _on(emu.can, emu.gyro_port)
        killed_at: list[float] = []

        def prepare(loop, hw):  # type: ignore[no-untyped-def]
            def kill() -> None:
                os.kill(emu.process.pid, signal.SIGKILL)
                emu.process.wait(5)
                killed_at.append(time.monotonic())

            loop.at_sample(400, kill)

        out = Session(cfg, tmp_path / "runs").run(open_loop_controller(T_S), duration_s=3.0, prepare=prepare)
        ended = time.monotonic()
    r = out.result
    assert r.reason in (StopReason.GYRO_ERROR, StopReason.GYRO_TIMEOUT, StopReason.BUS_ERROR), r.detail
    assert ended - killed_at[0] < 3.0  # no wait for drives that are gone (SDO timeouts, 0.3 s each, at most)
    assert not r.safe_stop_ok
    summary = json.loads((out.run_dir / "summary.json").read_text())
    stop = summary["safe_stop"]
    assert summary["safe_stop_ok"] is False and stop["confirmed"] is False
    for name in ("az (node 1)", "el (node 2)"):
        assert stop["drives"][name]["confirmed"] is False and stop["drives"][name]["statusword"] is None
        assert f"{name}: not confirmed: disable by SDO: node " in stop["failed"]
    assert len(read_samples(out.run_dir)) == r.samples  # every sample up to the stop kept


@pytest.mark.slow
def test_a_lost_adapter_ends_the_session_within_its_bound_and_leaves_no_thread(tmp_path: Path) -> None:
    before = _session_threads()
    args = ["--transport", "slcan", "--realtime", "--rt-priority", "0", "--config", str(_emulator_rig(tmp_path)),
            "--fault", "adapter-loss@0.5s", "--events-out", str(tmp_path / "events.json")]  # fmt: skip
    with separate_emulator(args) as emu:
        cfg = _on(emu.can, emu.gyro_port)
        out = Session(cfg, tmp_path / "runs").run(open_loop_controller(T_S), duration_s=3.0)
        ended = time.monotonic()
    r = out.result
    assert r.reason is StopReason.BUS_ERROR, r.detail
    assert "SLCAN adapter /dev/pts/" in r.detail  # the adapter named, not "unknown"
    events = json.loads((tmp_path / "events.json").read_text())
    (fault,) = events["faults"]
    assert ended - fault["time_s"] < ADAPTER_LOSS_END_S, ended - fault["time_s"]
    assert r.samples < 0.5 / T_S + 0.2 / T_S  # stopped at the loss, not at the end of the run
    assert not r.safe_stop_ok  # nothing can be read back through a lost adapter
    summary = json.loads((out.run_dir / "summary.json").read_text())
    assert summary["safe_stop"]["failed"].startswith("zero-torque frames: Could not write to serial device")
    # the notifier, the heartbeat and the sample writer are gone with the session
    time.sleep(0.1)
    assert {t for t in _session_threads() - before if t.is_alive()} == set()
