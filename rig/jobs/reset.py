"""``gimbal-rig reset``: each drive's error history, and a fault reset when the operator asks.

Opens the rig the file describes (locked, as a session is), reads each
axis' drive by SDO (:func:`drivers.cia402.recovery.read_errors`: statusword,
error register, 0x603F, 0x1003), asks ``decide`` which axes to reset, and
resets only those (:func:`drivers.cia402.recovery.reset_fault`: the
controlword's fault-reset edge and, with ``clear_history``, 0x1003 emptied).
Nothing is enabled and no heartbeat is sent; the drives stay disabled. No
command resets a drive on its own: ``run`` refuses a drive in fault and
names this command.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

from drivers.cia402.recovery import ErrorHistory, read_errors, reset_fault
from drivers.errors import AmplifierError, BusError
from rig.config.rigfile import RigConfig
from rig.session.hardware import open_rig

__all__ = ["DriveErrors", "ResetReport", "candidates", "inspect_and_reset", "report_lines"]


@dataclass(frozen=True)
class DriveErrors:
    """One axis' drive: what it said before, what was done, what it says after.

    Attributes
    ----------
    axis : "az" or "el"
    node_id : its node id
    before : its errors as found (None: it could not be read, see ``error``)
    after : its errors after the reset (None: not reset, or not readable after)
    reset : a reset was asked for
    error : what failed (reading, or the reset), one line
    """

    axis: str
    node_id: int
    before: ErrorHistory | None
    after: ErrorHistory | None = None
    reset: bool = False
    error: str = ""

    @property
    def name(self) -> str:
        return f"{self.axis} (node {self.node_id})"

    @property
    def in_fault(self) -> bool:
        """In fault as last read (or unreadable, which is no better)."""
        last = self.after if self.after is not None else self.before
        return last is None or last.in_fault


@dataclass
class ResetReport:
    """Both axes' drives, and where they were read."""

    where: str
    drives: list[DriveErrors] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No drive in fault (or unreadable) at the end, and nothing failed."""
        return all(not d.in_fault and not d.error for d in self.drives)


def candidates(drives: Sequence[DriveErrors], clear_history: bool) -> list[DriveErrors]:
    """The drives a reset would change: in fault, or (with ``clear_history``) with an error history."""
    return [
        d
        for d in drives
        if d.before is not None and (d.before.in_fault or (clear_history and bool(d.before.history)))
    ]


def inspect_and_reset(
    cfg: RigConfig,
    decide: Callable[[list[DriveErrors]], Sequence[str]],
    clear_history: bool = False,
) -> ResetReport:
    """Read both drives' errors, reset the axes ``decide`` names, read them again.

    Parameters
    ----------
    cfg : the rig
    decide : given what was read, the axes to reset (``[]``: none; the command
        line asks the operator, or takes ``--yes``); it runs while the rig
        is open and nothing is enabled
    clear_history : the reset also empties 0x1003

    Raises
    ------
    BusError, GyroPortError
        The rig cannot be opened.
    RigInUseError
        Another session holds it.
    """
    with open_rig(cfg) as hw:
        pair = hw.amplifiers
        report = ResetReport(hw.description)
        axes = {"az": pair.az, "el": pair.el}
        for axis, drive in axes.items():
            try:
                report.drives.append(DriveErrors(axis, drive.node_id, read_errors(drive)))
            except (AmplifierError, BusError) as exc:
                report.drives.append(DriveErrors(axis, drive.node_id, None, error=f"not read: {exc}"))
        chosen = set(decide(list(report.drives)))
        for i, d in enumerate(report.drives):
            if d.axis not in chosen or d.before is None:
                continue
            try:
                after = reset_fault(axes[d.axis], clear_history)
                report.drives[i] = replace(d, after=after, reset=True)
            except (AmplifierError, BusError) as exc:
                try:
                    after_failure: ErrorHistory | None = read_errors(axes[d.axis])
                except (AmplifierError, BusError):
                    after_failure = None
                report.drives[i] = replace(d, after=after_failure, reset=True, error=f"reset failed: {exc}")
    return report


def report_lines(report: ResetReport, before: bool = True, after: bool = True) -> list[str]:
    """The readable report: per drive, what it said before and after."""
    lines = []
    for d in report.drives:
        if before:
            if d.before is None:
                lines.append(f"{d.name}: {d.error}")
            else:
                lines.append(f"{d.name}:")
                lines.extend(f"  {line}" for line in d.before.lines())
        if after and d.reset:
            if d.after is not None:
                verdict = "still in fault" if d.after.in_fault else "reset"
                lines.append(f"{d.name} after the reset: {verdict}")
                lines.extend(f"  {line}" for line in d.after.lines())
            if d.error:
                lines.append(f"{d.name}: {d.error}")
    return lines
