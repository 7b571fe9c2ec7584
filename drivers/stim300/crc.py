"""CRC-32/MPEG-2 as used by the STIM300 family.

Polynomial 0x04C11DB7, initial value 0xFFFFFFFF, no input or output
reflection, no final XOR. Python's :func:`binascii.crc32` computes a different
CRC (CRC-32/ISO-HDLC: reflected, final XOR), so it does not match as such.

Two implementations are kept:

* :func:`crc32_mpeg2_table` is the textbook table-driven (256-entry, MSB
  first) form, a byte at a time in Python;
* :func:`crc32_mpeg2` is the fast path used on the wire. CRC-32/MPEG-2 is the
  bit-mirror image of the reflected register of :func:`binascii.crc32`: with
  every input byte bit-reversed (``bytes.translate``), the reflected CRC with the
  same initial value, read back bit-reversed, is the non-reflected one. All of
  it runs in C, about ten times faster than the table in Python. The tests check
  that both agree with an independent bitwise reference.
"""

from __future__ import annotations

import binascii

__all__ = [
    "crc32",
    "crc32_mpeg2",
    "crc32_mpeg2_table",
    "crc_pad_length",
]

_POLY = 0x04C11DB7
_MASK = 0xFFFFFFFF

#: ``_BIT_REVERSE[b]`` is the byte ``b`` with its bit order reversed.
_BIT_REVERSE = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        reg = byte << 24
        for _ in range(8):
            reg = ((reg << 1) ^ _POLY) if reg & 0x80000000 else (reg << 1)
        table.append(reg & _MASK)
    return tuple(table)


_TABLE = _make_table()


def crc32_mpeg2_table(data: bytes | bytearray | memoryview) -> int:
    """CRC-32/MPEG-2 of ``data`` (no padding), table-driven in Python.

    Parameters
    ----------
    data : the bytes to check

    Returns
    -------
    int : the CRC, 0 .. 2**32 - 1 (check value over ``b"123456789"``: 0x0376E6E7)
    """
    reg = _MASK
    table = _TABLE
    for byte in bytes(data):
        reg = ((reg << 8) & _MASK) ^ table[(reg >> 24) ^ byte]
    return reg


def crc32_mpeg2(data: bytes | bytearray | memoryview) -> int:
    """CRC-32/MPEG-2 of ``data`` (no padding), computed in C.

    Parameters
    ----------
    data : the bytes to check

    Returns
    -------
    int : the CRC, 0 .. 2**32 - 1 (check value over ``b"123456789"``: 0x0376E6E7)
    """
    reflected = binascii.crc32(bytes(data).translate(_BIT_REVERSE)) ^ _MASK
    return int.from_bytes(reflected.to_bytes(4, "little").translate(_BIT_REVERSE), "big")


def crc_pad_length(n_bytes: int) -> int:
    """Zero dummy bytes the STIM300 appends to ``n_bytes`` before its CRC."""
    return -n_bytes % 4


def crc32(data: bytes | bytearray | memoryview) -> int:
    """The STIM300 datagram CRC over every byte before the CRC field.

    ``data`` is padded inside with zero dummy bytes to a multiple of 4 (two for
    the 14 bytes of a 0x90 datagram before its CRC), then CRC-32/MPEG-2 is
    computed, so the result can be checked against captures from real units.

    Parameters
    ----------
    data : the identifier and all fields up to (not including) the CRC

    Returns
    -------
    int : the CRC as sent big-endian in the datagram's last four bytes
    """
    raw = bytes(data)
    return crc32_mpeg2(raw + b"\x00" * crc_pad_length(len(raw)))


def _crc_ok_reflected(mirrored_payload: bytes | bytearray, mirrored_crc: bytes | bytearray) -> bool:
    """Check a CRC on already bit-mirrored bytes (payload includes padding)."""
    return (binascii.crc32(mirrored_payload) ^ _MASK) == int.from_bytes(mirrored_crc, "little")
