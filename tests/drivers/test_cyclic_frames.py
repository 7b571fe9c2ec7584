"""drivers.cia402.cyclic: the cycle's frames built in place, and reception that decodes only what is wanted.

The bytes are checked against independent encoders, not against the
project's other half: python-can's own slcan encoding
(``can.interfaces.slcan.slcanBus.send``) and its socketcan ``build_can_frame``,
and ``struct can_frame`` packed here from the ``<linux/can.h>`` layout
(u32 identifier with EFF bit 31 and RTR bit 30, u8 length, u8 padding, u8
reserved, u8 len8_dlc, 8 data bytes; python-can writes the DLC into len8_dlc) and the CiA 301 identifiers (SYNC 0x080, RPDO1 0x200 + node,
TPDO1 0x180 + node, heartbeat 0x700 + node).
"""

from __future__ import annotations

import os
import select
import struct
import tty
from collections.abc import Iterator
from typing import Any

import can
import pytest
from can.interfaces.socketcan.socketcan import build_can_frame

from drivers.cia402 import open_bus
from drivers.cia402.codec import RPDO1_STRUCT
from drivers.cia402.cyclic import (
    GenericCyclic,
    SlcanCyclic,
    SocketcanCyclic,
    cyclic_link,
    socketcan_frame,
)
from drivers.cia402.lawicel import encode_message as lawicel_text
from drivers.cia402.slcan import SlcanBus
from tests.drivers.python_can_peer import python_can_slcan


def rpdo(node: int, controlword: int, torque: int) -> can.Message:
    return can.Message(arbitration_id=0x200 + node, data=bytearray(struct.pack("<Hh", controlword, torque)), is_extended_id=False)


SYNC = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
HEARTBEAT = can.Message(arbitration_id=0x77F, data=b"\x05", is_extended_id=False)
GUARD = can.Message(arbitration_id=0x702, is_remote_frame=True, dlc=1, is_extended_id=False)
EXTENDED = can.Message(arbitration_id=0x1ABCDE01, data=b"\x01\x02\x03", is_extended_id=True)
EXTENDED_RTR = can.Message(arbitration_id=0x00000123, is_remote_frame=True, dlc=2, is_extended_id=True)


def linux_can_frame(can_id: int, data: bytes, *, extended: bool = False, remote: bool = False, dlc: int | None = None) -> bytes:
    flags = (0x80000000 if extended else 0) | (0x40000000 if remote else 0)
    length = len(data) if dlc is None else dlc
    return struct.pack("=IBBBB8s", can_id | flags, length, 0, 0, length, data)


@pytest.mark.parametrize(
    "msg", [rpdo(1, 0x0F, 300), rpdo(2, 0x0F, -300), SYNC, HEARTBEAT, GUARD, EXTENDED, EXTENDED_RTR], ids=repr
)
def test_lawicel_text_is_python_cans_encoding(msg: can.Message) -> None:
    assert lawicel_text(msg) == python_can_slcan(msg)


@pytest.mark.parametrize(
    "msg", [rpdo(1, 0x0F, 300), rpdo(2, 0x0F, -300), SYNC, HEARTBEAT, GUARD, EXTENDED, EXTENDED_RTR], ids=repr
)
def test_socketcan_frame_is_python_cans_and_linux_layout(msg: can.Message) -> None:
    assert socketcan_frame(msg) == build_can_frame(msg)
    expected = linux_can_frame(
        msg.arbitration_id, b"" if msg.is_remote_frame else bytes(msg.data),
        extended=msg.is_extended_id, remote=msg.is_remote_frame, dlc=msg.dlc,
    )  # fmt: skip
    assert socketcan_frame(msg) == expected


def test_rpdo_and_sync_bytes_from_the_cia301_layout() -> None:
    # RPDO1 of node 1: COB-ID 0x201, controlword 0x000F, target torque -300 = 0xFED4, little-endian
    assert socketcan_frame(rpdo(1, 0x0F, -300)) == bytes.fromhex("01020000" "04000004" "0f00d4fe00000000")
    assert lawicel_text(rpdo(1, 0x0F, -300)) == b"t20140F00D4FE\r"
    assert socketcan_frame(SYNC) == bytes.fromhex("80000000" "00000000" "0000000000000000")


# --- SLCAN ------------------------------------------------------------------
@pytest.fixture
def adapter() -> Iterator[tuple[int, SlcanBus]]:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    bus = open_bus("slcan", os.ttyname(slave), 1_000_000)
    assert isinstance(bus, SlcanBus)
    while select.select([master], [], [], 0.05)[0]:
        os.read(master, 100)  # the opening sequence
    yield master, bus
    bus.shutdown()
    os.close(master)
    os.close(slave)


def _read_all(fd: int) -> bytes:
    out = b""
    while select.select([fd], [], [], 0.05)[0]:
        out += os.read(fd, 4096)
    return out


class Received:
    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def __call__(self, can_id: int, data: bytearray, timestamp: float) -> None:
        assert timestamp > 0
        self.frames.append((can_id, bytes(data)))


def test_slcan_cycle_is_one_write_of_python_cans_lines_with_the_rpdo_data_of_the_call(adapter: tuple[int, SlcanBus]) -> None:
    master, bus = adapter
    az, el = rpdo(1, 0x0F, 0), rpdo(2, 0x0F, 0)
    link = cyclic_link(bus, (az, el, SYNC), (HEARTBEAT, GUARD), (0, 1), Received(), {})
    assert isinstance(link, SlcanCyclic)
    for torque_az, torque_el, heartbeat in ((300, -300, False), (-32768, 32767, True), (0, 1, False)):
        RPDO1_STRUCT.pack_into(az.data, 0, 0x0F, torque_az)  # as Cia402Drive.pack_current does
        RPDO1_STRUCT.pack_into(el.data, 0, 0x0F, torque_el)
        link.send(heartbeat)
        expected = b"".join(python_can_slcan(m) for m in (az, el, SYNC, *((HEARTBEAT, GUARD) if heartbeat else ())))
        assert _read_all(master) == expected


def test_slcan_reception_hands_on_only_subscribed_frames_and_keeps_a_split_line(adapter: tuple[int, SlcanBus]) -> None:
    master, bus = adapter
    got = Received()
    subscribers = {0x181: [], 0x701: [], 0x702: [], 0x081: [], 0x1ABCDE01: []}
    link = cyclic_link(bus, (rpdo(1, 0x0F, 0), SYNC), (), (0,), got, subscribers)
    os.write(master, b"z\rz\rz\r")
    link.receive()
    assert got.frames == []  # acknowledgements only
    os.write(master, b"z\rt18163712F401D200\rt1826371200000000\rz\r\at701105\rr7021\rt0818")  # 0x182 not subscribed
    link.receive()
    # the remote frame on the subscribed 0x702 (a node-guarding request) is no frame of a drive's
    assert got.frames == [(0x181, bytes.fromhex("3712F401D200")), (0x701, b"\x05")]
    os.write(master, b"1000000000000000\rT1ABCDE013010203\rtXYZ0\rt1812zz\r")  # the rest of 0x081; garbled lines
    link.receive()
    assert got.frames[2:] == [(0x081, bytes.fromhex("1000000000000000"))]  # no 29-bit frame
    assert bus.recv(0.0) is None  # nothing left behind for python-can's recv


def test_slcan_reception_drops_remote_and_29_bit_frames_on_a_subscribed_identifier(
    adapter: tuple[int, SlcanBus],
) -> None:
    """An RTR on a drive's TPDO1 identifier ("r1810", "r1816") used to reach the drive as a TPDO1 of
    0 bytes and stop the run; a 29-bit frame numbered 0x181 ("T00000181...") as its TPDO1."""
    master, bus = adapter
    got = Received()
    link = cyclic_link(bus, (SYNC,), (), (), got, {0x181: [], 0x081: []})
    os.write(master, b"r1810\rr1816\rR000001816\rT0000018163712F401D200\rT000000812AABB\rt1812AABB\r")
    link.receive()
    assert got.frames == [(0x181, b"\xaa\xbb")]
    os.write(master, b"t1811DD\rr1816\rT000001811EE\rt1811CC\r")
    first = bus.recv(1.0)  # python-can's recv returns one and queues the rest as messages ...
    assert first is not None and bytes(first.data) == b"\xdd"
    link.receive()  # ... and the queued remote and 29-bit frames are dropped there too
    assert got.frames[1:] == [(0x181, b"\xcc")]
    assert bus.recv(0.0) is None  # nothing left behind for python-can's recv


def test_slcan_reception_first_hands_on_frames_recv_had_queued(adapter: tuple[int, SlcanBus]) -> None:
    master, bus = adapter
    os.write(master, b"t1811AA\rt1811BB\r")
    first = bus.recv(1.0)  # queues both, returns one
    assert first is not None and bytes(first.data) == b"\xaa"
    got = Received()
    link = cyclic_link(bus, (SYNC,), (), (), got, {0x181: []})
    link.receive()
    assert got.frames == [(0x181, b"\xbb")]


@pytest.mark.slow
def test_an_slcan_adapter_on_a_pyserial_url_takes_python_cans_path() -> None:
    bus = open_bus("slcan", "loop://", 1_000_000)
    try:
        assert isinstance(cyclic_link(bus, (SYNC,), (), (), Received(), {}), GenericCyclic)
    finally:
        bus.shutdown()


def test_variable_frames_must_have_four_data_bytes(adapter: tuple[int, SlcanBus]) -> None:
    _, bus = adapter
    with pytest.raises(ValueError, match="4 data bytes"):
        cyclic_link(bus, (SYNC,), (), (0,), Received(), {})


# --- SocketCAN ----------------------------------------------------------------
class FakeRawSocket:
    """What SocketcanCyclic uses of a raw CAN socket: send, and recv_into with MSG_DONTWAIT."""

    def __init__(self, incoming: list[bytes]) -> None:
        self.sent: list[bytes] = []
        self.incoming = list(incoming)

    def send(self, data: Any) -> int:
        self.sent.append(bytes(data))
        return len(data)

    def recv_into(self, buf: bytearray, nbytes: int, flags: int) -> int:
        if not self.incoming:
            raise BlockingIOError
        frame = self.incoming.pop(0)
        buf[: len(frame)] = frame
        return len(frame)


def test_socketcan_cycle_sends_one_can_frame_per_frame_with_the_rpdo_data_of_the_call() -> None:
    sock = FakeRawSocket([])
    az, el = rpdo(1, 0x0F, 0), rpdo(2, 0x0F, 0)
    link = SocketcanCyclic(sock, (az, el, SYNC), (HEARTBEAT, GUARD), (0, 1), Received(), {})  # type: ignore[arg-type]
    RPDO1_STRUCT.pack_into(az.data, 0, 0x0F, 1234)
    RPDO1_STRUCT.pack_into(el.data, 0, 0x0F, -1)
    link.send(False)
    assert sock.sent == [
        linux_can_frame(0x201, struct.pack("<Hh", 0x0F, 1234)),
        linux_can_frame(0x202, struct.pack("<Hh", 0x0F, -1)),
        linux_can_frame(0x080, b""),
    ]
    link.send(True)
    assert sock.sent[3:] == [build_can_frame(m) for m in (az, el, SYNC, HEARTBEAT, GUARD)]


def test_socketcan_reception_skips_error_frames_and_unsubscribed_identifiers() -> None:
    sock = FakeRawSocket([
        linux_can_frame(0x181, bytes.fromhex("3712F401D200")),
        linux_can_frame(0x182, bytes.fromhex("3712F401D200")),  # not subscribed
        struct.pack("=IBBBB8s", 0x20000004, 8, 0, 0, 8, bytes(8)),  # an error frame (CAN_ERR_FLAG)
        linux_can_frame(0x1ABCDE01, b"\x01\x02\x03", extended=True),  # 29-bit: none of CANopen's
        linux_can_frame(0x181, b"\x01\x02\x03", extended=True),  # 29-bit, numbered like a TPDO1
        linux_can_frame(0x701, b"", remote=True, dlc=1),  # a node-guarding request
        linux_can_frame(0x181, b"", remote=True, dlc=6),  # an RTR on the TPDO1's identifier
        linux_can_frame(0x701, b"\x05"),
    ])  # fmt: skip
    got = Received()
    link = SocketcanCyclic(sock, (SYNC,), (), (), got, {0x181: [], 0x1ABCDE01: [], 0x701: [], 0x004: []})  # type: ignore[arg-type]
    link.receive()
    assert got.frames == [(0x181, bytes.fromhex("3712F401D200")), (0x701, b"\x05")]


# --- anything else ------------------------------------------------------------------
def test_generic_cycle_on_python_cans_virtual_bus() -> None:
    a = can.Bus(interface="virtual", channel="cyclic-test", ignore_config=True)
    b = can.Bus(interface="virtual", channel="cyclic-test", ignore_config=True)
    try:
        got = Received()
        az = rpdo(1, 0x0F, 0)
        link = cyclic_link(a, (az, SYNC), (HEARTBEAT,), (0,), got, {0x181: []})
        assert isinstance(link, GenericCyclic)
        RPDO1_STRUCT.pack_into(az.data, 0, 0x0F, 77)
        link.send(True)
        frames = [b.recv(1.0) for _ in range(3)]
        assert [(m.arbitration_id, bytes(m.data)) for m in frames if m is not None] == [
            (0x201, struct.pack("<Hh", 0x0F, 77)), (0x080, b""), (0x77F, b"\x05"),
        ]  # fmt: skip
        b.send(can.Message(arbitration_id=0x182, data=b"\x01", is_extended_id=False))
        b.send(can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=6, is_extended_id=False))
        b.send(can.Message(arbitration_id=0x181, data=b"\x03", is_extended_id=True))
        b.send(can.Message(arbitration_id=0x181, data=b"\x02", is_extended_id=False))
        link.receive()
        assert got.frames == [(0x181, b"\x02")]  # no remote frame, no 29-bit frame
    finally:
        a.shutdown()
        b.shutdown()


# --- the trace ----------------------------------------------------------------
class Trace:
    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes, int]] = []

    def record(self, timestamp_s: float, can_id: int, data: bytes | bytearray, flags: int = 0) -> None:
        assert timestamp_s > 0
        self.frames.append((can_id, bytes(data), flags))


def test_a_traced_slcan_cycle_records_each_frame_as_it_left_and_each_frame_handed_on(
    adapter: tuple[int, SlcanBus],
) -> None:
    master, bus = adapter
    az, el = rpdo(1, 0x0F, 0), rpdo(2, 0x0F, 0)
    trace, got = Trace(), Received()
    link = cyclic_link(bus, (az, el, SYNC), (HEARTBEAT, GUARD), (0, 1), got, {0x181: []}, trace)
    RPDO1_STRUCT.pack_into(az.data, 0, 0x0F, 300)
    link.send(True)
    assert _read_all(master) == b"".join(python_can_slcan(m) for m in (az, el, SYNC, HEARTBEAT, GUARD))  # unchanged
    RPDO1_STRUCT.pack_into(az.data, 0, 0x0F, -300)
    link.send(False)
    os.write(master, b"z\rt18163712F401D200\rt1826371200000000\r")
    link.receive()
    assert trace.frames == [
        (0x201, bytes.fromhex("0F002C01"), 0),  # 300 per mille, little-endian
        (0x202, bytes.fromhex("0F000000"), 0),
        (0x080, b"", 0),
        (0x77F, b"\x05", 0),
        (0x702, b"", 2),  # the guarding request is a remote frame
        (0x201, bytes.fromhex("0F00D4FE"), 0),  # -300 per mille: the data of that cycle, not a later one
        (0x202, bytes.fromhex("0F000000"), 0),
        (0x080, b"", 0),
        (0x181, bytes.fromhex("3712F401D200"), 1),  # received; 0x182 is not subscribed, so not decoded
    ]
    assert got.frames == [(0x181, bytes.fromhex("3712F401D200"))]
