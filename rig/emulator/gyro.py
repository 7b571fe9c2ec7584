"""The gyro side: STIM300 datagrams 0x90 on a pseudo-terminal or an in-process line.

The datagrams are built by the drivers' one encoder
(:func:`drivers.stim300.codec.encode_rate_datagram`). The pty's master end (or
the in-process port, :class:`~rig.emulator.inproc.InProcessSerialPort`) is
written non-blocking, like a serial line that keeps sending whether anyone
listens or not: a datagram that does not fit is dropped and counted.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import tty

from drivers.stim300.codec import RATE_RAW_MAX, RATE_RAW_MIN, RAW_PER_DEG_S, encode_rate_datagram
from rig.emulator.config import GyroEmulation
from rig.emulator.inproc import InProcessSerialPort

__all__ = ["GyroLine", "open_pty"]

_RAW_PER_RAD_S = RAW_PER_DEG_S * 180.0 / math.pi


def open_pty() -> tuple[int, int, str]:
    """Open a pseudo-terminal in raw mode.

    Returns
    -------
    (master_fd, slave_fd, slave_path) : the master is non-blocking
    """
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class GyroLine:
    """The emulated STIM300 serial output, with fault injection.

    Parameters
    ----------
    config : channel mapping, latency field, CR LF
    port : write into this in-process port instead of opening a pty

    Attributes
    ----------
    path : the tty the driver opens (``/dev/pts/N``), or the in-process port's name
    sent, dropped_overflow : datagrams written / dropped because nobody read
    """

    def __init__(self, config: GyroEmulation, port: InProcessSerialPort | None = None) -> None:
        self.config = config
        self._port = port
        if port is None:
            self._master, self._slave, self.path = open_pty()
        else:
            self._master = self._slave = -1
            self.path = port.port
        m = config.mapping
        self._az = (int(m.az), m.az_sign * _RAW_PER_RAD_S)
        self._el = (int(m.el), m.el_sign * _RAW_PER_RAD_S)
        self._counter = 0
        self._lock = threading.Lock()
        self._drop = 0
        self._corrupt = 0
        #: the counters of the datagrams sent corrupted (what a test checks the stop against)
        self.corrupted_counters: list[int] = []
        self.stopped = False
        self.status = 0
        self.sent = 0
        self.dropped_overflow = 0
        #: the last datagram encoded is a valid one (not dropped, corrupted or silenced)
        self.last_valid = False

    # --- fault injection (any thread) ---------------------------------------
    def drop(self, n: int) -> None:
        """Skip the next ``n`` datagrams (the counter still advances: a gap)."""
        with self._lock:
            self._drop += n

    def corrupt(self, n: int) -> None:
        """Flip one payload byte in each of the next ``n`` datagrams (CRC fails)."""
        with self._lock:
            self._corrupt += n

    # --- output (loop thread) -----------------------------------------------
    def emit(self, rate_az_rad_s: float, rate_el_rad_s: float) -> bool:
        """Send one datagram (or not, per the injected faults); True if written."""
        data = self.encode(rate_az_rad_s, rate_el_rad_s)
        return data is not None and self.write(data)

    def encode(self, rate_az_rad_s: float, rate_el_rad_s: float) -> bytes | None:
        """The next datagram's bytes, counter advanced; None if a fault suppresses it.

        With :meth:`write`, what :meth:`emit` does in two steps: the real-time
        clock encodes ahead of the deadline and writes on it.
        """
        counter = self._counter
        self._counter = (counter + 1) & 0xFF
        self.last_valid = False
        if self.stopped:
            return None
        if self._drop:
            with self._lock:
                self._drop -= 1
            return None
        raw = [0, 0, 0]
        ch, scale = self._az
        raw[ch] = _clip(round(rate_az_rad_s * scale))
        ch, scale = self._el
        raw[ch] = _clip(round(rate_el_rad_s * scale))
        data = encode_rate_datagram(
            (raw[0], raw[1], raw[2]),
            status=self.status,
            counter=counter,
            latency_us=self.config.latency_us,
            crlf=self.config.crlf,
        )
        if self._corrupt:
            with self._lock:
                self._corrupt -= 1
            self.corrupted_counters.append(counter)
            buf = bytearray(data)
            buf[5] ^= 0x5A
            return bytes(buf)
        self.last_valid = True
        return data

    def write(self, data: bytes) -> bool:
        """Write one encoded datagram; True if written (False: dropped, nobody reads)."""
        port = self._port
        try:
            n = os.write(self._master, data) if port is None else port.push(data)
        except BlockingIOError:
            self.dropped_overflow += 1
            return False
        except OSError:
            return False
        if n != len(data):  # partial write: a real line would finish it
            with contextlib.suppress(OSError):
                os.write(self._master, data[n:])
        self.sent += 1
        return True

    def close(self) -> None:
        """Close both ends of the pty (the in-process port is the link's to close)."""
        if self._port is not None:
            return
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def _clip(raw: int) -> int:
    return RATE_RAW_MIN if raw < RATE_RAW_MIN else RATE_RAW_MAX if raw > RATE_RAW_MAX else raw
