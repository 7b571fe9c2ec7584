"""drivers.cia402.slcan.SlcanBus: python-can's slcan with one-read receive and one-write send."""

from __future__ import annotations

import os
import select
import threading
import tty
from collections.abc import Iterator

import can
import pytest

from drivers.cia402 import open_bus
from drivers.cia402.slcan import SlcanBus, format_lawicel


@pytest.fixture
def adapter() -> Iterator[tuple[int, SlcanBus]]:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    bus = open_bus("slcan", os.ttyname(slave), 1_000_000)
    assert isinstance(bus, SlcanBus)
    opening = b""
    while select.select([master], [], [], 0.05)[0]:
        opening += os.read(master, 100)
    assert opening.endswith(b"S8\r\rO\rO\r")  # python-can's opening sequence, unchanged
    yield master, bus
    bus.shutdown()
    os.close(master)
    os.close(slave)


def test_acknowledgements_errors_and_garbled_lines_are_skipped_in_one_receive(adapter: tuple[int, SlcanBus]) -> None:
    master, bus = adapter
    os.write(master, b"z\rz\r\at181601020304\rt1816010203040506\rZ\rT00000701122\r")
    a = bus.recv(0.0)  # not ended by the acknowledgements before it
    b = bus.recv(0.0)
    assert a is not None and (a.arbitration_id, bytes(a.data), a.is_extended_id) == (0x181, bytes(range(1, 7)), False)
    assert b is not None and (b.arbitration_id, bytes(b.data), b.is_extended_id) == (0x701, b"\x22", True)
    assert bus.recv(0.0) is None


def test_a_line_split_across_reads_is_kept(adapter: tuple[int, SlcanBus]) -> None:
    master, bus = adapter
    os.write(master, b"t18")
    assert bus.recv(0.0) is None
    threading.Timer(0.05, os.write, (master, b"10\r")).start()
    msg = bus.recv(1.0)
    assert msg is not None and msg.arbitration_id == 0x181 and msg.dlc == 0


def test_frames_go_out_in_one_write_in_order(adapter: tuple[int, SlcanBus]) -> None:
    master, bus = adapter
    rpdo = can.Message(arbitration_id=0x201, data=b"\x0f\x00\x2c\x01", is_extended_id=False)
    sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
    bus.send_frames((rpdo, sync))
    bus.send(rpdo)
    assert os.read(master, 100) == b"t20140F002C01\rt0800\rt20140F002C01\r"
    assert format_lawicel(can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=2)) == b"R000001232\r"
