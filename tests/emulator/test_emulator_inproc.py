"""The emulator on its in-process link, synchronous lockstep, through the real drivers."""

from __future__ import annotations

import time
from collections.abc import Iterator

import can
import numpy as np
import pytest

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair
from drivers.cia402.codec import DriveState
from drivers.errors import AmplifierEmergencyError, GyroPortError, GyroTimeoutError
from drivers.stim300 import Stim300Gyro
from rig.emulator.config import EmulatorConfig, Transport
from rig.emulator.emulator import Emulator
from rig.emulator.inproc import InProcessLink, InProcessSerialPort
from tests.emulator.test_emulator_wire import Rig, close_rig, run, wire_current_A


def open_inproc() -> Rig:
    emu = Emulator(EmulatorConfig(transport=Transport.IN_PROCESS)).start()
    assert emu.link is not None
    pair = CurrentAmplifierPair(emu.link.master, AmplifierConfig())
    return Rig(emu, pair, Stim300Gyro(emu.link.serial, port_name=emu.link.serial.port))


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = open_inproc()
    r.pair.enable()  # SDO bring-up: answers produced inside send() reach the client
    yield r
    close_rig(r)


def test_the_datagram_is_there_when_send_returns(rig: Rig) -> None:
    rig.pair.send_currents(0.0, 0.0)
    rig.pair.receive()
    assert rig.emu.link is not None and rig.emu.link.serial.in_waiting == 18
    assert rig.gyro.read(0.0).lost_before == 0  # no waiting: already decoded at once


def test_step_is_the_same_as_on_the_virtual_bus(rig: Rig) -> None:
    n = 3000
    y = run(rig, np.full(n, 1.0), np.full(n, 1.0))
    i = wire_current_A(np.array([1.0]))[0]
    assert y[-1, 0] == pytest.approx(2 * 2.18 * i / 1.15, rel=2e-3)
    assert np.all(y[:10] == 0.0) and np.all(y[10] > 0.0)  # 4.5 ms = 9 samples


def test_stopped_gyro_times_out_and_injected_faults_arrive(rig: Rig) -> None:
    rig.pair.send_currents(0.0, 0.0)
    rig.pair.receive()
    rig.gyro.read(1.0)
    rig.emu.stop_gyro()
    rig.pair.send_currents(0.0, 0.0)
    rig.pair.receive()
    t0 = time.monotonic()
    with pytest.raises(GyroTimeoutError):
        rig.gyro.read(0.05)
    assert 0.045 <= time.monotonic() - t0 < 0.5
    rig.emu.resume_gyro()
    rig.pair.send_currents(0.0, 0.0)
    rig.pair.receive()
    assert rig.gyro.read(1.0).lost_before == 1
    rig.emu.inject_drive_fault("el")
    with pytest.raises(AmplifierEmergencyError, match="node 2"):
        for _ in range(3):
            rig.pair.send_currents(0.0, 0.0)
            rig.pair.receive()
            rig.gyro.read(1.0)
    assert rig.emu.el.state is DriveState.FAULT


def test_silent_master_is_detected_without_any_frame(rig: Rig) -> None:
    consumer_s = AmplifierConfig().heartbeat_consumer_timeout_s
    for _ in range(20):
        rig.pair.send_currents(1.0, 1.0)
        rig.pair.receive()
        rig.gyro.read(1.0)
    rig.pair.stop_heartbeat()
    t0 = time.monotonic()
    while rig.emu.az.state is DriveState.OPERATION_ENABLED and time.monotonic() - t0 < 1.0:
        time.sleep(0.002)
    assert time.monotonic() - t0 <= consumer_s + 0.06
    assert rig.emu.az.state is DriveState.FAULT and rig.emu.az.current_ref_A == 0.0


def test_serial_port_blocks_until_data_or_timeout_and_fails_when_closed() -> None:
    port = InProcessSerialPort("test", capacity=36)
    port.timeout = 0.02
    t0 = time.monotonic()
    assert port.read(4) == b""
    assert time.monotonic() - t0 >= 0.019
    port.push(b"abc")
    assert port.read(4) == b"abc"  # what arrived by the timeout
    port.push(bytes(36))
    with pytest.raises(BlockingIOError):
        port.push(b"x")
    port.reset_input_buffer()
    assert port.in_waiting == 0
    gyro = Stim300Gyro(port, port_name="test")
    port.close()
    with pytest.raises(GyroPortError):
        gyro.read(0.01)


def test_bus_pair_queues_both_ways_and_copies_the_bytes() -> None:
    link = InProcessLink("test-pair")
    try:
        data = bytearray(b"\x01\x02")
        msg = can.Message(arbitration_id=0x123, data=data, is_extended_id=False)
        link.master.send(msg)
        data[0] = 0xFF  # the sender reuses its buffer
        got = link.device.recv(0.1)
        assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == b"\x01\x02"
        assert link.device.recv(0.0) is None
        seen: list[can.Message] = []
        link.device.set_handler(seen.append)
        link.master.send(msg)
        assert len(seen) == 1 and link.device.recv(0.0) is None  # handled, not queued
        link.device.send(msg)
        back = link.master.recv(0.1)
        assert back is not None and bytes(back.data) == b"\xff\x02"
    finally:
        link.master.shutdown()
        link.close()
    with pytest.raises(can.CanOperationError):
        link.master.send(msg)
