"""The truth model of the two-axis gimbal: parameters, exact discretization, one step.

Per axis the linear part is the chain of eq 11 with an exact transport delay
instead of its Padé approximation, and optional extras::

    i_ref --delay d--> sat(K_a i_ref) --[amplifier lag]--> i_m
    tau_m = R(s) (K_t i_m + coupling torque)                  (optional resonance R)
    J dw/dt = tau_m + tau_coulomb - B_v w,  dtheta/dt = w     (w: rate relative to base)
    gyro:  w_meas = w_g^2 / (s^2 + 2 xi w_g s + w_g^2) (w + w_base) + bias + noise

Choices, stated once:

* The transport delay acts on the current reference (a buffer of the input on the
  internal step). A non-integer number of internal steps is handled exactly: the
  input is piecewise constant on the internal step, so a delayed step input
  switches once inside a substep and the substep integral is split in two.
* Base motion is an output (rate) disturbance at the gimbal: the line of sight's
  inertial rate is the rate relative to the base plus the base rate, and the gyro
  sees it through its own dynamics (eq 8). Within a substep the base rate is held
  at its value at the substep's midpoint (second-order accurate).
* Coulomb friction and the travel limits are evaluated explicitly at the start of
  each substep (they are the only state-dependent nonlinearities); without them the
  whole gyro sample is one exact lifted matrix product.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from controller.plant import AZIMUTH, ELEVATION, AxisParameters

__all__ = [
    "AxisTruth",
    "BaseMotion",
    "DiscreteTruth",
    "GimbalTruth",
    "LiftedStepper",
    "PlantState",
    "PureStepper",
    "Resonance",
    "StepOutput",
]

GYRO_LSB_DEG_S = 1.0 / 2**14


@dataclass(frozen=True, slots=True)
class Resonance:
    """A structural mode on the motor torque, unity gain at DC and at high frequency.

    R(s) = (s^2 + 2 peak_gain·damping·w s + w^2) / (s^2 + 2 damping·w s + w^2), so
    |R(jw)| = peak_gain at w = 2π frequency_Hz (> 1: resonance, < 1: anti-resonance).
    """

    frequency_Hz: float
    damping: float
    peak_gain: float


@dataclass(frozen=True, slots=True)
class AxisTruth:
    """Truth parameters of one axis (defaults: the paper's azimuth,
    :data:`controller.plant.AZIMUTH`; :meth:`of` makes one from any axis' parameters).

    Attributes
    ----------
    K_a : amplifier gain [A/A]; K_t : torque constant [Nm/A]
    inertia_kgm2 : J; viscous_friction_Nms_per_rad : B_v [Nm/(rad/s)]
    w_g_rad_s, xi_g : gyro natural frequency and damping
    delay_s : transport delay of the current reference (exact, not a Padé)
    resonance : optional structural mode on the motor torque
    coulomb_Nm : Coulomb friction torque (0 = none)
    current_limit_A : saturation of the motor current K_a·i_ref (None = none)
    amplifier_bandwidth_Hz : first-order amplifier lag (None = ideal amplifier)
    travel_limits_rad : hard stops on the angle relative to the base (None = free)
    gyro_bias_rad_s, gyro_arw_deg_sqrt_h : gyro bias and angle random walk
    gyro_quantization_deg_s : LSB of the gyro output (None = unquantized)
    """

    K_a: float = AZIMUTH.amplifier_gain_A_per_A
    K_t: float = AZIMUTH.torque_constant_Nm_per_A
    inertia_kgm2: float = AZIMUTH.inertia_kgm2
    viscous_friction_Nms_per_rad: float = AZIMUTH.viscous_friction_Nms_per_rad
    w_g_rad_s: float = AZIMUTH.gyro_natural_frequency_rad_s
    xi_g: float = AZIMUTH.gyro_damping
    delay_s: float = AZIMUTH.gyro_delay_s
    resonance: Resonance | None = None
    coulomb_Nm: float = 0.0
    current_limit_A: float | None = None
    amplifier_bandwidth_Hz: float | None = None
    travel_limits_rad: tuple[float, float] | None = None
    gyro_bias_rad_s: float = 0.0
    gyro_arw_deg_sqrt_h: float = 0.0
    gyro_quantization_deg_s: float | None = GYRO_LSB_DEG_S

    def __post_init__(self) -> None:
        for name in ("K_a", "K_t", "inertia_kgm2", "viscous_friction_Nms_per_rad", "w_g_rad_s", "xi_g"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"AxisTruth.{name} must be > 0, got {getattr(self, name)!r}")
        if self.delay_s < 0.0:
            raise ValueError(f"AxisTruth.delay_s must be >= 0, got {self.delay_s!r}")
        if self.coulomb_Nm < 0.0 or self.gyro_arw_deg_sqrt_h < 0.0:
            raise ValueError("AxisTruth.coulomb_Nm and gyro_arw_deg_sqrt_h must be >= 0")

    @classmethod
    def of(cls, p: AxisParameters, **extras: Any) -> AxisTruth:
        """The truth whose linear part is ``p`` (the gyro delay exact), with ``extras``
        (resonance, friction, limits, gyro errors) as given."""
        return cls(
            K_a=p.amplifier_gain_A_per_A,
            K_t=p.torque_constant_Nm_per_A,
            inertia_kgm2=p.inertia_kgm2,
            viscous_friction_Nms_per_rad=p.viscous_friction_Nms_per_rad,
            w_g_rad_s=p.gyro_natural_frequency_rad_s,
            xi_g=p.gyro_damping,
            delay_s=p.gyro_delay_s,
            **extras,
        )


@dataclass(frozen=True, slots=True)
class BaseMotion:
    """Base (platform) angular rate per axis as a sum of sinusoids.

    Attributes
    ----------
    tones_az, tones_el : (frequency_Hz, amplitude_rad_s, phase_rad) triples
    """

    tones_az: tuple[tuple[float, float, float], ...] = ()
    tones_el: tuple[tuple[float, float, float], ...] = ()

    @classmethod
    def from_spectrum(
        cls,
        frequency_Hz: Sequence[float],
        psd_az: Sequence[float],
        psd_el: Sequence[float],
        seed: int = 0,
    ) -> BaseMotion:
        """Realize one-sided rate PSDs [(rad/s)^2/Hz] on a frequency grid as tones.

        Each grid point k becomes a tone of amplitude sqrt(2 PSD_k Δf_k) with a
        random phase (seeded), so the variance equals the integral of the PSD.
        """
        f = np.asarray(frequency_Hz, dtype=float)
        if f.ndim != 1 or f.size < 2 or np.any(np.diff(f) <= 0):
            raise ValueError("frequency_Hz must be increasing with at least 2 points")
        df = np.gradient(f)
        rng = np.random.default_rng(seed)

        def tones(psd: Sequence[float]) -> tuple[tuple[float, float, float], ...]:
            p = np.asarray(psd, dtype=float)
            if p.shape != f.shape or np.any(p < 0):
                raise ValueError("a PSD must be >= 0 and match frequency_Hz")
            amp = np.sqrt(2.0 * p * df)
            ph = rng.uniform(0.0, 2 * np.pi, f.size)
            return tuple(zip(f.tolist(), amp.tolist(), ph.tolist(), strict=True))

        return cls(tones(psd_az), tones(psd_el))

    def rate_rad_s(self, t_s: np.ndarray) -> np.ndarray:
        """Base rate, shape (2, len(t_s))."""
        out = np.zeros((2, t_s.size))
        for row, tones in enumerate((self.tones_az, self.tones_el)):
            for f_Hz, a, ph in tones:
                out[row] += a * np.sin(2 * np.pi * f_Hz * t_s + ph)
        return out


@dataclass(frozen=True, slots=True)
class GimbalTruth:
    """Both axes, their cross-coupling and the base motion.

    ``coupling_az_from_el`` is the fraction of the elevation motor torque that
    also acts on azimuth (and vice versa).
    """

    az: AxisTruth = field(default_factory=lambda: AxisTruth.of(AZIMUTH))
    el: AxisTruth = field(default_factory=lambda: AxisTruth.of(ELEVATION))
    coupling_az_from_el: float = 0.0
    coupling_el_from_az: float = 0.0
    base: BaseMotion = field(default_factory=BaseMotion)


@dataclass(frozen=True, slots=True)
class PlantState:
    """State of the truth model after ``k`` gyro samples.

    ``x`` is the continuous state, ``history_A`` the buffered motor-current
    commands (2 × H, newest last, one entry per internal step).
    """

    k: int
    x: np.ndarray
    history_A: np.ndarray


@dataclass(frozen=True, slots=True)
class StepOutput:
    """What one gyro sample produces: the measured rates and the drive-side current."""

    rate_rad_s: np.ndarray
    motor_current_A: np.ndarray


class _Layout:
    """Index bookkeeping of the continuous state of one axis."""

    def __init__(self, p: AxisTruth, offset: int) -> None:
        n = offset
        self.amp = n if p.amplifier_bandwidth_Hz is not None else -1
        n += self.amp >= 0
        self.res = n if p.resonance is not None else -1
        n += 2 * (self.res >= 0)
        self.w, self.theta, self.g1, self.g2 = n, n + 1, n + 2, n + 3
        self.end = n + 4


# input columns of the continuous model
_U_I_AZ, _U_I_EL, _U_F_AZ, _U_F_EL, _U_B_AZ, _U_B_EL = range(6)


def _continuous(truth: GimbalTruth) -> tuple[np.ndarray, np.ndarray, list[_Layout], np.ndarray]:
    """Continuous A, B (inputs: delayed motor currents, Coulomb torques, base rates).

    Also returns the rows (over [x, u]) of the motor torque per axis, for stiction.
    """
    lay_az = _Layout(truth.az, 0)
    lay_el = _Layout(truth.el, lay_az.end)
    n = lay_el.end
    A = np.zeros((n, n))
    B = np.zeros((n, 6))
    tau_rows = np.zeros((2, n + 6))
    axes = (
        (truth.az, lay_az, _U_I_AZ, _U_F_AZ, _U_B_AZ),
        (truth.el, lay_el, _U_I_EL, _U_F_EL, _U_B_EL),
    )
    # motor current signal i_m per axis as a row over [x, u]
    i_rows = []
    for p, lay, ui, _, _ in axes:
        row = np.zeros(n + 6)
        if lay.amp >= 0:
            assert p.amplifier_bandwidth_Hz is not None
            wa = 2 * np.pi * p.amplifier_bandwidth_Hz
            A[lay.amp, lay.amp] = -wa
            B[lay.amp, ui] = wa
            row[lay.amp] = 1.0
        else:
            row[n + ui] = 1.0
        i_rows.append(row)
    coupling = (truth.coupling_az_from_el, truth.coupling_el_from_az)
    for ax, (p, lay, _, uf, ub) in enumerate(axes):
        other = axes[1 - ax][0]
        v = p.K_t * i_rows[ax] + coupling[ax] * other.K_t * i_rows[1 - ax]
        tau = v.copy()
        if lay.res >= 0:
            assert p.resonance is not None
            wr = 2 * np.pi * p.resonance.frequency_Hz
            z = p.resonance.damping
            r1, r2 = lay.res, lay.res + 1
            A[r1, r2] = 1.0
            A[r2, r1] = -wr * wr
            A[r2, r2] = -2 * z * wr
            A[r2, :] += v[:n]
            B[r2, :] += v[n:]
            tau[r2] += 2 * (p.resonance.peak_gain - 1.0) * z * wr
        tau_rows[ax] = tau
        A[lay.w, :] += tau[:n] / p.inertia_kgm2
        B[lay.w, :] += tau[n:] / p.inertia_kgm2
        A[lay.w, lay.w] -= p.viscous_friction_Nms_per_rad / p.inertia_kgm2
        B[lay.w, uf] += 1.0 / p.inertia_kgm2
        A[lay.theta, lay.w] = 1.0
        wg2 = p.w_g_rad_s**2
        A[lay.g1, lay.g2] = 1.0
        A[lay.g2, lay.g1] = -wg2
        A[lay.g2, lay.g2] = -2 * p.xi_g * p.w_g_rad_s
        A[lay.g2, lay.w] = wg2
        B[lay.g2, ub] = wg2
    return A, B, [lay_az, lay_el], tau_rows


def _zoh(A: np.ndarray, B: np.ndarray, h_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretization over ``h_s``: (e^{Ah}, ∫_0^h e^{Aσ} dσ B)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * h_s
    M[:n, n:] = B * h_s
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def _split_delay(delay_s: float, h_s: float) -> tuple[int, float]:
    """delay = (m + f)·h with integer m >= 0 and 0 <= f < 1 (near-integers snapped)."""
    q = delay_s / h_s
    m = round(q)
    if abs(q - m) < 1e-9:
        return int(m), 0.0
    m = int(np.floor(q))
    return m, q - m


class DiscreteTruth:
    """The truth model discretized exactly on the internal step.

    Parameters
    ----------
    truth : the parameters
    sample_period_s : the gyro sample period T
    substeps : internal steps per gyro sample (h = T / substeps)

    The current reference is held over each gyro sample (the drives apply it at
    SYNC). :meth:`step` is pure: it returns a new state and never mutates its
    arguments.
    """

    def __init__(self, truth: GimbalTruth, sample_period_s: float, substeps: int = 4) -> None:
        if sample_period_s <= 0 or substeps < 1:
            raise ValueError("sample_period_s must be > 0 and substeps >= 1")
        self.truth = truth
        self.sample_period_s = sample_period_s
        self.substeps = substeps
        self.h_s = h = sample_period_s / substeps
        A, B, self._layouts, self._tau_rows = _continuous(truth)
        self.n_states = A.shape[0]
        self._Phi, Gam = _zoh(A, B, h)
        N = substeps
        self._delay = [_split_delay(truth.az.delay_s, h), _split_delay(truth.el.delay_s, h)]
        # delayed current columns split into "old" (first f·h) and "new" parts
        G_old = np.zeros((self.n_states, 2))
        G_new = np.zeros((self.n_states, 2))
        for ax, (_, f) in enumerate(self._delay):
            b = B[:, [ax]]
            if f == 0.0:
                G_new[:, ax] = Gam[:, ax]
            else:
                Pl, Gl = _zoh(A, b, (1.0 - f) * h)
                _, Ge = _zoh(A, b, f * h)
                G_new[:, ax] = Gl[:, 0]
                G_old[:, ax] = (Pl @ Ge)[:, 0]
        self._G_sub = np.hstack([G_old, G_new, Gam[:, 2:6]])  # u = [old2, new2, fric2, base2]
        depth = max(m for m, _ in self._delay) + 2 + N
        self._H = depth
        # gather indices into the history (newest last) for substep s of a sample
        self._idx_old = np.array(
            [[depth - N + s - m - 1 for s in range(N)] for m, _ in self._delay]
        )
        self._idx_new = np.array([[depth - N + s - m for s in range(N)] for m, _ in self._delay])
        # lifted sample map for the linear case: x+ = Phi^N x + L @ [u_old, u_new, base]
        powers = [np.linalg.matrix_power(self._Phi, N - 1 - s) for s in range(N)]
        self._PhiN = np.linalg.matrix_power(self._Phi, N)
        cols = [np.stack([P @ G for P in powers], axis=2) for G in (G_old, G_new, Gam[:, 4:6])]
        self._L = np.concatenate([c.reshape(self.n_states, 2 * N) for c in cols], axis=1)
        H = self._H
        self._flat_gather = np.concatenate(
            [
                (self._idx_old + np.arange(2)[:, None] * H).ravel(),
                (self._idx_new + np.arange(2)[:, None] * H).ravel(),
            ]
        )
        self._has_base = bool(truth.base.tones_az or truth.base.tones_el)
        self._explicit = any(
            p.coulomb_Nm > 0.0 or p.travel_limits_rad is not None for p in (truth.az, truth.el)
        )
        self._sat = np.array(
            [
                np.inf if p.current_limit_A is None else p.current_limit_A
                for p in (truth.az, truth.el)
            ]
        )
        self._saturates = bool(np.isfinite(self._sat).any())
        self._L_cur = np.ascontiguousarray(self._L[:, : 4 * N])
        # the common case (lifted, no base motion) as one product [Phi^N | L_cur] @ [x; u]:
        # each small matrix product costs more than its arithmetic
        self._PhiN_L_cur = np.ascontiguousarray(np.hstack([self._PhiN, self._L_cur]))
        self._xu = np.zeros(self.n_states + 4 * N)  # scratch input of that product
        self._K_a = np.array([truth.az.K_a, truth.el.K_a])
        self._g1 = np.array([lay.g1 for lay in self._layouts], dtype=np.intp)
        self._bias = np.array([truth.az.gyro_bias_rad_s, truth.el.gyro_bias_rad_s])
        self._biased = bool(self._bias.any())  # a zero bias is not added (x + 0.0 is x, but -0.0)
        q = [p.gyro_quantization_deg_s for p in (truth.az, truth.el)]
        self._quantized = any(q)
        self._q_mask = np.array([bool(v) for v in q])
        self._all_quantized = bool(self._q_mask.all())
        self._lsb_div = np.array([np.deg2rad(v) if v else 1.0 for v in q])
        self._no_base = np.zeros((2, N))
        # ARW [deg/√h] -> rate noise density [rad/s·√s] -> per-sample std
        arw = np.array([truth.az.gyro_arw_deg_sqrt_h, truth.el.gyro_arw_deg_sqrt_h])
        self.noise_std_rad_s = np.deg2rad(arw / 60.0) / np.sqrt(sample_period_s)

    @property
    def lifted(self) -> bool:
        """True when a sample is one exact matrix product (no friction, no stops)."""
        return not self._explicit

    def initial_state(self) -> PlantState:
        """At rest, zero current in the delay line."""
        return PlantState(0, np.zeros(self.n_states), np.zeros((2, self._H)))

    def step(
        self,
        state: PlantState,
        current_ref_A: np.ndarray,
        noise_rad_s: np.ndarray | None = None,
    ) -> tuple[PlantState, StepOutput]:
        """Advance one gyro sample with the current reference held; return the new gyro rates.

        Parameters
        ----------
        state : the state at sample k
        current_ref_A : amplifier references (az, el) [A], held over [kT, (k+1)T)
        noise_rad_s : the gyro's white noise for this sample (drawn by the caller)
        """
        N = self.substeps
        i_m = self._K_a * (
            current_ref_A
            if type(current_ref_A) is np.ndarray and current_ref_A.dtype == np.float64
            else np.asarray(current_ref_A, dtype=float)
        )
        if self._saturates:
            i_m = np.minimum(np.maximum(i_m, -self._sat), self._sat)
        hist = np.empty_like(state.history_A)
        hist[:, :-N] = state.history_A[:, N:]
        hist[:, -N:] = i_m[:, None]
        if not self._explicit and not self._has_base:
            xu = self._xu
            n = self.n_states
            xu[:n] = state.x
            # the method, not np.take: the function form costs a Python wrapper
            hist.ravel().take(self._flat_gather, out=xu[n:])
            x = self._PhiN_L_cur @ xu
            return self._output(state, x, hist, i_m, noise_rad_s)
        gathered = hist.ravel()[self._flat_gather]
        u_old = gathered[: 2 * N].reshape(2, N)
        u_new = gathered[2 * N :].reshape(2, N)
        if self._has_base:
            t = (state.k * N + np.arange(N) + 0.5) * self.h_s
            base = self.truth.base.rate_rad_s(t)
        else:
            base = self._no_base
        if not self._explicit:
            if self._has_base:
                x = self._PhiN @ state.x + self._L @ np.concatenate([gathered, base.ravel()])
            else:
                x = self._PhiN @ state.x + self._L_cur @ gathered
        else:
            x = state.x.copy()
            for s in range(N):
                fric = self._explicit_torque(x, u_new[:, s])
                u = np.concatenate([u_old[:, s], u_new[:, s], fric, base[:, s]])
                x = self._Phi @ x + self._G_sub @ u
                self._stops(x)
        return self._output(state, x, hist, i_m, noise_rad_s)

    def _output(
        self,
        state: PlantState,
        x: np.ndarray,
        hist: np.ndarray,
        i_m: np.ndarray,
        noise_rad_s: np.ndarray | None,
    ) -> tuple[PlantState, StepOutput]:
        """The gyro rates of the new state (bias, noise, quantization) and the step's result."""
        rate = x[self._g1] + self._bias if self._biased else x[self._g1]
        if noise_rad_s is not None:
            rate = rate + noise_rad_s
        if self._quantized:
            quantized = np.rint(rate / self._lsb_div) * self._lsb_div
            rate = quantized if self._all_quantized else np.where(self._q_mask, quantized, rate)
        return PlantState(state.k + 1, x, hist), StepOutput(rate, i_m)

    def _explicit_torque(self, x: np.ndarray, u_new: np.ndarray) -> np.ndarray:
        """Coulomb friction (with sticking) and hard-stop reaction torque per axis.

        Evaluated from the state at the substep start; the drive torque is the
        motor torque signal with the substep's (newest) current command.
        """
        out = np.zeros(2)
        u6 = np.zeros(6)
        u6[[_U_I_AZ, _U_I_EL]] = u_new
        n = self.n_states
        axes = zip((self.truth.az, self.truth.el), self._layouts, strict=True)
        for ax, (p, lay) in enumerate(axes):
            w = x[lay.w]
            tau = float(self._tau_rows[ax, :n] @ x + self._tau_rows[ax, n:] @ u6) - p.viscous_friction_Nms_per_rad * w
            fric = 0.0
            if p.coulomb_Nm > 0.0:
                if abs(w) > p.coulomb_Nm * self.h_s / p.inertia_kgm2:
                    fric = -p.coulomb_Nm * float(np.sign(w))
                else:
                    # sticking: friction cancels the drive torque up to its breakaway value
                    fric = -float(np.clip(tau, -p.coulomb_Nm, p.coulomb_Nm))
            if p.travel_limits_rad is not None:
                lo, hi = p.travel_limits_rad
                net = tau + fric
                if (x[lay.theta] >= hi and net > 0.0) or (x[lay.theta] <= lo and net < 0.0):
                    fric -= net  # the stop takes the torque that pushes into it
            out[ax] = fric
        return out

    def _stops(self, x: np.ndarray) -> None:
        """Inelastic hard stops on the angle (mutates the local working copy only)."""
        for p, lay in zip((self.truth.az, self.truth.el), self._layouts, strict=True):
            if p.travel_limits_rad is None:
                continue
            lo, hi = p.travel_limits_rad
            if x[lay.theta] > hi:
                x[lay.theta] = hi
                x[lay.w] = min(x[lay.w], 0.0)
            elif x[lay.theta] < lo:
                x[lay.theta] = lo
                x[lay.w] = max(x[lay.w], 0.0)

    def stepper(self) -> LiftedStepper | PureStepper:
        """An in-place stepper from the initial state (what the emulator steps per sample).

        Lifted: :class:`LiftedStepper` (one matrix product per sample); with
        friction or stops, :class:`PureStepper` around :meth:`step`.
        """
        return PureStepper(self) if self._explicit else LiftedStepper(self)

    def angle_rad(self, state: PlantState) -> np.ndarray:
        """Angles relative to the base (az, el)."""
        return state.x[[lay.theta for lay in self._layouts]]


#: The lifted stepper recomputes its base-motion phasors from the sample
#: index this often, so that the rotation recurrence's rounding never builds up.
_PHASOR_RESYNC_SAMPLES = 1024


class LiftedStepper:
    """The lifted model stepped in place: one small matrix product per sample.

    The state is ``z = [x; i_m(k), i_m(k-1), ..., i_m(k-D+1); s; c]``: because the
    current is held over a sample, the substep history of :meth:`DiscreteTruth.step`
    holds one value per sample, and each gathered history column is one
    sample's current with a known lag; the columns of ``L`` that read the same
    lag are summed. ``s, c`` are sin/cos of ``ω kT`` per base tone: the base
    rate at substep midpoint ``kT + τ_s`` is ``a sin(ω kT) cos(ω τ_s + φ) +
    a cos(ω kT) sin(ω τ_s + φ)``, so the base term is linear in ``(s, c)``
    and ``(s, c)`` advances by a rotation by ``ω T``. The transition matrix
    ``F`` does all of it at once (delay line shift, rotation); the new sample's
    current is written into ``z`` before the product. Same model as
    :meth:`DiscreteTruth.step`, different rounding (tests compare the two).
    Not thread-safe (the emulator's one caller at a time).
    """

    def __init__(self, model: DiscreteTruth) -> None:
        assert not model._explicit
        self._model = model
        n, N, H = model.n_states, model.substeps, model._H
        # lag in samples of each gathered history column (newest entry = lag 0)
        lag = -((model._flat_gather % H - (H - N)) // N)
        # slots: the lags read, and enough more that a snapshot holds the whole
        # substep history (after a step, slot j + 1 holds the current of lag j)
        self._D = D = max(int(lag.max()) + 1, -(-H // N) + 1)
        tones = [
            (ax, f, a, ph)
            for ax, ts in enumerate((model.truth.base.tones_az, model.truth.base.tones_el))
            for f, a, ph in ts
        ]
        nt = len(tones)
        self._n, self._i0, self._p0 = n, n, n + 2 * D
        size = n + 2 * D + 2 * nt
        F = np.zeros((size, size))
        F[:n, :n] = model._PhiN
        L_cur = model._L_cur
        for col in range(4 * N):
            ax = (col // N) % 2  # [old az, old el, new az, new el], N substeps each
            F[:n, n + 2 * int(lag[col]) + ax] += L_cur[:, col]
        for j in range(1, D):  # the delay line shifts by one sample
            F[n + 2 * j, n + 2 * (j - 1)] = 1.0
            F[n + 2 * j + 1, n + 2 * (j - 1) + 1] = 1.0
        T, h = model.sample_period_s, model.h_s
        L_base = model._L[:, 4 * N :]  # columns ax * N + s
        p0 = self._p0
        self._omega = np.array([2 * np.pi * f for _, f, _, _ in tones])
        for t, (ax, f, a, ph) in enumerate(tones):
            w = 2 * np.pi * f
            tau = (np.arange(N) + 0.5) * h
            cols = L_base[:, ax * N : (ax + 1) * N]
            F[:n, p0 + t] += cols @ (a * np.cos(w * tau + ph))
            F[:n, p0 + nt + t] += cols @ (a * np.sin(w * tau + ph))
            c, s = math.cos(w * T), math.sin(w * T)
            F[p0 + t, p0 + t], F[p0 + t, p0 + nt + t] = c, s
            F[p0 + nt + t, p0 + t], F[p0 + nt + t, p0 + nt + t] = -s, c
        self._nt = nt
        self._F = np.ascontiguousarray(F)
        self._z = np.zeros(size)
        self._z_next = np.zeros(size)
        self._z[p0 + nt :] = 1.0  # cos(0)
        self.k = 0
        az, el = model._layouts
        self._g_az, self._g_el = az.g1, el.g1
        self._K_az, self._K_el = float(model._K_a[0]), float(model._K_a[1])
        self._sat_az, self._sat_el = float(model._sat[0]), float(model._sat[1])
        self._saturates = model._saturates
        self._bias_az, self._bias_el = float(model._bias[0]), float(model._bias[1])
        self._biased = model._biased
        # per axis: the LSB in rad/s, or 0.0 when that axis is not quantized
        self._lsb_az, self._lsb_el = (
            float(model._lsb_div[i]) if model._q_mask[i] else 0.0 for i in range(2)
        )

    def step(
        self, i_ref_az: float, i_ref_el: float, noise_rad_s: np.ndarray | None = None
    ) -> tuple[float, float]:
        """Advance one sample with the references held; the gyro rates (az, el) [rad/s]."""
        i_az = self._K_az * i_ref_az
        i_el = self._K_el * i_ref_el
        if self._saturates:
            i_az = min(max(i_az, -self._sat_az), self._sat_az)
            i_el = min(max(i_el, -self._sat_el), self._sat_el)
        z, out = self._z, self._z_next
        z[self._i0] = i_az
        z[self._i0 + 1] = i_el
        np.matmul(self._F, z, out=out)
        self._z, self._z_next = out, z
        self.k = k = self.k + 1
        if self._nt and k % _PHASOR_RESYNC_SAMPLES == 0:
            wt = self._omega * (k * self._model.sample_period_s)
            p0, nt = self._p0, self._nt
            out[p0 : p0 + nt] = np.sin(wt)
            out[p0 + nt :] = np.cos(wt)
        r_az = out.item(self._g_az)
        r_el = out.item(self._g_el)
        if self._biased:  # a zero bias is not added (x + 0.0 is x, but -0.0)
            r_az += self._bias_az
            r_el += self._bias_el
        if noise_rad_s is not None:
            n_az, n_el = noise_rad_s.tolist()
            r_az += n_az
            r_el += n_el
        # round() is round half to even, as np.rint in DiscreteTruth._output
        if self._lsb_az:
            r_az = round(r_az / self._lsb_az) * self._lsb_az
        if self._lsb_el:
            r_el = round(r_el / self._lsb_el) * self._lsb_el
        return r_az, r_el

    def state(self) -> PlantState:
        """A snapshot as :meth:`DiscreteTruth.step` would hold it."""
        m = self._model
        n, N, H = self._n, m.substeps, m._H
        hist = np.zeros((2, H))
        for j in range(H):
            slot = 1 - ((j - (H - N)) // N)
            hist[:, j] = self._z[n + 2 * slot : n + 2 * slot + 2]
        return PlantState(self.k, self._z[:n].copy(), hist)


class PureStepper:
    """The stepper interface around :meth:`DiscreteTruth.step` (friction, stops)."""

    def __init__(self, model: DiscreteTruth) -> None:
        self._model = model
        self._state = model.initial_state()
        self._u = np.zeros(2)

    @property
    def k(self) -> int:
        """Samples stepped."""
        return self._state.k

    def step(
        self, i_ref_az: float, i_ref_el: float, noise_rad_s: np.ndarray | None = None
    ) -> tuple[float, float]:
        """Advance one sample with the references held; the gyro rates (az, el) [rad/s]."""
        u = self._u
        u[0] = i_ref_az
        u[1] = i_ref_el
        self._state, out = self._model.step(self._state, u, noise_rad_s)
        r_az, r_el = out.rate_rad_s.tolist()
        return r_az, r_el

    def state(self) -> PlantState:
        """The current state."""
        return self._state
