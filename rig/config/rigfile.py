"""The rig file (TOML), loaded once into validated, frozen dataclasses.

The built-in default is the paper's gimbal: Tables 1 and 2 for the plant,
eq 18–22 for the weights, design 2 with rho = 1e-4, on the in-process
emulator. ``gimbal-rig init`` writes this file out, commented.
"""

from __future__ import annotations

import enum
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from controller.delay_aware import DesignMethod
from controller.design import DesignSpec
from controller.lqg_ltr import StateWeight
from controller.plant import AZIMUTH, PAPER_AXES, AxisParameters
from controller.weights import (
    AZIMUTH_UNCERTAINTY,
    ELEVATION_UNCERTAINTY,
    Design2Modification,
    SensitivityWeight,
    UncertaintyWeight,
    Weights,
)
from drivers.cia402.codec import TorqueBasis
from drivers.cia402.pair import WATCH_PERIOD_S
from drivers.stim300 import RATE_DATAGRAM_LENGTH, AxisMapping
from rig.config.acceptance import AcceptanceSection
from rig.config.busload import MAX_BUS_LOAD, bus_load
from rig.config.files import read_text_file
from rig.config.identification import IdentificationSection
from rig.config.run_records import RecordsSection
from rig.config.schema import build, section, setting, to_toml
from rig.emulator.config import Wiring
from rig.emulator.faults import parse_faults
from rig.emulator.profiles import PROFILES, profile_named
from rig.errors import ConfigError

if TYPE_CHECKING:
    import control as ct

    from controller.sampled_data import LoopDelay


@dataclass(frozen=True)
class LoopLimits:
    """The loop's limits, every watchdog in seconds (converted at the rig's sample rate)."""

    #: keys of earlier rig files and what replaced them (a clear error, not "unknown key")
    RENAMED: ClassVar[dict[str, str]] = {"max_lost_samples": "max_lost_s (the same limit in seconds: samples / sample_rate_hz)"}

    current_limit_A: float = setting(4.0, "clamp of each axis' current reference, A", gt=0.0, le=100.0)
    slew_limit_A_per_s: float = setting(
        20000.0, "slew-rate limit of each current reference, A/s", gt=0.0, le=1e7
    )
    max_saturation_s: float = setting(
        1.0, "safe stop when a current stays saturated longer than this, s", gt=0.0, le=3600.0
    )
    max_lost_s: float = setting(
        0.002,
        "safe stop when the gyro samples lost in a row span more than this, s (0: stop at the first lost sample)",
        ge=0.0,
        le=1.0,
    )
    gyro_timeout_s: float = setting(
        0.05,
        "safe stop when no gyro sample arrives for this long, s (at least 4 sample periods; in real time "
        "at most 255)",
        gt=0.0,
        le=60.0,
    )
    max_sample_age_s: float = setting(
        0.001,
        "a gyro sample older than this when the loop takes it is dropped, never acted on, s "
        "(the loop uses at least 2 sample periods)",
        gt=0.0,
        le=1.0,
    )
    max_stall_s: float = setting(
        0.1,
        "safe stop ('loop stalled') when the loop falls behind the gyro by more than this; "
        "shorter stalls drop the stale samples and resynchronize, s",
        gt=0.0,
        le=10.0,
    )

    def validate(self) -> None:
        if self.max_stall_s <= self.max_sample_age_s:
            raise ValueError(
                f"max_stall_s = {self.max_stall_s} must exceed max_sample_age_s = {self.max_sample_age_s}"
            )


class StatusReaction(enum.Enum):
    """What the loop does with a gyro sample whose status byte has a flag set."""

    STOP = "stop"  # safe stop at once; the flagged sample is not acted on
    WARN = "warn"  # act on it, count it (summary) and record it (every row has the status byte)


@dataclass(frozen=True)
class GyroStatusSection:
    """The reaction to each flag of the STIM300 status byte (recorded in every row either way).

    An overload or channel error whose channel bits (0-2) name only gyro
    channels that measure neither axis is counted, not stopped on.
    """

    system_integrity: StatusReaction = setting(StatusReaction.STOP, "bit 7, system integrity error")
    startup: StatusReaction = setting(StatusReaction.STOP, "bit 6, start-up: the data are not valid yet")
    outside_operating_conditions: StatusReaction = setting(
        StatusReaction.WARN, "bit 5, outside operating conditions (temperature, supply)"
    )
    overload: StatusReaction = setting(StatusReaction.STOP, "bit 4, a rate beyond the measurement range")
    channel_error: StatusReaction = setting(StatusReaction.STOP, "bit 3 (and bits 0-2), error in a measurement channel")


@dataclass(frozen=True)
class RigSection:
    sample_rate_hz: float = setting(
        2000.0, "gyro sample rate = control rate, Hz (STIM300: 125..2000)", ge=125.0, le=2000.0
    )
    limits: LoopLimits = section(LoopLimits, "safety limits of the control loop")

    @property
    def sample_time_s(self) -> float:
        return 1.0 / self.sample_rate_hz


@dataclass(frozen=True)
class PlantSection:
    """Table 1 (shared by both axes)."""

    amplifier_gain_A_per_A: float = setting(
        AZIMUTH.amplifier_gain_A_per_A, "current amplifier gain K_a, A/A", gt=0.0, le=1e3
    )
    torque_constant_Nm_per_A: float = setting(
        AZIMUTH.torque_constant_Nm_per_A, "motor torque constant K_t, Nm/A", gt=0.0, le=1e3
    )
    gyro_natural_frequency_rad_s: float = setting(
        AZIMUTH.gyro_natural_frequency_rad_s, "rate gyro natural frequency w_g, rad/s", ge=1.0, le=1e6
    )
    gyro_damping: float = setting(AZIMUTH.gyro_damping, "rate gyro damping xi", ge=1e-3, le=100.0)
    gyro_delay_s: float = setting(AZIMUTH.gyro_delay_s, "gyro delay d, s", gt=0.0, lt=0.1)
    cross_coupling: float = setting(
        0.0, "off-diagonal gain of eq 16 (0 for a mass-balanced gimbal)", ge=-0.5, le=0.5
    )


def inertia_setting(default: float, doc: str = "inertia J, kg m^2", *, required: bool = False) -> Any:
    """The inertia J of an axis, kg m^2, as every file states it (rig file, emulated truth, plant file)."""
    return setting(default, doc, ge=1e-6, le=1e4, required=required)


def viscous_friction_setting(
    default: float, doc: str = "viscous friction B_v, Nm/(rad/s)", *, required: bool = False
) -> Any:
    """The viscous friction B_v of an axis, Nm/(rad/s), as every file states it."""
    return setting(default, doc, ge=1e-6, le=1e4, required=required)


@dataclass(frozen=True)
class AxisSection:
    """Table 2 (one axis) and its drive (defaults: the azimuth's; :data:`AXIS_DEFAULTS` has each axis')."""

    inertia_kgm2: float = inertia_setting(AZIMUTH.inertia_kgm2, required=True)
    viscous_friction_Nms_per_rad: float = viscous_friction_setting(AZIMUTH.viscous_friction_Nms_per_rad, required=True)
    node_id: int = setting(1, "CANopen node id of this axis' current amplifier", ge=1, le=127)
    torque_basis: TorqueBasis = setting(
        TorqueBasis.RATED_TORQUE,
        "what one unit of target torque 0x6071 is on this axis' drive: 'rated_torque' (CiA 402: "
        "per-thousand of 0x6076), 'rated_current' (per-thousand of 0x6075) or 'vendor' (vendor_A_per_unit)",
    )
    vendor_A_per_unit: float = setting(
        0.0, "motor current of one unit of 0x6071, A (torque_basis 'vendor' only; 0 otherwise)", ge=0.0
    )

    def validate(self) -> None:
        vendor = self.torque_basis is TorqueBasis.VENDOR
        if vendor and not self.vendor_A_per_unit > 0.0:
            raise ValueError("torque_basis = 'vendor' needs vendor_A_per_unit > 0 (A of motor current per unit of 0x6071)")
        if not vendor and self.vendor_A_per_unit != 0.0:
            raise ValueError(
                f"vendor_A_per_unit = {self.vendor_A_per_unit} is used only with torque_basis = 'vendor' "
                f"(got {self.torque_basis.value!r})"
            )


#: Each axis' section when the rig file leaves it out, key by key: the
#: paper's J and B_v of that axis (:data:`controller.plant.PAPER_AXES`) and
#: distinct node ids.
AXIS_DEFAULTS: Mapping[str, AxisSection] = MappingProxyType(
    {
        name: AxisSection(
            inertia_kgm2=p.inertia_kgm2, viscous_friction_Nms_per_rad=p.viscous_friction_Nms_per_rad, node_id=node_id
        )
        for (name, p), node_id in zip(PAPER_AXES.items(), (1, 2), strict=True)
    }
)


@dataclass(frozen=True)
class AxesSection:
    az: AxisSection = section(lambda: AXIS_DEFAULTS["az"], "azimuth axis")  # type: ignore[arg-type]
    el: AxisSection = section(lambda: AXIS_DEFAULTS["el"], "elevation axis")  # type: ignore[arg-type]

    def validate(self) -> None:
        if self.az.node_id == self.el.node_id:
            raise ValueError(f"az.node_id and el.node_id must differ, both are {self.az.node_id}")


@dataclass(frozen=True)
class PerformanceWeightSection:
    """w_e of eq 18."""

    peak_M_s: float = setting(3.162, "sensitivity peak M_s", ge=1.0, le=100.0)
    epsilon: float = setting(0.01, "low-frequency sensitivity epsilon (1/dc gain)", ge=1e-6, lt=1.0)
    damping_xi: float = setting(0.5, "damping xi", ge=1e-3, le=100.0)
    bandwidth_hz: float = setting(10.0, "bandwidth w_b/2pi, Hz", ge=1e-3, le=1e4)


@dataclass(frozen=True)
class Design2Section:
    bandwidth_hz: float = setting(15.0, "design 2 shaping-weight bandwidth, Hz", ge=1e-3, le=1e4)
    dc_gain_factor: float = setting(2.5, "design 2 multiplies the weight's dc gain by this", ge=1e-3, le=1e3)


@dataclass(frozen=True)
class UncertaintySection:
    """w_1a and w_1e of eq 20–21, coefficients in descending powers of s."""

    azimuth_numerator: tuple[float, ...] = setting(AZIMUTH_UNCERTAINTY.numerator, "w_1a numerator")
    azimuth_denominator: tuple[float, ...] = setting(AZIMUTH_UNCERTAINTY.denominator, "w_1a denominator")
    elevation_numerator: tuple[float, ...] = setting(ELEVATION_UNCERTAINTY.numerator, "w_1e numerator")
    elevation_denominator: tuple[float, ...] = setting(
        ELEVATION_UNCERTAINTY.denominator, "w_1e denominator"
    )

    def validate(self) -> None:
        for axis in ("azimuth", "elevation"):
            num = getattr(self, f"{axis}_numerator")
            den = getattr(self, f"{axis}_denominator")
            for key, coefficients in ((f"{axis}_numerator", num), (f"{axis}_denominator", den)):
                if len(coefficients) > 20 or any(not abs(c) <= 1e15 for c in coefficients):
                    raise ValueError(f"{key} = {list(coefficients)} must have at most 20 coefficients within +-1e15")
            if len(den) < 1 or den[0] == 0.0:
                raise ValueError(f"{axis}_denominator = {list(den)} must have a nonzero leading coefficient")
            if len(num) > len(den):
                raise ValueError(f"{axis}_numerator = {list(num)} is improper (more coefficients than the denominator)")
            roots = np.roots(den)
            if np.any(roots.real >= 0.0):
                raise ValueError(
                    f"{axis}_denominator = {list(den)} is not stable (pole at {roots[np.argmax(roots.real)]:.4g}); "
                    "an uncertainty weight must be stable"
                )


@dataclass(frozen=True)
class DesignSection:
    design: int = setting(2, "LQG/LTR design of §5: 1 or 2", ge=1, le=2)
    rho: float = setting(1e-4, "LQ regulator weight, R = rho I", ge=1e-12, le=1e6)
    measurement_intensity: float = setting(1.0, "measurement noise intensity V (V = v I)", ge=1e-12, le=1e6)
    state_weight: StateWeight = setting(
        StateWeight.OUTPUT, "LQ state weight: 'output' (Q = C^T C) or 'identity' (Q = I)"
    )
    reduced_order: int = setting(12, "order of the balanced truncation", ge=1, le=14)
    method: DesignMethod = setting(
        DesignMethod.PAPER,
        "'paper' (continuous LQG/LTR, then Tustin), 'delay-aware' (discrete LQG/LTR on the held plant with "
        "the computation delay below, rho and V tuned) or 'pade-hold-delay' (a Pade of hold and delay, for comparison)",
    )
    computation_delay_samples: int = setting(
        1, "computation delay of the loop, whole samples (the sampled-data check; a delay-aware design's model)", ge=0, le=10
    )
    computation_delay_fraction: float = setting(
        0.0, "and a fraction of a sample on top: the measured latency gyro datagram -> SYNC over the period", ge=0.0, lt=1.0
    )
    tune: bool = setting(
        True, "delay-aware methods: tune rho and V, from the values above, for the lowest sampled-data RP peak"
    )
    prewarp_hz: float = setting(0.0, "Tustin prewarp frequency, Hz (0 = none)", ge=0.0, le=1e3)
    comparison_rates_hz: tuple[float, ...] = setting(
        (1000.0, 2000.0), "sample rates at which the report shows the discretization cost, Hz"
    )
    performance_weight: PerformanceWeightSection = section(
        PerformanceWeightSection, "performance weight w_e, eq 18"
    )
    design2: Design2Section = section(Design2Section, "design-2 modification of the shaping weight, §5.2")
    uncertainty: UncertaintySection = section(UncertaintySection, "uncertainty weights, eq 20-21")

    def validate(self) -> None:
        for rate in self.comparison_rates_hz:
            if not 1.0 <= rate <= 1e5:
                raise ValueError(f"comparison_rates_hz contains {rate!r}; rates must be 1..1e5 Hz")


@dataclass(frozen=True)
class CanSection:
    interface: str = setting("virtual", "python-can interface: virtual, socketcan, slcan, ...")
    channel: str = setting("gimbal-rig", "python-can channel (vcan0, /dev/ttyACM0, a virtual bus name)")
    bitrate: int = setting(1_000_000, "bit rate, bit/s", ge=10_000, le=1_000_000)
    master_node_id: int = setting(127, "node id of this master (its heartbeat COB-ID is 0x700 + id)", ge=1, le=127)
    heartbeat_period_s: float = setting(0.05, "master heartbeat period, s", gt=0.0, le=10.0)
    consumer_timeout_s: float = setting(
        0.2, "drives disable themselves when the master's heartbeat is silent this long, s", gt=0.0, le=60.0
    )
    tpdo_every_n_sync: int = setting(10, "drives report statusword and current every N SYNCs", ge=1, le=240)
    tpdo_timeout_s: float = setting(
        0.05,
        "safe stop when a drive's TPDO1 is this late after the SYNC that was due to bring it "
        "(every tpdo_every_n_sync-th), s; at least four cycles",
        gt=0.0,
        le=10.0,
    )
    state_timeout_s: float = setting(0.5, "time allowed for each CiA 402 state transition, s", gt=0.0, le=60.0)
    command_timeout_s: float = setting(
        0.05,
        "drives with an RPDO deadline (0x1400:5) take the torque away when no command arrives for this long, s "
        "(0 = not set; at least two cycles)",
        ge=0.0,
        le=65.535,
    )
    sdo_timeout_s: float = setting(0.3, "time allowed for each SDO answer during set-up and stop, s", gt=0.0, le=60.0)

    def validate(self) -> None:
        if self.consumer_timeout_s <= self.heartbeat_period_s:
            raise ValueError(
                f"consumer_timeout_s = {self.consumer_timeout_s} must exceed heartbeat_period_s = {self.heartbeat_period_s}"
            )


@dataclass(frozen=True)
class GyroSection:
    port: str = setting("", "serial device or pyserial URL of the gyro; empty = the built-in emulator")
    baudrate: int = setting(921600, "baud rate (2000 Hz needs 460800 or more)", ge=9600, le=16_000_000)
    azimuth_channel: str = setting("+Z", "gyro channel and sign that measure azimuth rate: +X, -X, +Y, -Y, +Z, -Z")
    elevation_channel: str = setting("+Y", "gyro channel and sign that measure elevation rate")
    low_latency: bool = setting(True, "ask the serial adapter for low-latency mode")
    status: GyroStatusSection = section(GyroStatusSection, "the loop's reaction to each flag of the gyro's status byte")

    def validate(self) -> None:
        allowed = {f"{s}{c}" for s in "+-" for c in "XYZ"}
        for key in ("azimuth_channel", "elevation_channel"):
            if getattr(self, key) not in allowed:
                raise ValueError(f"{key} = {getattr(self, key)!r} must be one of {sorted(allowed)}")
        if self.azimuth_channel[1] == self.elevation_channel[1]:
            raise ValueError("azimuth_channel and elevation_channel must be different gyro channels")


@dataclass(frozen=True)
class EmulatedAxisSection:
    """The truth of one axis (defaults: the paper's values, exact delay)."""

    amplifier_gain_A_per_A: float = setting(AZIMUTH.amplifier_gain_A_per_A, "truth K_a, A/A", gt=0.0, le=1e3)
    torque_constant_Nm_per_A: float = setting(AZIMUTH.torque_constant_Nm_per_A, "truth K_t, Nm/A", gt=0.0, le=1e3)
    inertia_kgm2: float = inertia_setting(AZIMUTH.inertia_kgm2, "truth inertia J, kg m^2")
    viscous_friction_Nms_per_rad: float = viscous_friction_setting(
        AZIMUTH.viscous_friction_Nms_per_rad, "truth viscous friction B_v, Nm/(rad/s)"
    )
    gyro_natural_frequency_rad_s: float = setting(
        AZIMUTH.gyro_natural_frequency_rad_s, "truth gyro natural frequency, rad/s", ge=1.0, le=1e6
    )
    gyro_damping: float = setting(AZIMUTH.gyro_damping, "truth gyro damping", ge=1e-3, le=100.0)
    delay_s: float = setting(AZIMUTH.gyro_delay_s, "truth transport delay (exact, not a Pade), s", ge=0.0, lt=0.1)
    resonance_hz: float = setting(0.0, "structural resonance frequency, Hz (0 = none)", ge=0.0, le=1e4)
    resonance_damping: float = setting(0.05, "structural resonance damping", ge=1e-4, le=100.0)
    resonance_peak_gain: float = setting(
        3.0, "resonance gain at its frequency (>1 peak, <1 notch)", ge=1e-3, le=1e3
    )
    coulomb_friction_Nm: float = setting(0.0, "Coulomb friction torque, Nm (0 = none)", ge=0.0, le=1e3)
    motor_current_limit_A: float = setting(0.0, "motor current saturation, A (0 = none)", ge=0.0, le=1e3)
    amplifier_bandwidth_hz: float = setting(
        0.0, "amplifier first-order bandwidth, Hz (0 = ideal)", ge=0.0, le=1e6
    )
    travel_limit_rad: float = setting(0.0, "symmetric travel limit of the angle, rad (0 = free)", ge=0.0, le=1e3)
    gyro_bias_rad_s: float = setting(0.0, "gyro bias, rad/s", ge=-100.0, le=100.0)
    gyro_arw_deg_sqrt_h: float = setting(
        0.0, "gyro angle random walk, deg/sqrt(h) (0 = no noise)", ge=0.0, le=1e4
    )
    gyro_quantization: bool = setting(True, "quantize the gyro output to 1/2^14 deg/s")
    base_motion_frequencies_hz: tuple[float, ...] = setting((), "base (platform) motion tones, Hz")
    base_motion_amplitudes_rad_s: tuple[float, ...] = setting((), "amplitude of each tone, rad/s")

    def parameters(self) -> AxisParameters:
        """The linear part of this truth as the plant's parameters (``delay_s`` as the gyro delay)."""
        return AxisParameters(
            self.amplifier_gain_A_per_A,
            self.torque_constant_Nm_per_A,
            self.inertia_kgm2,
            self.viscous_friction_Nms_per_rad,
            self.gyro_natural_frequency_rad_s,
            self.gyro_damping,
            self.delay_s,
        )

    def validate(self) -> None:
        if len(self.base_motion_frequencies_hz) != len(self.base_motion_amplitudes_rad_s):
            raise ValueError(
                f"base_motion_frequencies_hz ({len(self.base_motion_frequencies_hz)} values) and "
                f"base_motion_amplitudes_rad_s ({len(self.base_motion_amplitudes_rad_s)}) must have the same length"
            )
        for f in self.base_motion_frequencies_hz:
            if not 0.0 < f <= 1e4:
                raise ValueError(f"base_motion_frequencies_hz contains {f!r}; frequencies must be > 0 and <= 1e4 Hz")
        for a in self.base_motion_amplitudes_rad_s:
            if not abs(a) <= 100.0:
                raise ValueError(f"base_motion_amplitudes_rad_s contains {a!r}; amplitudes must be within +-100 rad/s")


#: Each axis' emulated truth when the rig file leaves it out, key by key:
#: the paper's axis (:data:`controller.plant.PAPER_AXES`), the delay exact.
EMULATED_AXIS_DEFAULTS: Mapping[str, EmulatedAxisSection] = MappingProxyType(
    {
        name: EmulatedAxisSection(
            amplifier_gain_A_per_A=p.amplifier_gain_A_per_A,
            torque_constant_Nm_per_A=p.torque_constant_Nm_per_A,
            inertia_kgm2=p.inertia_kgm2,
            viscous_friction_Nms_per_rad=p.viscous_friction_Nms_per_rad,
            gyro_natural_frequency_rad_s=p.gyro_natural_frequency_rad_s,
            gyro_damping=p.gyro_damping,
            delay_s=p.gyro_delay_s,
        )
        for name, p in PAPER_AXES.items()
    }
)


@dataclass(frozen=True)
class EmulatorSection:
    time_mode: str = setting("lockstep", "'lockstep' (one sample per SYNC) or 'realtime' (free-running)")
    substeps: int = setting(4, "internal model steps per gyro sample", ge=1, le=64)
    seed: int = setting(0, "seed of the gyro noise", ge=0)
    gyro_latency_us: int = setting(0, "value of the datagrams' latency field, us", ge=0, le=65535)
    gyro_sample_rate_hz: float = setting(
        0.0,
        "real time only: the rate the emulated gyro sends at, Hz, 125..2000 (0: [rig] sample_rate_hz); "
        "another rate rehearses a gyro set differently from the rig file",
        ge=0.0,
        le=2000.0,
    )
    coupling_az_from_el: float = setting(0.0, "fraction of the elevation torque acting on azimuth", ge=-0.5, le=0.5)
    coupling_el_from_az: float = setting(0.0, "fraction of the azimuth torque acting on elevation", ge=-0.5, le=0.5)
    faults: tuple[str, ...] = setting(
        (),
        "faults to inject, KIND[=VALUE]@SAMPLE or @SECONDSs after the first SYNC, e.g. 'gyro-status=0x80@1s'; "
        "kinds: gyro-corrupt, gyro-drop, gyro-stop, gyro-status, bus-silence, adapter-loss, stall, drive-fault, emcy",
    )
    az: EmulatedAxisSection = section(lambda: EMULATED_AXIS_DEFAULTS["az"], "truth of the azimuth axis")  # type: ignore[arg-type]
    el: EmulatedAxisSection = section(lambda: EMULATED_AXIS_DEFAULTS["el"], "truth of the elevation axis")  # type: ignore[arg-type]

    wiring: str = setting(
        "normal",
        "the drives to the motors: 'normal', 'az-reversed' or 'el-reversed' (that motor turns against its "
        "current), 'swapped' (the az node turns the el motor and vice versa): wiring mistakes, to rehearse them",
    )
    drive_profile: str = setting(
        "lenient",
        "the emulated drives: 'lenient' (the fast one of the loop tests) or a strict profile: "
        + ", ".join(repr(n) for n in PROFILES),
    )

    def validate(self) -> None:
        if self.time_mode not in ("lockstep", "realtime"):
            raise ValueError(f"time_mode = {self.time_mode!r} must be 'lockstep' or 'realtime'")
        if self.gyro_sample_rate_hz and self.gyro_sample_rate_hz < 125.0:
            raise ValueError(
                f"gyro_sample_rate_hz = {self.gyro_sample_rate_hz:g} must be 0 (the rig's rate) or 125..2000"
            )
        profile_named(self.drive_profile)  # ValueError naming the known profiles
        Wiring.named(self.wiring)  # ValueError naming the known wirings
        parse_faults(self.faults)  # ValueError names the fault and what is allowed


@dataclass(frozen=True)
class RigConfig:
    """The whole rig file."""

    rig: RigSection = section(RigSection, "sampling and safety")
    plant: PlantSection = section(PlantSection, "nominal plant, Table 1 and eq 16")
    axes: AxesSection = section(AxesSection, "per-axis parameters, Table 2")
    design: DesignSection = section(DesignSection, "controller design, §4-§7")
    can: CanSection = section(CanSection, "CAN bus of the current amplifiers")
    gyro: GyroSection = section(
        GyroSection,
        "rate gyro (STIM300 family), set to angular-rate output at [rig] sample_rate_hz: each session "
        "measures the rate it sends at and refuses another; the output unit is assumed, not read (docs/wire-contract.md)",
    )
    emulator: EmulatorSection = section(
        EmulatorSection, "the built-in plant emulator (used when [gyro] port is empty): the truth, not the nominal model"
    )
    identification: IdentificationSection = section(
        IdentificationSection, "the identification session: excitation, EKF model, convergence"
    )
    acceptance: AcceptanceSection = section(AcceptanceSection, "the acceptance test: method, limits, verdict policy, records")
    records: RecordsSection = section(RecordsSection, "what each run keeps beside its samples")
    source: str = field(default="built-in default", compare=False, metadata={"internal": True})

    def axis_parameters(self, axis: str) -> AxisParameters:
        a: AxisSection = getattr(self.axes, axis)
        p = self.plant
        return AxisParameters(
            p.amplifier_gain_A_per_A,
            p.torque_constant_Nm_per_A,
            a.inertia_kgm2,
            a.viscous_friction_Nms_per_rad,
            p.gyro_natural_frequency_rad_s,
            p.gyro_damping,
            p.gyro_delay_s,
        )

    def gyro_mapping(self) -> AxisMapping:
        """Which gyro channel (and sign) measures each axis."""
        return AxisMapping.from_strings(self.gyro.azimuth_channel, self.gyro.elevation_channel)

    def sampled_loop(self) -> tuple[ct.StateSpace, LoopDelay]:
        """The rig's plant (continuous, eq 11 per axis and the coupling) and the computation delay its loop has."""
        spec = self.design_spec()
        return spec.plant(), spec.loop_delay

    def design_spec(
        self, design: int | None = None, rho: float | None = None, method: DesignMethod | None = None
    ) -> DesignSpec:
        """The controller's design inputs, optionally with another design, rho or method."""
        d = self.design
        u = d.uncertainty
        weights = Weights(
            SensitivityWeight(
                d.performance_weight.peak_M_s,
                d.performance_weight.epsilon,
                d.performance_weight.damping_xi,
                d.performance_weight.bandwidth_hz,
            ),
            Design2Modification(d.design2.bandwidth_hz, d.design2.dc_gain_factor),
            UncertaintyWeight(u.azimuth_numerator, u.azimuth_denominator),
            UncertaintyWeight(u.elevation_numerator, u.elevation_denominator),
        )
        return DesignSpec(
            azimuth=self.axis_parameters("az"),
            elevation=self.axis_parameters("el"),
            cross_coupling=self.plant.cross_coupling,
            weights=weights,
            design=d.design if design is None else design,
            rho=d.rho if rho is None else rho,
            measurement_intensity=d.measurement_intensity,
            state_weight=d.state_weight,
            reduced_order=d.reduced_order,
            sample_rate_hz=self.rig.sample_rate_hz,
            computation_delay_samples=d.computation_delay_samples,
            prewarp_hz=d.prewarp_hz if d.prewarp_hz > 0.0 else None,
            comparison_rates_hz=d.comparison_rates_hz,
            method=d.method if method is None else method,
            computation_delay_fraction=d.computation_delay_fraction,
            tune=d.tune,
        )

    def validate(self) -> None:
        timeout = self.can.command_timeout_s
        if 0.0 < timeout < 2.0 * self.rig.sample_time_s:
            raise ValueError(
                f"[can] command_timeout_s = {timeout} must be at least two cycles ({2.0 * self.rig.sample_time_s:g} s) or 0"
            )
        tpdo_timeout = self.can.tpdo_timeout_s
        if tpdo_timeout < 4.0 * self.rig.sample_time_s:
            # below: a TPDO1 one or two cycles late (a SYNC lost on the bus, a
            # busy adapter) would stop the loop as a silent drive
            raise ValueError(
                f"[can] tpdo_timeout_s = {tpdo_timeout} must be at least four cycles "
                f"({4.0 * self.rig.sample_time_s:g} s at {self.rig.sample_rate_hz:g} Hz)"
            )
        nyquist = self.rig.sample_rate_hz / 2.0
        if self.design.prewarp_hz >= nyquist:
            raise ValueError(
                f"[design] prewarp_hz = {self.design.prewarp_hz} must be below the Nyquist frequency {nyquist:g} Hz"
            )
        if not math.isfinite(self.rig.sample_time_s):
            raise ValueError("[rig] sample_rate_hz must be finite")
        step, limit = self.acceptance.current_step_A, self.rig.limits.current_limit_A
        if step > 0.01 * limit:
            # the stability check allows two steps of it: more would hide an oscillation of percents of the limit
            raise ValueError(
                f"[acceptance] current_step_A = {step:g} is out of range: must be >= 0 and <= {0.01 * limit:g} "
                f"(1 % of [rig.limits] current_limit_A = {limit:g})"
            )
        T = self.rig.sample_time_s
        lim = self.rig.limits
        rate = self.rig.sample_rate_hz
        if lim.gyro_timeout_s < 4 * T:
            # a sample a little late would stop the loop
            raise ValueError(
                f"[rig.limits] gyro_timeout_s = {lim.gyro_timeout_s} must be at least 4 sample periods "
                f"at {rate:g} Hz ({4 * T:.6g} s)"
            )
        if lim.max_stall_s <= 2 * T:
            raise ValueError(
                f"[rig.limits] max_stall_s = {lim.max_stall_s} must exceed two sample periods ({2 * T:.6g} s at {rate:g} Hz)"
            )
        c = self.can
        ride_through_s = c.consumer_timeout_s - c.heartbeat_period_s - WATCH_PERIOD_S
        if lim.max_stall_s >= ride_through_s:
            # the cycle sends the master heartbeat: a stall this long is the drives'
            # heartbeat loss (EMCY 0x8130) before the loop can name it a stall
            raise ValueError(
                f"[rig.limits] max_stall_s = {lim.max_stall_s} must be below [can] consumer_timeout_s - "
                f"heartbeat_period_s - {WATCH_PERIOD_S * 1e3:g} ms = {ride_through_s:.6g} s, the longest stall the "
                "drives' heartbeat watch lets pass (raise consumer_timeout_s to ride a longer one through)"
            )
        ids = {"[axes.az] node_id": self.axes.az.node_id, "[axes.el] node_id": self.axes.el.node_id}
        for key, node_id in ids.items():
            if node_id == self.can.master_node_id:
                raise ValueError(
                    f"[can] master_node_id = {self.can.master_node_id} is also {key}: the master needs its own node id"
                )
        line_bits_per_s = 10 * RATE_DATAGRAM_LENGTH * rate  # 8N1: ten bits a byte
        if line_bits_per_s > self.gyro.baudrate:
            raise ValueError(
                f"[gyro] baudrate = {self.gyro.baudrate} cannot carry {rate:g} datagrams/s of {RATE_DATAGRAM_LENGTH} "
                f"bytes ({line_bits_per_s:.0f} bit/s needed)"
            )
        load = self.bus_load()
        if load > MAX_BUS_LOAD:
            c = self.can
            raise ValueError(
                f"[can] bitrate = {c.bitrate} is too low for the cycle: SYNC, two RPDO1 and a TPDO1 every "
                f"{c.tpdo_every_n_sync} SYNCs at {rate:g} Hz take {load:.0%} of the bus at worst-case stuffing "
                f"(at most {MAX_BUS_LOAD:.0%}); raise the bitrate, lower the sample rate or raise tpdo_every_n_sync"
            )

    def bus_load(self) -> float:
        """Fraction of the CAN bus the cyclic traffic takes at worst (see :mod:`rig.config.busload`)."""
        c = self.can
        return bus_load(self.rig.sample_rate_hz, c.bitrate, c.tpdo_every_n_sync, c.heartbeat_period_s)


DEFAULT = RigConfig()


def check_real_time_limits(cfg: RigConfig) -> None:
    """The limits that only a free-running gyro needs (a lockstep emulator
    loses no sample: its next waits for the master's SYNC).

    Raises
    ------
    ConfigError
        gyro_timeout_s beyond 255 sample periods: a silence of 256 samples or
        more aliases in the datagram's u8 counter, and the lost samples it
        hides would not be counted.
    """
    T = cfg.rig.sample_time_s
    timeout = cfg.rig.limits.gyro_timeout_s
    if timeout > 255 * T:
        raise ConfigError(
            f"{cfg.source}: [rig.limits] gyro_timeout_s = {timeout} must be at most 255 sample periods in real time "
            f"at {cfg.rig.sample_rate_hz:g} Hz ({255 * T:.6g} s; a lockstep emulator allows up to 60 s)"
        )


def load_config(path: Path | None) -> RigConfig:
    """Load and validate a rig file; ``None`` gives the built-in default.

    Raises
    ------
    ConfigError
        One clear error naming the file, the key, the value and what is
        allowed.
    """
    if path is None:
        return DEFAULT
    where = f"rig file {path}"
    text = read_text_file(Path(path), where)
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{where}: not valid TOML here (nested too deeply)") from None
    cfg = build(RigConfig, table, where)
    return _with_source(cfg, str(path))


def _with_source(cfg: RigConfig, source: str) -> RigConfig:
    from dataclasses import replace

    return replace(cfg, source=source)


def default_config_text() -> str:
    """The commented rig file ``gimbal-rig init`` writes."""
    header = (
        "# gimbal-rig rig file. Every key is optional: a missing key takes the\n"
        "# built-in default shown here (the paper's gimbal, Tables 1-2, eq 17-22).\n"
    )
    return header.replace("Every key is optional", "Every key but the [required] ones is optional") + to_toml(DEFAULT)


def with_sample_rate(cfg: RigConfig, rate_hz: float) -> RigConfig:
    """``cfg`` at another sample rate (``design --rate``), validated as a rig file's key.

    Raises
    ------
    ConfigError
        If the rate is out of the rig file's range or leaves the prewarp
        frequency above Nyquist.
    """
    table = tomllib.loads(to_toml(cfg))
    table.setdefault("rig", {})["sample_rate_hz"] = rate_hz
    out = build(RigConfig, table, f"--rate {rate_hz:g}")
    return _with_source(out, f"{cfg.source} at {rate_hz:g} Hz")
