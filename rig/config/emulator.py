"""The emulator's configuration from the rig file's [emulator] section."""

from __future__ import annotations

from dataclasses import replace

from rig.config.rigfile import EmulatedAxisSection, RigConfig
from rig.emulator.config import (
    CanEndpoint,
    DriveEmulation,
    EmulatorConfig,
    GyroEmulation,
    TimeMode,
    Wiring,
)
from rig.emulator.faults import parse_faults
from rig.emulator.plant import AxisTruth, BaseMotion, GimbalTruth, Resonance


def _axis_truth(a: EmulatedAxisSection) -> AxisTruth:
    return AxisTruth.of(
        a.parameters(),
        resonance=(
            Resonance(a.resonance_hz, a.resonance_damping, a.resonance_peak_gain) if a.resonance_hz > 0 else None
        ),
        coulomb_Nm=a.coulomb_friction_Nm,
        current_limit_A=a.motor_current_limit_A or None,
        amplifier_bandwidth_Hz=a.amplifier_bandwidth_hz or None,
        travel_limits_rad=(-a.travel_limit_rad, a.travel_limit_rad) if a.travel_limit_rad > 0 else None,
        gyro_bias_rad_s=a.gyro_bias_rad_s,
        gyro_arw_deg_sqrt_h=a.gyro_arw_deg_sqrt_h,
        gyro_quantization_deg_s=(1.0 / 2**14) if a.gyro_quantization else None,
    )


def _tones(a: EmulatedAxisSection) -> tuple[tuple[float, float, float], ...]:
    return tuple((f, amp, 0.0) for f, amp in zip(a.base_motion_frequencies_hz, a.base_motion_amplitudes_rad_s, strict=True))


def emulator_config(cfg: RigConfig) -> EmulatorConfig:
    """The emulator that stands in for the rig the file describes.

    The drives answer on the file's node ids and scale with its nominal
    K_a, K_t (the wire contract) on its [can] bus; the gyro maps channels as
    the file says.
    """
    e = cfg.emulator
    truth = GimbalTruth(
        az=_axis_truth(e.az),
        el=_axis_truth(e.el),
        coupling_az_from_el=e.coupling_az_from_el,
        coupling_el_from_az=e.coupling_el_from_az,
        base=BaseMotion(_tones(e.az), _tones(e.el)),
    )
    p = cfg.plant
    return EmulatorConfig(
        truth=truth,
        sample_rate_Hz=cfg.rig.sample_rate_hz,
        gyro_rate_Hz=e.gyro_sample_rate_hz or None,
        substeps=e.substeps,
        time_mode=TimeMode(e.time_mode),
        az=DriveEmulation(cfg.axes.az.node_id, p.amplifier_gain_A_per_A, p.torque_constant_Nm_per_A),
        el=DriveEmulation(cfg.axes.el.node_id, p.amplifier_gain_A_per_A, p.torque_constant_Nm_per_A),
        can=CanEndpoint(cfg.can.interface, cfg.can.channel, cfg.can.bitrate),
        master_node_id=cfg.can.master_node_id,
        gyro=GyroEmulation(mapping=cfg.gyro_mapping(), latency_us=e.gyro_latency_us),
        seed=e.seed,
        drive_profile=e.drive_profile,
        faults=parse_faults(e.faults),
        wiring=Wiring.named(e.wiring),
    )


def on_separate_emulator(cfg: RigConfig, can_interface: str, can_channel: str, gyro_port: str) -> RigConfig:
    """``cfg`` with its bus and gyro on a separate emulator's endpoints (``gimbal-rig emulate`` prints them)."""
    return replace(
        cfg,
        can=replace(cfg.can, interface=can_interface, channel=can_channel),
        gyro=replace(cfg.gyro, port=gyro_port),
        source=f"{cfg.source} on the emulator at {can_interface}:{can_channel}, gyro {gyro_port}",
    )
