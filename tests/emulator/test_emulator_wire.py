"""The emulator through the drivers, on the in-process virtual bus (lockstep and real time)."""

from __future__ import annotations

import itertools
import math
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass

import can
import numpy as np
import pytest

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair
from drivers.cia402.codec import DriveState
from drivers.errors import (
    AmplifierEmergencyError,
    AmplifierFaultError,
    AmplifierTimeoutError,
    GyroTimeoutError,
)
from drivers.stim300 import Stim300Gyro, open_stim300
from rig.emulator.config import CanEndpoint, EmulatorConfig, TimeMode
from rig.emulator.emulator import Emulator
from tests.emulator.test_emulator_analytic import AZ, EL, zoh_sampled, zoh_sampled_nominal
from tests.emulator.test_emulator_plant import N_PERIOD, T_S, TONES_HZ, multisine, pade_error

_channels = itertools.count()


@dataclass
class Rig:
    emu: Emulator
    pair: CurrentAmplifierPair
    gyro: Stim300Gyro


def open_rig(time_mode: TimeMode = TimeMode.LOCKSTEP) -> Rig:
    channel = f"test-emulator-{next(_channels)}"
    emu = Emulator(EmulatorConfig(can=CanEndpoint(channel=channel), time_mode=time_mode)).start()
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    pair = CurrentAmplifierPair(bus, AmplifierConfig())
    return Rig(emu, pair, open_stim300(emu.gyro_port))


def close_rig(rig: Rig) -> None:
    rig.pair.disable()
    rig.pair.close()
    rig.gyro.close()
    rig.pair.network.bus.shutdown()
    rig.emu.stop()
    assert rig.emu.error is None


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = open_rig()
    r.pair.enable()
    yield r
    close_rig(r)


def wire_current_A(i_ref_A: np.ndarray) -> np.ndarray:
    """What the drive applies, per docs/wire-contract.md (computed here independently)."""
    gain = 1000 * 2.0 * 2.18 / 10.9  # per-thousand per ampere, T_rated = 10.9 Nm
    torque = np.sign(i_ref_A) * np.floor(np.abs(i_ref_A) * gain + 0.5)
    return torque / gain


def run(rig: Rig, u_az: np.ndarray, u_el: np.ndarray) -> np.ndarray:
    """y[k] = gyro rates at kT; u[k] is sent with the SYNC that starts sample k."""
    y = np.zeros((u_az.size + 1, 2))
    for k in range(u_az.size):
        rig.pair.send_currents(float(u_az[k]), float(u_el[k]))
        rig.pair.receive()
        s = rig.gyro.read(1.0)
        assert s.lost_before == 0
        y[k + 1] = (s.rate_az_rad_s, s.rate_el_rad_s)
    return y[:-1]


@pytest.mark.slow
def test_frequency_response_on_the_wire_matches_the_truth(rig: Rig) -> None:
    n = 3 * N_PERIOD
    u_az, u_el = multisine(n, seed=3), multisine(n, seed=4)
    y = run(rig, u_az, u_el)
    bins = np.rint(TONES_HZ * N_PERIOD * T_S).astype(int)
    worst = []
    for u, yy, par in ((u_az, y[:, 0], AZ), (u_el, y[:, 1], EL)):
        U = np.fft.rfft(wire_current_A(u)[-N_PERIOD:])[bins]
        H = np.fft.rfft(yy[-N_PERIOD:])[bins] / U
        ratio = H / zoh_sampled(TONES_HZ, *par, T_S)
        gain_db = np.abs(20 * np.log10(np.abs(ratio)))
        phase_deg = np.abs(np.degrees(np.angle(ratio)))
        assert np.max(gain_db) < 0.1 and np.max(phase_deg) < 1.0, (gain_db, phase_deg)
        worst.append((np.max(gain_db), np.max(phase_deg)))
        # against the nominal model of eq 11 (Padé): the difference is the Padé error
        nominal = H / zoh_sampled_nominal(TONES_HZ, *par, T_S)
        _, err_deg = pade_error(TONES_HZ)
        low = TONES_HZ < 100
        diff = np.degrees(np.angle(nominal * np.exp(-1j * np.radians(err_deg))))
        assert np.max(np.abs(diff[low])) < 1.0
    # a real tolerance check, not a tautology: the wire adds only quantization
    assert max(w[0] for w in worst) > 0.0


@pytest.mark.slow
def test_step_on_the_wire_shows_gain_and_delay(rig: Rig) -> None:
    n = 3000
    y = run(rig, np.full(n, 1.0), np.full(n, 1.0))
    i = wire_current_A(np.array([1.0]))[0]
    assert y[-1, 0] == pytest.approx(2 * 2.18 * i / 1.15, rel=2e-3)  # 13 J/B_v: settled
    assert y[-1, 1] == pytest.approx(2 * 2.18 * i / 0.61, abs=2e-5)
    assert np.all(y[:10] == 0.0) and np.all(y[10] > 0.0)  # 4.5 ms = 9 samples


def test_cia402_transitions_the_master_uses(rig: Rig) -> None:
    emu, drive = rig.emu, rig.pair.az
    assert emu.az.state is DriveState.OPERATION_ENABLED
    drive.quick_stop()
    assert emu.az.state is DriveState.QUICK_STOP_ACTIVE and emu.az.current_ref_A == 0.0
    drive.disable()
    assert emu.az.state is DriveState.SWITCH_ON_DISABLED
    drive.enable()
    assert emu.az.state is DriveState.OPERATION_ENABLED
    rig.emu.inject_drive_fault("az")
    with pytest.raises(AmplifierEmergencyError):
        for _ in range(50):
            rig.pair.send_currents(0.1, 0.1)
            rig.pair.receive()
            rig.gyro.read(1.0)
    assert emu.az.state is DriveState.FAULT
    drive.fault_reset()
    assert emu.az.state is DriveState.SWITCH_ON_DISABLED
    drive.enable()
    # The loop above may have sent a SYNC whose datagram it did not read (when
    # receive() raised after it): the emulator handles frames in order, so it
    # was written before the SDO answers just received, and is dropped here.
    rig.gyro.discard_input()
    rig.pair.send_currents(0.5, 0.0)
    rig.pair.receive()
    rig.gyro.read(1.0)
    assert emu.az.current_ref_A == pytest.approx(0.5, abs=3e-3)
    # the RPDO's "disable voltage" at SYNC (the pair's disable) ends in switch on disabled
    rig.pair.disable()
    assert (
        emu.az.state is DriveState.SWITCH_ON_DISABLED
        and emu.el.state is DriveState.SWITCH_ON_DISABLED
    )


def test_silent_master_heartbeat_disables_the_motor_within_the_consumer_time(rig: Rig) -> None:
    consumer_s = AmplifierConfig().heartbeat_consumer_timeout_s
    for _ in range(20):
        rig.pair.send_currents(1.0, 1.0)
        rig.pair.receive()
        rig.gyro.read(1.0)
    assert rig.emu.az.current_ref_A > 0.9
    rig.pair.stop_heartbeat()
    t0 = time.monotonic()
    drives = (rig.emu.az, rig.emu.el)
    while (
        any(d.state is DriveState.OPERATION_ENABLED for d in drives) and time.monotonic() - t0 < 1
    ):
        time.sleep(0.002)
    elapsed = time.monotonic() - t0
    assert elapsed <= consumer_s + 0.03, elapsed
    assert rig.emu.az.state is DriveState.FAULT and rig.emu.el.state is DriveState.FAULT
    assert rig.emu.az.current_ref_A == 0.0 and rig.emu.el.current_ref_A == 0.0
    with pytest.raises(AmplifierEmergencyError, match="0x8130"):  # EMCY arrives asynchronously
        for _ in range(50):
            rig.pair.send_currents(1.0, 1.0)
            rig.pair.receive()
            rig.gyro.read(1.0)


def test_injected_gyro_faults_are_seen_by_the_driver(rig: Rig) -> None:
    def cycle() -> int:
        rig.pair.send_currents(0.0, 0.0)
        rig.pair.receive()
        return rig.gyro.read(1.0).lost_before

    cycle()
    # in lockstep a datagram lost on the line is followed at once by the next
    # sample's: one SYNC, and the driver sees the gap
    rig.emu.drop_datagrams(3)
    assert cycle() == 3
    crc_before = rig.gyro.crc_errors
    rig.pair.send_currents(0.0, 0.0)
    rig.pair.receive()
    before = rig.gyro.read(1.0).counter
    rig.emu.corrupt_datagrams(1)
    rig.pair.send_currents(0.0, 0.0)
    rig.pair.receive()
    after = rig.gyro.read(1.0)
    assert rig.gyro.crc_errors == crc_before + 1
    assert (after.counter - before) % 256 == 2 and after.lost_before == 1  # the corrupted one was not accepted
    rig.emu.stop_gyro()
    rig.pair.send_currents(0.0, 0.0)
    rig.pair.receive()
    with pytest.raises(GyroTimeoutError):
        rig.gyro.read(0.05)
    rig.emu.resume_gyro()
    assert cycle() == 1  # the one sample the stopped gyro did not send
    rig.emu.set_gyro_status(0x10)
    rig.pair.send_currents(0.0, 0.0)
    rig.pair.receive()
    assert rig.gyro.read(1.0).status == 0x10


def test_injected_drive_faults_are_seen_as_typed_errors() -> None:
    r = open_rig()
    try:
        r.pair.enable()
        r.emu.inject_drive_fault("el", emcy=False)
        with pytest.raises(AmplifierFaultError, match="node 2"):
            for _ in range(50):
                r.pair.send_currents(0.0, 0.0)
                r.pair.receive()
                r.gyro.read(1.0)
        r.pair.el.fault_reset()
        r.pair.el.enable()
        r.emu.inject_emcy("az", 0x4210)
        with pytest.raises(AmplifierEmergencyError, match="0x4210"):
            for _ in range(50):
                r.pair.send_currents(0.0, 0.0)
                r.pair.receive()
                r.gyro.read(1.0)
        r.pair.az.fault_reset()
        r.pair.az.enable()
        r.emu.set_bus_silent(True)
        # the TPDO1 watchdog is wall time (tpdo_timeout_s after the due SYNC), lockstep runs
        # faster than that: cycles until it trips, for at most a second
        deadline = time.monotonic() + 1.0
        with pytest.raises(AmplifierTimeoutError, match="no TPDO1"):
            while time.monotonic() < deadline:
                r.pair.send_currents(0.0, 0.0)
                r.pair.receive()
                r.gyro.read(1.0)
        r.emu.set_bus_silent(False)
    finally:
        close_rig(r)


def test_over_current_faults_the_drive_with_an_emcy() -> None:
    r = open_rig()
    try:
        r.pair.enable()
        # the master reads back max current; lower it on the drive side after bring-up
        r.pair.az.sdo_write(0x6073, 0, struct.Struct("<H"), 100)  # 0.5 A
        with pytest.raises(AmplifierEmergencyError, match="0x2310"):
            for _ in range(50):
                r.pair.send_currents(1.0, 0.0)
                r.pair.receive()
                r.gyro.read(1.0)
        assert r.emu.az.state is DriveState.FAULT
    finally:
        close_rig(r)


@pytest.mark.slow
def test_real_time_mode_paces_the_datagrams_on_its_own_clock() -> None:
    r = open_rig(TimeMode.REALTIME)
    try:
        r.pair.enable()
        r.gyro.discard_input()
        samples = [r.gyro.read(1.0) for _ in range(1000)]
        r.gyro.discard_input()
        later = []
        for _ in range(600):  # applied at SYNC, the plant keeps its own clock
            # the cycle carries the master heartbeat: a loop that stopped
            # cycling would have the drives time out after 0.2 s
            r.pair.send_currents(1.0, 0.0)
            r.pair.receive()
            later.append(r.gyro.read(1.0))
        counters = [s.counter for s in samples]
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(counters))
        # drift-free: the plant's sample count follows the wall clock. At either
        # end the emulator may be catching up after a stall of this shared
        # machine (it bursts up to 20 late samples, and skips, counted in
        # overruns, beyond that): so 25 samples either way, and no drift.
        k0, o0, t0 = r.emu.state.k, r.emu.overruns, time.monotonic()
        time.sleep(1.0)
        k1, o1, t1 = r.emu.state.k, r.emu.overruns, time.monotonic()
        assert abs((k1 - k0) + (o1 - o0) - 2000.0 * (t1 - t0)) <= 25
        assert later[-1].rate_az_rad_s > 0.5 * 2 * 2.18 / 1.15 * (1 - math.exp(-0.3 / 0.151))
    finally:
        close_rig(r)
