"""drivers.cia402.slcan.SlcanBus: python-can's slcan with one-read receive and one-write send."""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Iterator

import can
import pytest

from drivers.cia402 import open_bus
from drivers.cia402.lawicel import encode_message as format_lawicel
from drivers.cia402.slcan import SlcanBus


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
    expected = b"t20140F002C01\rt0800\rt20140F002C01\r"
    # the pty hands the writes on through the kernel's own worker: the second
    # one may not be readable yet when the first is (a loaded machine showed it)
    got = b""
    deadline = time.monotonic() + 2.0
    while len(got) < len(expected) and select.select([master], [], [], max(0.0, deadline - time.monotonic()))[0]:
        got += os.read(master, 100)
    assert got == expected
    assert format_lawicel(can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=2)) == b"R000001232\r"


def test_an_adapter_that_hangs_up_is_a_receive_error_at_once_not_a_busy_wait() -> None:
    """The other side of the line closes (a USB adapter unplugged, an emulator gone): a raw tty then
    reads 0 bytes and select() calls it readable for ever. A receive with a timeout raises at once
    instead of spinning to its deadline; a receive with none (nothing waiting) still returns None."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    bus = open_bus("slcan", os.ttyname(slave), 1_000_000)
    try:
        while select.select([master], [], [], 0.05)[0]:
            os.read(master, 100)  # the opening sequence
        assert bus.recv(0.01) is None  # nothing waiting: a timeout, not a hang-up
        os.write(master, b"t1810\r")
        msg = bus.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x181
        os.close(master)
        assert bus.recv(0.0) is None  # the cyclic path's look: nothing, and no wait
        started = time.monotonic()
        with pytest.raises(can.CanOperationError, match="the adapter hung up"):
            bus.recv(5.0)
        assert time.monotonic() - started < 0.5
        with pytest.raises(can.CanOperationError, match="Could not write to serial device"):
            bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
    finally:
        with contextlib.suppress(Exception):
            bus.shutdown()
        os.close(slave)


def test_the_cyclic_read_of_an_adapter_that_hangs_up_raises_within_six_cycles() -> None:
    """The cycle's own read (``take_frame_lines``, no wait): a live line with nothing
    waiting reads empty for ever without complaint; a hung-up one reads empty and is
    readable: after four empty reads each one asks, and the third such is reported."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    bus = open_bus("slcan", os.ttyname(slave), 1_000_000)
    assert isinstance(bus, SlcanBus)
    try:
        while select.select([master], [], [], 0.05)[0]:
            os.read(master, 100)  # the opening sequence
        for _ in range(10):
            assert bus.take_frame_lines() == []  # nothing waiting, not a hang-up
        os.write(master, b"z\rt1810\r")
        time.sleep(0.01)
        assert bus.take_frame_lines() == [b"t1810"]
        os.close(master)
        master = -1
        for _ in range(5):
            assert bus.take_frame_lines() == []
        with pytest.raises(can.CanOperationError, match="the adapter hung up"):
            bus.take_frame_lines()
    finally:
        with contextlib.suppress(Exception):
            bus.shutdown()
        if master >= 0:
            os.close(master)
        os.close(slave)


def test_the_notifier_on_a_bus_that_fails_at_once_ends_at_its_first_error() -> None:
    """A dead adapter fails the notifier thread's first receive: the thread ends
    there (one receive), not after spinning until the thread that started it ran
    again (at SCHED_FIFO on one CPU that took up to 30 s)."""
    from drivers.cia402.config import AmplifierConfig
    from drivers.cia402.pair import CurrentAmplifierPair

    class Dead(can.BusABC):
        def __init__(self) -> None:
            self.receives = 0
            super().__init__(channel="dead")
            self.channel_info = "dead adapter"

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("Could not write to serial device: gone")

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            self.receives += 1
            raise can.CanOperationError("Could not read from serial device: the adapter hung up")

    bus = Dead()
    pair = CurrentAmplifierPair(bus, AmplifierConfig())
    try:
        notifier = pair.network.notifier
        assert notifier is not None
        deadline = time.monotonic() + 2.0
        while any(t.is_alive() for t in notifier._readers if isinstance(t, threading.Thread)):
            assert time.monotonic() < deadline, f"the notifier thread still runs after {bus.receives} receives"
            time.sleep(0.01)
        assert bus.receives == 1
    finally:
        with contextlib.suppress(Exception):
            pair.close()
        bus.shutdown()
