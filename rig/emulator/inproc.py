"""An in-process link to the emulator: a pair of CAN buses and a serial line.

The drivers talk to the emulator through the same objects as to hardware (a
``can.BusABC`` and a pyserial-like port) and the frames and datagram bytes
are the real ones, but nothing crosses a kernel object or a thread:

- :class:`InProcessBus` ends. A frame sent on one end is either handed to the
  other end's *handler* at once, in the sender's thread (the emulator in
  synchronous lockstep; the handler copies what it keeps), or copied (its
  bytes, not a deep copy) and queued for the other end's ``recv``. The emulator's answers (TPDO, SDO, EMCY, heartbeat)
  are queued for the master end, whose canopen notifier and cyclic drain read
  them with ``recv`` as from any bus. An SDO answer produced inside the
  request's ``send`` is therefore already queued when the client starts to
  wait on its response queue: no deadlock, no lost answer.
- :class:`InProcessSerialPort`: what ``Stim300Gyro`` reads (``in_waiting``,
  ``timeout``, ``read``, ``reset_input_buffer``, ``close``), fed by the
  emulator's gyro line with :meth:`InProcessSerialPort.push`. A datagram
  written inside SYNC handling is there when the loop reads; a read that must
  wait blocks on a condition with the port's timeout, as pyserial does.

Python-can's virtual bus deep-copies each frame for each receiver and wakes a
receiving thread; a pty costs four system calls per datagram. At 2 kHz in
lockstep those, and the two threads handing the GIL to each other, were most
of the cost of a sample.
"""

from __future__ import annotations

import errno
import queue
import threading
import time
from collections.abc import Callable

import can

__all__ = ["InProcessBus", "InProcessLink", "InProcessSerialPort"]

FrameHandler = Callable[[can.Message], None]


class InProcessBus(can.BusABC):
    """One end of an in-process CAN link (see :func:`InProcessLink`).

    Parameters
    ----------
    channel : a name for messages and ``channel_info``

    ``send_periodic`` is python-can's software fallback (a thread calling
    :meth:`send`).
    """

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.channel_info = f"in-process CAN {channel}"
        self._rx: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._peer: InProcessBus | None = None
        self._handler: FrameHandler | None = None
        super().__init__(channel=channel)

    def connect(self, peer: InProcessBus) -> None:
        """Make ``peer`` the other end (both directions)."""
        self._peer, peer._peer = peer, self

    def set_handler(self, handler: FrameHandler | None) -> None:
        """Handle frames sent by the peer synchronously (None: queue them for :meth:`recv`).

        The handler runs in the thread that calls the peer's ``send`` and must
        not send on the peer end (it would re-enter itself); sending on this
        end is what it is for. An exception it raises reaches that ``send``.
        It gets the sender's own ``Message``, valid during the call only: what
        it keeps beyond the call it copies (:meth:`copy_frame`), since the
        sender may repack the frame right after ``send`` returns.
        """
        self._handler = handler

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Copy the frame to the other end (its handler, or its receive queue).

        Raises
        ------
        can.CanOperationError
            This end is shut down or has no peer.
        """
        peer = self._peer
        if self._is_shutdown or peer is None:
            raise can.CanOperationError(f"{self.channel_info}: bus is shut down or not connected")
        handler = peer._handler
        if handler is not None:
            # Synchronous: the sender's own frame, valid for the call only (see
            # set_handler); no copy on the cyclic path (three frames a sample).
            handler(msg)
        elif not peer._is_shutdown:
            # Only the bytes are copied: the sender may reuse (and repack) its
            # Message, and the fields below are all a receiver reads.
            peer._rx.put(self.copy_frame(msg))

    def copy_frame(self, msg: can.Message) -> can.Message:
        """A copy of ``msg`` as sent from this end (its bytes, stamped now, this end's channel)."""
        return can.Message(
            timestamp=time.time(),
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            dlc=msg.dlc,
            data=bytearray(msg.data),
            channel=self.channel,
            check=False,
        )

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Next received frame (see ``can.BusABC.recv``); None at once when
        nothing is queued and ``timeout`` is 0 (the cyclic drain's case)."""
        if timeout == 0.0 and self._rx.empty():
            return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            if timeout is not None and timeout <= 0.0:
                return self._rx.get_nowait(), False
            return self._rx.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        """Stop periodic tasks; frames sent to this end from now on are dropped."""
        super().shutdown()
        self._handler = None


class InProcessSerialPort:
    """The host side of a serial line inside the process (``SerialPortLike``).

    Parameters
    ----------
    name : the port's name (``port``), for messages
    capacity : bytes the line buffers before it drops what the device sends
        (a pty's input buffer is about 4 KiB)
    timeout : initial read timeout, s (None: block until enough bytes)

    The device writes with :meth:`push`; the driver reads. Reading a closed
    port raises ``OSError``, as pyserial's ``SerialException`` does.
    """

    def __init__(self, name: str, capacity: int = 4096, timeout: float | None = 0.1) -> None:
        self.port = name
        self.timeout = timeout
        self._capacity = capacity
        self._buf = bytearray()
        # The device (emulator) and the reader may be different threads (the
        # housekeeping or a test's writer thread), so the buffer is guarded.
        # Holding ``_lock`` is holding ``_cond`` (it is the Condition's lock):
        # the paths that never wait take the lock directly, without the
        # Condition's Python-level __enter__/__exit__.
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._waiting = 0
        self._closed = False

    # --- device side ------------------------------------------------------------
    def push(self, data: bytes) -> int:
        """The device sends ``data``; returns ``len(data)``.

        Raises
        ------
        BlockingIOError
            The buffer is full (nobody reads): the data is dropped.
        OSError
            The port is closed.
        """
        with self._lock:
            if self._closed:
                raise OSError(errno.EBADF, f"{self.port}: port closed")
            if len(self._buf) + len(data) > self._capacity:
                raise BlockingIOError(errno.EAGAIN, f"{self.port}: input buffer full")
            self._buf += data
            if self._waiting:  # notify() is not free; most reads never wait
                self._cond.notify()
        return len(data)

    # --- host side (SerialPortLike) ----------------------------------------------
    @property
    def in_waiting(self) -> int:
        """Bytes received and not read yet."""
        return len(self._buf)

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes: blocks until ``size`` are there or :attr:`timeout` passes.

        Raises
        ------
        OSError
            The port is closed (also while waiting).
        """
        buf = self._buf
        with self._lock:
            if len(buf) < size and not self._closed and self.timeout != 0:
                cond = self._cond
                timeout = self.timeout
                deadline = None if timeout is None else time.monotonic() + timeout
                self._waiting += 1
                try:
                    while len(buf) < size and not self._closed:
                        remaining = None if deadline is None else deadline - time.monotonic()
                        if remaining is not None and remaining <= 0.0:
                            break
                        cond.wait(remaining)
                finally:
                    self._waiting -= 1
            if self._closed:
                raise OSError(errno.EBADF, f"{self.port}: port closed")
            if size >= len(buf):  # all of it (the gyro reads what is waiting)
                data = bytes(buf)
                buf.clear()
            else:
                data = bytes(buf[:size])
                del buf[:size]
        return data

    def reset_input_buffer(self) -> None:
        """Drop everything received and not read."""
        with self._lock:
            self._buf.clear()

    def close(self) -> None:
        """Close the port; a blocked :meth:`read` raises, later pushes raise."""
        with self._cond:
            self._closed = True
            self._buf.clear()
            self._cond.notify_all()

    @property
    def is_open(self) -> bool:
        """False after :meth:`close`."""
        return not self._closed


class InProcessLink:
    """Both ends of the emulator's in-process CAN link and its gyro line.

    Parameters
    ----------
    name : channel and port name

    Attributes
    ----------
    master : the bus the drivers open (``CurrentAmplifierPair(link.master, ...)``)
    device : the bus the emulator serves on
    serial : the gyro's port (``Stim300Gyro(link.serial, ...)``)
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.master = InProcessBus(f"{name}-master")
        self.device = InProcessBus(f"{name}-device")
        self.master.connect(self.device)
        self.serial = InProcessSerialPort(f"in-process://{name}/gyro")

    def close(self) -> None:
        """Shut the device end down and close the serial line (the master's are the drivers')."""
        self.device.shutdown()
        self.serial.close()
