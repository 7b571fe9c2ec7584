"""The STIM300 rate gyro as a thin device class on an injected serial port."""

from __future__ import annotations

import enum
import logging
import math
import os
import select
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from drivers.errors import GyroConfigError, GyroPortError, GyroTimeoutError
from drivers.roles import Arrival, RateGyro, RateSample
from drivers.stim300.codec import _RAD_S_PER_RAW, RATE_DATAGRAM_ID
from drivers.stim300.parser import ParsedSample, Stim300Parser, Stim300Stats

__all__ = [
    "DEFAULT_BAUDRATE",
    "AxisMapping",
    "GyroChannel",
    "GyroCycleParameters",
    "SerialPortLike",
    "Stim300Gyro",
    "enable_low_latency",
    "open_serial_port",
    "open_stim300",
]

_log = logging.getLogger(__name__)

DEFAULT_BAUDRATE = 921600

#: one os.read of the port asks for this much; a read that fills it may have
#: left more waiting (a backlog)
_FD_READ_BYTES = 4096


class SerialPortLike(Protocol):
    """What the driver uses of a pyserial port (``serial.SerialBase``)."""

    @property
    def in_waiting(self) -> int: ...

    timeout: float | None

    def read(self, size: int = 1) -> bytes: ...

    def reset_input_buffer(self) -> None: ...

    def close(self) -> None: ...


class GyroChannel(enum.IntEnum):
    """A gyro measurement axis (the value indexes X, Y, Z)."""

    X = 0
    Y = 1
    Z = 2


@dataclass(frozen=True, slots=True)
class AxisMapping:
    """Which gyro channel, with which sign, measures each gimbal axis.

    ``rate_az = az_sign * rate[az]``, ``rate_el = el_sign * rate[el]``.
    Default: az = +Z, el = +Y (docs/wire-contract.md).

    Raises
    ------
    GyroConfigError
        both axes on one channel, or a sign other than +1 / -1
    """

    az: GyroChannel = GyroChannel.Z
    az_sign: int = 1
    el: GyroChannel = GyroChannel.Y
    el_sign: int = 1

    def __post_init__(self) -> None:
        for name in ("az", "el"):
            if not isinstance(getattr(self, name), GyroChannel):
                raise GyroConfigError(
                    f"gyro axis mapping: {name} = {getattr(self, name)!r}, "
                    f"a GyroChannel (X, Y or Z) expected"
                )
        for name in ("az_sign", "el_sign"):
            sign = getattr(self, name)
            if sign not in (1, -1) or isinstance(sign, bool):
                raise GyroConfigError(f"gyro axis mapping: {name} = {sign!r}, +1 or -1 expected")
        if self.az == self.el:
            raise GyroConfigError(
                f"gyro axis mapping: azimuth and elevation both on channel {self.az.name}, "
                f"two different channels expected"
            )

    @classmethod
    def from_strings(cls, az: str, el: str) -> AxisMapping:
        """Build from signed channel names as in a rig file, e.g. ``("+Z", "-Y")``.

        Raises
        ------
        GyroConfigError
            a name that is not [+|-]X, Y or Z, or both on one channel
        """

        def parse(axis: str, text: str) -> tuple[GyroChannel, int]:
            t = text.strip().upper()
            sign = -1 if t.startswith("-") else 1
            name = t.lstrip("+-")
            if len(t) - len(name) > 1 or name not in GyroChannel.__members__:
                raise GyroConfigError(
                    f"gyro axis mapping: {axis} = {text!r}, one of +X, -X, +Y, -Y, +Z, -Z expected"
                )
            return GyroChannel[name], sign

        az_ch, az_sign = parse("az", az)
        el_ch, el_sign = parse("el", el)
        return cls(az=az_ch, az_sign=az_sign, el=el_ch, el_sign=el_sign)


def enable_low_latency(port: object) -> bool:
    """Set ``ASYNC_LOW_LATENCY`` (TIOCSSERIAL) on a serial port where supported.

    Uses pyserial's ``set_low_latency_mode`` (Linux ``Serial`` only). USB-serial
    adapters (FTDI and others) then drop their receive latency timer from up to
    16 ms to about 1 ms.

    Returns
    -------
    bool : True if set; False where the port or adapter does not support it
        (pseudo-terminals, ``loop://``, other platforms)

    Raises
    ------
    Nothing: an unsupported port is reported by the return value.
    """
    setter = getattr(port, "set_low_latency_mode", None)
    if setter is None:
        return False
    try:
        setter(True)
    except (ValueError, OSError, NotImplementedError, AttributeError) as exc:
        _log.info("low-latency mode not available on %s: %s", getattr(port, "port", port), exc)
        return False
    return True


def open_serial_port(
    device: str, baudrate: int = DEFAULT_BAUDRATE, *, low_latency: bool = True
) -> tuple[Any, bool]:
    """Open a serial port from a device path or a pyserial URL.

    Parameters
    ----------
    device : ``/dev/ttyUSB0``, ``/dev/pts/5``, ``loop://``, ``socket://...`` ...
    baudrate : bit rate (921600 is usual at 2 kHz; 460800 at least)
    low_latency : try to enable the adapter's low-latency mode

    Returns
    -------
    (port, low_latency_enabled) : the open pyserial port, and whether the
        low-latency mode is on (False when not asked for or not supported)

    Raises
    ------
    GyroPortError
        the port cannot be opened or configured
    """
    import serial  # pyserial; imported here so the codecs do not need it

    try:
        port = serial.serial_for_url(device, baudrate=baudrate, timeout=0.1)
    except (OSError, ValueError) as exc:
        raise GyroPortError(
            f"gyro port {device}: cannot open at {baudrate} baud ({exc}); "
            f"a serial device path or pyserial URL expected"
        ) from exc
    enabled = enable_low_latency(port) if low_latency else False
    return port, enabled


@dataclass(frozen=True, slots=True)
class GyroCycleParameters:
    """What a compiled cycle needs to read the gyro itself (:meth:`Stim300Gyro.cyclic_parameters`).

    ``rate_az = raw[az_channel] * az_scale`` (and el), raw the 24-bit channel
    value of a 0x90 datagram, exactly as :meth:`Stim300Gyro.read` computes it.
    """

    fd: int
    az_channel: int
    az_scale: float
    el_channel: int
    el_scale: float


class Stim300Gyro:
    """A STIM300-family rate gyro on a serial port, as a :class:`~drivers.roles.RateGyro`.

    Reads datagrams 0x90 (or the given identifiers), checks every CRC,
    resynchronizes after corruption, and maps channels X/Y/Z to azimuth and
    elevation rates in rad/s.

    A nonzero gyro status byte is not an exception here: it is passed on in
    ``RateSample.status`` (see :class:`~drivers.stim300.codec.GyroStatus`) and
    the control loop decides. Likewise lost samples are reported in
    ``RateSample.lost_before`` and counted, not raised.

    Parameters
    ----------
    port : an open pyserial port (anything with ``in_waiting``, ``read``,
        ``timeout``, ``reset_input_buffer`` and ``close``); the gyro owns it
        and closes it in :meth:`close`
    mapping : channel-to-axis mapping with signs
    port_name : name used in error messages (default: ``port.port``)
    sample_identifiers : datagram identifiers that carry samples
    low_latency : whether the port's low-latency mode is on, for reporting
        (None: unknown)
    clock : monotonic clock for ``RateSample.time_s`` and timeouts
    """

    def __init__(
        self,
        port: SerialPortLike,
        mapping: AxisMapping | None = None,
        *,
        port_name: str | None = None,
        sample_identifiers: tuple[int, ...] = (RATE_DATAGRAM_ID,),
        low_latency: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._port = port
        self.mapping = mapping if mapping is not None else AxisMapping()
        self.port_name = port_name or str(getattr(port, "port", None) or port)
        self.low_latency = low_latency
        self._clock = clock
        self._parser = Stim300Parser(sample_identifiers)
        self._sample_identifiers = tuple(sorted(set(sample_identifiers)))
        self._queue: deque[RateSample] = deque()
        self._waited = False  # input seen empty since the last sample returned
        self._port_timeout_s: float | None = port.timeout
        m = self.mapping
        # index into RateDatagram (field 0 is the identifier) and signed scale
        self._az_index = 1 + int(m.az)
        self._el_index = 1 + int(m.el)
        self._az_scale = m.az_sign * _RAD_S_PER_RAW
        self._el_scale = m.el_sign * _RAD_S_PER_RAW
        # A pyserial port on a file descriptor (a tty, a pty) is read with
        # os.read and waited for with poll/select on it: pyserial's own read
        # costs an ioctl, a select and a read per call (25 µs of a cycle
        # against 3). Other ports (URLs, the in-process line) keep its API.
        fd = getattr(port, "fd", None)
        self._fd: int | None = fd if isinstance(fd, int) and fd >= 0 else None
        self._poll: select.poll | None = None
        if self._fd is not None:
            os.set_blocking(self._fd, False)  # pyserial opens it so; the reads rely on it
            self._poll = select.poll()
            self._poll.register(self._fd, select.POLLIN)

    # --- RateGyro ------------------------------------------------------------
    def read(self, timeout_s: float) -> RateSample:
        """Block until the next valid sample and return it mapped to the axes.

        Reads what the port has waiting, or else blocks for exactly the bytes
        that complete the datagram in progress, so a sample is returned as soon
        as its last byte arrives and no CPU is spent spinning. Samples that
        arrived together are returned one per call, oldest first (see
        :attr:`queued`).

        Parameters
        ----------
        timeout_s : longest wait, s (>= 0; 0 returns only what is already there)

        Returns
        -------
        RateSample : rates in rad/s, ``time_s`` = monotonic time of decoding,
            counter, status (nonzero is passed on, not raised), latency,
            samples lost before this one, and ``arrival``: whether this
            reader (or :meth:`wait_for_input`) was waiting when the sample
            came (``time_s`` is its arrival), it was waiting alone, or it
            was read with others or more bytes were waiting behind it (a
            backlog: ``time_s`` is only an upper bound; see
            :class:`~drivers.roles.Arrival`)

        Raises
        ------
        GyroTimeoutError
            no valid datagram within ``timeout_s``
        GyroPortError
            the port cannot be read (closed, unplugged)
        GyroConfigError
            ``timeout_s`` negative or not a number
        """
        queue = self._queue
        if queue:
            return queue.popleft()
        if not timeout_s >= 0.0 or math.isinf(timeout_s):
            raise GyroConfigError(
                f"gyro {self.port_name}: timeout_s = {timeout_s!r}, a finite number >= 0 expected"
            )
        fd = self._fd
        if fd is not None:
            # the cycle's usual case inline (one datagram waiting): read, check, map
            try:
                chunk = os.read(fd, _FD_READ_BYTES)
            except BlockingIOError:
                chunk = b""
            except OSError as exc:
                raise self._read_error(exc) from exc
            one = self._parser.feed_rate(chunk) if chunk else None
            if one is not None:
                # the read took all that was waiting (less than it asked for):
                # this datagram alone, nothing behind it
                arrival = Arrival.WAITED if self._waited else Arrival.WAITING
                self._waited = False
                return RateSample(
                    self._clock(),
                    one[self._az_index] * self._az_scale,
                    one[self._el_index] * self._el_scale,
                    one[5],
                    one[4],
                    one[6] * 1e-6,
                    one[7],
                    arrival,
                )
            return self._read_fd(timeout_s, chunk)
        clock = self._clock
        deadline = clock() + timeout_s
        port = self._port
        parser = self._parser
        waited = self._waited  # wait_for_input saw no input since the last sample
        data: bytes | None
        while True:
            blocking = False
            try:
                waiting = port.in_waiting
                if waiting:
                    data = port.read(waiting)
                else:
                    waited = True
                    remaining = deadline - clock()
                    if remaining > 0.0:
                        self._set_port_timeout(remaining)
                        blocking = True
                        data = port.read(parser.bytes_needed())
                    else:
                        data = None
            except OSError as exc:  # serial.SerialException is an OSError
                raise self._read_error(exc) from exc
            if data is None:  # outside the try: GyroTimeoutError is an OSError too
                raise self._timeout_error(timeout_s)
            if data:
                one = parser.feed_rate(data)
                if one is not None:  # the usual case: one datagram, no intermediate objects
                    # A blocking read took the bytes it asked for: more may be
                    # waiting behind them (a backlog the kernel hands over in chunks).
                    if blocking and self._more_waiting():
                        arrival = Arrival.BACKLOG
                    else:
                        arrival = Arrival.WAITED if waited else Arrival.WAITING
                    self._waited = False
                    return RateSample(
                        clock(),
                        one[self._az_index] * self._az_scale,
                        one[self._el_index] * self._el_scale,
                        one[5],
                        one[4],
                        one[6] * 1e-6,
                        one[7],
                        arrival,
                    )
                parsed = parser.feed(data)
                if parsed:
                    now = clock()
                    self._waited = False
                    if len(parsed) == 1 and not parser.pending_bytes and not (blocking and self._more_waiting()):
                        # the usual case of a datagram split across reads: no detour through the queue
                        return self._to_sample(parsed[0], now, Arrival.WAITED if waited else Arrival.WAITING)
                    last = len(parsed) - 1
                    for i, item in enumerate(parsed):
                        queue.append(self._to_sample(item, now, Arrival.BACKLOG, last - i))
                    return queue.popleft()

    def _read_fd(self, timeout_s: float, data: bytes) -> RateSample:
        """:meth:`read` on the port's file descriptor (non-blocking reads, select to
        wait), from ``data`` (read already, not fed to the parser).

        A read asks for up to ``_FD_READ_BYTES`` and gets all that is waiting
        when less: a read that returned one datagram and left nothing
        buffered is a sample that was alone; several datagrams, a partial one
        left over, or a full read (more may wait behind it) are a backlog.
        """
        fd = self._fd
        assert fd is not None
        parser = self._parser
        clock = self._clock
        waited = self._waited  # wait_for_input saw no input since the last sample
        deadline = -1.0
        first = True
        while True:
            if not first:
                try:
                    data = os.read(fd, _FD_READ_BYTES)
                except BlockingIOError:
                    data = b""
                except OSError as exc:
                    raise self._read_error(exc) from exc
            first = False
            if data:
                one = parser.feed_rate(data)
                if one is not None:  # the usual case: one datagram, no intermediate objects
                    self._waited = False
                    return RateSample(
                        clock(),
                        one[self._az_index] * self._az_scale,
                        one[self._el_index] * self._el_scale,
                        one[5],
                        one[4],
                        one[6] * 1e-6,
                        one[7],
                        Arrival.WAITED if waited else Arrival.WAITING,
                    )
                parsed = parser.feed(data)
                if parsed:
                    self._waited = False
                    self._queue_parsed(parsed, data, waited)
                    return self._queue.popleft()
                continue  # part of a datagram: read again before waiting
            waited = True  # nothing waiting: what comes next arrives while this reader waits
            now = clock()
            if deadline < 0.0:
                deadline = now + timeout_s
            remaining = deadline - now
            if remaining <= 0.0:
                raise self._timeout_error(timeout_s)
            try:
                select.select([fd], [], [], remaining)
            except (OSError, ValueError) as exc:  # closed under us
                raise GyroPortError(
                    f"gyro {self.port_name}: read failed ({exc}); an open serial port expected"
                ) from exc

    def wait_for_input(self, block_until_s: float, spin_until_s: float) -> bool:
        """Wait for input without consuming it: blocked until one time, then busy-polling.

        A real-time loop calls this before :meth:`read` when it knows when the
        next datagram is due: it sleeps in ``select`` until ``block_until_s``
        (waking at once if bytes arrive), then polls until ``spin_until_s``.
        The busy part keeps the CPU from going idle just before the sample: on
        a virtual machine a halted CPU runs the next cycle several times slower.
        Bytes are noticed as they arrive either way, so the sample's
        ``time_s`` stays its arrival time.

        Parameters
        ----------
        block_until_s, spin_until_s : times on this gyro's clock (monotonic)

        Returns
        -------
        bool : True if a sample is queued or bytes are waiting

        Raises
        ------
        GyroPortError
            the port cannot be polled
        """
        if self._queue:
            return True
        clock = self._clock
        poll = self._poll
        if poll is not None:
            try:
                if poll.poll(0):  # the datagram is there already (the cycle was late)
                    return True
            except (OSError, ValueError) as exc:
                raise GyroPortError(
                    f"gyro {self.port_name}: poll failed ({exc}); an open serial port expected"
                ) from exc
            self._waited = True  # the next sample arrives while the reader waits
            return self._wait_fd(block_until_s, spin_until_s)
        port = self._port
        try:
            if port.in_waiting:
                return True
            self._waited = True  # the next sample arrives while the reader waits
            remaining = block_until_s - clock()
            fileno = getattr(port, "fileno", None)
            if remaining > 0.0 and fileno is not None:
                select.select([fileno()], [], [], remaining)
            while True:
                if port.in_waiting:
                    return True
                if clock() >= spin_until_s:
                    return False
        except (OSError, ValueError) as exc:
            raise GyroPortError(
                f"gyro {self.port_name}: poll failed ({exc}); an open serial port expected"
            ) from exc

    def _wait_fd(self, block_until_s: float, spin_until_s: float) -> bool:
        """:meth:`wait_for_input` on the port's file descriptor."""
        assert self._poll is not None and self._fd is not None
        ready = self._poll.poll
        clock = self._clock
        try:
            remaining = block_until_s - clock()
            if remaining > 0.0:  # select: microseconds (poll's timeout is whole milliseconds)
                select.select([self._fd], [], [], remaining)
            while True:
                if ready(0):
                    return True
                if clock() >= spin_until_s:
                    return False
        except (OSError, ValueError) as exc:
            raise GyroPortError(
                f"gyro {self.port_name}: poll failed ({exc}); an open serial port expected"
            ) from exc

    def close(self) -> None:
        """Close the serial port.

        Raises
        ------
        Nothing: errors while closing are ignored (the port is gone anyway).
        """
        try:
            self._port.close()
        except OSError as exc:
            _log.debug("gyro %s: close failed: %s", self.port_name, exc)

    # --- the compiled cycle's hand-over (rig.loop.fastcycle) -----------------------
    #: the fields of :meth:`cyclic_state`, in order
    CYCLIC_STATE = ("last_counter", "samples", "bytes_received", "datagram_bytes", "waited")

    def cyclic_parameters(self) -> GyroCycleParameters | None:
        """How a compiled cycle reads this gyro itself, or None where it cannot
        (a port without a file descriptor, another clock than ``time.monotonic``,
        0x90 not among the sample identifiers): the descriptor, and per axis
        the channel and the signed scale [rad/s per LSB] :meth:`read` applies."""
        if self._fd is None or self._clock is not time.monotonic or RATE_DATAGRAM_ID not in self._sample_identifiers:
            return None
        return GyroCycleParameters(
            self._fd, self._az_index - 1, self._az_scale, self._el_index - 1, self._el_scale
        )

    def cyclic_state(self) -> list[float] | None:
        """The state a compiled cycle carries on (:attr:`CYCLIC_STATE`), or None
        when a sample is queued or bytes are buffered (then :meth:`read` goes first)."""
        state = self._parser.steady_state()
        if state is None or self._queue:
            return None
        return [float(v) for v in state] + [float(self._waited)]

    def restore_cyclic_state(self, state: list[float]) -> None:
        """Carry on after a compiled cycle read datagrams as :meth:`read` does."""
        last, samples, received, datagram_bytes, waited = (int(v) for v in state)
        self._parser.resume(last, samples, received, datagram_bytes)
        self._waited = bool(waited)

    def take_bytes(self, data: bytes) -> None:
        """Bytes a reader took from the descriptor (one ``read`` of up to
        ``_FD_READ_BYTES``) and did not handle: parsed and queued as
        :meth:`read` does with what its own read returned, so that the next
        :meth:`read` returns their samples (what is left of a datagram waits
        for the rest)."""
        parsed = self._parser.feed(data)
        if parsed:
            waited, self._waited = self._waited, False
            self._queue_parsed(parsed, data, waited)

    def take_backlog(self, data: bytes, read_time_s: float) -> None:
        """The rest of a backlog (whole datagrams of one read at ``read_time_s``,
        handed back part way by a reader that acted on its first ones): parsed and
        queued as :meth:`read` queued the read's samples, each with that read's
        time and how many were read behind it."""
        self._queue_backlog(self._parser.feed(data), read_time_s)

    def _queue_parsed(self, parsed: list[ParsedSample], data: bytes, waited: bool) -> None:
        """Queue the samples one read of ``data`` brought: one datagram with nothing
        left over from a read that took all that waited arrived alone (``waited``:
        while the reader waited); several, a partial one left over, or a full
        read are a backlog (see :meth:`_read_fd`)."""
        now = self._clock()
        queue = self._queue
        if len(parsed) == 1 and not self._parser.pending_bytes and len(data) < _FD_READ_BYTES:
            queue.append(self._to_sample(parsed[0], now, Arrival.WAITED if waited else Arrival.WAITING))
            return
        self._queue_backlog(parsed, now)

    def _queue_backlog(self, parsed: list[ParsedSample], read_time_s: float) -> None:
        """Samples read together, each with the read's time and how many were read behind it."""
        last = len(parsed) - 1
        for i, item in enumerate(parsed):
            self._queue.append(self._to_sample(item, read_time_s, Arrival.BACKLOG, last - i))

    def timeout_error(self, timeout_s: float) -> GyroTimeoutError:
        """The error :meth:`read` raises when nothing valid came within ``timeout_s``."""
        return self._timeout_error(timeout_s)

    # --- extras ----------------------------------------------------------------
    @property
    def queued(self) -> int:
        """Samples already decoded and waiting to be returned by :meth:`read`."""
        return len(self._queue)

    @property
    def crc_errors(self) -> int:
        """Candidate datagrams rejected by their CRC so far."""
        return self._parser.crc_errors

    @property
    def framing_bytes_dropped(self) -> int:
        """Bytes discarded while resynchronizing so far."""
        return self._parser.framing_bytes_dropped

    @property
    def lost_samples(self) -> int:
        """Samples lost (counter gaps) so far."""
        return self._parser.lost_samples

    def stats(self) -> Stim300Stats:
        """All parser counters (see :class:`~drivers.stim300.parser.Stim300Stats`)."""
        return self._parser.stats()

    def discard_input(self) -> None:
        """Drop bytes and samples not yet read (e.g. stale data before the loop starts).

        The next sample has ``lost_before`` = 0.

        Raises
        ------
        GyroPortError
            the port cannot be flushed
        """
        try:
            self._port.reset_input_buffer()
        except OSError as exc:
            raise GyroPortError(
                f"gyro {self.port_name}: input flush failed ({exc}); an open serial port expected"
            ) from exc
        self._queue.clear()
        self._parser.clear()
        self._waited = False

    # --- internals -------------------------------------------------------------
    def _to_sample(self, item: ParsedSample, now: float, arrival: Arrival, behind: int = 0) -> RateSample:
        dg = item.datagram
        return RateSample(
            now,
            dg[self._az_index] * self._az_scale,
            dg[self._el_index] * self._el_scale,
            dg.counter,
            dg.status,
            dg.latency_us * 1e-6,
            item.lost_before,
            arrival,
            behind,
        )

    def _more_waiting(self) -> bool:
        try:
            return bool(self._port.in_waiting)
        except OSError as exc:
            raise self._read_error(exc) from exc

    def _read_error(self, exc: OSError) -> GyroPortError:
        return GyroPortError(f"gyro {self.port_name}: read failed ({exc}); an open serial port expected")

    def _set_port_timeout(self, remaining_s: float) -> None:
        # Setting a pyserial timeout reconfigures the port (tcsetattr): do it
        # only when the current one would overshoot the deadline by more than
        # 10 % + 0.2 ms, or wake up far too early.
        current = self._port_timeout_s
        if current is None or current > remaining_s * 1.1 + 2e-4 or current < remaining_s * 0.5:
            self._port.timeout = remaining_s
            self._port_timeout_s = remaining_s

    def _timeout_error(self, timeout_s: float) -> GyroTimeoutError:
        p = self._parser
        other = p.last_other_identifier
        hint = "" if other is None else (
            f": the gyro sends valid datagrams of identifier 0x{other:02X}, not "
            f"{'/'.join(f'0x{i:02X}' for i in self._sample_identifiers)}; set its datagram "
            "format (service mode) to the one the rig reads"
        )  # fmt: skip
        return GyroTimeoutError(
            f"gyro {self.port_name}: no valid STIM300 datagram within {timeout_s:g} s, "
            f"one every sample period expected (so far: {p.bytes_received} bytes, "
            f"{p.samples} samples, {p.other_datagrams} datagrams of another identifier, "
            f"{p.crc_errors} CRC errors, {p.framing_bytes_dropped} framing bytes dropped, "
            f"{p.pending_bytes} pending){hint}"
        )


def open_stim300(
    device: str,
    baudrate: int = DEFAULT_BAUDRATE,
    mapping: AxisMapping | None = None,
    *,
    low_latency: bool = True,
    sample_identifiers: tuple[int, ...] = (RATE_DATAGRAM_ID,),
) -> Stim300Gyro:
    """Open a serial port and return the gyro on it.

    Parameters
    ----------
    device : device path or pyserial URL (``/dev/ttyUSB0``, ``/dev/pts/5``, ``loop://``)
    baudrate : bit rate, default 921600
    mapping : channel-to-axis mapping (default az = +Z, el = +Y)
    low_latency : try to enable low-latency mode; whether it took is in
        ``Stim300Gyro.low_latency``
    sample_identifiers : datagram identifiers that carry samples

    Returns
    -------
    Stim300Gyro

    Raises
    ------
    GyroPortError
        the port cannot be opened
    GyroConfigError, FrameError
        unusable mapping or identifiers
    """
    port, enabled = open_serial_port(device, baudrate, low_latency=low_latency)
    try:
        return Stim300Gyro(
            port,
            mapping,
            port_name=device,
            sample_identifiers=sample_identifiers,
            low_latency=enabled,
        )
    except Exception:
        port.close()
        raise


def _satisfies_role(gyro: Stim300Gyro) -> RateGyro:
    """Static check (mypy) that the class satisfies the RateGyro protocol."""
    return gyro
