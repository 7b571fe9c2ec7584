"""Gimbal plant models (paper §3).

The nominal model of one axis, from current reference to measured inertial
rate, is eq 11:

.. math::

    G(s) = \\frac{K_a K_t}{J s + B_v}
           \\cdot \\frac{w_g^2}{s^2 + 2 \\xi w_g s + w_g^2}
           \\cdot \\frac{(d^2/12) s^2 - (d/2) s + 1}{(d^2/12) s^2 + (d/2) s + 1}

(motor and load, rate gyro, second-order Padé approximation of the gyro
delay). The two-axis model of eq 16 puts one such axis on each diagonal entry;
the paper neglects the off-diagonal terms of a mass-balanced gimbal, and an
optional small cross-coupling gain is provided to study them.

The simplified model of eq 13–14 replaces the Padé factor by 1/(d s + 1); it
is the model the identification EKF uses (eq 15).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType

import control as ct
import numpy as np

AXIS_NAMES = ("az", "el")


@dataclass(frozen=True, slots=True)
class AxisParameters:
    """Physical parameters of one gimbal axis (paper Tables 1 and 2).

    No field has a default: the paper's values are :data:`AZIMUTH` and
    :data:`ELEVATION`, so that no axis silently takes another's.

    Attributes
    ----------
    amplifier_gain_A_per_A : K_a, motor current per unit current reference
    torque_constant_Nm_per_A : K_t
    inertia_kgm2 : J
    viscous_friction_Nms_per_rad : B_v
    gyro_natural_frequency_rad_s : w_g
    gyro_damping : xi of the gyro
    gyro_delay_s : d, the gyro's transport delay
    """

    amplifier_gain_A_per_A: float
    torque_constant_Nm_per_A: float
    inertia_kgm2: float
    viscous_friction_Nms_per_rad: float
    gyro_natural_frequency_rad_s: float
    gyro_damping: float
    gyro_delay_s: float


#: The paper's azimuth axis: Table 1 (shared by both axes) and Table 2.
#: The one declaration of the paper's gimbal: the rig file's defaults, the
#: emulator's truth and the design's defaults all refer to it.
AZIMUTH = AxisParameters(
    amplifier_gain_A_per_A=2.0,
    torque_constant_Nm_per_A=2.18,
    inertia_kgm2=0.1736,
    viscous_friction_Nms_per_rad=1.15,
    gyro_natural_frequency_rad_s=1646.0,
    gyro_damping=0.8,
    gyro_delay_s=4.5e-3,
)

#: The paper's elevation axis: Table 2's J and B_v, Table 1 as azimuth's.
ELEVATION = replace(AZIMUTH, inertia_kgm2=0.063, viscous_friction_Nms_per_rad=0.61)

#: Each axis' paper values by axis name.
PAPER_AXES: Mapping[str, AxisParameters] = MappingProxyType({"az": AZIMUTH, "el": ELEVATION})


def _tf(num: list[float], den: list[float]) -> ct.TransferFunction:
    return ct.tf(num, den)


def motor_tf(p: AxisParameters) -> ct.TransferFunction:
    """Motor and load, K_a K_t / (J s + B_v), the first factor of eq 11."""
    gain = p.amplifier_gain_A_per_A * p.torque_constant_Nm_per_A
    return _tf([gain], [p.inertia_kgm2, p.viscous_friction_Nms_per_rad])


def gyro_tf(p: AxisParameters) -> ct.TransferFunction:
    """Rate gyro dynamics w_g^2 / (s^2 + 2 xi w_g s + w_g^2), eq 11."""
    wg, xi = p.gyro_natural_frequency_rad_s, p.gyro_damping
    return _tf([wg**2], [1.0, 2.0 * xi * wg, wg**2])


def pade2_tf(delay_s: float) -> ct.TransferFunction:
    """Second-order Padé approximation of e^{-s d}, the last factor of eq 11."""
    d = delay_s
    return _tf([d**2 / 12.0, -d / 2.0, 1.0], [d**2 / 12.0, d / 2.0, 1.0])


def first_order_delay_tf(delay_s: float) -> ct.TransferFunction:
    """Low-pass 1/(d s + 1) that replaces the Padé factor at 4 Hz, eq 12."""
    return _tf([1.0], [delay_s, 1.0])


def _series_ss(*factors: ct.TransferFunction) -> ct.StateSpace:
    # Realize factor by factor: a product of well-scaled first/second-order
    # blocks is far better conditioned than the realization of the expanded
    # fifth-order polynomial (its coefficients span 1e-6 .. 1e7).
    sys = ct.ss(factors[0])
    for f in factors[1:]:
        sys = ct.ss(f) * sys
    return sys


def axis_plant(p: AxisParameters) -> ct.StateSpace:
    """Nominal model of one axis, eq 11, as a 5-state ``StateSpace``.

    Input: current reference [A]; output: measured inertial rate [rad/s].
    """
    return _series_ss(motor_tf(p), gyro_tf(p), pade2_tf(p.gyro_delay_s))


def axis_plant_simplified(p: AxisParameters) -> ct.StateSpace:
    """Simplified model of eq 13–14 (first-order lag instead of Padé).

    The state is ordered as eq 14: x = [gyro rate, its derivative,
    gimbal rate, delayed current], so that ``A`` is exactly the matrix of
    eq 14 (with K_t there standing for K_a K_t: the amplifier gain is kept).
    """
    wg, xi, d = p.gyro_natural_frequency_rad_s, p.gyro_damping, p.gyro_delay_s
    J, B = p.inertia_kgm2, p.viscous_friction_Nms_per_rad
    gain = p.amplifier_gain_A_per_A * p.torque_constant_Nm_per_A
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-(wg**2), -2.0 * xi * wg, wg**2, 0.0],
            [0.0, 0.0, -B / J, gain / J],
            [0.0, 0.0, 0.0, -1.0 / d],
        ]
    )
    Bm = np.array([[0.0], [0.0], [0.0], [1.0 / d]])
    C = np.array([[1.0, 0.0, 0.0, 0.0]])
    return ct.ss(A, Bm, C, np.zeros((1, 1)))


def two_axis_plant(
    az: AxisParameters, el: AxisParameters, cross_coupling: float = 0.0
) -> ct.StateSpace:
    """Two-axis nominal model of eq 16, 10 states.

    Parameters
    ----------
    az, el : parameters of the azimuth and elevation axes
    cross_coupling : gain c of the off-diagonal terms, G_12 = c G_11 and
        G_21 = c G_22 (a current on one axis leaks into the other axis'
        torque). The paper takes c = 0 for a mass-balanced gimbal.

    Returns
    -------
    StateSpace with inputs (i_az, i_el) [A] and outputs (w_az, w_el) [rad/s].
    """
    g = ct.append(axis_plant(az), axis_plant(el))
    if cross_coupling != 0.0:
        # The coupling acts on the torque: mixing the inputs with
        # [[1, c], [c, 1]] keeps the order at 10.
        mix = np.array([[1.0, cross_coupling], [cross_coupling, 1.0]])
        g = ct.ss(g.A, g.B @ mix, g.C, g.D @ mix)
    g.input_labels = ["i_az_A", "i_el_A"]
    g.output_labels = ["w_az_rad_s", "w_el_rad_s"]
    return g
