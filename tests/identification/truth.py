"""Data for the identification tests from the emulator's truth model, not the EKF's.

The truth (:mod:`rig.emulator.plant`) has an exact transport delay on the
substep grid, the gyro's second-order dynamics, optional Coulomb friction
with sticking, and the gyro's noise and quantization: a STIM300-class gyro
is 0.15 deg/sqrt(h) of angle random walk (1.95e-3 rad/s per sample at 2 kHz)
plus the 0x90 datagram's LSB of 2^-14 deg/s.
"""

from __future__ import annotations

import numpy as np

from rig.emulator.plant import GYRO_LSB_DEG_S, AxisTruth, DiscreteTruth, GimbalTruth, Resonance

T_S = 1 / 2000
STIM300_ARW_DEG_SQRT_H = 0.15
STIM300_NOISE_STD_RAD_S = float(np.deg2rad(STIM300_ARW_DEG_SQRT_H / 60.0) / np.sqrt(T_S))


def sine(seconds: float, amplitude_A: float = 1.0, frequency_hz: float = 4.0) -> np.ndarray:
    """The identification excitation: u_k = A sin(2 pi f k T)."""
    t = np.arange(round(seconds / T_S)) * T_S
    return amplitude_A * np.sin(2 * np.pi * frequency_hz * t)


def measured_rates(
    u: np.ndarray,
    inertia_kgm2: float = 0.1736,
    viscous_friction_Nms_per_rad: float = 1.15,
    coulomb_Nm: float = 0.0,
    delay_s: float = 4.5e-3,
    arw_deg_sqrt_h: float = STIM300_ARW_DEG_SQRT_H,
    quantized: bool = True,
    resonance: Resonance | None = None,
    seed: int = 0,
) -> np.ndarray:
    """The gyro rate y_k before u_k acts (the EKF's convention), on azimuth."""
    axis = AxisTruth(
        inertia_kgm2=inertia_kgm2,
        viscous_friction_Nms_per_rad=viscous_friction_Nms_per_rad,
        delay_s=delay_s,
        coulomb_Nm=coulomb_Nm,
        resonance=resonance,
        gyro_arw_deg_sqrt_h=arw_deg_sqrt_h,
        gyro_quantization_deg_s=GYRO_LSB_DEG_S if quantized else None,
    )
    plant = DiscreteTruth(GimbalTruth(az=axis), T_S)
    stepper = plant.stepper()
    rng = np.random.default_rng(seed)
    y = np.empty(u.size)
    rate = 0.0
    for k in range(u.size):
        y[k] = rate
        noise = rng.standard_normal(2) * plant.noise_std_rad_s if arw_deg_sqrt_h > 0 else None
        rate, _ = stepper.step(float(u[k]), 0.0, noise)
    return y
