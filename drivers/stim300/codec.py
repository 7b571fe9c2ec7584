"""Pure codecs for the STIM300-family normal-mode datagrams (bytes <-> values).

Datagram 0x90 (rate only), 18 bytes, big-endian (docs/wire-contract.md)::

    offset  bytes  field
    0       1      identifier 0x90
    1,4,7   3 each gyro X, Y, Z: signed 24-bit two's complement, deg/s = raw / 2**14
    10      1      gyro status (0 = OK, see :class:`GyroStatus`)
    11      1      counter, u8, wraps
    12      2      latency, u16, µs
    14      4      CRC-32/MPEG-2 over bytes 0..13 + two zero dummy bytes

optionally followed by CR LF when the unit is configured so.

Every normal-mode datagram of the family starts with the identifier and the
gyro block (three rates and the gyro status) and ends with counter, latency and
CRC; the blocks in between depend on the identifier. So the gyro part of each
identifier in :data:`DATAGRAM_FORMATS` decodes with the same code
(:func:`decode_datagram`); the middle blocks (acceleration, inclination,
temperatures, aux) are carried but not interpreted here.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass
from enum import IntFlag
from typing import NamedTuple

from drivers.errors import CrcError, FrameError
from drivers.stim300.crc import _BIT_REVERSE, _crc_ok_reflected, crc32, crc_pad_length

__all__ = [
    "CRLF",
    "DATAGRAM_FORMATS",
    "RATE_DATAGRAM_ID",
    "RATE_DATAGRAM_LENGTH",
    "RATE_RAW_MAX",
    "RATE_RAW_MIN",
    "RAW_PER_DEG_S",
    "DatagramFormat",
    "GyroStatus",
    "RateDatagram",
    "decode_datagram",
    "decode_rate_datagram",
    "encode_datagram",
    "encode_rate_datagram",
    "encode_rate_datagram_deg_s",
    "rate_raw_from_deg_s",
    "rate_raw_from_rad_s",
]

RATE_DATAGRAM_ID = 0x90
RATE_DATAGRAM_LENGTH = 18
CRLF = b"\r\n"

#: Counts per deg/s of the rate fields (deg/s = raw / 2**14).
RAW_PER_DEG_S = 1 << 14
RATE_RAW_MIN = -(1 << 23)
RATE_RAW_MAX = (1 << 23) - 1
_DEG_S_PER_RAW = 1.0 / RAW_PER_DEG_S
_RAD_S_PER_RAW = math.pi / 180.0 / RAW_PER_DEG_S

_GYRO_BLOCK = 10  # three 24-bit rates + status
_TAIL = 7  # counter u8 + latency u16 + CRC u32


class GyroStatus(IntFlag):
    """Bits of the gyro status byte (0 = OK).

    A nonzero status is not an error of the codec or the driver: it is passed on
    in :class:`RateDatagram` and ``RateSample.status`` and the control loop
    decides.
    """

    X_CHANNEL = 0x01
    Y_CHANNEL = 0x02
    Z_CHANNEL = 0x04
    CHANNEL_ERROR = 0x08
    OVERLOAD = 0x10
    OUTSIDE_OPERATING_CONDITIONS = 0x20
    STARTUP = 0x40
    SYSTEM_INTEGRITY = 0x80


@dataclass(frozen=True, slots=True)
class DatagramFormat:
    """Layout facts of one normal-mode datagram identifier.

    Attributes
    ----------
    identifier : first byte of the datagram
    name : what it carries
    length : total length in bytes, CRC included, CR LF excluded
    """

    identifier: int
    name: str
    length: int

    @property
    def crc_offset(self) -> int:
        """Offset of the 4-byte CRC (= number of bytes the CRC covers, unpadded)."""
        return self.length - 4

    @property
    def pad_length(self) -> int:
        """Zero dummy bytes inserted before the CRC computation."""
        return crc_pad_length(self.length - 4)

    @property
    def middle_length(self) -> int:
        """Bytes between the gyro block and the counter (acc, incl, temp, aux)."""
        return self.length - 1 - _GYRO_BLOCK - _TAIL


def _length(n_inertial: int, temperature: bool, aux: bool) -> int:
    # identifier; per inertial sensor 3 x 24 bit + status; with temperature, per
    # inertial sensor 3 x 16 bit + status; aux 24 bit + status; counter; latency; CRC
    return (
        1
        + n_inertial * 10
        + (n_inertial * 7 if temperature else 0)
        + (4 if aux else 0)
        + 1
        + 2
        + 4
    )


def _formats() -> dict[int, DatagramFormat]:
    # Identifiers of the normal-mode datagrams. The layouts without temperature
    # (0x90-0x93, 0x98-0x9B) follow from the block structure of the STIM300
    # datasheet (TS1524) and are certain. The identifiers with temperature
    # (0x94, 0x9C, 0xA5-0xA7, 0xAD-0xAF) are those of datasheet revisions from
    # D on as tabulated by public drivers; their lengths follow from the same
    # block structure (temperature 3 x 16 bit + status per inertial sensor) but
    # have not been checked against a capture. Deliberately NOT recognized:
    # 0x95-0x97 (older revisions' rate+temperature datagrams, whose layout is
    # not known here), the configuration, serial-number and part-number
    # datagrams of init/service mode. An unrecognized or wrongly-sized datagram
    # can never be accepted: the stream parser drops its bytes as framing
    # errors (a wrong length only fails the CRC).
    table = [
        (0x90, "rate", 1, False, False),
        (0x91, "rate, acceleration", 2, False, False),
        (0x92, "rate, inclination", 2, False, False),
        (0x93, "rate, acceleration, inclination", 3, False, False),
        (0x94, "rate, temperature", 1, True, False),
        (0xA5, "rate, acceleration, temperature", 2, True, False),
        (0xA6, "rate, inclination, temperature", 2, True, False),
        (0xA7, "rate, acceleration, inclination, temperature", 3, True, False),
        (0x98, "rate, aux", 1, False, True),
        (0x99, "rate, acceleration, aux", 2, False, True),
        (0x9A, "rate, inclination, aux", 2, False, True),
        (0x9B, "rate, acceleration, inclination, aux", 3, False, True),
        (0x9C, "rate, temperature, aux", 1, True, True),
        (0xAD, "rate, acceleration, temperature, aux", 2, True, True),
        (0xAE, "rate, inclination, temperature, aux", 2, True, True),
        (0xAF, "rate, acceleration, inclination, temperature, aux", 3, True, True),
    ]
    return {
        ident: DatagramFormat(ident, name, _length(n, temp, aux))
        for ident, name, n, temp, aux in table
    }


#: Recognized normal-mode datagrams by identifier.
DATAGRAM_FORMATS: dict[int, DatagramFormat] = _formats()

#: ``_LENGTH_BY_ID[b]`` is the datagram length for identifier ``b``, 0 if unknown.
_LENGTH_BY_ID: tuple[int, ...] = tuple(
    DATAGRAM_FORMATS[b].length if b in DATAGRAM_FORMATS else 0 for b in range(256)
)
_PAD_BY_ID: tuple[bytes, ...] = tuple(
    b"\x00" * DATAGRAM_FORMATS[b].pad_length if b in DATAGRAM_FORMATS else b"" for b in range(256)
)

# Gyro block + status, split as (signed high 16 bits, low 8 bits) per rate
# because struct has no 24-bit type: raw = (high << 8) | low.
_HEAD = struct.Struct(">BhBhBhBB")  # identifier, x, y, z, status: 11 bytes
_TAIL_STRUCT = struct.Struct(">BHI")  # counter, latency, CRC: 7 bytes
_RATE = struct.Struct(">BhBhBhBBBHI")  # the whole 0x90 datagram
_RATE_BODY = struct.Struct(">BhBhBhBBBH")  # 0x90 without its CRC
_CRC = struct.Struct(">I")
_PAD2 = b"\x00\x00"  # the CRC's dummy bytes after the 14 bytes of a 0x90 body
_PAD2 = b"\x00\x00"
assert _RATE.size == RATE_DATAGRAM_LENGTH


class RateDatagram(NamedTuple):
    """The gyro content of one datagram (raw wire values).

    Attributes
    ----------
    identifier : datagram identifier (0x90 for rate only)
    rate_x_raw, rate_y_raw, rate_z_raw : signed 24-bit rates, deg/s = raw / 2**14
    status : gyro status byte (0 = OK, see :class:`GyroStatus`)
    counter : datagram counter, u8, wraps
    latency_us : the unit's latency field, µs
    """

    identifier: int
    rate_x_raw: int
    rate_y_raw: int
    rate_z_raw: int
    status: int
    counter: int
    latency_us: int

    @property
    def rates_deg_s(self) -> tuple[float, float, float]:
        """Rates X, Y, Z in deg/s."""
        k = _DEG_S_PER_RAW
        return (self.rate_x_raw * k, self.rate_y_raw * k, self.rate_z_raw * k)

    @property
    def rates_rad_s(self) -> tuple[float, float, float]:
        """Rates X, Y, Z in rad/s."""
        k = _RAD_S_PER_RAW
        return (self.rate_x_raw * k, self.rate_y_raw * k, self.rate_z_raw * k)


def _check_crc(buf: bytes | bytearray, length: int, pad: bytes) -> bool:
    mirrored = buf[:length].translate(_BIT_REVERSE)
    crc_at = length - 4
    return _crc_ok_reflected(mirrored[:crc_at] + pad, mirrored[crc_at:])


def _crc_error(buf: bytes | bytearray, length: int) -> CrcError:
    received = int.from_bytes(buf[length - 4 : length], "big")
    expected = crc32(buf[: length - 4])
    return CrcError(
        f"STIM300 datagram 0x{buf[0]:02X}: CRC 0x{received:08X} received, "
        f"0x{expected:08X} expected from its content"
    )


def decode_rate_datagram(buf: bytes | bytearray) -> RateDatagram:
    """Decode one 18-byte rate datagram 0x90 and check its CRC.

    Parameters
    ----------
    buf : exactly 18 bytes, or 20 ending in CR LF

    Returns
    -------
    RateDatagram

    Raises
    ------
    FrameError
        wrong length, identifier other than 0x90, or bad termination
    CrcError
        (a ``FrameError``) the CRC does not match
    """
    n = len(buf)
    if n != RATE_DATAGRAM_LENGTH and not (n == RATE_DATAGRAM_LENGTH + 2 and buf[18:] == CRLF):
        raise FrameError(
            f"STIM300 datagram 0x90: {n} bytes received, 18 expected (or 20 ending in CR LF)"
        )
    if buf[0] != RATE_DATAGRAM_ID:
        raise FrameError(
            f"STIM300 datagram: identifier 0x{buf[0]:02X} received, 0x90 expected"
        )
    mirrored = buf[:18].translate(_BIT_REVERSE)
    if not _crc_ok_reflected(mirrored[:14] + _PAD2, mirrored[14:18]):
        raise _crc_error(buf, 18)
    ident, xh, xl, yh, yl, zh, zl, status, counter, latency, _ = _RATE.unpack_from(buf)
    return RateDatagram(
        ident, (xh << 8) | xl, (yh << 8) | yl, (zh << 8) | zl, status, counter, latency
    )


def decode_datagram(buf: bytes | bytearray) -> RateDatagram:
    """Decode the gyro part of any recognized normal-mode datagram.

    Parameters
    ----------
    buf : one datagram of a length given by :data:`DATAGRAM_FORMATS`, optionally
        followed by CR LF

    Returns
    -------
    RateDatagram : gyro rates and status, counter and latency; the middle blocks
        (acceleration, inclination, temperatures, aux) are not decoded

    Raises
    ------
    FrameError
        empty buffer, unrecognized identifier, wrong length or termination
    CrcError
        (a ``FrameError``) the CRC does not match
    """
    if not buf:
        raise FrameError("STIM300 datagram: 0 bytes received, an identifier expected")
    fmt = DATAGRAM_FORMATS.get(buf[0])
    if fmt is None:
        known = ", ".join(f"0x{i:02X}" for i in DATAGRAM_FORMATS)
        raise FrameError(
            f"STIM300 datagram: identifier 0x{buf[0]:02X} is not recognized; "
            f"expected one of {known}"
        )
    n, length = len(buf), fmt.length
    if n != length and not (n == length + 2 and buf[length:] == CRLF):
        raise FrameError(
            f"STIM300 datagram 0x{fmt.identifier:02X}: {n} bytes received, {length} expected "
            f"(or {length + 2} ending in CR LF)"
        )
    if not _check_crc(buf, length, _PAD_BY_ID[fmt.identifier]):
        raise _crc_error(buf, length)
    return _unpack_gyro(buf, 0, length)


def _unpack_gyro(buf: bytes | bytearray, pos: int, length: int) -> RateDatagram:
    ident, xh, xl, yh, yl, zh, zl, status = _HEAD.unpack_from(buf, pos)
    counter, latency, _ = _TAIL_STRUCT.unpack_from(buf, pos + length - _TAIL)
    return RateDatagram(
        ident, (xh << 8) | xl, (yh << 8) | yl, (zh << 8) | zl, status, counter, latency
    )


def _check_field(name: str, value: int, low: int, high: int) -> None:
    if not low <= value <= high:
        raise FrameError(
            f"STIM300 datagram: {name} = {value} out of range, {low} .. {high} expected"
        )


def _split_rates(rates_raw: tuple[int, int, int]) -> tuple[int, int, int, int, int, int]:
    if len(rates_raw) != 3:
        raise FrameError(f"STIM300 datagram: {len(rates_raw)} rates given, 3 (X, Y, Z) expected")
    out: list[int] = []
    for axis, raw in zip("XYZ", rates_raw, strict=True):
        if not isinstance(raw, int):
            raise FrameError(f"STIM300 datagram: rate {axis} = {raw!r}, an integer expected")
        _check_field(f"raw rate {axis}", raw, RATE_RAW_MIN, RATE_RAW_MAX)
        out += (raw >> 8, raw & 0xFF)
    return out[0], out[1], out[2], out[3], out[4], out[5]


def encode_rate_datagram(
    rates_raw: tuple[int, int, int],
    *,
    status: int = 0,
    counter: int = 0,
    latency_us: int = 0,
    crlf: bool = False,
) -> bytes:
    """Encode one rate datagram 0x90 with its CRC.

    Parameters
    ----------
    rates_raw : X, Y, Z as signed 24-bit integers (deg/s * 2**14)
    status : gyro status byte, 0 .. 255
    counter : datagram counter, 0 .. 255 (the caller wraps it)
    latency_us : latency field, 0 .. 65535 µs
    crlf : append CR LF

    Returns
    -------
    bytes : 18 bytes (20 with CR LF)

    Raises
    ------
    FrameError
        a value out of its field's range (the message names it)
    """
    # Fast path (the emulator's, once per sample): three plain ints and every
    # field in range, checked inline; anything else takes the checking path
    # below, which raises the same errors as before.
    if type(rates_raw) is tuple and len(rates_raw) == 3:
        x, y, z = rates_raw
        if (
            type(x) is int
            and type(y) is int
            and type(z) is int
            and RATE_RAW_MIN <= x <= RATE_RAW_MAX
            and RATE_RAW_MIN <= y <= RATE_RAW_MAX
            and RATE_RAW_MIN <= z <= RATE_RAW_MAX
            and 0 <= status <= 0xFF
            and 0 <= counter <= 0xFF
            and 0 <= latency_us <= 0xFFFF
        ):
            body = _RATE_BODY.pack(
                RATE_DATAGRAM_ID,
                x >> 8,
                x & 0xFF,
                y >> 8,
                y & 0xFF,
                z >> 8,
                z & 0xFF,
                status,
                counter,
                latency_us,
            )
            # crc32(body) inlined: 14 bytes + 2 zero pad bytes, bit-mirrored
            # through binascii.crc32 (see drivers.stim300.crc); the mirrored
            # reflected register read little-endian is the CRC big-endian.
            reflected = binascii.crc32((body + _PAD2).translate(_BIT_REVERSE)) ^ 0xFFFFFFFF
            out = body + reflected.to_bytes(4, "little").translate(_BIT_REVERSE)
            return out + CRLF if crlf else out
    xh, xl, yh, yl, zh, zl = _split_rates(rates_raw)
    _check_field("status", status, 0, 0xFF)
    _check_field("counter", counter, 0, 0xFF)
    _check_field("latency_us", latency_us, 0, 0xFFFF)
    body = _RATE_BODY.pack(RATE_DATAGRAM_ID, xh, xl, yh, yl, zh, zl, status, counter, latency_us)
    out = body + _CRC.pack(crc32(body))
    return out + CRLF if crlf else out


def encode_datagram(
    identifier: int,
    rates_raw: tuple[int, int, int],
    *,
    status: int = 0,
    counter: int = 0,
    latency_us: int = 0,
    middle: bytes | None = None,
    crlf: bool = False,
) -> bytes:
    """Encode any recognized datagram; the middle blocks are given as raw bytes.

    Parameters
    ----------
    identifier : a key of :data:`DATAGRAM_FORMATS`
    rates_raw, status, counter, latency_us, crlf : as :func:`encode_rate_datagram`
    middle : the bytes between gyro status and counter (acc, incl, temp, aux
        blocks), exactly ``DATAGRAM_FORMATS[identifier].middle_length`` of them;
        zeros when omitted

    Returns
    -------
    bytes

    Raises
    ------
    FrameError
        unrecognized identifier, wrong middle length or a value out of range
    """
    fmt = DATAGRAM_FORMATS.get(identifier)
    if fmt is None:
        raise FrameError(f"STIM300 datagram: identifier 0x{identifier:02X} is not recognized")
    if middle is None:
        middle = bytes(fmt.middle_length)
    if len(middle) != fmt.middle_length:
        raise FrameError(
            f"STIM300 datagram 0x{identifier:02X}: middle block of {len(middle)} bytes, "
            f"{fmt.middle_length} expected"
        )
    xh, xl, yh, yl, zh, zl = _split_rates(rates_raw)
    _check_field("status", status, 0, 0xFF)
    _check_field("counter", counter, 0, 0xFF)
    _check_field("latency_us", latency_us, 0, 0xFFFF)
    body = (
        _HEAD.pack(identifier, xh, xl, yh, yl, zh, zl, status)
        + middle
        + struct.pack(">BH", counter, latency_us)
    )
    out = body + _CRC.pack(crc32(body))
    return out + CRLF if crlf else out


def rate_raw_from_deg_s(rate_deg_s: float) -> int:
    """Quantize a rate in deg/s to the wire's signed 24-bit count (round half even).

    Raises
    ------
    FrameError
        the rate is not finite or outside the 24-bit range (about ±512 deg/s)
    """
    if not math.isfinite(rate_deg_s):
        raise FrameError(f"STIM300 datagram: rate {rate_deg_s!r} deg/s, a finite number expected")
    raw = round(rate_deg_s * RAW_PER_DEG_S)
    if not RATE_RAW_MIN <= raw <= RATE_RAW_MAX:
        raise FrameError(
            f"STIM300 datagram: rate {rate_deg_s!r} deg/s out of range, "
            f"{RATE_RAW_MIN / RAW_PER_DEG_S} .. {RATE_RAW_MAX / RAW_PER_DEG_S} deg/s expected"
        )
    return raw


def rate_raw_from_rad_s(rate_rad_s: float) -> int:
    """Quantize a rate in rad/s to the wire's signed 24-bit count.

    Raises
    ------
    FrameError
        the rate is not finite or outside the 24-bit range
    """
    return rate_raw_from_deg_s(math.degrees(rate_rad_s))


def encode_rate_datagram_deg_s(
    rates_deg_s: tuple[float, float, float],
    *,
    status: int = 0,
    counter: int = 0,
    latency_us: int = 0,
    crlf: bool = False,
) -> bytes:
    """Encode a rate datagram 0x90 from rates in deg/s (quantized to 2**-14 deg/s).

    Raises
    ------
    FrameError
        a rate or field out of range (the message names it)
    """
    if len(rates_deg_s) != 3:
        raise FrameError(f"STIM300 datagram: {len(rates_deg_s)} rates given, 3 (X, Y, Z) expected")
    x, y, z = (rate_raw_from_deg_s(r) for r in rates_deg_s)
    return encode_rate_datagram(
        (x, y, z), status=status, counter=counter, latency_us=latency_us, crlf=crlf
    )
