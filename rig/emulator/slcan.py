"""The adapter side of SLCAN (LAWICEL) on a pseudo-terminal.

A USB-CAN adapter in serial-line mode, in software: the master opens the pty
slave with python-can's ``slcan`` interface; this side parses the LAWICEL
commands on the pty master and bridges frames to a python-can ``virtual``
channel on which the emulator serves.

Commands answered: ``O``/``L``/``C`` (open, listen-only, close), ``S0``-``S8``
and ``s`` (bit rate, accepted), ``V``/``v``/``N`` (version, serial number),
``F`` (status flags), ``Z``/``M``/``m``/``X``/``W`` (accepted), and the frames
``t``/``T``/``r``/``R`` (answered ``z``/``Z`` as LAWICEL does). Anything else is
answered with BEL (error).
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import tty

import can

from drivers.cia402 import lawicel

__all__ = ["SlcanAdapter", "format_frame", "parse_frame"]

_OK = b"\r"
_ERR = b"\a"


def parse_frame(line: str) -> can.Message:
    """A LAWICEL frame command (``t``, ``T``, ``r``, ``R``) as a python-can message
    (the drivers' codec, ``drivers.cia402.lawicel``: one definition of the format).

    Raises
    ------
    ValueError
        a malformed command
    """
    frame = lawicel.decode(line.encode("ascii", errors="replace"))
    return can.Message(
        arbitration_id=frame.can_id,
        is_extended_id=frame.extended,
        is_remote_frame=frame.remote,
        dlc=frame.dlc,
        data=frame.data,
    )


format_frame = lawicel.encode_message


class SlcanAdapter:
    """An SLCAN adapter on a pty, bridged to the python-can ``virtual`` channel ``channel``.

    Attributes
    ----------
    path : the tty a master opens (``can.Bus(interface="slcan", channel=path)``)
    is_open : the channel was opened with ``O`` (frames flow only then)
    """

    def __init__(self, channel: str) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        self.path = os.ttyname(self._slave)
        self._bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.is_open = False
        self.listen_only = False
        self.lost = False  # unplugged (fault injection): the pty is closed
        self._buf = bytearray()  # service mode's partial command line

    def start(self, threads: bool = True) -> None:
        """Start the two bridge threads (pty -> bus, bus -> pty).

        ``threads=False``: no threads; the owner calls :meth:`service` from its
        own loop instead (the real-time emulator does, so that no other thread
        competes with its clock for the GIL and the core).
        """
        if not threads:
            os.set_blocking(self._master, False)
            return
        for target, name in ((self._from_pty, "slcan-rx"), (self._to_pty, "slcan-tx")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def fileno(self) -> int:
        """The pty master, readable when the master has sent something."""
        return self._master

    def service(self) -> None:
        """Without threads: answer the commands waiting on the pty, forward the bus's frames.

        Never blocks. Frames from the master reach the ``virtual`` channel
        before this returns; the replies of one read go out in one write.
        """
        if self.lost:
            return
        # Everything waiting, not one 4 kB read: after a stall of this thread
        # the master's heartbeats may sit behind many cyclic frames, and the
        # heartbeat consumer looks right after this returns.
        for _ in range(64):
            try:
                chunk = os.read(self._master, 4096)
            except BlockingIOError:
                break
            except OSError:
                return
            if not chunk:
                break
            self._buf += chunk
            self._write(self._handle_lines(self._buf))
            if len(chunk) < 4096:
                break
        recv = self._bus.recv
        msg = recv(0.0)
        while msg is not None:
            if self.is_open:
                self._write(format_frame(msg))
            msg = recv(0.0)

    def _handle_lines(self, buf: bytearray) -> bytes:
        replies: list[bytes] = []
        while True:
            end = buf.find(b"\r")
            if end < 0:
                return b"".join(replies)
            line = buf[:end].decode("ascii", errors="replace").lstrip("\n")
            del buf[: end + 1]
            replies.append(self.handle(line))

    def lose(self) -> None:
        """The adapter is unplugged: its pty closes (the master's reads fail), frames stop."""
        self.lost = True
        self._stop.set()
        for t in self._threads:  # before the close: a bridge thread must not touch a reused fd number
            t.join(timeout=1.0)
        self._threads.clear()
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def stop(self) -> None:
        """Stop the threads, close the pty and the bridge bus."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self._threads.clear()
        if not self.lost:  # closed already (and the numbers may be reused)
            for fd in (self._master, self._slave):
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._bus.shutdown()

    def _write(self, data: bytes) -> None:
        with self._write_lock:
            view = memoryview(data)
            while view:
                try:
                    n = os.write(self._master, view)
                except BlockingIOError:  # service mode: wait a little, then drop (nobody reads)
                    if not select.select([], [self._master], [], 0.01)[1]:
                        return
                    continue
                except OSError:
                    return
                view = view[n:]

    def _from_pty(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.05)
            if not ready:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:
                return
            buf += chunk
            self._write(self._handle_lines(buf))

    def handle(self, line: str) -> bytes:
        """Answer one command line (without its CR); frames go to the bus."""
        if not line:
            return _OK
        c = line[0]
        if c in "tTrR":
            if not self.is_open or self.listen_only:
                return _ERR
            try:
                msg = parse_frame(line)
            except ValueError:
                return _ERR
            self._bus.send(msg)
            return (b"Z" if c in "TR" else b"z") + _OK
        if c in "OL":
            self.is_open, self.listen_only = True, c == "L"
            return _OK
        if c == "C":
            self.is_open = False
            return _OK
        if c == "V":
            return b"V1013" + _OK
        if c == "v":
            return b"v0101" + _OK
        if c == "N":
            return b"NGR01" + _OK
        if c == "F":
            return b"F00" + _OK
        if c in "SsZMmXWQ":
            return _OK
        return _ERR

    def _to_pty(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(0.05)
            if msg is not None and self.is_open:
                self._write(format_frame(msg))
