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
