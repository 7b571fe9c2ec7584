"""Creating python-can buses from the rig file's (interface, channel, bitrate)."""

from __future__ import annotations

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
        return can.Bus(
            interface=interface, channel=channel, bitrate=bitrate, ignore_config=True, **kwargs
        )
    except (can.CanError, OSError, ValueError, ImportError, TypeError, NotImplementedError) as exc:
        raise BusError(
            f"cannot open CAN bus interface={interface!r} channel={channel!r} "
            f"bitrate={bitrate}: {exc}"
        ) from exc
