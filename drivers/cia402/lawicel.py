"""LAWICEL (SLCAN) frame commands: the one codec of the master and the emulated adapter.

A classic CAN frame is one ASCII command ended by CR::

    t iii l dd..       standard data frame (11-bit identifier, 3 hex digits)
    T iiiiiiii l dd..  extended data frame (29-bit identifier, 8 hex digits)
    r iii l            standard remote frame
    R iiiiiiii l       extended remote frame

``l`` is the length 0..8 and ``dd`` the data bytes as two upper-case hex
digits each; an adapter with time stamps switched on (``Z1``) appends four
hex digits of milliseconds to each frame it reports, which decoding accepts
and ignores. The same lines go both ways: the host sends them to transmit, the
adapter sends them for each frame received. Its other replies (CR alone for OK,
BEL for an error, ``z``/``Z`` after a transmission) are not frames.
"""

from __future__ import annotations

import binascii
from typing import NamedTuple

import can

__all__ = ["FRAME_COMMANDS", "Frame", "LawicelError", "decode", "encode", "encode_message", "identifier"]

#: the first byte of a frame command
FRAME_COMMANDS = frozenset(b"tTrR")
_TIME_STAMP_DIGITS = 4


class LawicelError(ValueError):
    """A line that is not a well-formed frame command."""


class Frame(NamedTuple):
    can_id: int
    extended: bool
    remote: bool
    dlc: int
    data: bytes


def encode(can_id: int, data: bytes = b"", *, extended: bool = False, remote: bool = False, dlc: int | None = None) -> bytes:
    """One frame as its command, CR included.

    Raises
    ------
    LawicelError
        An identifier out of its range, or more than 8 data bytes.
    """
    length = len(data) if dlc is None else dlc
    if not 0 <= can_id <= (0x1FFFFFFF if extended else 0x7FF):
        raise LawicelError(f"identifier 0x{can_id:X} out of range for a {'29' if extended else '11'}-bit frame")
    if not 0 <= length <= 8 or (not remote and length != len(data)):
        raise LawicelError(f"length {length} with {len(data)} data bytes (a classic frame has 0..8)")
    if extended:
        head = b"%s%08X%d" % (b"R" if remote else b"T", can_id, length)
    else:
        head = b"%s%03X%d" % (b"r" if remote else b"t", can_id, length)
    return head + (b"" if remote else binascii.b2a_hex(data).upper()) + b"\r"


def encode_message(msg: can.Message) -> bytes:
    """A python-can message as its command, CR included."""
    return encode(
        msg.arbitration_id,
        b"" if msg.is_remote_frame else bytes(msg.data),
        extended=msg.is_extended_id,
        remote=msg.is_remote_frame,
        dlc=msg.dlc,
    )


def identifier(line: bytes | bytearray) -> int:
    """The identifier of a frame command (without its CR), decoding nothing else:
    reception looks at it first and decodes only the frames it wants.

    Raises
    ------
    LawicelError
    """
    n_digits = 8 if line[:1] in (b"T", b"R") else 3
    try:
        return int(line[1 : 1 + n_digits], 16)
    except ValueError:
        raise LawicelError(f"no identifier in {bytes(line)!r}") from None


def decode(line: bytes | bytearray) -> Frame:
    """A frame command (without its CR).

    Raises
    ------
    LawicelError
        Naming what is wrong: not a frame command, a bad identifier or length,
        data digits that are not hex or do not match the length.
    """
    if not line or line[0] not in FRAME_COMMANDS:
        raise LawicelError(f"not a frame command: {bytes(line[:12])!r}")
    extended = line[0] in b"TR"
    remote = line[0] in b"rR"
    n_digits = 8 if extended else 3
    can_id = identifier(line)
    if len(line[1 : 1 + n_digits]) != n_digits:
        raise LawicelError(f"identifier of {n_digits} hex digits expected in {bytes(line)!r}")
    length_digit = line[1 + n_digits : 2 + n_digits]
    if len(length_digit) != 1 or not 0x30 <= length_digit[0] <= 0x38:
        raise LawicelError(f"length 0..8 expected in {bytes(line)!r}")
    dlc = length_digit[0] - 0x30
    digits = line[2 + n_digits :]
    n_data = 0 if remote else 2 * dlc
    if len(digits) not in (n_data, n_data + _TIME_STAMP_DIGITS):
        what = "a remote frame carries no data" if remote else f"{len(digits)} data digits for length {dlc}"
        raise LawicelError(f"{what} in {bytes(line)!r}")
    if remote:
        return Frame(can_id, extended, True, dlc, b"")
    try:
        data = binascii.a2b_hex(digits[:n_data])
    except (binascii.Error, ValueError):
        raise LawicelError(f"data digits that are not hex in {bytes(line)!r}") from None
    return Frame(can_id, extended, False, dlc, data)
