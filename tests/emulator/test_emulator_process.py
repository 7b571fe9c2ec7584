"""The emulator as its own process over SLCAN on a pty, driven from this process."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import can
import can.interfaces.slcan
import pytest

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair, open_bus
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
