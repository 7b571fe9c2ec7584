"""EMCY frames (CiA 301) and the error codes of CiA 301 / CiA 402: pure functions.

EMCY (COB-ID 0x80 + id), 8 bytes ``"<HB5s"``: error code (u16), error
register 0x1001 (u8), 5 vendor bytes.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from drivers.errors import FrameError

EMCY_STRUCT = struct.Struct("<HB5s")

# -------------------------------------------------------------------
#: Error codes of CiA 301 / CiA 402 (exact codes first, then classes).
EMCY_CODES: dict[int, str] = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2000: "current",
    0x2100: "current, device input side",
    0x2200: "current inside the device",
    0x2300: "current, device output side",
    0x2310: "continuous over-current",
    0x2320: "short circuit / earth leakage",
    0x2330: "earth leakage",
    0x2340: "short circuit",
    0x3000: "voltage",
    0x3100: "mains voltage",
    0x3200: "voltage inside the device",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x3300: "output voltage",
    0x4000: "temperature",
    0x4100: "ambient temperature",
    0x4200: "device temperature",
    0x4210: "excess ambient temperature",
    0x4310: "excess drive temperature",
    0x4320: "too low drive temperature",
    0x5000: "device hardware",
    0x5500: "data storage",
    0x5530: "flash memory error",
    0x6000: "device software",
    0x6100: "internal software",
    0x6200: "user software",
    0x6300: "data set",
    0x6320: "parameter error",
    0x7000: "additional modules",
    0x7100: "power",
    0x7300: "sensor",
    0x7500: "communication",
    0x8000: "monitoring",
    0x8100: "communication",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard error or heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8200: "protocol error",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8600: "positioning controller",
    0x8611: "following error",
    0x9000: "external error",
    0xF000: "additional functions",
    0xFF00: "device specific",
}


def emcy_text(error_code: int) -> str:
    """Readable text of an EMCY error code.

    Looks up the exact code, then its class (``code & 0xFF00``, then
    ``code & 0xF000``); ``0xFFxx`` is manufacturer specific.

    Parameters
    ----------
    error_code : u16 error code of the EMCY frame.

    Returns
    -------
    str
        For example ``"0x2310 continuous over-current"``.
    """
    text = EMCY_CODES.get(error_code)
    if text is None and error_code & 0xFF00 == 0xFF00:
        text = "manufacturer specific"
    if text is None:
        text = EMCY_CODES.get(error_code & 0xFF00)
    if text is None:
        text = EMCY_CODES.get(error_code & 0xF000, "unknown error code")
    return f"0x{error_code:04X} {text}"


class Emergency(NamedTuple):
    """A decoded EMCY frame."""

    error_code: int
    error_register: int
    vendor: bytes

    @property
    def is_reset(self) -> bool:
        """True for "error reset or no error" (code 0x00xx)."""
        return self.error_code & 0xFF00 == 0

    @property
    def text(self) -> str:
        """Readable text of the error code."""
        return emcy_text(self.error_code)

    @property
    def error_class(self) -> str:
        """The CiA 301 class of the code (``"current"``, ``"monitoring"``, ...)."""
        if self.error_code & 0xFF00 == 0xFF00:
            return "device specific"
        return EMCY_CODES.get(self.error_code & 0xF000, "unknown class")


def decode_emcy(data: bytes | bytearray) -> Emergency:
    """Decode an 8-byte EMCY frame.

    Raises
    ------
    FrameError
        If the frame is not 8 bytes long.
    """
    if len(data) != EMCY_STRUCT.size:
        raise FrameError(f"EMCY: expected {EMCY_STRUCT.size} bytes, got {len(data)}")
    code, register, vendor = EMCY_STRUCT.unpack(data)
    return Emergency(code, register, vendor)


def encode_emcy(error_code: int, error_register: int, vendor: bytes = b"") -> bytes:
    """Encode an EMCY frame (the emulator's side); vendor bytes are zero-padded.

    Raises
    ------
    struct.error
        If a field is out of range.
    """
    return EMCY_STRUCT.pack(error_code, error_register, vendor)
