"""Supervision tied to the loop, on the built-in emulator in several drive profiles.

A stalled cyclic path (0.5 s, every other thread alive: the master's
heartbeat thread, the emulator's housekeeping) must take the torque away
within the stated bound and stop the loop with the reason; a drive that
reboots mid-run stops it with "node N rebooted".
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from drivers.cia402.pair import WATCH_PERIOD_S
from rig.config.rigfile import DEFAULT, RigConfig
from rig.loop.cycle import ControlLoop, StopReason
from rig.session.hardware import amplifier_config, open_rig
from rig.session.session import loop_settings
from tests.rig.loop_helpers import Trigger, with_limits

#: How late the emulated drives' watchdogs may act: the housekeeping timer's
#: period (5 ms) and a scheduling delay on a shared machine.
GRANULARITY_S = 0.02


class ConstantCurrent:
    """A stand-in controller: the same current reference on both axes."""

    def __init__(self, current_A: float) -> None:
        self.u = np.full(2, current_A)
        self.saturated = np.zeros(2, dtype=bool)

    def step(self, error_rad_s: np.ndarray) -> np.ndarray:
        return self.u


def rig_with(profile: str, rate_hz: float) -> RigConfig:
    return dataclasses.replace(
        DEFAULT,
        rig=dataclasses.replace(DEFAULT.rig, sample_rate_hz=rate_hz),
        emulator=dataclasses.replace(DEFAULT.emulator, drive_profile=profile),
    )


def stated_bound_s(cfg: RigConfig, has_deadline: bool) -> float:
    """The bound the README states: the RPDO deadline where the drive has one,
    else the consumer (or life) time plus the background heartbeat's look period."""
    a = amplifier_config(cfg)
    if has_deadline:
        return a.command_timeout_s
    return a.heartbeat_consumer_timeout_s + WATCH_PERIOD_S


@pytest.mark.parametrize(
    ("profile", "rate_hz", "has_deadline", "emcy"),
    [
        ("lenient", 2000.0, False, "0x8130"),
        ("generic", 2000.0, True, "0x8250"),
        ("guarding", 1000.0, True, "0x8250"),
        ("epos4", 1000.0, True, "0x8250"),
    ],
)
@pytest.mark.slow
def test_a_stalled_loop_takes_the_torque_away_within_the_bound(
    profile: str, rate_hz: float, has_deadline: bool, emcy: str
) -> None:
    cfg = rig_with(profile, rate_hz)
    stall: dict[str, float] = {}
    alive: set[str] = set()

    def stall_the_cycle() -> None:  # inside the cyclic path: the loop's own thread sleeps
        stall["start"] = time.time()
        time.sleep(0.5)
        alive.update(t.name for t in threading.enumerate() if t.is_alive())

    with open_rig(cfg) as hw:
        assert hw.emulator is not None
        loop = ControlLoop(hw.gyro, hw.amplifiers, ConstantCurrent(0.5), loop_settings(cfg))
        loop.az.disturbance = Trigger(300, stall_the_cycle)
        result = loop.run(2.0)
        off = [d.torque_off_at for d in (hw.emulator.az, hw.emulator.el)]
    assert {"master-heartbeat", "emulator"} <= alive  # every other thread was alive throughout
    assert result.reason is StopReason.EMERGENCY, (result.reason, result.detail)
    assert emcy in result.detail
    bound = stated_bound_s(cfg, has_deadline)
    for t_off in off:
        assert t_off is not None
        assert stall["start"] < t_off <= stall["start"] + bound + GRANULARITY_S, (t_off - stall["start"], bound)
    assert result.safe_stop_ok


@pytest.mark.slow
@pytest.mark.parametrize(("profile", "rate_hz"), [("lenient", 2000.0), ("generic", 1000.0), ("guarding", 1000.0)])
def test_a_drive_rebooting_mid_run_stops_the_loop_with_node_n_rebooted(profile: str, rate_hz: float) -> None:
    cfg = rig_with(profile, rate_hz)
    with open_rig(cfg) as hw:
        assert hw.emulator is not None
        emulator = hw.emulator
        loop = ControlLoop(hw.gyro, hw.amplifiers, ConstantCurrent(0.2), loop_settings(cfg))
        loop.el.disturbance = Trigger(200, lambda: emulator.inject_reboot("el"))
        result = loop.run(1.0)
    assert result.reason is StopReason.DRIVE_FAULT
    assert result.detail.startswith("node 2 rebooted"), result.detail


@pytest.mark.slow
def test_a_loop_slower_than_its_rate_keeps_the_drives_alive() -> None:
    """The heartbeat comes from the cycles, and from the thread when cycles run but
    are too few to carry it: a loop stepped by hand 30 ms apart is not a stall."""
    cfg = rig_with("lenient", 2000.0)
    with open_rig(cfg) as hw:
        assert hw.emulator is not None
        pair = hw.amplifiers
        pair.enable()
        for _ in range(20):  # 0.6 s at 33 cycles per second, 60 times below 2 kHz
            pair.send_currents(0.1, 0.1)
            pair.receive()
            hw.gyro.read(1.0)
            time.sleep(0.03)
        assert hw.emulator.az.state.name == "OPERATION_ENABLED"
        assert hw.emulator.az.current_ref_A == pytest.approx(0.1, abs=3e-3)


def test_a_drive_limiting_its_current_itself_is_saturation_to_the_loop() -> None:
    """The controller asks for i_ref 2.5 A (5 A of motor current, within current_limit_A = 4 A,
    never saturated itself); the EPOS4-like drive's own limit (0x3001:2) is 3 A and its
    statusword shows bit 11. The loop counts those samples as saturated and stops, naming it."""
    cfg = with_limits(rig_with("epos4", 1000.0), max_saturation_s=0.1)
    with open_rig(cfg) as hw:
        assert hw.emulator is not None
        for drive in (hw.emulator.az, hw.emulator.el):
            drive._store(0x3001, 2, 3000)  # type: ignore[attr-defined]
        loop = ControlLoop(hw.gyro, hw.amplifiers, ConstantCurrent(2.5), loop_settings(cfg))
        result = loop.run(2.0)
        stats = loop.stats
    assert result.reason is StopReason.SATURATION, (result.reason, result.detail)
    assert "the drive of az and el limits its current itself (statusword bit 11" in result.detail
    assert stats.drive_limited_samples == stats.saturated_samples > 0.1 * 1000
    # and the summary a bench keeps says how long the drives limited themselves
    assert result.summary()["drive_limited_time_s"] == result.saturated_time_s == pytest.approx(
        stats.saturated_samples / 1000.0
    )
    assert result.samples < 1000  # stopped within the bound, not at the end of the run
    assert result.safe_stop_ok
