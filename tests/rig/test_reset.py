"""``gimbal-rig reset``: a drive put in fault is shown, reset only when the operator says so, and runs again.

Against the emulator as its own process (SLCAN and gyro ptys, lockstep), so
that its drives outlive each command as real drives outlive a session: a
drive fault injected in the first run, the next ``run`` refused with one
line naming this command, ``reset`` without a yes changing nothing, with one
(``--yes``, or "y" at a terminal) resetting it, and a run that completes.
Once on the project's own drive and once on a strict profile written from
CiA 301 / CiA 402 (its own 0x1003, 0x603F and state machine).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w

from drivers.cia402.codec import DriveState
from drivers.cia402.recovery import ErrorHistory
from rig.config.rigfile import default_config_text
from rig.emulator.process import separate_emulator

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "rig.cli.main"]


def test_the_error_history_reads_as_the_drive_keeps_it() -> None:
    h = ErrorHistory(2, 0x0208, DriveState.FAULT, 0x01, 0x5000, (0x8130, 0x0003_2310), 3)
    assert h.in_fault
    assert h.lines() == [
        "statusword 0x0208 (fault)",
        "error register 0x1001 = 0x01",
        "error code 0x603F = 0x5000 device hardware",
        "error history 0x1003, 3 entries, newest first (1 older ones not read):",
        "  1: 0x8130 life guard error or heartbeat error",
        "  2: 0x2310 continuous over-current, manufacturer info 0x0003",
    ]
    bare = ErrorHistory(1, 0x0240, DriveState.SWITCH_ON_DISABLED, None, None, None)
    assert not bare.in_fault
    assert bare.lines() == [
        "statusword 0x0240 (switch on disabled)",
        "error code 0x603F: not in this drive's dictionary",
        "error history 0x1003: not in this drive's dictionary",
    ]


def _cli(*args: str, stdin: int | None = subprocess.DEVNULL) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], cwd=ROOT, capture_output=True, text=True, stdin=stdin, timeout=120)


def _reset_at_a_terminal(rig: Path, answer: str) -> subprocess.CompletedProcess[str]:
    """``gimbal-rig reset`` with a terminal as stdin, answering each question with ``answer``."""
    master, slave = os.openpty()
    try:
        os.write(master, ((answer + "\n") * 4).encode())
        return _cli("reset", "--config", str(rig), stdin=slave)
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.slow
@pytest.mark.parametrize(("profile", "yes"), [("lenient", "--yes"), ("generic", "at a terminal")])
def test_a_faulted_drive_is_reset_only_on_request_and_runs_again(tmp_path: Path, profile: str, yes: str) -> None:
    table = tomllib.loads(default_config_text())
    table["emulator"]["drive_profile"] = profile
    emu_rig = tmp_path / "emulator.toml"
    emu_rig.write_text(tomli_w.dumps(table))
    args = ["--transport", "slcan", "--lockstep", "--config", str(emu_rig), "--fault", "drive-fault=el@400"]
    with separate_emulator(args) as emu:
        table["can"]["interface"], table["can"]["channel"] = "slcan", emu.can["channel"]
        table["gyro"]["port"] = emu.gyro_port
        # lockstep against an emulator at normal priority on a shared machine: slack for its answers
        table["can"]["tpdo_timeout_s"] = 1.0
        table["can"]["consumer_timeout_s"] = 1.0
        table["can"]["command_timeout_s"] = 0.5  # the strict drive's RPDO deadline (0x1400:5)
        table["rig"]["limits"]["gyro_timeout_s"] = 0.1275
        rig = tmp_path / "rig.toml"
        rig.write_text(tomli_w.dumps(table))
        runs = str(tmp_path / "runs")

        first = _cli("run", "--config", str(rig), "--duration", "1", "--runs", runs)
        assert first.returncode == 1 and "stopped: drive emergency (EMCY): node 2: EMCY 0x5000" in first.stdout

        refused = _cli("run", "--config", str(rig), "--duration", "1", "--runs", runs)
        assert refused.returncode == 1
        (line,) = [x for x in refused.stderr.splitlines() if x.startswith("gimbal-rig run:")]
        assert line.startswith(
            "gimbal-rig run: drives could not be enabled: node 2: in fault, statusword 0x"
        ), refused.stderr
        assert "it needs a fault reset before it is enabled: 'gimbal-rig reset' shows its error history" in line
        assert "Traceback" not in refused.stderr

        # shown, not reset: no --yes and no terminal, or "n" at one
        for shown in (_cli("reset", "--config", str(rig)), _reset_at_a_terminal(rig, "n")):
            assert shown.returncode == 1, shown.stderr
            out = shown.stdout
            assert "el (node 2):\n  statusword 0x" in out and " (fault)\n" in out
            assert "  error code 0x603F = 0x5000 device hardware\n" in out
            assert "0x5000 device hardware" in out.split("error history 0x1003")[-1]  # in the history too
            assert "not reset: el (node 2); to reset, " in out and "after the reset" not in out
            assert out.rstrip().endswith(": NOT all ready")

        if yes == "--yes":
            done = _cli("reset", "--config", str(rig), "--yes")
        else:
            done = _reset_at_a_terminal(rig, "y")
            assert "fault reset for el (node 2), now fault? [y/N]" in done.stdout
        assert done.returncode == 0, done.stdout + done.stderr
        after = done.stdout.split("el (node 2) after the reset: reset\n")[1]
        assert after.startswith("  statusword 0x0240 (switch on disabled)\n  error register 0x1001 = 0x00\n")
        assert "  error code 0x603F = 0x0000 (no error)\n" in after
        assert "az (node 1) after the reset" not in done.stdout  # not in fault: left alone
        assert done.stdout.rstrip().endswith(": none in fault")

        again = _cli("run", "--config", str(rig), "--duration", "1", "--runs", runs)
        assert again.returncode == 0, again.stdout + again.stderr
        assert again.stdout.startswith("stopped: completed\n2000 samples, 0 lost")


@pytest.mark.slow
def test_the_history_is_cleared_only_with_clear_history(tmp_path: Path) -> None:
    """On the built-in emulator: a fresh drive with an empty history has nothing to reset or clear."""
    out = _cli("reset", "--clear-history", "--yes")
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("error history 0x1003: empty") == 2
    assert "after the reset" not in out.stdout and "not reset" not in out.stdout
