"""Stream parser for STIM300-family datagrams: resynchronization and bookkeeping.

Pure: bytes in, decoded datagrams out; no I/O and no clock.
"""

from __future__ import annotations

from binascii import crc32 as _crc32
from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple

from drivers.errors import FrameError
from drivers.stim300.codec import (
    _LENGTH_BY_ID,
    _PAD_BY_ID,
    _RATE,
    DATAGRAM_FORMATS,
    RATE_DATAGRAM_ID,
    RATE_DATAGRAM_LENGTH,
    RateDatagram,
    _unpack_gyro,
)
from drivers.stim300.crc import _BIT_REVERSE, _crc_ok_reflected

__all__ = ["ParsedSample", "Stim300Parser", "Stim300Stats"]

_PAD2 = b"\x00\x00"

#: :meth:`Stim300Parser.feed_rate`'s result
_RateFields = tuple[int, int, int, int, int, int, int, int]
_CR = 0x0D
_LF = 0x0A


class ParsedSample(NamedTuple):
    """A CRC-valid sample datagram and the samples lost just before it.

    Attributes
    ----------
    datagram : the decoded gyro content
    lost_before : counter gap to the previous sample, ``(counter - previous - 1) mod 256``;
        0 for the first sample. A gap of 256 or more samples aliases (modulo 256).
    """

    datagram: RateDatagram
    lost_before: int


@dataclass(frozen=True, slots=True)
class Stim300Stats:
    """A snapshot of a parser's counters (all cumulative since creation or reset).

    ``bytes_received == datagram_bytes + framing_bytes_dropped + crlf_bytes + pending_bytes``
    always holds.

    Attributes
    ----------
    bytes_received : every byte fed
    samples : sample datagrams accepted (identifier in ``sample_identifiers``)
    other_datagrams : CRC-valid datagrams of other recognized identifiers, skipped
    datagram_bytes : bytes of all accepted and skipped CRC-valid datagrams
    crc_errors : candidate datagrams (a recognized identifier byte and enough
        bytes after it) whose CRC failed; each drops one byte. Random garbage
        counts here too whenever one of its bytes looks like an identifier
    truncated_datagrams : incomplete candidates at the end of the buffer
        abandoned because a complete valid datagram starts after them
    framing_bytes_dropped : bytes discarded while resynchronizing
    crlf_bytes : CR LF terminations consumed after valid datagrams
    lost_samples : sum of the counter gaps between accepted samples
    pending_bytes : bytes buffered, waiting for the rest of a datagram
    """

    bytes_received: int
    samples: int
    other_datagrams: int
    datagram_bytes: int
    crc_errors: int
    truncated_datagrams: int
    framing_bytes_dropped: int
    crlf_bytes: int
    lost_samples: int
    pending_bytes: int


class Stim300Parser:
    """Resynchronizing parser of a STIM300 byte stream.

    At each position: a byte that is no recognized identifier is dropped; a
    recognized identifier with its full length available is accepted only if
    its CRC matches, otherwise one byte is dropped and the scan goes on (so a
    datagram right after any corruption is found: resynchronization within one
    datagram). A CR LF right after a valid datagram is consumed silently. A
    recognized identifier whose datagram is still incomplete waits for more
    bytes, unless a complete CRC-valid datagram already starts after it, in
    which case the incomplete candidate is dropped (so a stray identifier byte
    of a long datagram cannot hold a sample back). No sample is ever accepted
    without a matching CRC.

    Parameters
    ----------
    sample_identifiers : identifiers whose datagrams are returned as samples
        (default: 0x90 only); other recognized identifiers are CRC-checked and
        skipped (counted in ``other_datagrams``)

    Raises
    ------
    FrameError
        a sample identifier that is not recognized
    """

    def __init__(self, sample_identifiers: Iterable[int] = (RATE_DATAGRAM_ID,)) -> None:
        ids = frozenset(sample_identifiers)
        unknown = sorted(i for i in ids if i not in DATAGRAM_FORMATS)
        if unknown or not ids:
            raise FrameError(
                f"STIM300 parser: sample identifiers {[hex(i) for i in unknown] or 'none'} "
                f"given; recognized identifiers expected"
            )
        self._is_sample = tuple(b in ids for b in range(256))
        self._rate_is_sample = self._is_sample[RATE_DATAGRAM_ID]
        self._buf = bytearray()
        self._crlf_at = -1
        self._last_counter = -1
        self.reset_counters()

    # --- bookkeeping -------------------------------------------------------
    def reset_counters(self) -> None:
        """Zero the counters (buffered bytes are kept and counted again as received)."""
        self.bytes_received = len(self._buf)
        self.samples = 0
        self.other_datagrams = 0
        self.last_other_identifier: int | None = None  # of the latest of them
        self.datagram_bytes = 0
        self.crc_errors = 0
        self.truncated_datagrams = 0
        self.framing_bytes_dropped = 0
        self.crlf_bytes = 0
        self.lost_samples = 0

    def clear(self) -> None:
        """Drop buffered bytes (counted as framing bytes) and forget the last counter."""
        self.framing_bytes_dropped += len(self._buf)
        self._buf.clear()
        self._crlf_at = -1
        self._last_counter = -1

    def stats(self) -> Stim300Stats:
        """A snapshot of the counters."""
        return Stim300Stats(
            bytes_received=self.bytes_received,
            samples=self.samples,
            other_datagrams=self.other_datagrams,
            datagram_bytes=self.datagram_bytes,
            crc_errors=self.crc_errors,
            truncated_datagrams=self.truncated_datagrams,
            framing_bytes_dropped=self.framing_bytes_dropped,
            crlf_bytes=self.crlf_bytes,
            lost_samples=self.lost_samples,
            pending_bytes=len(self._buf),
        )

    @property
    def pending_bytes(self) -> int:
        """Bytes buffered, waiting for the rest of a datagram."""
        return len(self._buf)

    def steady_state(self) -> tuple[int, int, int, int] | None:
        """What :meth:`feed_rate` changes, for a reader that does its work
        elsewhere (a compiled cycle): ``(last_counter, samples, bytes_received,
        datagram_bytes)``, the last counter -1 before the first sample; None
        while bytes are buffered or 0x90 is not a sample identifier (then only
        :meth:`feed` may take the next bytes)."""
        if self._buf or not self._rate_is_sample:
            return None
        return self._last_counter, self.samples, self.bytes_received, self.datagram_bytes

    def resume(self, last_counter: int, samples: int, bytes_received: int, datagram_bytes: int) -> None:
        """Take over :meth:`steady_state` after that many more datagrams were
        taken exactly as :meth:`feed_rate` takes them (no sample lost)."""
        if samples != self.samples:
            self._crlf_at = 0  # as feed_rate leaves it: a CR LF may follow the last datagram
        self._last_counter = last_counter
        self.samples = samples
        self.bytes_received = bytes_received
        self.datagram_bytes = datagram_bytes

    def bytes_needed(self) -> int:
        """Bytes that must still arrive before :meth:`feed` can return a sample.

        A lower bound a reader can pass to a blocking ``read(n)``: it never asks
        for bytes beyond the end of the datagram in progress.
        """
        buf = self._buf
        n = len(buf)
        if n == 0:
            return RATE_DATAGRAM_LENGTH
        length = _LENGTH_BY_ID[buf[0]]
        if length == 0:
            return 1
        return max(length - n, 1)

    # --- parsing -----------------------------------------------------------
    def feed(self, data: bytes | bytearray) -> list[ParsedSample]:
        """Add bytes from the line; return the samples completed by them, oldest first.

        Parameters
        ----------
        data : any number of bytes, arbitrarily split

        Returns
        -------
        list[ParsedSample] : CRC-valid sample datagrams with their counter gaps

        Raises
        ------
        Nothing: corrupt input is counted, never raised.
        """
        one = self.feed_rate(data)
        if one is not None:
            return [ParsedSample(RateDatagram(*one[:7]), one[7])]
        buf = self._buf
        buf += data
        self.bytes_received += len(data)
        out: list[ParsedSample] = []
        n = len(buf)
        pos = 0
        crlf_at = self._crlf_at
        lengths = _LENGTH_BY_ID
        rev = _BIT_REVERSE
        while pos < n:
            ident = buf[pos]
            if ident == _CR and pos == crlf_at:
                if pos + 1 == n:
                    break  # wait for the LF
                if buf[pos + 1] == _LF:
                    pos += 2
                    self.crlf_bytes += 2
                    continue
            length = lengths[ident]
            if length == 0:
                pos += 1
                self.framing_bytes_dropped += 1
                continue
            end = pos + length
            if end > n:
                nxt, failed = self._next_valid(pos + 1, n)
                if nxt < 0:
                    break  # wait for the rest of this candidate
                self.truncated_datagrams += 1
                self.crc_errors += failed
                self.framing_bytes_dropped += nxt - pos
                pos = nxt
                continue
            mirrored = buf[pos:end].translate(rev)
            crc_at = length - 4
            if not _crc_ok_reflected(mirrored[:crc_at] + _PAD_BY_ID[ident], mirrored[crc_at:]):
                self.crc_errors += 1
                self.framing_bytes_dropped += 1
                pos += 1
                continue
            self.datagram_bytes += length
            if self._is_sample[ident]:
                dg = _unpack_gyro(buf, pos, length)
                last = self._last_counter
                lost = 0 if last < 0 else (dg.counter - last - 1) & 0xFF
                self._last_counter = dg.counter
                self.samples += 1
                self.lost_samples += lost
                out.append(ParsedSample(dg, lost))
            else:
                self.other_datagrams += 1
                self.last_other_identifier = ident
            pos = end
            crlf_at = end
        if pos:
            del buf[:pos]
        self._crlf_at = 0 if crlf_at == pos else -1
        return out

    def feed_rate(self, data: bytes | bytearray) -> _RateFields | None:
        """:meth:`feed`'s usual case without its objects: ``data`` is exactly one
        CRC-valid rate datagram 0x90 (a sample identifier) and nothing is buffered.

        Returns
        -------
        (identifier, rate_x_raw, rate_y_raw, rate_z_raw, status, counter,
        latency_us, lost_before) : the fields of :class:`ParsedSample` flattened
        in :class:`RateDatagram`'s order, the counters updated as :meth:`feed`
        does; None when ``data`` is anything else: then nothing was consumed
        or counted, and :meth:`feed` takes it
        """
        if self._buf or len(data) != RATE_DATAGRAM_LENGTH or data[0] != RATE_DATAGRAM_ID or not self._rate_is_sample:
            return None
        # the CRC check of _crc_ok_reflected, inline: this runs once a sample
        mirrored = data.translate(_BIT_REVERSE)
        if (_crc32(mirrored[:14] + _PAD2) ^ 0xFFFFFFFF) != int.from_bytes(mirrored[14:], "little"):
            return None
        ident, xh, xl, yh, yl, zh, zl, status, counter, latency, _ = _RATE.unpack(data)
        self.bytes_received += RATE_DATAGRAM_LENGTH
        self.datagram_bytes += RATE_DATAGRAM_LENGTH
        last = self._last_counter
        lost = 0 if last < 0 else (counter - last - 1) & 0xFF
        self._last_counter = counter
        self.samples += 1
        if lost:
            self.lost_samples += lost
        self._crlf_at = 0
        return (
            ident,
            (xh << 8) | xl,
            (yh << 8) | yl,
            (zh << 8) | zl,
            status,
            counter,
            latency,
            lost,
        )

    def _next_valid(self, start: int, n: int) -> tuple[int, int]:
        """First position >= start where a complete CRC-valid datagram starts.

        Returns the position (-1 if none) and the number of complete candidates
        before it that failed their CRC (they are skipped, so they are counted).
        """
        buf = self._buf
        lengths = _LENGTH_BY_ID
        failed = 0
        for pos in range(start, n - RATE_DATAGRAM_LENGTH + 1):
            ident = buf[pos]
            length = lengths[ident]
            if length == 0 or pos + length > n:
                continue
            mirrored = buf[pos : pos + length].translate(_BIT_REVERSE)
            crc_at = length - 4
            if _crc_ok_reflected(mirrored[:crc_at] + _PAD_BY_ID[ident], mirrored[crc_at:]):
                return pos, failed
            failed += 1
        return -1, 0
