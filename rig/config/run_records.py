"""What each run keeps beside its samples: the ``[records]`` section of the rig file."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from rig.config.schema import setting


class TraceFormat(enum.Enum):
    """File format of a run's CAN trace (python-can's writers)."""

    BLF = "blf"  # Vector's binary logging format: CANalyzer, python-can, asammdf read it
    ASC = "asc"  # Vector's ASCII log
    LOG = "log"  # candump -l text, for can-utils' canplayer
    OFF = "off"

    @property
    def suffix(self) -> str:
        return "." + self.value


@dataclass(frozen=True)
class RecordsSection:
    can_trace: TraceFormat = setting(
        TraceFormat.BLF,
        "CAN trace of each run (can-trace.<format> in its directory): 'blf', 'asc', 'log' (candump) or 'off'",
    )
    can_trace_ring_frames: int = setting(
        65536,
        "frames the trace holds between its writer's looks (every 50 ms); more are counted as dropped",
        ge=1024,
        le=1 << 24,
    )
