r"""Continuous-discrete extended Kalman filter for J, B_v (and F_c) of one axis (paper §3).

The paper's model is the simplified axis of eq 13, the chain of eq 11 with
the gyro's transport delay replaced by the first-order lag of eq 12,

.. math::

    G(s) \approx \frac{K_a K_t}{J s + B_v}
                 \cdot \frac{w_g^2}{s^2 + 2 \xi w_g s + w_g^2}
                 \cdot \frac{1}{d s + 1},                              \qquad (13)

augmented with the two unknown parameters as constant states (eq 15, the
states as printed; the filter's default estimates the same model in the
coordinates (1/J, B_v/J), see :class:`~identification.model.Parameterization`):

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
:class:`~identification.model.ModelStructure` selects this model (the
default) or a delay-consistent one, with an optional Coulomb term
(:mod:`identification.model`).

The parameters are constants (eq 15) unless ``parameter_drift_per_s`` gives
them a random walk. After each update they are projected onto plausibility
bounds around the guesses (the first samples, before the excitation has
built up, can throw an estimate far off); an estimate that stays on a bound
is a divergence (:class:`~identification.errors.FilterDivergedError`), as
are a non-finite innovation, state or covariance.

.. note::

    Eq 15 as printed writes :math:`K_t x_4 / x_5`; the gain from current
    reference to torque in eq 11 is :math:`K_a K_t` (the amplifier's gain
    :math:`K_a` = 2 A/A multiplies the reference). This module uses
    :math:`K_a K_t`, as :func:`controller.plant.axis_plant_simplified` does for
    the matrix of eq 14; with :math:`K_t` alone the estimates of J and B_v
    would come out :math:`K_a` times too small.

Time update (between samples, u held over the sample period T), one of
(:class:`Discretization`):

- ``EXACT`` (the default): the model linearized at the start of the sample,
  :math:`F = \partial f / \partial x (\hat x_k)`, discretized exactly over T
  (the parameters' columns of F, :math:`(K_a K_t i, -\omega, -\sigma(\omega))`
  up to scale, are averaged over the sample from the exact mean at its two
  ends: they move with the current and the rate within it).
  The mean follows the local linearization
  :math:`\hat x_{k+1} = \hat x_k + \int_0^T e^{F s} ds\, f(\hat x_k, u_k)`,
  which is exact for eq 15 (with the parameters held, f is linear in the
  other states and the input); the covariance
  :math:`P_{k+1} = \Phi P_k \Phi^T + Q_d` with :math:`\Phi = e^{F T}` and
  :math:`Q_d = \int_0^T e^{F s} Q_c e^{F^T s} ds`. Both in closed form from
  the model's cascade structure (:mod:`identification.discretization`).
- ``RK4`` (the reference): :math:`\dot{\hat x} = f(\hat x, u)` and
  :math:`\dot P = F(\hat x) P + P F(\hat x)^T + Q_c` integrated together with
  the classical fourth-order Runge-Kutta method on ``substeps`` equal steps
  per sample.

Measurement update (at each sample): the discrete EKF update with
:math:`H = [1, 0, \dots, 0]` and variance R in Joseph form,

.. math::

    S = H P^- H^T + R, \quad K = P^- H^T / S, \quad
    \hat x^+ = \hat x^- + K (y_k - H \hat x^-), \quad
    P^+ = (I - K H) P^- (I - K H)^T + K R K^T,

either written out for the scalar measurement (the default; with the optimal
gain the Joseph form is :math:`P^- - K (P^- H^T)^T` exactly) or by filterpy's
:class:`~filterpy.kalman.ExtendedKalmanFilter` (:class:`MeasurementUpdate`;
the same numbers to rounding, filterpy's general code costs about 20 µs more
a sample).

Pure math: no I/O, no threads, no clocks.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from identification.discretization import CascadeExponential, ProcessNoise, cascade_blocks
from identification.errors import FilterDivergedError, IdentificationError
from identification.model import (
    AxisModel,
    DelayModel,
    ModelStructure,
    Parameterization,
    StateLayout,
    continuous_jacobian,
    continuous_state_derivative,
    motor_current_A,
    split_delay,
)

__all__ = [
    "N_STATES",
    "AxisModel",
    "Discretization",
    "EkfTuning",
    "MeasurementUpdate",
    "ParameterEKF",
    "jacobian",
    "state_derivative",
]

N_STATES = 6
"""The state dimension of eq 15 (the default model)."""

_PAPER = ModelStructure()


class Discretization(Enum):
    """How the time update integrates over one sample (see the module docstring)."""

    EXACT = "exact"
    """Closed-form exponential of the model linearized at the sample's start."""
    RK4 = "rk4"
    """The reference: RK4 substeps of the mean and the Riccati equation."""


class MeasurementUpdate(Enum):
    """Who computes the measurement update (the same equations)."""

    SCALAR = "scalar"
    """Written out for the scalar measurement y = x1."""
    FILTERPY = "filterpy"
    """filterpy's ExtendedKalmanFilter.update (Joseph form)."""


@dataclass(frozen=True, slots=True)
class EkfTuning:
    """Noise model, initial uncertainty and numerics of the filter.

    Attributes
    ----------
    measurement_std_rad_s : sqrt(R), the gyro's white noise per sample
        (a STIM300 at 2 kHz: 0.15 deg/sqrt(h) is 1.95e-3 rad/s)
    initial_inertia_std_fraction : the prior's relative standard deviation
        of the inertia coordinate (J, or 1/J)
    initial_friction_std_fraction : the same for B_v (or B_v/J)
    initial_coulomb_std_Nm : the prior's standard deviation of F_c (with the
        Coulomb term; in the inverse coordinates divided by the guess of J)
    initial_rate_std_rad_s : sqrt(P0) of x1 and x3
    initial_rate_derivative_std_rad_s2 : sqrt(P0) of x2
    initial_current_std_A : sqrt(P0) of the delay states
    rate_noise_intensity : Q_c of x1 and x3, (rad/s)^2 / s
    rate_derivative_noise_intensity : Q_c of x2, (rad/s^2)^2 / s
    current_noise_intensity : Q_c of the delay states, A^2 / s
    parameter_drift_per_s : Q_c of each parameter coordinate as a fraction
        of its prior variance per second (0: constant parameters, eq 15)
    parameterization : the coordinates of the parameters in the state
    discretization : the time update (exact by default, RK4 the reference)
    substeps : RK4 steps per sample (``RK4`` only)
    update : who computes the measurement update
    noise_refresh_tolerance : Q_d is recomputed when the linearization has
        moved by more than this (relative, see
        :class:`~identification.discretization.ProcessNoise`)
    parameter_bounds_fraction : (low, high): J and B_v are kept within
        [low, high] times their guesses (in the inverse coordinates: 1/J
        within [1/high, 1/low] / J0, B_v/J within [low/high, high/low] B0/J0),
        F_c >= 0
    max_time_on_bound_s : an estimate on a bound for this long is a divergence
    divergence_nis : the innovations' mean normalized square over about
        0.1 s (an exponential average) above this is a divergence: with 1e4
        they are 100 times the σ the covariance predicts, the filter has lost
        track (an inadequate model that still tracks stays far below: Coulomb
        friction of 0.5 Nm reaches about 1e3 in the first 0.2 s)
    hold_parameters_until_rate_std : the parameters are held (their gain set
        to 0, a Schmidt "consider" update) until the measured rate has first
        moved this many measurement standard deviations from its value at the
        first sample (0: no hold). Before the motion stands out of the noise
        the data say little about them while the linearization at a wrong
        guess, or a gimbal that sticks until its drive torque exceeds the
        Coulomb friction, would make the first updates throw them far off
        with a covariance that believes it; after a short hold they are not.
        (A longer one is worse: the states drift on the held guesses.)
    """

    measurement_std_rad_s: float = 2e-3
    initial_inertia_std_fraction: float = 1.0
    initial_friction_std_fraction: float = 1.0
    initial_coulomb_std_Nm: float = 0.5
    initial_rate_std_rad_s: float = 1e-2
    initial_rate_derivative_std_rad_s2: float = 1.0
    initial_current_std_A: float = 1e-2
    rate_noise_intensity: float = 1e-6
    rate_derivative_noise_intensity: float = 1e-6
    current_noise_intensity: float = 1e-8
    parameter_drift_per_s: float = 0.0
    parameterization: Parameterization = Parameterization.INVERSE
    discretization: Discretization = Discretization.EXACT
    substeps: int = 4
    update: MeasurementUpdate = MeasurementUpdate.SCALAR
    noise_refresh_tolerance: float = 1e-3
    parameter_bounds_fraction: tuple[float, float] = (0.1, 10.0)
    max_time_on_bound_s: float = 0.25
    hold_parameters_until_rate_std: float = 10.0
    divergence_nis: float = 1e4

    def __post_init__(self) -> None:
        for name in (
            "measurement_std_rad_s",
            "initial_inertia_std_fraction",
            "initial_friction_std_fraction",
            "initial_coulomb_std_Nm",
            "initial_rate_std_rad_s",
            "initial_rate_derivative_std_rad_s2",
            "initial_current_std_A",
            "noise_refresh_tolerance",
            "max_time_on_bound_s",
            "divergence_nis",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise IdentificationError(f"EkfTuning.{name} must be finite and > 0, got {value!r}")
        for name in (
            "rate_noise_intensity",
            "rate_derivative_noise_intensity",
            "current_noise_intensity",
            "parameter_drift_per_s",
            "hold_parameters_until_rate_std",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise IdentificationError(f"EkfTuning.{name} must be finite and >= 0, got {value!r}")
        for name, kind in (
            ("parameterization", Parameterization),
            ("discretization", Discretization),
            ("update", MeasurementUpdate),
        ):
            if not isinstance(getattr(self, name), kind):
                allowed = ", ".join(v.value for v in kind)
                raise IdentificationError(f"EkfTuning.{name} must be a {kind.__name__} ({allowed}), got {getattr(self, name)!r}")
        if self.substeps < 1:
            raise IdentificationError(f"EkfTuning.substeps must be >= 1, got {self.substeps!r}")
        low, high = self.parameter_bounds_fraction
        if not (0.0 < low < 1.0 < high and np.isfinite(high)):
            raise IdentificationError(
                f"EkfTuning.parameter_bounds_fraction must satisfy 0 < low < 1 < high, got {self.parameter_bounds_fraction!r}"
            )

    def dynamic_noise_intensity(self, structure: ModelStructure = _PAPER) -> np.ndarray:
        """The diagonal of Q_c for the dynamic states [x1, x2, x3, <delay states>]."""
        lay = StateLayout.of(structure)
        q = [self.rate_noise_intensity, self.rate_derivative_noise_intensity, self.rate_noise_intensity]
        return np.array(q + [self.current_noise_intensity] * lay.n_delay)


def state_derivative(x: np.ndarray, current_ref_A: float, model: AxisModel) -> np.ndarray:
    r"""f(x, u) of eq 15 as printed (see
    :func:`identification.model.continuous_state_derivative` for the other models).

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
    return continuous_state_derivative(x, current_ref_A, model, _PAPER, Parameterization.PHYSICAL)


def jacobian(x: np.ndarray, model: AxisModel) -> np.ndarray:
    r"""The analytic Jacobian :math:`F = \partial f / \partial x` of eq 15 as printed.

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
    return continuous_jacobian(x, 0.0, model, _PAPER, Parameterization.PHYSICAL)


def _positive(name: str, value: float) -> float:
    if not (np.isfinite(value) and value > 0.0):
        raise IdentificationError(f"{name} must be finite and > 0, got {value!r}")
    return float(value)


_NAMES = ("J", "B_v", "F_c")


class ParameterEKF:
    r"""The CD-EKF of §3, one sample at a time.

    Call :meth:`update` with the measured rate of sample k, then
    :meth:`predict` with the current reference held from sample k to k+1
    (:meth:`step` does both).

    Parameters
    ----------
    model : the known parameters of the axis (Table 1)
    sample_period_s : T, the time between two gyro samples
    initial_inertia_kgm2, initial_viscous_friction_Nms_per_rad : the initial
        guesses of J and B_v (> 0)
    tuning : noise intensities, initial covariance, coordinates, discretization
    initial_rate_rad_s : the rate at the first sample (x1 = x3 = this, x2 = 0)
    initial_current_A : the current reference before the first sample (the
        delay states, or the delay line of ``SAMPLES``, start there)
    structure : the model (default: eq 15, the paper's lag)
    initial_coulomb_Nm : the initial guess of F_c (>= 0; with the Coulomb term)

    Raises
    ------
    IdentificationError
        If a guess or the sample period is not finite and > 0 (F_c: >= 0).
    FilterDivergedError
        From :meth:`update` and :meth:`predict`: a non-finite innovation, a
        non-positive innovation variance or inertia, innovations far above
        their predicted σ, an estimate outside its bounds for
        ``tuning.max_time_on_bound_s``.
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
        *,
        structure: ModelStructure | None = None,
        initial_coulomb_Nm: float = 0.0,
    ) -> None:
        tuning = EkfTuning() if tuning is None else tuning
        structure = _PAPER if structure is None else structure
        T = _positive("sample_period_s", sample_period_s)
        J0 = _positive("initial_inertia_kgm2", initial_inertia_kgm2)
        B0 = _positive("initial_viscous_friction_Nms_per_rad", initial_viscous_friction_Nms_per_rad)
        for name, value in (("initial_rate_rad_s", initial_rate_rad_s), ("initial_current_A", initial_current_A)):
            if not np.isfinite(value):
                raise IdentificationError(f"{name} must be finite, got {value!r}")
        if not (np.isfinite(initial_coulomb_Nm) and initial_coulomb_Nm >= 0.0):
            raise IdentificationError(f"initial_coulomb_Nm must be finite and >= 0, got {initial_coulomb_Nm!r}")
        self.model = model
        self.tuning = tuning
        self.structure = structure
        self.parameterization = tuning.parameterization
        self.sample_period_s = T
        self.layout = lay = StateLayout.of(structure)
        n, m = lay.n_states, lay.n_dynamic
        self._inverse = self.parameterization is Parameterization.INVERSE
        coulomb = structure.coulomb
        low, high = tuning.parameter_bounds_fraction
        Fc0, sFc = float(initial_coulomb_Nm), tuning.initial_coulomb_std_Nm
        if self._inverse:
            theta = [1.0 / J0, B0 / J0] + ([Fc0 / J0] if coulomb else [])
            std = [tuning.initial_inertia_std_fraction / J0, tuning.initial_friction_std_fraction * B0 / J0]
            std += [sFc / J0] if coulomb else []
            self._low = [1.0 / (high * J0), low * B0 / (high * J0)]
            self._high = [1.0 / (low * J0), high * B0 / (low * J0)]
        else:
            theta = [J0, B0] + ([Fc0] if coulomb else [])
            std = [tuning.initial_inertia_std_fraction * J0, tuning.initial_friction_std_fraction * B0]
            std += [sFc] if coulomb else []
            self._low = [low * J0, low * B0]
            self._high = [high * J0, high * B0]
        if coulomb:
            self._low.append(0.0)
            self._high.append(math.inf)
        x = np.zeros(n)
        x[0] = x[2] = initial_rate_rad_s
        if structure.delay is not DelayModel.SAMPLES:
            x[3] = initial_current_A  # the lag at rest, or the Padé block at rest (z1 = u, z2 = 0)
        x[m:] = theta
        p0 = [tuning.initial_rate_std_rad_s, tuning.initial_rate_derivative_std_rad_s2, tuning.initial_rate_std_rad_s]
        p0 += [tuning.initial_current_std_A] * lay.n_delay
        self._x = x
        self._P = np.diag(np.square(p0 + std))
        self._Qc = np.diag(np.concatenate([tuning.dynamic_noise_intensity(structure), tuning.parameter_drift_per_s * np.square(std)]))
        self._R = tuning.measurement_std_rad_s**2
        self._bound_limit = max(1, round(tuning.max_time_on_bound_s / T))
        self._nis_alpha = min(1.0, T / 0.1)
        self.recent_nis = 1.0  # the exponential average of nu^2 / S over about 0.1 s
        self.innovation_rad_s = 0.0
        self.innovation_variance_rad2_s2 = math.nan
        self.samples = 0
        self.samples_on_bound = 0
        self.parameters_released_at = -1  # the sample from which the parameters are updated
        self._hold_rate_rad_s = tuning.hold_parameters_until_rate_std * tuning.measurement_std_rad_s
        self._first_rate = math.nan
        self._K = model.gain_Nm_per_A
        self._eps = structure.coulomb_smoothing_rad_s
        # the delay line of SAMPLES: u_{k-m-1} .. u_k
        self._whole, self._fraction = split_delay(model.gyro_delay_s, T)
        if structure.delay is not DelayModel.SAMPLES:
            self._fraction = 0.0
        self._line: deque[float] = deque([float(initial_current_A)] * (self._whole + 2), maxlen=self._whole + 2)
        self._exact = tuning.discretization is Discretization.EXACT
        blocks = cascade_blocks(model, structure)
        f = self._fraction
        self._cascade = CascadeExponential(blocks, (T,) if f == 0.0 else (T, f * T, (1.0 - f) * T))
        self._noise = ProcessNoise(blocks, lay, self._Qc, T, tuning.noise_refresh_tolerance)
        size = blocks.size
        self._E = np.zeros((size, size))
        self._E1 = np.zeros((size, size))
        self._E2 = np.zeros((size, size))
        self._z = np.zeros(size)  # [dynamic states, current input, torque input]
        self._Phi = np.eye(n)
        self._g = np.zeros(n - m)
        self._filterpy: ExtendedKalmanFilter | None = None
        if tuning.update is MeasurementUpdate.FILTERPY:
            self._filterpy = ExtendedKalmanFilter(dim_x=n, dim_z=1)
            self._filterpy.R = np.array([[self._R]])
            self._H = np.zeros((1, n))
            self._H[0, 0] = 1.0

    # -- estimates ----------------------------------------------------------------

    @property
    def x(self) -> np.ndarray:
        """The augmented state estimate, shape (n,) (a copy)."""
        return self._x.copy()

    @property
    def P(self) -> np.ndarray:
        """The state covariance, n x n (a copy)."""
        return self._P.copy()

    @property
    def theta_view(self) -> np.ndarray:
        """The parameter coordinates of the state (a view into the filter: read, do not write)."""
        return self._x[self.layout.parameters]

    @property
    def theta_covariance_view(self) -> np.ndarray:
        """Their covariance block (a view into the filter: read, do not write)."""
        sl = self.layout.parameters
        return self._P[sl, sl]

    def parameters(self) -> tuple[np.ndarray, np.ndarray]:
        """(J, B_v[, F_c]) and their covariance (first-order map from the coordinates)."""
        th, C = self.theta_view, self.theta_covariance_view
        if not self._inverse:
            return th.copy(), C.copy()
        # J = 1/theta_0, B_v = theta_1/theta_0, F_c = theta_2/theta_0 (physical_parameters, one row)
        inv = 1.0 / float(th[0])
        values = th * inv
        values[0] = inv
        G = np.diag(np.full(th.size, inv))
        G[:, 0] = -values * inv
        G[0, 0] = -inv * inv
        return values, G @ C @ G.T

    @property
    def inertia_kgm2(self) -> float:
        """The estimate of J."""
        th = self.theta_view
        return float(1.0 / th[0] if self._inverse else th[0])

    @property
    def inertia_std_kgm2(self) -> float:
        """Its standard deviation."""
        _, cov = self.parameters()
        return math.sqrt(max(float(cov[0, 0]), 0.0))

    @property
    def viscous_friction_Nms_per_rad(self) -> float:
        """The estimate of B_v."""
        th = self.theta_view
        return float(th[1] / th[0] if self._inverse else th[1])

    @property
    def viscous_friction_std_Nms_per_rad(self) -> float:
        """Its standard deviation."""
        _, cov = self.parameters()
        return math.sqrt(max(float(cov[1, 1]), 0.0))

    @property
    def coulomb_friction_Nm(self) -> float:
        """The estimate of F_c (NaN without the Coulomb term)."""
        if not self.structure.coulomb:
            return math.nan
        th = self.theta_view
        return float(th[2] / th[0] if self._inverse else th[2])

    @property
    def coulomb_friction_std_Nm(self) -> float:
        """Its standard deviation (NaN without the Coulomb term)."""
        if not self.structure.coulomb:
            return math.nan
        _, cov = self.parameters()
        return math.sqrt(max(float(cov[2, 2]), 0.0))

    @property
    def noise_refreshes(self) -> int:
        """How many time updates recomputed Q_d (exact discretization; see ProcessNoise)."""
        return self._noise.refreshes

    def at_bound(self) -> list[str]:
        """The parameters whose coordinate sits on a bound (names; F_c = 0 is not a bound)."""
        th = self.theta_view
        return [
            _NAMES[j]
            for j in range(th.size)
            if (th[j] <= self._low[j] and self._low[j] > 0.0) or th[j] >= self._high[j]
        ]

    # -- the filter -----------------------------------------------------------

    def update(self, rate_rad_s: float) -> float:
        r"""Measurement update with the gyro rate :math:`y_k` (y = x1); returns the innovation.

        Followed by the projection of the parameters onto their bounds
        (``tuning.parameter_bounds_fraction``).

        Raises
        ------
        FilterDivergedError
            A non-finite innovation or innovation variance, a non-positive
            innovation variance, innovations far above their predicted σ
            (``tuning.divergence_nis``), an estimate outside its bounds for
            ``tuning.max_time_on_bound_s``.
        """
        y = float(rate_rad_s)
        x, P, R = self._x, self._P, self._R
        S = float(P[0, 0]) + R
        nu = y - float(x[0])
        if not (math.isfinite(nu) and math.isfinite(S) and S > 0.0):
            raise FilterDivergedError(
                f"the filter diverged at sample {self.samples}: innovation {nu!r} rad/s, "
                f"innovation variance {S!r} (rad/s)^2"
            )
        m = self.layout.n_dynamic
        if self.parameters_released_at < 0:
            if self.samples == 0:
                self._first_rate = y
            if abs(y - self._first_rate) >= self._hold_rate_rad_s:
                self.parameters_released_at = self.samples
        if self.parameters_released_at < 0:
            # the parameters held: a gain that is not the optimal one, so the Joseph form,
            # valid for any gain: (I - K H) P (I - K H)^T + K R K^T = P - K PH^T - PH K^T + S K K^T
            PH = P[:, 0].copy()
            K = PH / S
            K[m:] = 0.0
            x += K * nu
            KP = np.outer(K, PH)
            P -= KP
            P -= KP.T
            P += S * np.outer(K, K)
        elif self._filterpy is None:
            # the optimal gain: the Joseph form is P - K PH^T exactly (P kept symmetric in predict)
            PH = P[:, 0].copy()
            K = PH / S
            x += K * nu
            P -= np.outer(K, PH)
        else:
            ekf = self._filterpy
            ekf.x = x.reshape(-1, 1)
            ekf.P = P
            H = self._H
            ekf.update(np.array([[y]]), lambda _x: H, lambda s: H @ s)
            x[:] = np.asarray(ekf.x).ravel()
            P[:] = 0.5 * (ekf.P + ekf.P.T)
        self.innovation_rad_s = nu
        self.innovation_variance_rad2_s2 = S
        self.samples += 1
        self.recent_nis += (nu * nu / S - self.recent_nis) * self._nis_alpha
        if self.recent_nis > self.tuning.divergence_nis:
            raise FilterDivergedError(
                f"the filter lost track at sample {self.samples - 1}: the innovations are "
                f"{math.sqrt(self.recent_nis):.3g} times the sigma its covariance predicts (mean NIS "
                f"{self.recent_nis:.3g} over the last 0.1 s, above {self.tuning.divergence_nis:g})"
            )
        outside = False
        if self._inverse:
            # the model is linear in these coordinates and its exponential valid for
            # any a: only 1/J keeps a floor (> 0); the rest swing freely in the first
            # samples, where a projection would break the covariance's bookkeeping
            th = x[m:]
            outside = not (self._low[0] <= th[0] <= self._high[0] and self._low[1] <= th[1] <= self._high[1])
            if th[0] < self._low[0]:
                th[0] = self._low[0]
        else:
            for j, (lo, hi) in enumerate(zip(self._low, self._high, strict=True)):
                v = x[m + j]
                if v < lo or v > hi:
                    x[m + j] = lo if v < lo else hi
                    outside = outside or lo > 0.0 or v > hi  # F_c at 0 is an answer, not a bound
        self.samples_on_bound = self.samples_on_bound + 1 if outside else 0
        if self.samples_on_bound >= self._bound_limit:
            raise FilterDivergedError(
                f"the filter diverged: {', '.join(self.at_bound()) or 'an estimate'} stayed outside "
                f"{self.tuning.parameter_bounds_fraction} times the guess for "
                f"{self.samples_on_bound * self.sample_period_s:.3g} s (at sample {self.samples - 1})"
            )
        return nu

    def predict(self, current_ref_A: float) -> None:
        """Time update over one sample with the current reference u held (see the module docstring).

        Raises
        ------
        FilterDivergedError
            A non-positive inertia in the state (set from outside, or a
            non-finite state).
        """
        u = float(current_ref_A)
        if self.structure.delay is DelayModel.SAMPLES:
            self._line.append(u)
        if self._exact:
            self._predict_exact(u)
        else:
            self._predict_rk4(u)

    def step(self, current_ref_A: float, rate_rad_s: float) -> float:
        """:meth:`update` with the rate of sample k, then :meth:`predict` with its current; the innovation."""
        nu = self.update(rate_rad_s)
        self.predict(current_ref_A)
        return nu

    def check(self) -> None:
        """Raise :class:`FilterDivergedError` if the state or covariance is not finite or P has a negative variance."""
        if not (np.isfinite(self._x).all() and np.isfinite(self._P).all()):
            raise FilterDivergedError(f"the filter diverged at sample {self.samples}: non-finite state or covariance")
        if np.min(np.diag(self._P)) < 0.0:
            raise FilterDivergedError(
                f"the filter diverged at sample {self.samples}: the covariance lost positive definiteness"
            )

    def _coordinates(self) -> tuple[float, float, float]:
        """(1/J, B_v/J, F_c/J) of the estimate."""
        th = self._x[self.layout.parameters]
        c = float(th[2]) if self.structure.coulomb else 0.0
        if self._inverse:
            inv_J = float(th[0])
            if not inv_J > 0.0:
                raise FilterDivergedError(f"the filter diverged: 1/J estimate {inv_J!r} is not > 0")
            return inv_J, float(th[1]), c
        J = float(th[0])
        if not J > 0.0:
            raise FilterDivergedError(f"the filter diverged: inertia estimate {J!r} kg m^2 is not > 0")
        return 1.0 / J, float(th[1]) / J, c / J

    def _predict_exact(self, u: float) -> None:
        x, P, lay = self._x, self._P, self.layout
        m = lay.n_dynamic
        inv_J, b, c = self._coordinates()
        w0 = float(x[2])
        if self.structure.coulomb:
            s = math.tanh(w0 / self._eps)
            ds = (1.0 - s * s) / self._eps
            a = -b - c * ds
            # local linearization: a w + (K i + tau) / J equals omega' at the estimate
            tau = (c / inv_J) * (ds * w0 - s)
        else:
            s = 0.0
            a = -b
            tau = 0.0
        T = self.sample_period_s
        z = self._z
        z[:m] = x[:m]
        z[-1] = tau
        if self.structure.delay is not DelayModel.SAMPLES:
            i0 = motor_current_A(x, u, self.structure)
            E = self._cascade(a, inv_J, T, self._E)
            z[m] = u
            x[:m] = E[:m] @ z
        elif self._fraction == 0.0:
            i0 = self._line[1]  # u_{k-m}
            E = self._cascade(a, inv_J, T, self._E)
            z[m] = i0
            x[:m] = E[:m] @ z
        else:  # u_{k-m-1} over the first f T, then u_{k-m}
            f = self._fraction
            i0 = self._line[0]
            E1 = self._cascade(a, inv_J, f * T, self._E1)
            z[m] = i0
            x[:m] = E1[:m] @ z
            E2 = self._cascade(a, inv_J, (1.0 - f) * T, self._E2)
            z[:m] = x[:m]
            z[m] = self._line[1]
            x[:m] = E2[:m] @ z
            E = np.matmul(E2, E1, out=self._E)
        # the parameters enter the motor's row as torques g . d(theta), g = J d(omega')/d(theta);
        # g moves with the current and the rate within the sample: its average over the
        # sample, from the exact mean at both ends (second order in that motion)
        w1 = float(x[2])
        w_mean = 0.5 * (w0 + w1)
        if self.structure.delay is DelayModel.SAMPLES:
            f = self._fraction
            i_mean = f * self._line[0] + (1.0 - f) * self._line[1]
        else:
            i_mean = 0.5 * (i0 + motor_current_A(x, u, self.structure))
        s_mean = 0.5 * (s + math.tanh(w1 / self._eps)) if lay.coulomb >= 0 else 0.0
        g = self._g
        if self._inverse:
            J = 1.0 / inv_J
            g[0] = J * self._K * i_mean
            g[1] = -J * w_mean
            if lay.coulomb >= 0:
                g[2] = -J * s_mean
        else:
            g[0] = -(inv_J * self._K * i_mean - b * w_mean - c * s_mean)  # J d(omega')/dJ = -omega'
            g[1] = -w_mean
            if lay.coulomb >= 0:
                g[2] = -s_mean
        Phi = self._Phi
        Phi[:m, :m] = E[:m, :m]
        np.outer(E[:m, -1], g, out=Phi[:m, m:])
        P[:] = Phi @ P @ Phi.T
        P += self._noise.covariance(a, inv_J, g)
        if self.samples % 64 == 0:  # rounding makes P drift from symmetric; bound it now and then
            P += P.T
            P *= 0.5

    def _predict_rk4(self, u: float) -> None:
        T = self.sample_period_s
        if self.structure.delay is DelayModel.SAMPLES:
            line, f = self._line, self._fraction
            segments = [(T, line[1])] if f == 0.0 else [(f * T, line[0]), ((1.0 - f) * T, line[1])]
        else:
            segments = [(T, u)]
        self._coordinates()  # refuses a non-positive inertia, as the exact update does
        x = self._x.copy()
        P = self._P.copy()
        n_sub = self.tuning.substeps
        for duration, v in segments:
            h = duration / n_sub
            for _ in range(n_sub):
                k1x, k1P = self._derivatives(x, P, v)
                k2x, k2P = self._derivatives(x + 0.5 * h * k1x, P + 0.5 * h * k1P, v)
                k3x, k3P = self._derivatives(x + 0.5 * h * k2x, P + 0.5 * h * k2P, v)
                k4x, k4P = self._derivatives(x + h * k3x, P + h * k3P, v)
                x = x + (h / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
                P = P + (h / 6.0) * (k1P + 2.0 * k2P + 2.0 * k3P + k4P)
        self._x[:] = x
        self._P[:] = 0.5 * (P + P.T)

    def _derivatives(self, x: np.ndarray, P: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray]:
        args = (x, u, self.model, self.structure, self.parameterization)
        F = continuous_jacobian(*args)
        FP = F @ P
        return continuous_state_derivative(*args), FP + FP.T + self._Qc
