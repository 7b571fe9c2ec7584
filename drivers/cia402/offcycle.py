"""The frames off the cycle, for the run's CAN trace.

The cyclic path records its own frames (:class:`drivers.cia402.cyclic.TracedLink`)
from the real-time thread into a ring that takes no lock. Everything else the
master exchanges - the bring-up's and the disable's SDO requests and answers,
NMT commands, boot-up and heartbeat frames, EMCY, the node-guarding requests,
the disable frames, the heartbeats the background thread sends - comes from
other threads (the caller's, the notifier's, the heartbeat's) at any time, the
cyclic phase included. So it goes to :meth:`SharedFrameTrace.record_shared`,
which takes a lock and never touches the ring; the trace puts both in time
order.

Sent frames are timestamped just before they are handed to the bus (and
recorded once the bus took them); received ones when the notifier delivers
them, before canopen's listeners see them. So an SDO answer always comes after
its request, and the next request after the answer, even when the answer is
made inside the request's ``send`` (the in-process emulator). The clock is
``time.monotonic``, the cyclic path's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

import can

from drivers.cia402.cyclic import TRACE_REMOTE, TRACE_RX, FrameTrace

__all__ = ["TRACE_ERROR", "TRACE_EXTENDED", "OffCycleRecorder", "SendMessage", "SharedFrameTrace"]

#: flags of a traced error frame and of a 29-bit frame (the other flags are the cyclic path's)
TRACE_ERROR, TRACE_EXTENDED = 4, 8

SendMessage = Callable[..., None]


class SharedFrameTrace(FrameTrace, Protocol):
    """A trace that also takes frames from any thread (off the cycle)."""

    def record_shared(
        self, timestamp_s: float, can_id: int, data: bytes | bytearray, flags: int = 0
    ) -> None: ...


class OffCycleRecorder(can.Listener):
    """Records what the notifier delivers (a listener ahead of canopen's) and
    what is sent through :meth:`send_message` or reported with :meth:`sent`."""

    def __init__(self, trace: SharedFrameTrace) -> None:
        self._record = trace.record_shared

    def on_message_received(self, msg: can.Message) -> None:
        flags = TRACE_RX
        if msg.is_remote_frame:
            flags |= TRACE_REMOTE
        if msg.is_error_frame:
            flags |= TRACE_ERROR
        if msg.is_extended_id:
            flags |= TRACE_EXTENDED
        self._record(time.monotonic(), msg.arbitration_id, msg.data, flags)

    def sent(self, timestamp_s: float, msg: can.Message) -> None:
        """``msg`` went out; ``timestamp_s`` (monotonic) was taken before its ``send``."""
        self._record(
            timestamp_s, msg.arbitration_id, msg.data, TRACE_REMOTE if msg.is_remote_frame else 0
        )

    def send_message(self, send_message: SendMessage) -> SendMessage:
        """``canopen.Network.send_message`` that records each frame it sent."""
        record, clock = self._record, time.monotonic

        def send_and_record(can_id: int, data: bytes, remote: bool = False) -> None:
            t = clock()
            send_message(can_id, data, remote)
            record(t, can_id, b"" if remote else bytes(data), TRACE_REMOTE if remote else 0)

        return send_and_record
