"""The cyclic path's frames on the wire, per transport: built in place, read without objects.

Each cycle the master sends both RPDO1 frames and the SYNC (every few cycles
the heartbeat and guarding requests too) and takes in what the drives sent
(TPDO1, EMCY, heartbeats) among the adapter's acknowledgements. python-can's
generic path costs a ``can.Message`` per frame each way and a LAWICEL
f-string per frame sent; here the frames are encoded once, when the cyclic
phase begins, and each cycle only the RPDOs' four data bytes are written
into place:

- :class:`SlcanCyclic`: all the cycle's frames as one preallocated LAWICEL
  text (``t2014...\\rt2024...\\rt0800\\r``), the data bytes' hex digits
  written in place, one ``write``; of what comes back, only lines of subscribed
  identifiers are decoded;
- :class:`SocketcanCyclic`: each frame a preallocated ``struct can_frame``
  (``<linux/can.h>``: u32 identifier with the EFF/RTR flags, u8 length,
  padding, reserved, the DLC again, eight data bytes), one ``send`` each;
  received frames are read into one buffer and only subscribed identifiers
  are handed on;
- :class:`GenericCyclic`: python-can's ``send`` and ``recv``, for any other
  interface.

The frames are the pair's ``can.Message`` objects: the variable ones (the
RPDOs, whose data the drives pack in place) are re-read at every
:meth:`send`; an identifier change (a drive's own PDO COB-IDs) takes a new
object. Reception hands each frame to ``notify(can_id, data, timestamp)``
(``canopen.Network.notify``) only when ``subscribers`` (its dict of
identifiers) has it, and only standard data frames: a remote frame (any
node's RTR, a node-guarding request) carries no data and a 29-bit frame is
none of CANopen's identifiers, as canopen's own listener drops them too;
everything else is dropped unread.
"""

from __future__ import annotations

import binascii
import os
import socket
import struct
import time
from array import array
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import NamedTuple, Protocol

import can

from drivers.cia402 import lawicel
from drivers.cia402.slcan import SlcanBus

__all__ = [
    "CyclicLink",
    "CyclicTrace",
    "FrameTrace",
    "GenericCyclic",
    "SlcanCyclic",
    "SocketcanCyclic",
    "TracedLink",
    "cyclic_link",
    "socketcan_frame",
]

Notify = Callable[[int, bytearray, float], None]

# <linux/can.h>
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x000007FF
#: struct can_frame: can_id (host order), len, __pad (CAN FD's flags), __res0,
#: len8_dlc, data[8]; python-can's socketcan writes the DLC into len8_dlc too
#: (only 9..15 mean anything there), and so does this
CAN_FRAME = struct.Struct("=IBxxB8s")
_CAN_ID = struct.Struct("=I")
_CANFD_MTU = 72


#: the flags of a frame that is not a CANopen data frame (error, remote, 29-bit)
_NOT_STANDARD_DATA = CAN_ERR_FLAG | CAN_RTR_FLAG | CAN_EFF_FLAG
#: the LAWICEL command of a standard data frame
_STANDARD_DATA = ord("t")


def _is_cia301_data(msg: can.Message) -> bool:
    """A standard (11-bit) data frame: what a drive's TPDO, EMCY or heartbeat is.

    A remote frame on a subscribed identifier (a node-guarding request, any
    node's RTR) carries no data, and canopen's own listener drops it; a
    29-bit frame is none of CANopen's identifiers whatever its number.
    """
    return not (msg.is_remote_frame or msg.is_extended_id or msg.is_error_frame)


#: flags of a traced frame
TRACE_RX, TRACE_REMOTE = 1, 2


class FrameTrace(Protocol):
    """Where the cycle's frames are copied for the run's CAN trace (cheap: a pack into a ring).

    A trace whose ring a compiled cycle may write itself also has
    ``cyclic_ring() -> (ring, capacity_frames, positions, record_format)``
    (see :class:`CyclicTrace`).
    """

    def record(self, timestamp_s: float, can_id: int, data: bytes | bytearray, flags: int = 0) -> None: ...


class CyclicTrace(NamedTuple):
    """A traced link's recording, for a compiled cycle that records as :class:`TracedLink` does.

    ``ring`` holds ``capacity`` records of ``record_format`` (time, identifier,
    flags, length, eight data bytes); ``positions`` are the frames recorded
    (the cycle's to advance, after the record is in place), the frames the
    trace has written out (the ring is full at ``capacity`` between the two)
    and the frames dropped on a full ring (the cycle's to count). Once the
    frames are sent, each of ``frames`` (``n_plain`` of them, all on a
    heartbeat cycle) is recorded, with one time: ``(identifier, flags,
    data)``, the data re-read each cycle (the RPDOs are packed in place);
    each TPDO1 taken is recorded with the flag ``rx_flags``.
    """

    ring: bytearray
    capacity: int
    positions: array[int]
    record_format: str
    frames: tuple[tuple[int, int, bytes | bytearray], ...]
    n_plain: int
    rx_flags: int


class CyclicLink(Protocol):
    """What :class:`drivers.cia402.pair.CurrentAmplifierPair` needs of a transport on the cycle."""

    def send(self, heartbeat: bool) -> None:
        """The cycle's frames (with the heartbeat frames when ``heartbeat``), in order.

        Raises
        ------
        can.CanError
            A frame cannot be sent.
        """
        ...

    def receive(self) -> None:
        """Hand what arrived to ``notify``, subscribed identifiers only; never blocks.

        Raises
        ------
        can.CanError
            The bus cannot be read.
        """
        ...


def socketcan_frame(msg: can.Message) -> bytes:
    """One classic frame as Linux's 16-byte ``struct can_frame``."""
    can_id = msg.arbitration_id | (CAN_EFF_FLAG if msg.is_extended_id else 0)
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    data = b"" if msg.is_remote_frame else bytes(msg.data)
    return CAN_FRAME.pack(can_id, msg.dlc, msg.dlc, data)


def _check_variable(frames: Sequence[can.Message], variable: Collection[int]) -> None:
    for i in variable:
        m = frames[i]
        if m.is_remote_frame or len(m.data) != 4 or m.dlc != 4:
            raise ValueError(f"variable frame {i} (0x{m.arbitration_id:X}): 4 data bytes expected")


class SlcanCyclic:
    """The cycle on an SLCAN adapter (:class:`~drivers.cia402.slcan.SlcanBus`).

    Parameters
    ----------
    bus : the adapter
    frames : the frames of every cycle, in order
    heartbeat_frames : sent after them when :meth:`send` is asked for the heartbeat
    variable : indices into ``frames`` whose data (4 bytes) changes between cycles
    notify, subscribers : where received frames go, and which identifiers are wanted
    """

    def __init__(
        self,
        bus: SlcanBus,
        frames: Sequence[can.Message],
        heartbeat_frames: Sequence[can.Message],
        variable: Collection[int],
        notify: Notify,
        subscribers: Mapping[int, object],
    ) -> None:
        _check_variable(frames, variable)
        self._bus = bus
        text = bytearray()
        slots: list[tuple[bytearray, int]] = []
        for i, m in enumerate(frames):
            if i in variable:
                slots.append((m.data, len(text) + 5))  # "tIIIL" then the data digits
            text += lawicel.encode_message(m)
        self._n_plain = len(text)
        for m in heartbeat_frames:
            text += lawicel.encode_message(m)
        self._text = text
        view = memoryview(text)
        self._plain = view[: self._n_plain]
        self._all = view
        fd = bus.fileno_or_none()
        if fd is None:
            raise ValueError("SlcanCyclic needs the adapter's file descriptor (not a pyserial URL)")
        self._fd = fd
        self._slots = tuple(slots)
        self._notify = notify
        self._subscribers = subscribers

    def send(self, heartbeat: bool) -> None:
        text, hexlify = self._text, binascii.b2a_hex
        for data, at in self._slots:
            text[at : at + 8] = hexlify(data).upper()  # the cheapest of the encodings measured here
        out = self._all if heartbeat else self._plain
        try:  # the usual case: the line takes it all at once, one system call
            n = os.write(self._fd, out)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            raise can.CanOperationError(f"Could not write to serial device: {exc}") from exc
        if n != len(out):
            self._bus.send_encoded(out[n:])  # the rest, waiting for room as the bus does

    def cyclic_text(self) -> tuple[bytearray, tuple[int, ...], int, int]:
        """The cycle's text for a compiled cycle that sends it itself: the text
        (all frames, then the heartbeat frames), where each variable frame's 8
        data digits go, the length without the heartbeat frames, the descriptor.
        A write that leaves a rest hands it to the bus's ``send_encoded``, as
        :meth:`send` does."""
        return self._text, tuple(at for _, at in self._slots), self._n_plain, self._fd

    def receive(self) -> None:
        lines = self._bus.take_frame_lines()
        if not lines:
            return
        subscribers, notify = self._subscribers, self._notify
        for line in lines:
            if isinstance(line, can.Message):  # queued by python-can's recv before the cycle began
                if line.arbitration_id in subscribers and _is_cia301_data(line):
                    notify(line.arbitration_id, line.data, line.timestamp)
                continue
            # 't' only: a remote frame ('r', 'R') carries no data and a 29-bit
            # frame ('T') is none of CANopen's 11-bit identifiers
            if line[0] != _STANDARD_DATA:
                continue
            try:
                if lawicel.identifier(line) not in subscribers:
                    continue
                frame = lawicel.decode(line)
            except lawicel.LawicelError:
                continue  # a garbled line: dropped, as python-can's path drops it
            can_id, data = frame.can_id, bytearray(frame.data)
            notify(can_id, data, time.time())


class SocketcanCyclic:
    """The cycle on a raw SocketCAN socket (python-can's ``socketcan`` bus's ``socket``).

    Parameters are those of :class:`SlcanCyclic`, with the socket in place of the adapter.
    """

    def __init__(
        self,
        sock: socket.socket,
        frames: Sequence[can.Message],
        heartbeat_frames: Sequence[can.Message],
        variable: Collection[int],
        notify: Notify,
        subscribers: Mapping[int, object],
    ) -> None:
        _check_variable(frames, variable)
        self._sock = sock
        size = CAN_FRAME.size
        every = [*frames, *heartbeat_frames]
        buf = bytearray(b"".join(socketcan_frame(m) for m in every))
        view = memoryview(buf)
        self._buf = buf
        self._frames_plain = tuple(view[i * size : (i + 1) * size] for i in range(len(frames)))
        self._frames_all = tuple(view[i * size : (i + 1) * size] for i in range(len(every)))
        self._slots = tuple((frames[i].data, i * size + 8) for i in sorted(variable))
        self._rx = bytearray(_CANFD_MTU)
        self._notify = notify
        self._subscribers = subscribers

    def send(self, heartbeat: bool) -> None:
        buf = self._buf
        for data, at in self._slots:
            buf[at : at + 4] = data
        send = self._sock.send
        try:
            for frame in self._frames_all if heartbeat else self._frames_plain:
                send(frame)
        except OSError as exc:
            raise can.CanOperationError(f"Failed to transmit: {exc.strerror}", exc.errno) from exc

    def receive(self) -> None:
        rx = self._rx
        recv_into = self._sock.recv_into
        subscribers, notify = self._subscribers, self._notify
        unpack = _CAN_ID.unpack_from
        while True:
            try:
                n = recv_into(rx, _CANFD_MTU, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            except OSError as exc:
                raise can.CanOperationError(f"Error receiving: {exc.strerror}", exc.errno) from exc
            if n < 8:
                continue
            can_id = unpack(rx)[0]
            if can_id & _NOT_STANDARD_DATA:
                continue  # an error, remote or 29-bit frame: none of a drive's PDO, EMCY or heartbeat
            if can_id in subscribers:
                notify(can_id, rx[8 : 8 + min(rx[4], n - 8)], time.time())


class GenericCyclic:
    """The cycle on any python-can bus: its ``send`` per frame, its ``recv``."""

    def __init__(
        self,
        bus: can.BusABC,
        frames: Sequence[can.Message],
        heartbeat_frames: Sequence[can.Message],
        notify: Notify,
        subscribers: Mapping[int, object],
    ) -> None:
        self._bus = bus
        self._plain = tuple(frames)
        self._all = (*frames, *heartbeat_frames)
        self._notify = notify
        self._subscribers = subscribers

    def send(self, heartbeat: bool) -> None:
        send = self._bus.send
        for frame in self._all if heartbeat else self._plain:
            send(frame)

    def receive(self) -> None:
        recv = self._bus.recv
        subscribers, notify = self._subscribers, self._notify
        msg = recv(0.0)
        while msg is not None:
            if msg.arbitration_id in subscribers and _is_cia301_data(msg):
                notify(msg.arbitration_id, msg.data, msg.timestamp)
            msg = recv(0.0)


class TracedLink:
    """A link whose frames are also recorded in a trace: each frame sent, after
    it left, and each frame handed on (the subscribed identifiers: on the cycle
    the frames of other nodes and the adapter's acknowledgements are not
    decoded, so they are not in the trace either)."""

    def __init__(
        self,
        link: CyclicLink,
        frames: Sequence[can.Message],
        heartbeat_frames: Sequence[can.Message],
        trace: FrameTrace,
    ) -> None:
        self._link = link
        self._plain = tuple(frames)
        self._all = (*frames, *heartbeat_frames)
        self._trace = trace
        self._record = trace.record

    def send(self, heartbeat: bool) -> None:
        self._link.send(heartbeat)
        self.record_sent(heartbeat)

    def record_sent(self, heartbeat: bool) -> None:
        """The cycle's frames into the trace, as sent just now (:meth:`send` after its link's)."""
        t, record = time.monotonic(), self._record
        for m in self._all if heartbeat else self._plain:
            record(t, m.arbitration_id, m.data, TRACE_REMOTE if m.is_remote_frame else 0)

    def cyclic_trace(self) -> CyclicTrace | None:
        """What a compiled cycle records as :meth:`record_sent` and
        :func:`traced_notify` do, into the trace's ring; None when the ring is
        not to be written from outside (the trace has no ``cyclic_ring``)."""
        ring_of = getattr(self._trace, "cyclic_ring", None)
        if not callable(ring_of):
            return None
        ring, capacity, positions, record_format = ring_of()
        frames = tuple((m.arbitration_id, TRACE_REMOTE if m.is_remote_frame else 0, m.data) for m in self._all)
        return CyclicTrace(ring, capacity, positions, record_format, frames, len(self._plain), TRACE_RX)

    @property
    def inner(self) -> CyclicLink:
        """The link that sends and receives."""
        return self._link

    def receive(self) -> None:
        self._link.receive()


def traced_notify(notify: Notify, trace: FrameTrace) -> Notify:
    """``notify`` that also records each frame it is handed, as received."""
    record, monotonic = trace.record, time.monotonic

    def notify_and_record(can_id: int, data: bytearray, timestamp: float) -> None:
        record(monotonic(), can_id, data, TRACE_RX)
        notify(can_id, data, timestamp)

    return notify_and_record


def _is_socketcan(bus: can.BusABC) -> bool:
    try:
        from can.interfaces.socketcan import SocketcanBus
    except ImportError:  # not Linux
        return False
    return isinstance(bus, SocketcanBus)


def cyclic_link(
    bus: can.BusABC,
    frames: Sequence[can.Message],
    heartbeat_frames: Sequence[can.Message],
    variable: Collection[int],
    notify: Notify,
    subscribers: Mapping[int, object],
    trace: FrameTrace | None = None,
) -> CyclicLink:
    """The fastest :class:`CyclicLink` the bus allows (recording into ``trace`` if given).

    An :class:`~drivers.cia402.slcan.SlcanBus` on a file descriptor takes
    :class:`SlcanCyclic`; python-can's ``socketcan`` bus :class:`SocketcanCyclic`;
    anything else (``virtual``, an in-process link, vendor interfaces, an
    SLCAN adapter on a pyserial URL) :class:`GenericCyclic`.
    """
    if trace is not None:
        inner = cyclic_link(bus, frames, heartbeat_frames, variable, traced_notify(notify, trace), subscribers)
        return TracedLink(inner, frames, heartbeat_frames, trace)
    if isinstance(bus, SlcanBus) and bus.fileno_or_none() is not None:
        return SlcanCyclic(bus, frames, heartbeat_frames, variable, notify, subscribers)
    sock = getattr(bus, "socket", None)
    if _is_socketcan(bus) and isinstance(sock, socket.socket):
        return SocketcanCyclic(sock, frames, heartbeat_frames, variable, notify, subscribers)
    return GenericCyclic(bus, frames, heartbeat_frames, notify, subscribers)
