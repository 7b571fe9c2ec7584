"""SDO and NMT access to one node through :mod:`canopen`, with the drivers' errors."""

from __future__ import annotations

import struct

import can
import canopen

from drivers.errors import AmplifierConfigError, AmplifierTimeoutError, BusError

U8 = struct.Struct("<B")
I8 = struct.Struct("<b")
U16 = struct.Struct("<H")
I16 = struct.Struct("<h")
U32 = struct.Struct("<I")


def sdo_write(
    node: canopen.RemoteNode,
    index: int,
    subindex: int,
    fmt: struct.Struct,
    value: int,
    timeout_s: float,
) -> None:
    """Expedited SDO download of ``fmt.pack(value)``.

    Raises
    ------
    AmplifierTimeoutError
        No SDO answer within ``timeout_s`` (the node's ``sdo.RESPONSE_TIMEOUT``).
    AmplifierConfigError
        The drive aborts the transfer.
    BusError
        The request cannot be sent.
    """
    nid = node.id
    try:
        node.sdo.download(index, subindex, fmt.pack(value))
    except canopen.SdoCommunicationError as exc:
        raise AmplifierTimeoutError(
            f"node {nid}: no SDO answer writing 0x{index:04X} sub {subindex} "
            f"within {timeout_s} s ({exc})"
        ) from exc
    except canopen.SdoAbortedError as exc:
        raise AmplifierConfigError(
            f"node {nid}: SDO write 0x{index:04X} sub {subindex} = 0x{value:X} refused: {exc}"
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
    AmplifierConfigError
        The drive aborts the transfer or the value is shorter than ``fmt``.
    BusError
        The request cannot be sent.
    """
    nid = node.id
    try:
        data = node.sdo.upload(index, subindex)
    except canopen.SdoCommunicationError as exc:
        raise AmplifierTimeoutError(
            f"node {nid}: no SDO answer reading 0x{index:04X} sub {subindex} "
            f"within {timeout_s} s ({exc})"
        ) from exc
    except canopen.SdoAbortedError as exc:
        raise AmplifierConfigError(
            f"node {nid}: SDO read 0x{index:04X} sub {subindex} refused: {exc}"
        ) from exc
    except can.CanError as exc:
        raise BusError(f"node {nid}: SDO read failed on the bus: {exc}") from exc
    if len(data) < fmt.size:
        raise AmplifierConfigError(
            f"node {nid}: 0x{index:04X} sub {subindex} has {len(data)} bytes, "
            f"expected {fmt.size}"
        )
    value: int = fmt.unpack_from(data)[0]
    return value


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
