"""python-can's ``slcan`` interface with a receive and send path fit for a 2 kHz cycle.

python-can 4.6's :class:`can.interfaces.slcan.slcanBus` reads the serial line
one byte per ``read(1)`` (a ``select`` and a ``read`` system call per byte),
returns an adapter's ``z`` acknowledgement as an empty receive, which ends a
``recv(0)`` before the frame behind it, and follows every frame written with
``tcdrain``. At 2 kHz with three frames sent and three acknowledgements plus
TPDOs received per cycle that costs hundreds of microseconds per cycle.

:class:`SlcanBus` keeps the same LAWICEL protocol, options and opening
sequence (it *is* a ``slcanBus``) and changes only the I/O:

- receive: everything waiting is read in one system call, split into lines;
  frames are queued, acknowledgements and errors of transmissions dropped;
  safe for the notifier thread and the control loop reading concurrently;
- send: one ``write`` per frame without ``tcdrain`` (the kernel sends it);
  :meth:`SlcanBus.send_frames` writes several frames in one ``write``, in order.

Ports that are not plain file descriptors (pyserial URLs such as ``loop://``)
fall back to python-can's own I/O.
"""

from __future__ import annotations

import os
import select
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import can
from can.interfaces.slcan import slcanBus

from drivers.cia402 import lawicel

__all__ = ["SlcanBus"]

# Replies of the adapter that are not received frames: OK (CR alone), the
# acknowledgements of a transmitted frame (z, Z) and BEL (error).
_FRAME_KINDS = frozenset(b"tTrR")
#: select() said readable and nothing came this many times in a row: the line hung up.
_HANGUPS_TO_FAIL = 3
#: The cycle's read (take_frame_lines) asks select() only after this many empty
#: reads in a row: a live line brings the acknowledgements every cycle or two,
#: and select() costs about 2 µs, more than the read.
_EMPTY_READS_BEFORE_LOOK = 4
#: A pseudo-terminal needs no wait for an adapter's boot loader after opening.
PTY_SLEEP_AFTER_OPEN_S = 0.0


def _parse(line: bytes) -> can.Message | None:
    try:
        frame = lawicel.decode(line)
    except lawicel.LawicelError:
        return None  # a garbled line: dropped
    return can.Message(
        timestamp=time.time(),
        arbitration_id=frame.can_id,
        is_extended_id=frame.extended,
        is_remote_frame=frame.remote,
        dlc=frame.dlc,
        data=frame.data,
    )


class SlcanBus(slcanBus):
    """An SLCAN (LAWICEL) adapter on a serial port; see the module docstring.

    Parameters are those of :class:`can.interfaces.slcan.slcanBus`.
    """

    def __init__(self, channel: Any, *args: Any, **kwargs: Any) -> None:
        self._rx_lock = threading.Lock()
        self._rx_buffer = bytearray()
        self._unread = b""  # read by a compiled cycle and handed back (see unread)
        self._frames: deque[can.Message] = deque()
        self._fd: int | None = None
        self._hangups = 0  # readable by select(), then nothing read: in a row
        self._empty_reads = 0  # the cycle's reads that came back empty: in a row
        super().__init__(channel, *args, **kwargs)
        self.channel_info = f"SLCAN adapter {channel}"  # python-can leaves "unknown"; errors name it
        fd = getattr(self.serialPortOrig, "fd", None)
        if isinstance(fd, int):
            os.set_blocking(fd, False)  # pyserial opens it so; reads below rely on it
            self._fd = fd

    # --- receive ---------------------------------------------------------------
    def _pump(self, readable: bool = False) -> None:
        """Read what is waiting and queue the frames in it (never blocks).

        ``readable``: select() just reported the line readable (so nothing to
        read means a hang-up).
        """
        fd = self._fd
        assert fd is not None
        with self._rx_lock:
            try:
                chunk = os.read(fd, 65536)
            except BlockingIOError:
                return
            except OSError as exc:
                raise can.CanOperationError(f"Could not read from serial device: {exc}") from exc
            if not chunk:
                # A raw tty answers an empty read with 0 bytes, not EAGAIN; after
                # select() said readable it is a hang-up (unplugged, or the other
                # side of a pseudo-terminal closed), which select() reports for
                # ever: a reader would spin until its deadline, and the notifier's
                # thread (at the loop's real-time priority) without end. Several
                # in a row: another reader may have taken what select() saw.
                if readable:
                    self._hung_up_once()
                return
            self._hangups = 0
            buf = self._rx_buffer
            buf += chunk
            end = max(buf.rfind(b"\r"), buf.rfind(b"\a"))
            if end < 0:
                return
            lines = bytes(buf[:end]).replace(b"\a", b"\r").split(b"\r")
            del buf[: end + 1]
            frames = self._frames  # under the lock: two readers keep the order
            for line in lines:
                if line and line[0] in _FRAME_KINDS:
                    msg = _parse(line)
                    if msg is not None:
                        frames.append(msg)

    def _hung_up_once(self) -> None:
        """The line was readable and yielded nothing: the third time in a row raises."""
        self._hangups += 1
        if self._hangups >= _HANGUPS_TO_FAIL:
            raise can.CanOperationError("Could not read from serial device: the adapter hung up")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._fd is None:
            return super()._recv_internal(timeout)
        frames = self._frames
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                return frames.popleft(), False
            except IndexError:
                pass
            self._pump()
            if frames:
                continue
            if deadline is None:
                wait: float | None = None
            else:
                wait = deadline - time.monotonic()
                if wait <= 0.0:
                    return None, False
            try:
                readable, _, _ = select.select([self._fd], [], [], wait)
            except (OSError, ValueError) as exc:  # closed under us
                raise can.CanOperationError(f"Could not read from serial device: {exc}") from exc
            if readable:
                self._pump(readable=True)

    # --- send ----------------------------------------------------------------------
    def _write_bytes(self, data: bytes) -> None:
        fd = self._fd
        if fd is not None:
            try:  # the common case: the line takes it all at once, one system call
                n = os.write(fd, data)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                raise can.CanOperationError(f"Could not write to serial device: {exc}") from exc
            if n == len(data):
                return
            data = data[n:]
        try:
            self.serialPortOrig.write(data)  # the rest, waiting for room (write_timeout)
        except Exception as exc:  # serial.SerialException, SerialTimeoutException
            raise can.CanOperationError(f"Could not write to serial device: {exc}") from exc

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._fd is None or msg.is_fd:
            super().send(msg, timeout)
            return
        if timeout != self.serialPortOrig.write_timeout:
            self.serialPortOrig.write_timeout = timeout
        self._write_bytes(lawicel.encode_message(msg))

    def send_frames(self, msgs: Sequence[can.Message]) -> None:
        """Send classic CAN frames in one ``write`` (the adapter keeps their order).

        Raises
        ------
        can.CanOperationError
            The serial line cannot be written.
        """
        if self._fd is None:
            for m in msgs:
                super().send(m)
            return
        self._write_bytes(b"".join([lawicel.encode_message(m) for m in msgs]))

    # --- the cyclic path (drivers.cia402.cyclic.SlcanCyclic) -------------------------
    def fileno_or_none(self) -> int | None:
        """The serial line's file descriptor; None on a pyserial URL (python-can's I/O then)."""
        return self._fd

    def send_encoded(self, data: bytes | bytearray | memoryview) -> None:
        """Write LAWICEL commands already encoded (CRs included) in one ``write``.

        Raises
        ------
        can.CanOperationError
            The serial line cannot be written.
        """
        self._write_bytes(data)  # type: ignore[arg-type]

    def take_frame_lines(self) -> list[bytes | can.Message]:
        """The frames received so far, undecoded: one LAWICEL line each (``t``/``T``/``r``/``R``,
        without the CR), never blocking; acknowledgements and errors are dropped.

        Frames that python-can's ``recv`` had already queued come first, as
        messages. A line still incomplete stays for the next call (or ``recv``).

        Raises
        ------
        can.CanOperationError
            The serial line cannot be read.
        """
        fd = self._fd
        if fd is None:
            raise can.CanOperationError("take_frame_lines needs the serial line's file descriptor")
        with self._rx_lock:
            out: list[bytes | can.Message] = []
            if self._frames:
                out.extend(self._frames)
                self._frames.clear()
            unread, self._unread = self._unread, b""
            try:
                chunk = unread + os.read(fd, 65536)
            except BlockingIOError:
                if not unread:
                    return out
                chunk = unread
            except OSError as exc:
                raise can.CanOperationError(f"Could not read from serial device: {exc}") from exc
            if not chunk:
                # nothing yet, or a hang-up (see _pump): only select() tells them
                # apart, asked here once the line has been empty for a few cycles
                # (a dead line raises within _EMPTY_READS_BEFORE_LOOK +
                # _HANGUPS_TO_FAIL - 1 cycles; the cycle never waits on it)
                self._empty_reads += 1
                if self._empty_reads < _EMPTY_READS_BEFORE_LOOK:
                    return out
                try:
                    readable = select.select([fd], [], [], 0.0)[0]
                except (OSError, ValueError) as exc:  # closed under us
                    raise can.CanOperationError(f"Could not read from serial device: {exc}") from exc
                if readable:
                    self._hung_up_once()
                return out
            self._hangups = 0
            self._empty_reads = 0
            buf = self._rx_buffer
            if not buf and chunk.count(b"z\r") * 2 == len(chunk):
                return out  # the usual cycle: the three acknowledgements only
            buf += chunk
            end = max(buf.rfind(b"\r"), buf.rfind(b"\a"))
            if end < 0:
                return out
            lines = bytes(buf[:end]).replace(b"\a", b"\r").split(b"\r")
            del buf[: end + 1]
            out.extend(line for line in lines if line and line[0] in _FRAME_KINDS)
            return out

    # --- a compiled cycle's hand-over (rig.loop.fastcycle) ---------------------------
    def cyclic_reception(self) -> tuple[threading.Lock, Callable[[bytes], None]]:
        """For a compiled cycle that reads the line itself: the lock every reader
        holds while it reads, and where bytes it read and did not handle go back
        (:meth:`take_frame_lines` takes them first)."""
        return self._rx_lock, self.unread

    def unread(self, data: bytes) -> None:
        """Bytes read from the line by someone else, to be taken before what follows them."""
        self._unread += data

    def cyclic_state(self) -> list[float]:
        """``[hangups, empty_reads, clean]``: the read counters of :meth:`take_frame_lines`,
        and whether nothing is buffered or queued (a compiled cycle reads only then)."""
        clean = not (self._rx_buffer or self._frames or self._unread)
        return [float(self._hangups), float(self._empty_reads), float(clean)]

    def restore_cyclic_state(self, hangups: float, empty_reads: float) -> None:
        """Carry on after a compiled cycle read the line as :meth:`take_frame_lines` does."""
        self._hangups = int(hangups)
        self._empty_reads = int(empty_reads)

    def flush(self) -> None:
        with self._rx_lock:
            self._unread = b""
            self._rx_buffer.clear()
            self._frames.clear()
        super().flush()
