"""python-can's own slcan interface as the peer implementation of LAWICEL encoding."""

from __future__ import annotations

import can
from can.interfaces.slcan import slcanBus


class _Capture:
    """What python-can's slcanBus.send needs of its instance: the line it writes."""

    class _Port:
        write_timeout: float | None = None

    def __init__(self) -> None:
        self.serialPortOrig = self._Port()
        self.lines: list[str] = []

    def _write(self, string: str) -> None:
        self.lines.append(string)


def python_can_slcan(msg: can.Message) -> bytes:
    """python-can's LAWICEL encoding of ``msg`` (slcanBus.send, no port needed), CR included."""
    capture = _Capture()
    slcanBus.send(capture, msg)  # type: ignore[arg-type]
    return capture.lines[0].encode("ascii") + b"\r"
