"""Creating python-can buses from the rig file's (interface, channel, bitrate)."""

from __future__ import annotations

import socket
from typing import Any

import can

from drivers.errors import BusError


def open_bus(interface: str, channel: str, bitrate: int, **kwargs: Any) -> can.BusABC:
    """Open a python-can bus, never reading python-can's config files.

    Parameters
    ----------
    interface : python-can interface name (``"virtual"``, ``"socketcan"``,
        ``"slcan"``, ...)
    channel : interface channel (``"vcan0"``, ``"/dev/ttyACM0"``, ...)
    bitrate : bit rate [bit/s]
    **kwargs : passed to :class:`can.Bus` (for example ``receive_own_messages``)

    ``"slcan"`` opens :class:`drivers.cia402.slcan.SlcanBus` (python-can's
    slcan with an I/O path fit for the cycle); on a pseudo-terminal
    (``/dev/pts/N``, an emulator) it does not wait ``sleep_after_open`` for an
    adapter to boot.

    Returns
    -------
    can.BusABC

    Raises
    ------
    BusError
        If the interface is unknown or the bus cannot be opened; the message
        names the interface and channel.
    """
    try:
        if interface == "slcan":
            return _open_slcan(channel, bitrate, **kwargs)
        return can.Bus(
            interface=interface, channel=channel, bitrate=bitrate, ignore_config=True, **kwargs
        )
    except (can.CanError, OSError, ValueError, ImportError, TypeError, NotImplementedError) as exc:
        raise BusError(
            f"cannot open CAN bus interface={interface!r} channel={channel!r} "
            f"bitrate={bitrate}: {exc}"
        ) from exc


def _open_slcan(channel: str, bitrate: int, **kwargs: Any) -> can.BusABC:
    from drivers.cia402.slcan import PTY_SLEEP_AFTER_OPEN_S, SlcanBus

    if channel.startswith("/dev/pts/"):
        kwargs.setdefault("sleep_after_open", PTY_SLEEP_AFTER_OPEN_S)
    return SlcanBus(channel, bitrate=bitrate, **kwargs)


def socketcan_problem(channel: str) -> str | None:
    """Why a SocketCAN ``channel`` cannot be used on this machine, or None if it can.

    Checks what python-can's ``socketcan`` interface needs, without opening a
    bus: the protocol family (a kernel without CAN, a container, macOS) and
    the network interface (``vcan0`` not created).

    Parameters
    ----------
    channel : network interface name (``"vcan0"``, ``"can0"``)

    Returns
    -------
    str or None
        One line naming what is missing and how to get it, or None.
    """
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return "this system has no SocketCAN (no AF_CAN)"
    try:
        socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"the kernel has no SocketCAN: {exc.strerror or exc}"
    try:
        socket.if_nametoindex(channel)
    except OSError:
        return (
            f"no network interface {channel!r}; a virtual one: "
            f"ip link add dev {channel} type vcan && ip link set up {channel}"
        )
    return None
