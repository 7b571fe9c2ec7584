"""The emulator as its own process (SLCAN on a pty, or SocketCAN where the
kernel has it), driven from this process; how its command line picks and
names the transport."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import can
import can.interfaces.slcan
import pytest
import tomli_w

from drivers.cia402 import (
    AmplifierConfig,
    CurrentAmplifierPair,
    DriveAxisConfig,
    TorqueBasis,
    open_bus,
    socketcan_problem,
)
from drivers.stim300 import open_stim300
from rig.config.emulator import emulator_config
from rig.config.rigfile import default_config_text, load_config
from rig.emulator.config import Transport
from rig.emulator.process import build_config, parse_args
from rig.emulator.slcan import format_frame, parse_frame

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "rig.cli.main"]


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


# With no arguments: SocketCAN where this machine has it (vcan0 up), else SLCAN.
DEFAULT_INTERFACE = "slcan" if socketcan_problem("vcan0") else "socketcan"


@pytest.mark.parametrize(
    ("argv", "interface"),
    [([], DEFAULT_INTERFACE), (["--transport", "slcan", "--lockstep"], "slcan")],
    ids=["no-arguments", "slcan"],
)
@pytest.mark.slow
def test_emulate_process_serves_another_process(argv: list[str], interface: str) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.emulator", *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stderr is not None
        info = json.loads(proc.stdout.readline())
        assert info["can"]["interface"] == interface and info["gyro"].startswith("/dev/")
        assert info["time_mode"] == "lockstep"
        # A person is told, in two lines, the rig-file settings that reach it.
        told = [proc.stderr.readline(), proc.stderr.readline()]
        assert told[0].startswith("gimbal-rig emulate: serving the drives on ")
        assert told[1] == (
            f'gimbal-rig emulate: connect with the rig file\'s [can] interface = "{interface}", '
            f'channel = "{info["can"]["channel"]}" and [gyro] port = "{info["gyro"]}"\n'
        )
        # open_bus gives python-can's slcan interface with a thread-safe receive
        # (drivers.cia402.slcan): the pair's notifier and its cyclic drain both
        # read, and the stock byte-wise reader interleaves their bytes ("tz\r").
        bus = open_bus(interface, info["can"]["channel"], 1_000_000)
        if interface == "slcan":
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


@pytest.mark.slow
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
            tpdo_timeout_s=1.0, command_timeout_s=0.5, heartbeat_consumer_timeout_s=1.0,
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


def _rig_file(tmp_path: Path, **can_keys: object) -> Path:
    rig = tomllib.loads(default_config_text())
    rig["can"].update(can_keys)
    path = tmp_path / "rig.toml"
    path.write_text(tomli_w.dumps(rig))
    return path


def _config(argv: list[str], probe_answer: str | None = None) -> tuple[Transport, str, str, list[str]]:
    asked: list[str] = []

    def probe(channel: str) -> str | None:
        asked.append(channel)
        return probe_answer

    cfg, why = build_config(parse_args(argv), lambda p: emulator_config(load_config(p)), probe)
    return cfg.transport, f"{cfg.can.interface}:{cfg.can.channel}", why, asked


def test_socketcan_takes_its_channel_from_the_rig_file_and_channel_overrides(tmp_path: Path) -> None:
    rig = str(_rig_file(tmp_path, interface="socketcan", channel="can1"))
    assert _config(["--config", rig, "--transport", "socketcan"])[:2] == (Transport.SOCKETCAN, "socketcan:can1")
    assert _config(["--config", rig, "--transport", "socketcan", "--channel", "vcan3"])[1] == "socketcan:vcan3"
    # a rig file on another interface names no SocketCAN channel: vcan0
    slcan = str(_rig_file(tmp_path, interface="slcan", channel="/dev/ttyACM0"))
    assert _config(["--config", slcan, "--transport", "socketcan"])[1] == "socketcan:vcan0"
    assert _config(["--transport", "socketcan"])[1] == "socketcan:vcan0"


def test_with_no_transport_socketcan_where_it_can_be_used_else_slcan(tmp_path: Path) -> None:
    rig = str(_rig_file(tmp_path, interface="socketcan", channel="can1"))
    transport, _, why, asked = _config(["--config", rig], probe_answer=None)
    assert (transport, why, asked) == (Transport.SOCKETCAN, "", ["can1"])
    transport, _, why, asked = _config([], probe_answer="the kernel has no SocketCAN: ...")
    assert (transport, why, asked) == (Transport.SLCAN, "the kernel has no SocketCAN: ...", ["vcan0"])
    # asked for by name, nothing is probed; the in-process bus stays available
    assert _config(["--transport", "virtual"], probe_answer="x") == (
        Transport.VIRTUAL, "virtual:gimbal-rig", "", []
    )  # fmt: skip
    assert _config(["--transport", "virtual", "--channel", "mine"])[1] == "virtual:mine"


@pytest.mark.slow
def test_socketcan_that_cannot_be_served_is_one_line_and_exit_2() -> None:
    channel = "gimbalrig-none0"  # no such interface on any machine
    proc = subprocess.run(
        [*CLI, "emulate", "--transport", "socketcan", "--channel", channel],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == (
        f"gimbal-rig emulate: cannot serve SocketCAN channel {channel!r}: {socketcan_problem(channel)}; "
        "--transport slcan serves a pseudo-terminal instead\n"
    )


@pytest.mark.slow
def test_emulate_with_a_bad_rig_file_is_one_line_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(default_config_text().replace("bitrate = 1000000", "bitrate = 3"))
    proc = subprocess.run(
        [*CLI, "emulate", "--config", str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith(f"gimbal-rig emulate: rig file {bad}: [can] bitrate = 3 ")
    assert proc.stderr.count("\n") == 1
