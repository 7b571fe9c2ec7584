"""Configuration of the CiA 402 current amplifiers (built by the rig's config layer)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from drivers.cia402.codec import TorqueBasis
from drivers.errors import AmplifierConfigError


@dataclass(frozen=True, slots=True)
class DriveAxisConfig:
    """One axis' drive.

    Attributes
    ----------
    node_id : CANopen node id, 1..127
    K_a : nominal amplifier gain [A/A] (paper Table 1: 2)
    K_t : nominal motor torque constant [Nm/A] (paper Table 1: 2.18)
    torque_basis : what one unit of target torque 0x6071 is on this drive
    vendor_A_per_unit : motor current [A] of one unit of 0x6071 (``VENDOR`` basis only)
    """

    node_id: int
    K_a: float = 2.0
    K_t: float = 2.18
    torque_basis: TorqueBasis = TorqueBasis.RATED_TORQUE
    vendor_A_per_unit: float = 0.0

    def __post_init__(self) -> None:
        """Check the basis.

        Raises
        ------
        AmplifierConfigError
            A vendor basis without a positive ``vendor_A_per_unit``, or a factor without it.
        """
        vendor = self.torque_basis is TorqueBasis.VENDOR
        ok = self.vendor_A_per_unit > 0 and math.isfinite(self.vendor_A_per_unit)
        if vendor and not ok:
            raise AmplifierConfigError(
                f"node {self.node_id}: torque_basis 'vendor' needs vendor_A_per_unit > 0, "
                f"got {self.vendor_A_per_unit}"
            )
        if not vendor and self.vendor_A_per_unit != 0.0:
            raise AmplifierConfigError(
                f"node {self.node_id}: vendor_A_per_unit = {self.vendor_A_per_unit} is used only "
                f"with torque_basis 'vendor' (got {self.torque_basis.value!r})"
            )


@dataclass(frozen=True, slots=True)
class AmplifierConfig:
    """Both axes' drives, the master and the timing of the CiA 402 link.

    Attributes
    ----------
    az, el : the two drives
    master_node_id : node id of the master's heartbeat (COB-ID 0x700 + id)
    cycle_period_s : SYNC period: written to 0x1006 in µs where the drive has
        it, and to 0x60C2 (value, index) where it has that
    master_heartbeat_period_s : period of the master's heartbeat (and of its
        node-guarding requests to drives without a heartbeat consumer)
    heartbeat_consumer_timeout_s : the drives' consumer time on the master
        (0x1016), or their life time (0x100C guard time x 0x100D factor)
    drive_heartbeat_period_s : the drives' heartbeat producer time (0x1017)
    command_timeout_s : the drives' RPDO1 deadline (event timer 0x1400:5), where
        they have one: no RPDO1 for this long and the drive reacts per 0x6007
        (set to "fault": the torque goes to zero); 0 = not set
    tpdo_every_n_sync : TPDO1 transmission type (one TPDO per N SYNCs), 1..240
    tpdo_timeout_s : the TPDO1-loss watchdog: how late a drive's TPDO1 may be
        after the SYNC that was due to bring it (the ``tpdo_every_n_sync``-th
        since the last one), in seconds, before the cyclic path raises
        (0 = never). Counted from that SYNC, it holds for every
        ``tpdo_every_n_sync``, and a cycle that stalls sends no SYNC, so a
        stall is not mistaken for a silent drive
    scaling_tolerance : largest relative difference allowed between 0x6076 and
        K_t·0x6075, and (doubled) between the actual current or torque a drive
        reports in the first cycles and the command
    actual_check_sync : SYNCs after enabling during which the reported actual
        current or torque is compared with the command
    follow_grace_sync : SYNCs after enabling that a drive may take to set
        statusword bit 12 ("target followed") in CST
    current_limit_A : the rig's clamp of each current reference i_ref [A]: a
        drive whose own limit (0x6072, 0x6073) cannot make K_a times it is
        refused at bring-up (inf: no check)
    sdo_timeout_s : time to wait for each SDO answer
    state_timeout_s : time to reach each state of the enable sequence
    state_poll_period_s : pause between statusword reads while waiting
    """

    az: DriveAxisConfig = field(default_factory=lambda: DriveAxisConfig(1))
    el: DriveAxisConfig = field(default_factory=lambda: DriveAxisConfig(2))
    master_node_id: int = 0x7F
    cycle_period_s: float = 0.0005
    master_heartbeat_period_s: float = 0.05
    heartbeat_consumer_timeout_s: float = 0.2
    drive_heartbeat_period_s: float = 0.1
    command_timeout_s: float = 0.05
    tpdo_every_n_sync: int = 10
    tpdo_timeout_s: float = 0.05
    scaling_tolerance: float = 0.02
    actual_check_sync: int = 4000
    follow_grace_sync: int = 50
    current_limit_A: float = math.inf
    sdo_timeout_s: float = 0.3
    state_timeout_s: float = 0.5
    state_poll_period_s: float = 0.002

    def __post_init__(self) -> None:
        """Check the ranges.

        Raises
        ------
        AmplifierConfigError
            Naming the field and its allowed range.
        """
        for name, node_id in (
            ("az.node_id", self.az.node_id),
            ("el.node_id", self.el.node_id),
            ("master_node_id", self.master_node_id),
        ):
            if not 1 <= node_id <= 127:
                raise AmplifierConfigError(f"{name} must be in 1..127, got {node_id}")
        ids = {self.az.node_id, self.el.node_id, self.master_node_id}
        if len(ids) != 3:
            raise AmplifierConfigError(
                "az.node_id, el.node_id and master_node_id must differ, got "
                f"{self.az.node_id}, {self.el.node_id}, {self.master_node_id}"
            )
        for name, value in (
            ("az.K_a", self.az.K_a), ("az.K_t", self.az.K_t),
            ("el.K_a", self.el.K_a), ("el.K_t", self.el.K_t),
            ("cycle_period_s", self.cycle_period_s),
            ("master_heartbeat_period_s", self.master_heartbeat_period_s),
            ("sdo_timeout_s", self.sdo_timeout_s),
            ("state_timeout_s", self.state_timeout_s),
            ("state_poll_period_s", self.state_poll_period_s),
        ):
            if not value > 0:
                raise AmplifierConfigError(f"{name} must be > 0, got {value}")
        if self.heartbeat_consumer_timeout_s < 0 or self.drive_heartbeat_period_s < 0:
            raise AmplifierConfigError("heartbeat times must be >= 0 (0 = off)")
        if 0 < self.heartbeat_consumer_timeout_s <= self.master_heartbeat_period_s:
            raise AmplifierConfigError(
                "heartbeat_consumer_timeout_s must exceed master_heartbeat_period_s, got "
                f"{self.heartbeat_consumer_timeout_s} <= {self.master_heartbeat_period_s}"
            )
        if not 0 <= self.command_timeout_s <= 65.535:
            raise AmplifierConfigError(
                f"command_timeout_s must be in 0..65.535 (0 = off), got {self.command_timeout_s}"
            )
        if 0 < self.command_timeout_s < 2 * self.cycle_period_s:
            raise AmplifierConfigError(
                f"command_timeout_s = {self.command_timeout_s} must be at least two cycles "
                f"({2 * self.cycle_period_s} s) or 0"
            )
        if not self.current_limit_A > 0:
            raise AmplifierConfigError(f"current_limit_A must be > 0 (inf: no check), got {self.current_limit_A}")
        if not 0 < self.scaling_tolerance < 0.5:
            raise AmplifierConfigError(
                f"scaling_tolerance must be in (0, 0.5), got {self.scaling_tolerance}"
            )
        if self.actual_check_sync < 0 or self.follow_grace_sync < 1:
            raise AmplifierConfigError(
                "actual_check_sync must be >= 0 and follow_grace_sync >= 1, got "
                f"{self.actual_check_sync}, {self.follow_grace_sync}"
            )
        if not 1 <= self.tpdo_every_n_sync <= 240:
            raise AmplifierConfigError(
                f"tpdo_every_n_sync must be in 1..240, got {self.tpdo_every_n_sync}"
            )
        if not (math.isfinite(self.tpdo_timeout_s) and self.tpdo_timeout_s >= 0):
            raise AmplifierConfigError(
                f"tpdo_timeout_s must be a finite number >= 0 (0 = off), got {self.tpdo_timeout_s}"
            )
