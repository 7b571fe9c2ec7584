"""What the loop does with each flag of the STIM300 gyro status byte.

The byte (0 = OK): bit 7 system integrity error, 6 start-up, 5 outside
operating conditions, 4 overload, 3 error in a measurement channel; bits
2/1/0 name the channel (Z/Y/X) that bits 3 and 4 concern. Each flag either
stops the loop (the flagged sample is not acted on) or is counted and acted
on; every row of the sample log keeps the byte either way.

An overload or a channel error that names only channels measuring neither
axis is counted, never stopped on: that channel's data are not used.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

__all__ = ["FLAGS", "GyroStatusPolicy"]

#: the status flags by name, in the rig file's ``[gyro.status]`` order
FLAGS: dict[str, int] = {
    "system_integrity": 0x80,
    "startup": 0x40,
    "outside_operating_conditions": 0x20,
    "overload": 0x10,
    "channel_error": 0x08,
}
_CHANNEL_BITS = 0x07
_CHANNEL_QUALIFIED = FLAGS["overload"] | FLAGS["channel_error"]
_TEXT = {
    "system_integrity": "system integrity error",
    "startup": "start-up",
    "outside_operating_conditions": "outside operating conditions",
    "overload": "overload",
    "channel_error": "channel error",
}


class GyroStatusPolicy:
    """The reaction to each status flag and the count of each.

    Parameters
    ----------
    stop : names of the flags (keys of :data:`FLAGS`) that stop the loop
    used_channels : the gyro channels (0 = X, 1 = Y, 2 = Z) that measure an axis

    Raises
    ------
    ValueError
        An unknown flag name or channel.
    """

    def __init__(self, stop: Iterable[str] = tuple(FLAGS), used_channels: Iterable[int] = (0, 1, 2)) -> None:
        stop = frozenset(stop)
        unknown = sorted(stop - set(FLAGS))
        if unknown:
            raise ValueError(f"unknown gyro status flag {unknown[0]!r}; known: {', '.join(FLAGS)}")
        used = 0
        for ch in used_channels:
            if ch not in (0, 1, 2):
                raise ValueError(f"gyro channel {ch!r} must be 0 (X), 1 (Y) or 2 (Z)")
            used |= 1 << ch
        self.stop_flags = stop
        self._stop_mask = sum(FLAGS[name] for name in stop)
        self._used = used
        self.counts: dict[str, int] = dict.fromkeys(FLAGS, 0)
        self.flagged_samples = 0

    def take(self, status: int) -> str | None:
        """Count a nonzero status byte; the reason to stop, or None to act on the sample."""
        self.flagged_samples += 1
        flags = status & ~_CHANNEL_BITS
        channels = status & _CHANNEL_BITS
        if channels and not flags & _CHANNEL_QUALIFIED:
            flags |= FLAGS["channel_error"]  # channel bits alone: an error in those channels
        for name, bit in FLAGS.items():
            if flags & bit:
                self.counts[name] += 1
        stopping = flags & self._stop_mask
        if stopping & _CHANNEL_QUALIFIED and channels and not channels & self._used:
            stopping &= ~_CHANNEL_QUALIFIED  # only channels no axis uses
        if not stopping:
            return None
        names = [_TEXT[name] for name, bit in FLAGS.items() if stopping & bit]
        where = f", channel {'/'.join(c for i, c in enumerate('XYZ') if channels >> i & 1)}" if channels else ""
        return f"gyro status 0x{status:02X} ({', '.join(names)}{where})"

    def summary(self) -> Mapping[str, object]:
        """What ``summary.json`` keeps: the flagged samples, per flag."""
        return {"flagged_samples": self.flagged_samples, **{k: v for k, v in self.counts.items() if v}}
