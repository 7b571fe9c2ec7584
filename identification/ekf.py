r"""Continuous-discrete extended Kalman filter for J and B_v of one axis (paper §3).

The model is the simplified axis of eq 13, the chain of eq 11 with the gyro's
transport delay replaced by the first-order lag of eq 12,

.. math::

    G(s) \approx \frac{K_a K_t}{J s + B_v}
                 \cdot \frac{w_g^2}{s^2 + 2 \xi w_g s + w_g^2}
                 \cdot \frac{1}{d s + 1},                              \qquad (13)

augmented with the two unknown parameters as constant states (eq 15):

.. math::

    \dot x = f(x, u) =
    \begin{bmatrix}
        x_2 \\
        -w_g^2 x_1 - 2 \xi w_g x_2 + w_g^2 x_3 \\
        (-x_6 x_3 + K_a K_t x_4) / x_5 \\
        (-x_4 + u) / d \\
        0 \\
        0
    \end{bmatrix} + w(t), \qquad y_k = x_1(t_k) + v_k,                 \qquad (15)

with x1 the gyro's rate, x2 its derivative, x3 the gimbal's rate, x4 the
delayed current, x5 = J and x6 = B_v; u is the current reference, w(t) white
process noise of intensity Q_c and v_k white measurement noise of variance R.

.. note::

    Eq 15 as printed writes :math:`K_t x_4 / x_5`; the gain from current
    reference to torque in eq 11 is :math:`K_a K_t` (the amplifier's gain
    :math:`K_a` = 2 A/A multiplies the reference). This module uses
    :math:`K_a K_t`, as :func:`controller.plant.axis_plant_simplified` does for
    the matrix of eq 14; with :math:`K_t` alone the estimates of J and B_v
    would come out :math:`K_a` times too small.

Time update (between samples, u held over the sample period T): the state and
the covariance follow

.. math::

    \dot{\hat x} = f(\hat x, u), \qquad
    \dot P = F(\hat x) P + P F(\hat x)^T + Q_c,

integrated together with the classical fourth-order Runge-Kutta method on
``substeps`` equal steps per sample, with the analytic Jacobian
:math:`F = \partial f / \partial x` (:func:`jacobian`).

Measurement update (at each sample): the discrete EKF update with
:math:`H = [1, 0, 0, 0, 0, 0]` and variance R, done by filterpy's
:class:`~filterpy.kalman.ExtendedKalmanFilter` (Joseph form).

Pure math: no I/O, no threads, no clocks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from controller.plant import AxisParameters
from identification.errors import IdentificationError

__all__ = [
    "N_STATES",
    "AxisModel",
    "EkfTuning",
    "IdentificationResult",
    "ParameterEKF",
    "identify_axis",
    "jacobian",
    "state_derivative",
]

N_STATES = 6
_J, _B = 4, 5  # indices of x5 = J and x6 = B_v
_H = np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])


@dataclass(frozen=True, slots=True)
class AxisModel:
    """The known parameters of one axis (paper Table 1).

    Attributes
    ----------
    amplifier_gain_A_per_A : K_a
    torque_constant_Nm_per_A : K_t
    gyro_natural_frequency_rad_s : w_g
    gyro_damping : xi
    gyro_delay_s : d, the time constant of the lag of eq 12
    """

    amplifier_gain_A_per_A: float = 2.0
    torque_constant_Nm_per_A: float = 2.18
    gyro_natural_frequency_rad_s: float = 1646.0
    gyro_damping: float = 0.8
    gyro_delay_s: float = 4.5e-3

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


@dataclass(frozen=True, slots=True)
class EkfTuning:
    """Noise model and initial uncertainty of the filter.

    Attributes
    ----------
    measurement_std_rad_s : sqrt(R), the gyro's white noise per sample
        (a STIM300 at 2 kHz: about 2e-3 rad/s)
    initial_inertia_std_fraction : sqrt(P0[J, J]) as a fraction of the initial J
    initial_friction_std_fraction : sqrt(P0[B_v, B_v]) as a fraction of the initial B_v
    initial_rate_std_rad_s : sqrt(P0) of x1 and x3
    initial_rate_derivative_std_rad_s2 : sqrt(P0) of x2
    initial_current_std_A : sqrt(P0) of x4
    rate_noise_intensity : Q_c of x1 and x3, (rad/s)^2 / s
    rate_derivative_noise_intensity : Q_c of x2, (rad/s^2)^2 / s
    current_noise_intensity : Q_c of x4, A^2 / s
    inertia_noise_intensity : Q_c of J, (kg m^2)^2 / s (0: J constant, eq 15)
    friction_noise_intensity : Q_c of B_v, (Nm s/rad)^2 / s (0: B_v constant, eq 15)
    substeps : Runge-Kutta steps per sample in the time update
    parameter_bounds_fraction : (low, high); after each measurement update J
        and B_v are projected onto [low, high] times their initial guesses
    """

    measurement_std_rad_s: float = 2e-3
    initial_inertia_std_fraction: float = 1.0
    initial_friction_std_fraction: float = 1.0
    initial_rate_std_rad_s: float = 1e-2
    initial_rate_derivative_std_rad_s2: float = 1.0
    initial_current_std_A: float = 1e-2
    rate_noise_intensity: float = 1e-6
    rate_derivative_noise_intensity: float = 1e-6
    current_noise_intensity: float = 1e-8
    inertia_noise_intensity: float = 0.0
    friction_noise_intensity: float = 0.0
    substeps: int = 4
    parameter_bounds_fraction: tuple[float, float] = (0.1, 10.0)

    def __post_init__(self) -> None:
        for name in (
            "measurement_std_rad_s",
            "initial_inertia_std_fraction",
            "initial_friction_std_fraction",
            "initial_rate_std_rad_s",
            "initial_rate_derivative_std_rad_s2",
            "initial_current_std_A",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise IdentificationError(f"EkfTuning.{name} must be finite and > 0, got {value!r}")
        for name in (
            "rate_noise_intensity",
            "rate_derivative_noise_intensity",
            "current_noise_intensity",
            "inertia_noise_intensity",
            "friction_noise_intensity",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise IdentificationError(f"EkfTuning.{name} must be finite and >= 0, got {value!r}")
        if self.substeps < 1:
            raise IdentificationError(f"EkfTuning.substeps must be >= 1, got {self.substeps!r}")
        low, high = self.parameter_bounds_fraction
        if not (0.0 < low < 1.0 < high and np.isfinite(high)):
            raise IdentificationError(
                f"EkfTuning.parameter_bounds_fraction must satisfy 0 < low < 1 < high, got {self.parameter_bounds_fraction!r}"
            )

    def process_noise_intensity(self) -> np.ndarray:
        """Q_c, the diagonal 6 x 6 intensity of w(t) in eq 15."""
        return np.diag(
            [
                self.rate_noise_intensity,
                self.rate_derivative_noise_intensity,
                self.rate_noise_intensity,
                self.current_noise_intensity,
                self.inertia_noise_intensity,
                self.friction_noise_intensity,
            ]
        )


def _positive_inertia(x5: float) -> float:
    # J is in a denominator; an estimate that strays through zero would blow
    # the model up. A floor far below any real gimbal keeps f finite.
    return x5 if x5 > 1e-9 else 1e-9


def state_derivative(x: np.ndarray, current_ref_A: float, model: AxisModel) -> np.ndarray:
    r"""f(x, u) of eq 15.

    Parameters
    ----------
    x : the augmented state [x1 .. x6] (gyro rate, its derivative, gimbal rate,
        delayed current, J, B_v)
    current_ref_A : u, the current reference
    model : the known parameters (K_a K_t is the torque gain, see the module note)

    Returns
    -------
    numpy array of shape (6,)
    """
    wg = model.gyro_natural_frequency_rad_s
    J = _positive_inertia(float(x[_J]))
    return np.array(
        [
            x[1],
            -wg * wg * x[0] - 2.0 * model.gyro_damping * wg * x[1] + wg * wg * x[2],
            (-x[_B] * x[2] + model.gain_Nm_per_A * x[3]) / J,
            (current_ref_A - x[3]) / model.gyro_delay_s,
            0.0,
            0.0,
        ]
    )


def jacobian(x: np.ndarray, model: AxisModel) -> np.ndarray:
    r"""The analytic Jacobian :math:`F = \partial f / \partial x` of eq 15.

    .. math::

        F = \begin{bmatrix}
            0 & 1 & 0 & 0 & 0 & 0 \\
            -w_g^2 & -2 \xi w_g & w_g^2 & 0 & 0 & 0 \\
            0 & 0 & -x_6/x_5 & K_a K_t / x_5
              & (x_6 x_3 - K_a K_t x_4)/x_5^2 & -x_3/x_5 \\
            0 & 0 & 0 & -1/d & 0 & 0 \\
            0 & 0 & 0 & 0 & 0 & 0 \\
            0 & 0 & 0 & 0 & 0 & 0
        \end{bmatrix}

    (u does not enter F: f is affine in u).
    """
    F = np.zeros((N_STATES, N_STATES))
    _fill_jacobian(F, x, model)
    return F


def _fill_jacobian(F: np.ndarray, x: np.ndarray, model: AxisModel) -> None:
    """Write the x-dependent row 3 and the constant rows of F in place."""
    wg = model.gyro_natural_frequency_rad_s
    K = model.gain_Nm_per_A
    J = _positive_inertia(float(x[_J]))
    F[0, 1] = 1.0
    F[1, 0] = -wg * wg
    F[1, 1] = -2.0 * model.gyro_damping * wg
    F[1, 2] = wg * wg
    F[2, 2] = -x[_B] / J
    F[2, 3] = K / J
    F[2, 4] = (x[_B] * x[2] - K * x[3]) / (J * J)
    F[2, 5] = -x[2] / J
    F[3, 3] = -1.0 / model.gyro_delay_s


@dataclass(frozen=True)
class IdentificationResult:
    """The estimates of J and B_v along the data, and at its end.

    Attributes
    ----------
    time_s : the time of each sample (k T), shape (N,)
    inertia_kgm2, inertia_std_kgm2 : estimate of J and sqrt(P[J, J]) after
        the measurement update of each sample
    viscous_friction_Nms_per_rad, viscous_friction_std_Nms_per_rad : the same for B_v
    innovation_rad_s : y_k minus the predicted x1, per sample
    sample_period_s : T
    """

    time_s: np.ndarray
    inertia_kgm2: np.ndarray
    inertia_std_kgm2: np.ndarray
    viscous_friction_Nms_per_rad: np.ndarray
    viscous_friction_std_Nms_per_rad: np.ndarray
    innovation_rad_s: np.ndarray
    sample_period_s: float

    @property
    def final_inertia_kgm2(self) -> float:
        """J at the last sample."""
        return float(self.inertia_kgm2[-1])

    @property
    def final_inertia_std_kgm2(self) -> float:
        """sqrt(P[J, J]) at the last sample."""
        return float(self.inertia_std_kgm2[-1])

    @property
    def final_viscous_friction_Nms_per_rad(self) -> float:
        """B_v at the last sample."""
        return float(self.viscous_friction_Nms_per_rad[-1])

    @property
    def final_viscous_friction_std_Nms_per_rad(self) -> float:
        """sqrt(P[B_v, B_v]) at the last sample."""
        return float(self.viscous_friction_std_Nms_per_rad[-1])


class ParameterEKF:
    r"""The CD-EKF of §3 on the augmented model of eq 15, one sample at a time.

    Call :meth:`update` with the measured rate of sample k, then
    :meth:`predict` with the current reference held from sample k to k+1
    (:meth:`step` does both).

    Parameters
    ----------
    model : the known parameters of the axis (Table 1)
    sample_period_s : T, the time between two gyro samples
    initial_inertia_kgm2, initial_viscous_friction_Nms_per_rad : the initial
        guesses of J and B_v (> 0)
    tuning : noise intensities, initial covariance, integration steps
    initial_rate_rad_s : the rate at the first sample (x1 = x3 = this, x2 = 0)
    initial_current_A : the delayed current x4 at the first sample

    Raises
    ------
    IdentificationError
        If a guess or the sample period is not finite and > 0.
    """

    def __init__(
        self,
        model: AxisModel,
        sample_period_s: float,
        initial_inertia_kgm2: float,
        initial_viscous_friction_Nms_per_rad: float,
        tuning: EkfTuning | None = None,
        initial_rate_rad_s: float = 0.0,
        initial_current_A: float = 0.0,
    ) -> None:
        tuning = EkfTuning() if tuning is None else tuning
        for name, value in (
            ("sample_period_s", sample_period_s),
            ("initial_inertia_kgm2", initial_inertia_kgm2),
            ("initial_viscous_friction_Nms_per_rad", initial_viscous_friction_Nms_per_rad),
        ):
            if not (np.isfinite(value) and value > 0.0):
                raise IdentificationError(f"{name} must be finite and > 0, got {value!r}")
        for name, value in (("initial_rate_rad_s", initial_rate_rad_s), ("initial_current_A", initial_current_A)):
            if not np.isfinite(value):
                raise IdentificationError(f"{name} must be finite, got {value!r}")
        self.model = model
        self.tuning = tuning
        self.sample_period_s = float(sample_period_s)
        self._Qc = tuning.process_noise_intensity()
        self._F = np.zeros((N_STATES, N_STATES))
        self._ekf = ExtendedKalmanFilter(dim_x=N_STATES, dim_z=1)
        self._ekf.x = np.array(
            [
                [initial_rate_rad_s],
                [0.0],
                [initial_rate_rad_s],
                [initial_current_A],
                [initial_inertia_kgm2],
                [initial_viscous_friction_Nms_per_rad],
            ]
        )
        self._ekf.P = np.diag(
            [
                tuning.initial_rate_std_rad_s**2,
                tuning.initial_rate_derivative_std_rad_s2**2,
                tuning.initial_rate_std_rad_s**2,
                tuning.initial_current_std_A**2,
                (tuning.initial_inertia_std_fraction * initial_inertia_kgm2) ** 2,
                (tuning.initial_friction_std_fraction * initial_viscous_friction_Nms_per_rad) ** 2,
            ]
        )
        self._ekf.R = np.array([[tuning.measurement_std_rad_s**2]])
        low, high = tuning.parameter_bounds_fraction
        self._low = np.array([low * initial_inertia_kgm2, low * initial_viscous_friction_Nms_per_rad])
        self._high = np.array([high * initial_inertia_kgm2, high * initial_viscous_friction_Nms_per_rad])
        self.innovation_rad_s = 0.0

    @property
    def x(self) -> np.ndarray:
        """The augmented state estimate [x1 .. x6], shape (6,) (a copy)."""
        return np.asarray(self._ekf.x, dtype=float).ravel().copy()

    @property
    def P(self) -> np.ndarray:
        """The state covariance, 6 x 6 (a copy)."""
        return np.array(self._ekf.P, dtype=float)

    @property
    def inertia_kgm2(self) -> float:
        """The estimate of J (x5)."""
        return float(self._ekf.x[_J, 0])

    @property
    def inertia_std_kgm2(self) -> float:
        """sqrt(P[J, J])."""
        return float(np.sqrt(max(self._ekf.P[_J, _J], 0.0)))

    @property
    def viscous_friction_Nms_per_rad(self) -> float:
        """The estimate of B_v (x6)."""
        return float(self._ekf.x[_B, 0])

    @property
    def viscous_friction_std_Nms_per_rad(self) -> float:
        """sqrt(P[B_v, B_v])."""
        return float(np.sqrt(max(self._ekf.P[_B, _B], 0.0)))

    def update(self, rate_rad_s: float) -> None:
        r"""Measurement update with the gyro rate :math:`y_k` (eq 15: y = x1).

        .. math::

            K = P^- H^T (H P^- H^T + R)^{-1}, \quad
            \hat x^+ = \hat x^- + K (y_k - H \hat x^-), \quad
            P^+ = (I - K H) P^- (I - K H)^T + K R K^T

        followed by the projection of J and B_v onto their bounds
        (``tuning.parameter_bounds_fraction`` times the initial guesses): in
        the first samples, before the excitation has built up, the
        linearization can throw J through zero, where eq 15 has a pole.
        """
        ekf = self._ekf
        ekf.update(np.array([[float(rate_rad_s)]]), _h_jacobian, _h_of_x)
        self.innovation_rad_s = float(np.asarray(ekf.y).ravel()[0])
        ekf.x[_J:, 0] = np.clip(ekf.x[_J:, 0], self._low, self._high)
        ekf.P = 0.5 * (ekf.P + ekf.P.T)

    def predict(self, current_ref_A: float) -> None:
        r"""Time update over one sample with the current reference u held.

        Integrates :math:`\dot x = f(x, u)` (eq 15) and
        :math:`\dot P = F P + P F^T + Q_c` together with RK4 on
        ``tuning.substeps`` steps of T / substeps.
        """
        u = float(current_ref_A)
        x = np.asarray(self._ekf.x, dtype=float).ravel().copy()
        P = np.array(self._ekf.P, dtype=float)
        h = self.sample_period_s / self.tuning.substeps
        for _ in range(self.tuning.substeps):
            k1x, k1P = self._derivatives(x, P, u)
            k2x, k2P = self._derivatives(x + 0.5 * h * k1x, P + 0.5 * h * k1P, u)
            k3x, k3P = self._derivatives(x + 0.5 * h * k2x, P + 0.5 * h * k2P, u)
            k4x, k4P = self._derivatives(x + h * k3x, P + h * k3P, u)
            x = x + (h / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            P = P + (h / 6.0) * (k1P + 2.0 * k2P + 2.0 * k3P + k4P)
        self._ekf.x = x.reshape(N_STATES, 1)
        self._ekf.P = 0.5 * (P + P.T)

    def step(self, current_ref_A: float, rate_rad_s: float) -> None:
        """:meth:`update` with the rate of sample k, then :meth:`predict` with its current."""
        self.update(rate_rad_s)
        self.predict(current_ref_A)

    def _derivatives(self, x: np.ndarray, P: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray]:
        F = self._F
        _fill_jacobian(F, x, self.model)
        FP = F @ P
        return state_derivative(x, u, self.model), FP + FP.T + self._Qc


def _h_jacobian(x: np.ndarray) -> np.ndarray:
    return _H


def _h_of_x(x: np.ndarray) -> np.ndarray:
    return _H @ x


def identify_axis(
    model: AxisModel,
    sample_period_s: float,
    current_ref_A: np.ndarray,
    rate_rad_s: np.ndarray,
    initial_inertia_kgm2: float,
    initial_viscous_friction_Nms_per_rad: float,
    tuning: EkfTuning | None = None,
    progress: Callable[[int, int], None] | None = None,
    progress_every: int = 2000,
) -> IdentificationResult:
    """Run the CD-EKF of eq 15 over recorded data of one axis.

    Parameters
    ----------
    model : the known parameters (Table 1)
    sample_period_s : T
    current_ref_A : u_k, the current reference applied from sample k to k+1, shape (N,)
    rate_rad_s : y_k, the gyro rate of sample k (before u_k acts), shape (N,)
    initial_inertia_kgm2, initial_viscous_friction_Nms_per_rad : initial guesses (> 0)
    tuning : see :class:`EkfTuning`
    progress : called as ``progress(k, N)`` every ``progress_every`` samples and at the end

    Returns
    -------
    IdentificationResult
        J and B_v with their standard deviations after each sample's update.

    Raises
    ------
    IdentificationError
        If the arrays are not one-dimensional, finite and of the same length
        (at least 2 samples), or a guess is not > 0.
    """
    u = np.asarray(current_ref_A, dtype=float)
    y = np.asarray(rate_rad_s, dtype=float)
    if u.ndim != 1 or y.ndim != 1:
        raise IdentificationError(
            f"current_ref_A and rate_rad_s must be one-dimensional, got shapes {u.shape} and {y.shape}"
        )
    if u.size != y.size:
        raise IdentificationError(
            f"current_ref_A and rate_rad_s must have the same length, got {u.size} and {y.size}"
        )
    if u.size < 2:
        raise IdentificationError(f"at least 2 samples are needed, got {u.size}")
    if not (np.isfinite(u).all() and np.isfinite(y).all()):
        raise IdentificationError("current_ref_A and rate_rad_s must be finite (no NaN or inf)")
    if progress_every < 1:
        raise IdentificationError(f"progress_every must be >= 1, got {progress_every!r}")
    ekf = ParameterEKF(
        model,
        sample_period_s,
        initial_inertia_kgm2,
        initial_viscous_friction_Nms_per_rad,
        tuning,
        initial_rate_rad_s=float(y[0]),
    )
    n = u.size
    out = np.empty((5, n))
    for k in range(n):
        ekf.update(y[k])
        out[0, k] = ekf.inertia_kgm2
        out[1, k] = ekf.inertia_std_kgm2
        out[2, k] = ekf.viscous_friction_Nms_per_rad
        out[3, k] = ekf.viscous_friction_std_Nms_per_rad
        out[4, k] = ekf.innovation_rad_s
        ekf.predict(u[k])
        if progress is not None and ((k + 1) % progress_every == 0 or k + 1 == n):
            progress(k + 1, n)
    return IdentificationResult(
        time_s=np.arange(n) * float(sample_period_s),
        inertia_kgm2=out[0],
        inertia_std_kgm2=out[1],
        viscous_friction_Nms_per_rad=out[2],
        viscous_friction_std_Nms_per_rad=out[3],
        innovation_rad_s=out[4],
        sample_period_s=float(sample_period_s),
    )
