"""The bench bring-up check: what is on the bus, and can each axis be driven.

:func:`scan` uses the amplifier pair's own network (one reader per bus):

1. nodes: an SDO request for 0x1000 to every node id (canopen's
   ``NodeScanner``), and what answers or sends in ``listen_s``;
2. per node: device type, identity, supported modes, rated values, error
   register and the pre-defined error field 0x1003, NMT state (heartbeat, or
   a node-guarding answer), CiA 402 state (0x6041) and mode (0x6061);
3. per axis of the rig: the master's whole bring-up for the rig's cycle
   (NMT pre-operational, nothing enabled) - configurable, or the reason;
4. with ``current_check_A``: each axis enabled alone, that current reference
   commanded for ``check_cycles`` cycles, the actual current it reports
   compared with what was asked (K_a · i_ref), then disabled.

Reads nothing from files and prints nothing: the caller formats the report.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from drivers.cia402.bringup import DriveDictionary, mode_names
from drivers.cia402.codec import HEARTBEAT_COB_BASE, decode_state
from drivers.cia402.drive import Cia402Drive
from drivers.cia402.pair import CurrentAmplifierPair
from drivers.cia402.sdo import I8, U8, U16, U32
from drivers.errors import AmplifierError, BusError

__all__ = ["AxisCheck", "CurrentCheck", "NodeReport", "ScanReport", "scan"]

_NMT_NAMES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
#: The current check passes within this fraction of the commanded motor current.
CURRENT_CHECK_TOLERANCE = 0.05


@dataclass(frozen=True)
class CurrentCheck:
    """A small current command read back as actual current.

    Attributes
    ----------
    commanded_A : the motor current asked for (K_a · i_ref)
    actual_A : what the drive reports (0x6078 x 0x6075, or 0x6077 x 0x6076 / K_t), or None
    source : which object it came from
    ok : within :data:`CURRENT_CHECK_TOLERANCE`
    detail : why not, when not
    warning : why an agreement proves nothing, where it does not (see
        :func:`~drivers.cia402.scaling.unverified_current`), else ""
    """

    commanded_A: float
    actual_A: float | None
    source: str
    ok: bool
    detail: str = ""
    warning: str = ""


@dataclass(frozen=True)
class AxisCheck:
    """The master's bring-up of one axis for the rig's cycle."""

    axis: str
    configurable: bool
    detail: str
    current: CurrentCheck | None = None


@dataclass(frozen=True)
class NodeReport:
    """What one node on the bus is and says."""

    node_id: int
    device_type: int | None = None
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    serial: int | None = None
    supported_modes: int | None = None
    rated_current_mA: int | None = None
    rated_torque_mNm: int | None = None
    max_current_permille: int | None = None
    max_torque_permille: int | None = None
    nmt_state: str = "unknown"
    statusword: int | None = None
    cia402_state: str | None = None
    mode_display: int | None = None
    error_register: int | None = None
    error_history: tuple[int, ...] = ()
    axis: AxisCheck | None = None
    error: str = ""

    @property
    def modes(self) -> str:
        return "?" if self.supported_modes is None else mode_names(self.supported_modes)


@dataclass(frozen=True)
class ScanReport:
    """The whole scan: the nodes found and the rig's axes."""

    cycle_period_s: float
    nodes: list[NodeReport] = field(default_factory=list)
    missing_axes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every axis of the rig found and configurable (and its current check passed)."""
        axes = [n.axis for n in self.nodes if n.axis is not None]
        return not self.missing_axes and all(
            a.configurable and (a.current is None or a.current.ok) for a in axes
        )

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["ok"] = self.ok
        for node, report in zip(out["nodes"], self.nodes, strict=True):
            node["supported_modes_text"] = report.modes
        return out


def _find_nodes(pair: CurrentAmplifierPair, listen_s: float) -> list[int]:
    network = pair.network
    network.scanner.reset()
    with pair.sdo_phase():
        network.scanner.search()
        time.sleep(listen_s)
    return sorted(set(network.scanner.nodes))


def _nmt_state(pair: CurrentAmplifierPair, node_id: int, seen: dict[int, int], wait_s: float) -> str:
    if node_id not in seen:  # no heartbeat heard: ask by node guarding (harmless if unsupported)
        with pair.sdo_phase():
            pair.network.send_message(HEARTBEAT_COB_BASE + node_id, b"", remote=True)
            time.sleep(wait_s)
    state = seen.get(node_id)
    return "unknown (no heartbeat, no guarding answer)" if state is None else _NMT_NAMES.get(state, hex(state))


def _describe(
    pair: CurrentAmplifierPair, drive: Cia402Drive, seen: dict[int, int], wait_s: float
) -> NodeReport:
    nid = drive.node_id
    try:
        found: DriveDictionary = drive.discover()
        sw = drive.sdo_read_optional(0x6041, 0, U16)
        mode = drive.sdo_read_optional(0x6061, 0, I8)
        count = drive.sdo_read_optional(0x1003, 0, U8) or 0
        history = tuple(drive.sdo_read(0x1003, sub, U32) for sub in range(1, min(count, 8) + 1))
    except (AmplifierError, BusError) as exc:
        return NodeReport(nid, nmt_state=_nmt_state(pair, nid, seen, wait_s), error=str(exc))
    r = found.rated
    return NodeReport(
        node_id=nid,
        device_type=found.device_type,
        vendor_id=found.identity.vendor_id,
        product_code=found.identity.product_code,
        revision=found.identity.revision,
        serial=found.identity.serial,
        supported_modes=found.supported_modes,
        rated_current_mA=r.rated_current_mA,
        rated_torque_mNm=r.rated_torque_mNm,
        max_current_permille=r.max_current_permille,
        max_torque_permille=r.max_torque_permille,
        nmt_state=_nmt_state(pair, nid, seen, wait_s),
        statusword=sw,
        cia402_state=None if sw is None else decode_state(sw).value,
        mode_display=mode,
        error_register=found.error_register,
        error_history=history,
    )


def _current_check(
    pair: CurrentAmplifierPair,
    axis: str,
    current_A: float,
    cycles: int,
    between_cycles: Callable[[], None],
) -> CurrentCheck:
    """Enable both axes, command ``current_A`` on ``axis`` only, read back, disable."""
    drive: Cia402Drive = getattr(pair, axis)
    other = "el" if axis == "az" else "az"
    cfg = pair.config
    k_a = getattr(cfg, axis).K_a
    commanded = k_a * current_A
    try:
        pair.enable()
        for _ in range(cycles):
            start = time.monotonic()
            currents = {axis: current_A, other: 0.0}
            pair.send_currents(currents["az"], currents["el"])
            pair.receive()
            between_cycles()
            left = cfg.cycle_period_s - (time.monotonic() - start)
            if left > 0:
                time.sleep(left)
    except (AmplifierError, BusError) as exc:
        return CurrentCheck(commanded, None, "", False, str(exc))
    finally:
        pair.disable()
    found = drive.found
    scaling = drive.scaling
    if found is None or scaling is None:
        return CurrentCheck(commanded, None, "", False, "not configured")
    rated = found.rated
    if found.current_actual and rated.rated_current_mA:
        actual = drive.current_actual_permille * rated.rated_current_mA / 1e6
        source = "0x6078 current actual"
    elif found.torque_actual and rated.rated_torque_mNm:
        actual = drive.torque_actual_permille * rated.rated_torque_mNm / 1e6 / getattr(cfg, axis).K_t
        source = "0x6077 torque actual / K_t"
    else:
        return CurrentCheck(commanded, None, "", False, "the drive reports neither current nor torque actual")
    ok = abs(actual - commanded) <= CURRENT_CHECK_TOLERANCE * abs(commanded)
    detail = "" if ok else (
        f"the drive reports {actual:.4g} A for {commanded:.4g} A commanded "
        f"({100 * (actual / commanded - 1):+.1f} %)"
    )
    return CurrentCheck(commanded, actual, source, ok, detail, drive.current_unverified)


def scan(
    pair: CurrentAmplifierPair,
    *,
    listen_s: float = 0.3,
    current_check_A: float | None = None,
    check_cycles: int = 200,
    between_cycles: Callable[[], None] = lambda: None,
) -> ScanReport:
    """Scan the bus and check the rig's axes (see the module docstring).

    Parameters
    ----------
    pair : the rig's amplifier pair (its network is the one reader of the bus)
    listen_s : how long to collect answers and heartbeats
    current_check_A : a current reference [A] to command on each axis in turn
        (None: no current check; nothing is enabled)
    check_cycles : cycles of the current check
    between_cycles : called after each cycle of the current check (the
        caller keeps a gyro line drained, for example)

    Returns
    -------
    ScanReport

    Raises
    ------
    BusError
        The bus cannot be written at all.
    """
    seen: dict[int, int] = {}

    def on_nmt(can_id: int, data: bytearray, timestamp: float) -> None:
        if data:
            seen[can_id - HEARTBEAT_COB_BASE] = data[0] & 0x7F

    cfg = pair.config
    axes = {cfg.az.node_id: "az", cfg.el.node_id: "el"}
    for nid in range(1, 128):
        if nid != cfg.master_node_id:
            pair.network.subscribe(HEARTBEAT_COB_BASE + nid, on_nmt)
    try:
        nodes = _find_nodes(pair, listen_s)
        nodes = sorted(set(nodes) | set(seen))
        report = ScanReport(cfg.cycle_period_s)
        described = []
        for nid in nodes:  # every node as found, before the axes are configured
            axis = axes.get(nid)
            drive = getattr(pair, axis) if axis is not None else pair.probe(nid)
            described.append((axis, _describe(pair, drive, seen, listen_s / 3)))
            pair.forget(drive)
        pair.start_heartbeat()  # the drives watch the master from their configuration on
        for axis, node in described:
            if axis is not None and node.error:
                node = _replace_axis(node, AxisCheck(axis, False, node.error))
            elif axis is not None:
                node = _with_axis(node, pair, axis, current_check_A, check_cycles, between_cycles)
            report.nodes.append(node)
        report.missing_axes.extend(f"{a} (node {n})" for n, a in axes.items() if n not in nodes)
        return report
    finally:
        pair.stop_heartbeat()
        for nid in range(1, 128):
            if nid != cfg.master_node_id:
                pair.network.unsubscribe(HEARTBEAT_COB_BASE + nid, on_nmt)


def _with_axis(
    node: NodeReport,
    pair: CurrentAmplifierPair,
    axis: str,
    current_check_A: float | None,
    check_cycles: int,
    between_cycles: Callable[[], None],
) -> NodeReport:
    drive: Cia402Drive = getattr(pair, axis)
    try:
        drive.configure()
        check = AxisCheck(axis, True, "; ".join(drive.setup_notes[1:]))
    except (AmplifierError, BusError) as exc:
        check = AxisCheck(axis, False, str(exc))
    if check.configurable and current_check_A is not None:
        other = pair.el if axis == "az" else pair.az
        if other.scaling is None:
            try:
                other.configure()
            except (AmplifierError, BusError) as exc:
                check = AxisCheck(axis, True, check.detail, CurrentCheck(
                    0.0, None, "", False, f"the other axis cannot be configured: {exc}"
                ))  # fmt: skip
                return _replace_axis(node, check)
        check = AxisCheck(
            axis, True, check.detail, _current_check(pair, axis, current_check_A, check_cycles, between_cycles)
        )
    return _replace_axis(node, check)


def _replace_axis(node: NodeReport, check: AxisCheck) -> NodeReport:
    from dataclasses import replace

    return replace(node, axis=check)
