r"""The axis models the EKF can estimate with: the paper's (eq 13–15) and two refinements.

One axis, from current reference u to measured rate y (eq 11): the current
goes through the gyro's delay d, drives the motor and load, whose rate the
gyro measures through its second-order dynamics,

.. math::

    u \xrightarrow{\ \text{delay } d\ } i
      \xrightarrow{\ J \dot\omega = K_a K_t i - B_v \omega - F_c \sigma(\omega)\ } \omega
      \xrightarrow{\ w_g^2 / (s^2 + 2 \xi w_g s + w_g^2)\ } y .

The delay is represented in one of three ways (:class:`DelayModel`):

- ``LAG``: the first-order lag :math:`1/(d s + 1)` of eq 12, one state x4,
  :math:`\dot x_4 = (u - x_4)/d`, :math:`i = x_4` (the paper's EKF, eq 15;
  the default);
- ``PADE2``: the second-order Padé factor of eq 11, two states,
  :math:`P(s) = 1 - \frac{12\,(sd)}{(sd)^2 + 6\,(sd) + 12}` realized as
  :math:`\dot z_1 = z_2/d`, :math:`\dot z_2 = (-12 z_1 - 6 z_2 + 12 u)/d`,
  :math:`i = u - z_2` (both states are of the order of u);
- ``SAMPLES``: the delay itself. The current reference is held over each
  sample, so with :math:`d = (m + f) T` (whole samples m, fraction
  :math:`0 \le f < 1`) the current over sample k is :math:`u_{k-m-1}` for the
  first :math:`f T` and :math:`u_{k-m}` for the rest: a known, piecewise
  constant input, no state at all. This is exact for a transport delay.

The optional Coulomb term :math:`F_c \sigma(\omega)` uses
:math:`\sigma(\omega) = \tanh(\omega / \varepsilon)`, a sign function smoothed
over :math:`\varepsilon` so that the Jacobian exists; :math:`F_c` is then
estimated with J and B_v.

The EKF state is ``[x1, x2, x3, <delay states>, theta]``: x1 the gyro's
rate, x2 its derivative, x3 = :math:`\omega` the gimbal's rate, and theta
the unknown parameters in one of two coordinate systems
(:class:`Parameterization`):

- ``PHYSICAL``: :math:`\theta = (J, B_v, F_c)`, eq 15 as printed (with
  ``LAG`` and no Coulomb term the state is exactly that of eq 15);
- ``INVERSE`` (the filter's default): :math:`\theta = (1/J, B_v/J, F_c/J)`,
  the same model written :math:`\dot\omega = \theta_1 K_a K_t i - \theta_2
  \omega - \theta_3 \sigma(\omega)`. The rate is linear in these, so the
  EKF's linearization is exact in the parameters: in eq 15's coordinates
  the rate goes as 1/J, and from a guess twice the truth the first updates
  throw J to its floor and shrink its covariance on the way (seconds to
  recover), while in these the estimate converges the same from 0.5× and
  2× guesses.

The structure the exact discretization uses (:mod:`identification.discretization`):
the delay block (upstream) and the gyro block (downstream) do not depend on
the estimate; only the motor's row does, through the two scalars
:math:`a = \partial \dot\omega / \partial \omega = -(B_v + F_c \sigma'(\omega))/J`
and :math:`1/J`.

Pure math: no I/O, no threads, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from controller.plant import AZIMUTH, AxisParameters
from identification.errors import IdentificationError

__all__ = [
    "AxisModel",
    "DelayModel",
    "ModelStructure",
    "Parameterization",
    "StateLayout",
    "continuous_jacobian",
    "continuous_state_derivative",
    "motor_current_A",
    "physical_parameters",
    "physical_values",
    "split_delay",
]


@dataclass(frozen=True, slots=True)
class AxisModel:
    """The known parameters of one axis (paper Table 1; defaults: :data:`controller.plant.AZIMUTH`'s).

    Attributes
    ----------
    amplifier_gain_A_per_A : K_a
    torque_constant_Nm_per_A : K_t
    gyro_natural_frequency_rad_s : w_g
    gyro_damping : xi
    gyro_delay_s : d: the time constant of the lag of eq 12, the delay of
        the Padé factor of eq 11, or the transport delay itself, depending on
        :class:`DelayModel`
    """

    amplifier_gain_A_per_A: float = AZIMUTH.amplifier_gain_A_per_A
    torque_constant_Nm_per_A: float = AZIMUTH.torque_constant_Nm_per_A
    gyro_natural_frequency_rad_s: float = AZIMUTH.gyro_natural_frequency_rad_s
    gyro_damping: float = AZIMUTH.gyro_damping
    gyro_delay_s: float = AZIMUTH.gyro_delay_s

    def __post_init__(self) -> None:
        for name in (
            "amplifier_gain_A_per_A",
            "torque_constant_Nm_per_A",
            "gyro_natural_frequency_rad_s",
            "gyro_damping",
            "gyro_delay_s",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise IdentificationError(f"AxisModel.{name} must be finite and > 0, got {value!r}")

    @property
    def gain_Nm_per_A(self) -> float:
        """K_a K_t: torque per unit current reference (eq 11)."""
        return self.amplifier_gain_A_per_A * self.torque_constant_Nm_per_A

    @classmethod
    def from_axis_parameters(cls, p: AxisParameters) -> AxisModel:
        """The known part of :class:`controller.plant.AxisParameters` (J and B_v are dropped)."""
        return cls(
            p.amplifier_gain_A_per_A,
            p.torque_constant_Nm_per_A,
            p.gyro_natural_frequency_rad_s,
            p.gyro_damping,
            p.gyro_delay_s,
        )


class DelayModel(Enum):
    """How the model represents the gyro delay d (see the module docstring)."""

    LAG = "lag"
    """The first-order lag of eq 12 (the paper's EKF, eq 15)."""
    PADE2 = "pade2"
    """The second-order Padé factor of eq 11."""
    SAMPLES = "samples"
    """The transport delay as whole samples plus a fraction of the held input (exact)."""


class Parameterization(Enum):
    """The coordinates of the unknown parameters in the EKF state (see the module docstring)."""

    INVERSE = "inverse"
    """theta = (1/J, B_v/J, F_c/J): the rate is linear in them."""
    PHYSICAL = "physical"
    """theta = (J, B_v, F_c): eq 15 as printed."""


@dataclass(frozen=True, slots=True)
class ModelStructure:
    """Which model the EKF estimates with.

    Attributes
    ----------
    delay : the delay representation (default: the paper's lag, eq 12)
    coulomb : estimate a Coulomb friction torque F_c with J and B_v
    coulomb_smoothing_rad_s : epsilon of sigma(w) = tanh(w / epsilon)
    """

    delay: DelayModel = DelayModel.LAG
    coulomb: bool = False
    coulomb_smoothing_rad_s: float = 2e-3

    def __post_init__(self) -> None:
        if not isinstance(self.delay, DelayModel):
            allowed = ", ".join(m.value for m in DelayModel)
            raise IdentificationError(f"ModelStructure.delay must be a DelayModel ({allowed}), got {self.delay!r}")
        eps = self.coulomb_smoothing_rad_s
        if not (math.isfinite(eps) and eps > 0.0):
            raise IdentificationError(f"ModelStructure.coulomb_smoothing_rad_s must be finite and > 0, got {eps!r}")

    @property
    def label(self) -> str:
        """A short name, e.g. ``lag`` or ``samples+coulomb``."""
        return self.delay.value + ("+coulomb" if self.coulomb else "")


@dataclass(frozen=True, slots=True)
class StateLayout:
    """Indices of the EKF state for a :class:`ModelStructure`.

    Attributes
    ----------
    n_delay : number of delay states (1 lag, 2 Padé, 0 samples)
    n_dynamic : m = 3 + n_delay, the states before the parameters
    n_states : n = m + 2 (+1 with the Coulomb term)
    inertia, viscous, coulomb : indices of the coordinates of J, B_v and F_c
        (coulomb = -1 if absent)
    """

    n_delay: int
    n_dynamic: int
    n_states: int
    inertia: int
    viscous: int
    coulomb: int

    @classmethod
    def of(cls, structure: ModelStructure) -> StateLayout:
        q = {DelayModel.LAG: 1, DelayModel.PADE2: 2, DelayModel.SAMPLES: 0}[structure.delay]
        m = 3 + q
        n = m + 2 + int(structure.coulomb)
        return cls(q, m, n, m, m + 1, m + 2 if structure.coulomb else -1)

    @property
    def parameters(self) -> slice:
        """The parameter coordinates theta of the state."""
        return slice(self.n_dynamic, self.n_states)


def split_delay(delay_s: float, sample_period_s: float) -> tuple[int, float]:
    """d = (m + f) T with integer m >= 0 and 0 <= f < 1 (within 1e-9 of an integer: f = 0)."""
    q = delay_s / sample_period_s
    m = round(q)
    if abs(q - m) < 1e-9:
        return int(m), 0.0
    m = math.floor(q)
    return int(m), q - m


def physical_values(theta: np.ndarray, parameterization: Parameterization) -> np.ndarray:
    """(J, B_v[, F_c]) from the coordinates theta, shape (p,) or (N, p)."""
    th = np.asarray(theta, dtype=float)
    if parameterization is Parameterization.PHYSICAL:
        return th.copy()
    values = th / th[..., :1]
    values[..., 0] = 1.0 / th[..., 0]
    return values


def physical_parameters(theta: np.ndarray, parameterization: Parameterization) -> tuple[np.ndarray, np.ndarray]:
    """(J, B_v[, F_c]) from the coordinates theta, and the Jacobian d(J, B_v[, F_c]) / d theta.

    Parameters
    ----------
    theta : the parameter coordinates, shape (p,) or (N, p) (rows: samples)
    parameterization : their meaning

    Returns
    -------
    values : shape of theta
    jacobian : shape (p, p) or (N, p, p); the first-order map of a covariance
        is ``jacobian @ P_theta @ jacobian.T``
    """
    th = np.asarray(theta, dtype=float)
    p = th.shape[-1]
    eye = np.broadcast_to(np.eye(p), (*th.shape[:-1], p, p))
    if parameterization is Parameterization.PHYSICAL:
        return th.copy(), eye.copy()
    inv_J = th[..., :1]
    values = physical_values(th, parameterization)
    G = eye / inv_J[..., None]  # d(theta_j / theta_0) / d theta_j = 1 / theta_0
    G[..., :, 0] = -values / inv_J  # d(theta_j / theta_0) / d theta_0 = -theta_j / theta_0^2
    G[..., 0, 0] = -1.0 / th[..., 0] ** 2
    return values, G


def motor_current_A(x: np.ndarray, u: float, structure: ModelStructure) -> float:
    """i, the current that drives the motor: x4 (lag), u - z2 (Padé), u itself (samples).

    For ``SAMPLES`` u must already be the delayed current.
    """
    if structure.delay is DelayModel.LAG:
        return float(x[3])
    if structure.delay is DelayModel.PADE2:
        return u - float(x[4])
    return u


def _inverse_coordinates(x: np.ndarray, lay: StateLayout, parameterization: Parameterization) -> tuple[float, float, float]:
    """(1/J, B_v/J, F_c/J) of the state, whatever its coordinates."""
    th = x[lay.parameters]
    if parameterization is Parameterization.INVERSE:
        return float(th[0]), float(th[1]), float(th[2]) if lay.coulomb >= 0 else 0.0
    J = float(th[0])
    J = J if J > 1e-12 else 1e-12  # a derivative on the way to a divergence stays finite
    return 1.0 / J, float(th[1]) / J, float(th[2]) / J if lay.coulomb >= 0 else 0.0


def continuous_state_derivative(
    x: np.ndarray, u: float, model: AxisModel, structure: ModelStructure, parameterization: Parameterization
) -> np.ndarray:
    r"""f(x, u) of the augmented model (eq 15 for ``LAG``, no Coulomb, ``PHYSICAL``).

    Parameters
    ----------
    x : the state ``[x1, x2, x3, <delay states>, theta]``
    u : the current reference entering the delay block (``LAG``, ``PADE2``)
        or, for ``SAMPLES``, the delayed current itself
    model : the known parameters
    structure : the model
    parameterization : the coordinates theta

    Returns
    -------
    numpy array of the state's shape (the parameters' derivatives are 0)
    """
    lay = StateLayout.of(structure)
    wg = model.gyro_natural_frequency_rad_s
    d = model.gyro_delay_s
    inv_J, b, c = _inverse_coordinates(x, lay, parameterization)
    w = float(x[2])
    out = np.zeros(lay.n_states)
    out[0] = x[1]
    out[1] = -wg * wg * x[0] - 2.0 * model.gyro_damping * wg * x[1] + wg * wg * w
    out[2] = inv_J * model.gain_Nm_per_A * motor_current_A(x, u, structure) - b * w
    if structure.coulomb:
        out[2] -= c * math.tanh(w / structure.coulomb_smoothing_rad_s)
    if structure.delay is DelayModel.LAG:
        out[3] = (u - x[3]) / d
    elif structure.delay is DelayModel.PADE2:
        out[3] = x[4] / d
        out[4] = (-12.0 * x[3] - 6.0 * x[4] + 12.0 * u) / d
    return out


def continuous_jacobian(
    x: np.ndarray, u: float, model: AxisModel, structure: ModelStructure, parameterization: Parameterization
) -> np.ndarray:
    r"""F = ∂f/∂x of :func:`continuous_state_derivative`.

    The motor's row (x3) is the only one that depends on the estimate. With
    :math:`\dot\omega = (K_a K_t i - B_v \omega - F_c \sigma(\omega))/J`:

    .. math::

        rac{\partial \dot\omega}{\partial \omega} = -rac{B_v + F_c \sigma'(\omega)}{J}, \quad
        rac{\partial \dot\omega}{\partial i} = rac{K_a K_t}{J},

    and for the parameters, ``PHYSICAL``:
    :math:`(-\dot\omega/J, -\omega/J, -\sigma(\omega)/J)`; ``INVERSE``:
    :math:`(K_a K_t i, -\omega, -\sigma(\omega))`. For ``PADE2`` and
    ``SAMPLES`` i depends on u through its feedthrough, so F does too.
    """
    lay = StateLayout.of(structure)
    n = lay.n_states
    wg = model.gyro_natural_frequency_rad_s
    d = model.gyro_delay_s
    K = model.gain_Nm_per_A
    inv_J, b, c = _inverse_coordinates(x, lay, parameterization)
    w = float(x[2])
    i = motor_current_A(x, u, structure)
    s = math.tanh(w / structure.coulomb_smoothing_rad_s) if structure.coulomb else 0.0
    ds = (1.0 - s * s) / structure.coulomb_smoothing_rad_s if structure.coulomb else 0.0
    F = np.zeros((n, n))
    F[0, 1] = 1.0
    F[1, 0] = -wg * wg
    F[1, 1] = -2.0 * model.gyro_damping * wg
    F[1, 2] = wg * wg
    F[2, 2] = -b - c * ds
    if parameterization is Parameterization.INVERSE:
        F[2, lay.inertia] = K * i
        F[2, lay.viscous] = -w
        if structure.coulomb:
            F[2, lay.coulomb] = -s
    else:
        F[2, lay.inertia] = -(inv_J * K * i - b * w - c * s) * inv_J
        F[2, lay.viscous] = -w * inv_J
        if structure.coulomb:
            F[2, lay.coulomb] = -s * inv_J
    if structure.delay is DelayModel.LAG:
        F[2, 3] = K * inv_J
        F[3, 3] = -1.0 / d
    elif structure.delay is DelayModel.PADE2:
        F[2, 4] = -K * inv_J
        F[3, 4] = 1.0 / d
        F[4, 3] = -12.0 / d
        F[4, 4] = -6.0 / d
    return F
