"""``gimbal-rig scan``: the bench bring-up check, as a table and as JSON.

Opens the rig the file describes (the built-in emulator, in its drive
profile, when the file names no gyro port), scans the bus with
:func:`drivers.cia402.scan.scan` and formats what it found.
"""

from __future__ import annotations

from typing import Any

from drivers.cia402.scan import NodeReport, ScanReport, scan
from rig.config.rigfile import RigConfig
from rig.session.hardware import open_rig
from rig.session.session import terminate_as_interrupt

__all__ = ["report_json", "report_lines", "scan_rig"]


def scan_rig(
    cfg: RigConfig, current_check_A: float | None = None, listen_s: float = 0.3
) -> tuple[ScanReport, str]:
    """Scan the rig's bus; (the report, where it ran).

    SIGTERM stops it like Ctrl-C, through the same disable: the current check
    enables drives, and the signal's default action would end the process
    with one enabled.

    Raises
    ------
    BusError, GyroPortError
        The bus or the gyro's port cannot be opened.
    KeyboardInterrupt
        Ctrl-C or SIGTERM (the drives disabled, the rig closed first).
    """
    with terminate_as_interrupt(), open_rig(cfg) as hw:
        report = scan(
            hw.amplifiers,
            listen_s=listen_s,
            current_check_A=current_check_A,
            between_cycles=hw.gyro.discard_input,
        )
        where = hw.description
    return report, where


def _hex(value: int | None, digits: int = 8) -> str:
    return "-" if value is None else f"0x{value:0{digits}X}"


def _num(value: int | None, unit: str) -> str:
    return "-" if value is None else f"{value} {unit}"


def _row(n: NodeReport) -> list[str]:
    state = "-" if n.statusword is None else f"{n.cia402_state} (0x{n.statusword:04X})"
    history = ", ".join(f"0x{code & 0xFFFF:04X}" for code in n.error_history) or "-"
    return [
        str(n.node_id), n.axis.axis if n.axis else "-", _hex(n.vendor_id), _hex(n.product_code),
        _hex(n.device_type), n.modes, _num(n.rated_current_mA, "mA"), _num(n.rated_torque_mNm, "mNm"),
        n.nmt_state, state, _hex(n.error_register, 2), history,
    ]  # fmt: skip


_HEADER = [
    "node", "axis", "vendor", "product", "device type", "modes", "I rated", "T rated",
    "NMT", "CiA 402 state", "error reg", "0x1003",
]  # fmt: skip


def report_lines(report: ScanReport, where: str) -> list[str]:
    """The readable table and one line per axis."""
    cycle_us = round(report.cycle_period_s * 1e6)
    lines = [f"scan of {where}, rig cycle {cycle_us} µs ({1 / report.cycle_period_s:g} Hz)"]
    rows = [_HEADER, *(_row(n) for n in report.nodes)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(_HEADER))]
    for r in rows:
        lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    if not report.nodes:
        lines.append("no node answered")
    for n in report.nodes:
        if n.error:
            lines.append(f"node {n.node_id}: {n.error}")
        if n.axis is None:
            continue
        a = n.axis
        verdict = "configurable" if a.configurable else "NOT configurable"
        lines.append(f"axis {a.axis} (node {n.node_id}): {verdict} for {cycle_us} µs: {a.detail}")
        c = a.current
        if c is not None:
            actual = "-" if c.actual_A is None else f"{c.actual_A:.4g} A ({c.source})"
            lines.append(
                f"  current check: {c.commanded_A:.4g} A commanded, actual {actual}: "
                + ("ok" if c.ok else f"FAILED: {c.detail}")
            )
            if c.warning:
                lines.append(f"  {c.warning}")
    for missing in report.missing_axes:
        lines.append(f"axis {missing}: not on the bus")
    lines.append("result: " + ("ok" if report.ok else "NOT ok"))
    return lines


def report_json(report: ScanReport, where: str) -> dict[str, Any]:
    """The report as JSON-ready data."""
    return {"rig": where, **report.as_dict()}
