"""SDO and NMT access to one node through :mod:`canopen`, with the drivers' errors.

Every refused transfer becomes one :class:`~drivers.errors.AmplifierSdoAbortError`
that names the node, the object, the value written (for a download), the
CiA 301 abort code with its meaning, and a hint of what to change.
"""

from __future__ import annotations

import struct

import can
import canopen

from drivers.errors import AmplifierSdoAbortError, AmplifierTimeoutError, BusError

U8 = struct.Struct("<B")
I8 = struct.Struct("<b")
U16 = struct.Struct("<H")
I16 = struct.Struct("<h")
U32 = struct.Struct("<I")

#: Abort codes that mean "this object (or sub-index) is not in the dictionary".
ABSENT_CODES = frozenset({0x06020000, 0x06090011})

#: CiA 301 SDO abort codes (table 22) and what they mean.
ABORT_TEXT: dict[int, str] = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "command specifier not valid or unknown",
    0x05040005: "out of memory",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "the number and length of the objects to be mapped would exceed the PDO length",
    0x06040043: "general parameter incompatibility",
    0x06040047: "general internal incompatibility in the device",
    0x06060000: "access failed due to a hardware error",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06070012: "data type does not match, length of service parameter too high",
    0x06070013: "data type does not match, length of service parameter too low",
    0x06090011: "sub-index does not exist",
    0x06090030: "invalid value for parameter",
    0x06090031: "value of parameter written too high",
    0x06090032: "value of parameter written too low",
    0x06090036: "maximum value is less than minimum value",
    0x060A0023: "resource not available: SDO connection",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored to the application",
    0x08000021: "data cannot be transferred or stored to the application because of local control",
    0x08000022: "data cannot be transferred or stored to the application because of the present device state",
    0x08000023: "object dictionary dynamic generation fails or no object dictionary is present",
    0x08000024: "no data available",
}

# Hints for an object whatever the code, then for a code whatever the object.
_OBJECT_HINTS: dict[int, str] = {
    0x1005: "the SYNC COB-ID is fixed on this drive: it must already be 0x080",
    0x1006: "the drive refuses this communication cycle period",
    0x60C2: "the drive refuses this interpolation time period (its CST cycle)",
    0x6060: "the drive does not accept cyclic synchronous torque (mode 10)",
    0x1016: "the drive has no heartbeat consumer entry to set",
}
_CODE_HINTS: dict[int, str] = {
    0x06010002: "the object is read-only on this drive",
    0x06020000: "the drive has no such object",
    0x06090011: "the drive has no such sub-index",
    0x06040041: "the drive cannot map this object into a PDO",
    0x06040042: "the mapping is longer than 64 bits",
    0x08000022: "the drive's state forbids this write (PDO parameters need NMT pre-operational "
    "and the PDO disabled, mappings a count of 0)",
    0x06090030: "the value is outside what the drive accepts",
    0x06090031: "the value is too high for the drive",
    0x06090032: "the value is too low for the drive",
}


def abort_text(code: int) -> str:
    """``0x06090030 invalid value for parameter``: the code and its CiA 301 meaning."""
    return f"0x{code:08X} {ABORT_TEXT.get(code, 'vendor-specific abort code')}"


def abort_hint(index: int, subindex: int, code: int, value: int | None) -> str:
    """A hint for an abort of ``index``/``subindex`` (shared by the bring-up and ``scan``)."""
    if index in (0x1400, 0x1401, 0x1800, 0x1801) and subindex == 1 and value is not None:
        return (
            "the COB-ID was refused: the master keeps every bit the drive reported "
            "(bit 30 'no RTR' included) and toggles bit 31 only; check the drive's COB-ID rules"
        )
    if index in (0x1600, 0x1A00) and code in (0x06020000, 0x06040041, 0x06040042):
        return "a mapped object does not exist, cannot be mapped, or the mapping exceeds 64 bits"
    hint = _OBJECT_HINTS.get(index) or _CODE_HINTS.get(code)
    return hint or "see the drive's manual for this object"


def _describe(index: int, subindex: int) -> str:
    return f"0x{index:04X} sub {subindex}"


def sdo_write(
    node: canopen.RemoteNode,
    index: int,
    subindex: int,
    fmt: struct.Struct,
    value: int,
    timeout_s: float,
    hint: str | None = None,
) -> None:
    """Expedited SDO download of ``fmt.pack(value)``.

    Parameters
    ----------
    hint : what to say instead of the generic hint if the drive refuses

    Raises
    ------
    AmplifierTimeoutError
        No SDO answer within ``timeout_s`` (the node's ``sdo.RESPONSE_TIMEOUT``).
    AmplifierSdoAbortError
        The drive aborts the transfer (node, object, value, abort code, hint).
    BusError
        The request cannot be sent.
    """
    nid = int(node.id or 0)
    try:
        node.sdo.download(index, subindex, fmt.pack(value))
    except canopen.SdoCommunicationError as exc:
        raise AmplifierTimeoutError(
            f"node {nid}: no SDO answer writing {_describe(index, subindex)} "
            f"within {timeout_s} s ({exc})"
        ) from exc
    except canopen.SdoAbortedError as exc:
        code = int(exc.code)
        raise AmplifierSdoAbortError(
            f"node {nid}: writing {_describe(index, subindex)} = 0x{value:X} ({value}) refused, "
            f"abort {abort_text(code)}: {hint or abort_hint(index, subindex, code, value)}",
            node_id=nid, index=index, subindex=subindex, code=code, value=value,
        ) from exc
    except can.CanError as exc:
        raise BusError(f"node {nid}: SDO write failed on the bus: {exc}") from exc


def sdo_read(
    node: canopen.RemoteNode, index: int, subindex: int, fmt: struct.Struct, timeout_s: float
) -> int:
    """SDO upload decoded with ``fmt`` (extra bytes are ignored).

    Raises
    ------
    AmplifierTimeoutError
        No SDO answer within ``timeout_s``.
    AmplifierSdoAbortError
        The drive aborts the transfer, or the value is shorter than ``fmt``.
    BusError
        The request cannot be sent.
    """
    nid = int(node.id or 0)
    try:
        data = node.sdo.upload(index, subindex)
    except canopen.SdoCommunicationError as exc:
        raise AmplifierTimeoutError(
            f"node {nid}: no SDO answer reading {_describe(index, subindex)} "
            f"within {timeout_s} s ({exc})"
        ) from exc
    except canopen.SdoAbortedError as exc:
        code = int(exc.code)
        raise AmplifierSdoAbortError(
            f"node {nid}: reading {_describe(index, subindex)} refused, abort "
            f"{abort_text(code)}: {abort_hint(index, subindex, code, None)}",
            node_id=nid, index=index, subindex=subindex, code=code, value=None,
        ) from exc
    except can.CanError as exc:
        raise BusError(f"node {nid}: SDO read failed on the bus: {exc}") from exc
    if len(data) < fmt.size:
        raise AmplifierSdoAbortError(
            f"node {nid}: {_describe(index, subindex)} has {len(data)} bytes, "
            f"expected {fmt.size}",
            node_id=nid, index=index, subindex=subindex, code=0x06070013, value=None,
        )
    value: int = fmt.unpack_from(data)[0]
    return value


def sdo_read_optional(
    node: canopen.RemoteNode, index: int, subindex: int, fmt: struct.Struct, timeout_s: float
) -> int | None:
    """:func:`sdo_read`, but None when the drive says the object does not exist.

    Raises
    ------
    AmplifierTimeoutError, AmplifierSdoAbortError, BusError
        As :func:`sdo_read`, for any other outcome.
    """
    try:
        return sdo_read(node, index, subindex, fmt, timeout_s)
    except AmplifierSdoAbortError as exc:
        if exc.code in ABSENT_CODES:
            return None
        raise


def nmt_command(node: canopen.RemoteNode, state: str) -> None:
    """Send the NMT command that puts ``node`` in ``state`` ("OPERATIONAL", ...).

    Raises
    ------
    BusError
        The NMT frame cannot be sent.
    """
    try:
        node.nmt.state = state
    except can.CanError as exc:
        raise BusError(f"node {node.id}: NMT {state} not sent: {exc}") from exc
