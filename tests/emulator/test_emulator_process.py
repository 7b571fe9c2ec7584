"""The emulator as its own process over SLCAN on a pty, driven from this process."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
from pathlib import Path

import can
import can.interfaces.slcan
import pytest

from drivers.cia402 import (
    AmplifierConfig,
    CurrentAmplifierPair,
    DriveAxisConfig,
    TorqueBasis,
    open_bus,
)
from drivers.stim300 import open_stim300
from rig.emulator.slcan import format_frame, parse_frame

ROOT = Path(__file__).resolve().parents[1]


def test_lawicel_frames_round_trip() -> None:
    msg = parse_frame("t201411223344")
    assert (msg.arbitration_id, bytes(msg.data)) == (0x201, b"\x11\x22\x33\x44")
    assert format_frame(msg) == b"t201411223344\r"
    ext = parse_frame("T1ABCDEF02A00B")
    assert (
        ext.is_extended_id and ext.arbitration_id == 0x1ABCDEF0 and bytes(ext.data) == b"\xa0\x0b"
    )
    with pytest.raises(ValueError):
        parse_frame("t2014112233")  # one data byte short


def test_emulate_process_over_slcan() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.emulator", "--transport", "slcan", "--lockstep"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        info = json.loads(proc.stdout.readline())
        assert info["can"]["interface"] == "slcan" and info["gyro"].startswith("/dev/")
        # open_bus gives python-can's slcan interface with a thread-safe receive
        # (drivers.cia402.slcan): the pair's notifier and its cyclic drain both
        # read, and the stock byte-wise reader interleaves their bytes ("tz\r").
        bus = open_bus("slcan", info["can"]["channel"], 1_000_000)
        assert isinstance(bus, can.interfaces.slcan.slcanBus)
        pair = CurrentAmplifierPair(bus, AmplifierConfig())
        gyro = open_stim300(info["gyro"])
        try:
            pair.enable()
            rates = []
            for _ in range(1000):
                pair.send_currents(1.0, -1.0)
                pair.receive()
                rates.append(gyro.read(1.0))
            assert all(s.lost_before == 0 for s in rates[1:])
            # 0.5 s of 1 A: az at 1 - e^{-0.5/0.151} of its DC gain 3.79 rad/s
            assert rates[-1].rate_az_rad_s == pytest.approx(3.79 * 0.964, rel=0.01)
            assert rates[-1].rate_el_rad_s < -7.0
            pair.disable()
        finally:
            pair.close()
            gyro.close()
            bus.shutdown()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("profile", ["epos4", "rated-current"])
def test_a_strict_drive_profile_in_its_own_process_over_slcan_in_real_time(profile: str, tmp_path: Path) -> None:
    """The emulator as a bench would have it (own process, real time, SLCAN) with a strict
    drive: brought up at 1 ms on the basis the drive needs, 200 cycles paced by the gyro,
    and the current the drive reports is the one commanded."""
    from rig.config.rigfile import DEFAULT, to_toml

    rig = dataclasses.replace(
        DEFAULT,
        rig=dataclasses.replace(DEFAULT.rig, sample_rate_hz=1000.0),
        emulator=dataclasses.replace(DEFAULT.emulator, drive_profile=profile),
    )
    path = tmp_path / "rig.toml"
    path.write_text(to_toml(rig))
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "emulate", "--transport", "slcan", "--realtime",
         "--config", str(path), "--rt-priority", "0"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        info = json.loads(proc.stdout.readline())
        bus = open_bus("slcan", info["can"]["channel"], 1_000_000)
        basis = TorqueBasis.RATED_CURRENT if profile == "rated-current" else TorqueBasis.RATED_TORQUE
        cfg = AmplifierConfig(
            az=DriveAxisConfig(1, torque_basis=basis), el=DriveAxisConfig(2, torque_basis=basis),
            cycle_period_s=0.001,
            # two processes without real-time priority on a shared machine: the
            # watchdogs (tested in tests/rig/test_supervision.py) get slack here
            tpdo_loss_limit_sync=1000, command_timeout_s=0.5, heartbeat_consumer_timeout_s=1.0,
        )  # fmt: skip
        pair = CurrentAmplifierPair(bus, cfg)
        gyro = open_stim300(info["gyro"])
        try:
            pair.enable()
            gyro.discard_input()
            for _ in range(200):
                gyro.read(1.0)
                pair.send_currents(0.5, -0.25)
                pair.receive()
            assert pair.az.tpdo_count >= 15
            # what the drive reports, by its own scaling: 1 A and -0.5 A of motor current
            if profile == "epos4":  # torque actual only, per-thousand of 10.9 Nm at 2.18 Nm/A
                assert pair.az.torque_actual_permille == pytest.approx(200, abs=1)
                assert pair.el.torque_actual_permille == pytest.approx(-100, abs=1)
            else:  # current actual, per-thousand of 5 A
                assert pair.az.current_actual_permille == pytest.approx(200, abs=1)
                assert pair.el.current_actual_permille == pytest.approx(-100, abs=1)
            pair.disable()
        finally:
            pair.close()
            gyro.close()
            bus.shutdown()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
