"""One session per rig: a second one is refused in one line naming the holder, and enables nothing."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest
import tomli_w

from rig.config.rigfile import DEFAULT, RigConfig, default_config_text
from rig.emulator.process import separate_emulator
from rig.errors import RigInUseError
from rig.session.lock import lock_rig, rig_resources
from tests.rig.test_loop_processes import CLI, ROOT, _sigint_as_at_a_terminal, wait_for_blocks


@pytest.fixture
def pty_rig() -> Iterator[RigConfig]:
    master, slave = os.openpty()
    cfg = dataclasses.replace(
        DEFAULT,
        can=dataclasses.replace(DEFAULT.can, interface="socketcan", channel=f"vcan-lock-test-{os.getpid()}"),
        gyro=dataclasses.replace(DEFAULT.gyro, port=os.ttyname(slave)),
    )
    yield cfg
    os.close(master)
    os.close(slave)


def test_a_second_lock_on_the_same_rig_names_the_holder_and_a_released_one_is_free(pty_rig: RigConfig) -> None:
    first = lock_rig(pty_rig)
    with pytest.raises(RigInUseError) as info:
        lock_rig(pty_rig)
    message = str(info.value)
    assert message.startswith(f"the rig is in use: the CAN channel socketcan:{pty_rig.can.channel} is held by pid {os.getpid()} (")
    assert "since 20" in message and message.endswith("nothing was opened or enabled") and "\n" not in message
    first.release()
    lock_rig(pty_rig).release()  # free again


def test_the_gyro_port_alone_is_locked_too(pty_rig: RigConfig) -> None:
    other_bus = dataclasses.replace(pty_rig, can=dataclasses.replace(pty_rig.can, channel="vcan-elsewhere"))
    with lock_rig(pty_rig), pytest.raises(RigInUseError, match=f"the gyro port {pty_rig.gyro.port} is held by pid"):
        lock_rig(other_bus)


def test_the_built_in_emulator_shares_nothing_and_takes_no_lock() -> None:
    assert rig_resources(DEFAULT) == []
    with lock_rig(DEFAULT), lock_rig(DEFAULT):
        pass


@pytest.mark.slow
def test_a_killed_holder_leaves_the_rig_free(pty_rig: RigConfig) -> None:
    code = (
        "import dataclasses, sys, time; from rig.config.rigfile import DEFAULT; from rig.session.lock import lock_rig;"
        f"cfg = dataclasses.replace(DEFAULT, can=dataclasses.replace(DEFAULT.can, interface='socketcan', channel={pty_rig.can.channel!r}),"
        f" gyro=dataclasses.replace(DEFAULT.gyro, port={pty_rig.gyro.port!r}));"
        "lock = lock_rig(cfg); print('locked', flush=True); time.sleep(60)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        with pytest.raises(RigInUseError, match=f"held by pid {holder.pid} "):
            lock_rig(pty_rig)
        holder.kill()
        holder.wait(10)
        lock_rig(pty_rig).release()
    finally:
        holder.kill()


@pytest.mark.slow
def test_a_second_run_on_a_rig_in_use_is_refused_and_the_first_runs_on(tmp_path: Path) -> None:
    with separate_emulator(["--transport", "slcan", "--lockstep"]) as emu:
        table = tomllib.loads(default_config_text())
        table["can"]["interface"] = "slcan"
        table["can"]["channel"] = emu.can["channel"]
        table["gyro"]["port"] = emu.gyro_port
        # lockstep over SLCAN against an emulator at normal priority on a busy machine:
        # its answers may lag by more than the default watchdogs allow; this test is
        # about the lock, so the first run gets the most slack the rig file allows
        table["can"]["tpdo_timeout_s"] = 1.0
        table["rig"]["limits"]["gyro_timeout_s"] = 0.1275  # 255 sample periods
        rig_file = tmp_path / "rig.toml"
        rig_file.write_text(tomli_w.dumps(table))
        runs = tmp_path / "runs"
        first = subprocess.Popen(
            [*CLI, "run", "--config", str(rig_file), "--duration", "60", "--runs", str(runs)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            preexec_fn=_sigint_as_at_a_terminal,
        )  # fmt: skip
        try:
            run_dir = wait_for_blocks(runs, 2)
            second = subprocess.run(
                [*CLI, "run", "--config", str(rig_file), "--duration", "1", "--runs", str(tmp_path / "second")],
                cwd=ROOT, capture_output=True, text=True, timeout=60,
            )  # fmt: skip
            assert second.returncode == 2
            assert second.stderr.startswith(
                f"gimbal-rig run: the rig is in use: the CAN channel slcan:{emu.can['channel']} is held by pid {first.pid} "
                f"(gimbal-rig run --config {rig_file} --duration 60 --runs {runs}) since "
            ), second.stderr
            assert second.stderr.count("\n") == 1
            assert not (tmp_path / "second").exists()  # refused before a design or a run directory
            # the first one was not disturbed: it runs on until asked to stop
            blocks = len(list((run_dir / "samples").glob("block-*.npy")))
            time.sleep(1.0)
            assert len(list((run_dir / "samples").glob("block-*.npy"))) > blocks
            first.send_signal(signal.SIGINT)
            first.communicate(timeout=30)
        finally:
            first.kill()
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["stop_reason"] == "interrupted" and summary["safe_stop_ok"] is True, summary["stop_detail"]
