r"""Identification as a stream: feed samples, poll the estimate, stop on convergence.

:class:`OnlineIdentifier` is what a live session runs beside its loop: it is
fed ``(current_ref_A, rate_rad_s)`` per sample (one at a time, or a block to
catch up), and polled for the current estimate of J, B_v (and F_c) with
both kinds of uncertainty and a convergence flag (:class:`LiveEstimate`).
:func:`identify_axis` runs the same object over a recorded log.

Honest uncertainty (:class:`ParameterEstimate`), per parameter:

- ``filter_std``: the filter's standard deviation, from its covariance. It
  covers the measurement noise given the model, nothing else.
- ``model_error``: the difference to the estimate of a second filter run on
  the same data with another representation of the gyro delay (the lag of eq
  12 against the delay itself; the delay against its Padé factor) and, with
  the Coulomb term, of its smoothed sign (:func:`reference_structure_for`).
  It says how much the answer depends on how the model idealizes these; the lag's bias
  against a gimbal with a true delay (J about −0.6 %, B_v about −0.7 … −1.5
  %) shows up here. It is a bias bound, not a standard deviation, and it does
  not cover unmodelled effects (Coulomb friction when the model has none, a
  resonance): those are what the adequacy verdict tests
  (:mod:`identification.consistency`).
- ``total_uncertainty``: ``coverage_factor`` × ``filter_std`` +
  ``model_error``, the half-width of the interval the result states.

Convergence (:class:`ConvergenceCriterion`), checked every 10 ms of data:
every parameter's filter σ below a fraction of its value, and the range of
its estimates at the checks over the last window below a fraction, after a
minimum time.

Pure math: no I/O, no threads, no clocks (time is the sample count times T).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from identification.consistency import (
    ConsistencyReport,
    ConsistencySettings,
    innovation_consistency,
)
from identification.ekf import EkfTuning, ParameterEKF
from identification.errors import FilterDivergedError, IdentificationError
from identification.model import (
    AxisModel,
    DelayModel,
    ModelStructure,
    Parameterization,
    physical_parameters,
)

__all__ = [
    "ConvergenceCriterion",
    "IdentificationResult",
    "LiveEstimate",
    "OnlineIdentifier",
    "ParameterEstimate",
    "identify_axis",
    "reference_structure_for",
]

PARAMETER_NAMES = ("J_kgm2", "B_v_Nms_per_rad", "F_c_Nm")


def reference_structure_for(structure: ModelStructure) -> ModelStructure:
    """The model whose estimate gives the model error of ``structure``'s.

    It represents differently what the model idealizes: the lag of eq 12 is
    compared with the delay itself (``SAMPLES``), a delay-consistent model
    with the other one (``SAMPLES`` with ``PADE2`` and back); with the
    Coulomb term, the reference also smooths its sign over 4 times the width
    (the estimates move with it about as much as with the delay's form).
    """
    other = DelayModel.PADE2 if structure.delay is DelayModel.SAMPLES else DelayModel.SAMPLES
    eps = structure.coulomb_smoothing_rad_s * (4.0 if structure.coulomb else 1.0)
    return ModelStructure(other, structure.coulomb, eps)


@dataclass(frozen=True, slots=True)
class ParameterEstimate:
    """One identified parameter and its two kinds of uncertainty (module docstring).

    Attributes
    ----------
    name : ``J_kgm2``, ``B_v_Nms_per_rad`` or ``F_c_Nm``
    value : the estimate
    filter_std : the filter's standard deviation (measurement noise, model taken as true)
    model_error : |value - the reference model's value| (NaN if not estimated)
    model_error_source : what the model error compares with, e.g. ``"samples"``
    coverage_factor : k of the total uncertainty
    """

    name: str
    value: float
    filter_std: float
    model_error: float
    model_error_source: str
    coverage_factor: float = 3.0

    @property
    def total_uncertainty(self) -> float:
        """k filter_std + model_error (the model error 0 where it was not estimated)."""
        me = 0.0 if math.isnan(self.model_error) else self.model_error
        return self.coverage_factor * self.filter_std + me

    def document(self) -> dict[str, Any]:
        """JSON-ready, each number named for what it is."""
        return {
            "value": self.value,
            "filter_std": self.filter_std,
            "filter_std_is": "standard deviation from the EKF covariance: measurement noise, the model taken as true",
            "model_error": None if math.isnan(self.model_error) else self.model_error,
            "model_error_is": (
                f"|estimate - estimate of the '{self.model_error_source}' model on the same data|: "
                "a bias bound for the delay's representation, not a standard deviation"
                if self.model_error_source
                else "not estimated"
            ),
            "total_uncertainty": self.total_uncertainty,
            "total_uncertainty_is": f"{self.coverage_factor:g} x filter_std + model_error (half-width)",
        }


@dataclass(frozen=True, slots=True)
class ConvergenceCriterion:
    """When the estimate counts as converged.

    Attributes
    ----------
    relative_std : every parameter's filter σ below this fraction of its value
    relative_drift : and the range of its estimates at the checks (every 10
        ms of data) over the last ``drift_window_s`` below this fraction of its value
    drift_window_s : that window
    min_time_s : never before this much data
    coulomb_scale_Nm : F_c's σ and drift are taken relative to max(|F_c|, this)
        (a Coulomb term near 0 has no useful relative scale)
    """

    relative_std: float = 4e-4
    relative_drift: float = 4e-4
    drift_window_s: float = 0.25
    min_time_s: float = 0.5
    coulomb_scale_Nm: float = 0.05

    def __post_init__(self) -> None:
        for name in ("relative_std", "relative_drift", "drift_window_s", "coulomb_scale_Nm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise IdentificationError(f"ConvergenceCriterion.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.min_time_s) and self.min_time_s >= 0.0):
            raise IdentificationError(f"ConvergenceCriterion.min_time_s must be finite and >= 0, got {self.min_time_s!r}")


@dataclass(frozen=True, slots=True)
class LiveEstimate:
    """What a poll returns (:meth:`OnlineIdentifier.estimate`).

    Attributes
    ----------
    samples, time_s : data consumed so far
    inertia, viscous_friction : the estimates of J and B_v
    coulomb_friction : F_c's, or None without the Coulomb term
    converged : the criterion holds now (at its last check; near its edge it
        can drop again for a check)
    converged_at_s : when it first held (None: not yet); it is never reset:
        a session that stops on convergence stops on this
    parameters_released_at_s : when the filter started updating the
        parameters (None: still held, the motion is not out of the noise yet)
    window_nis : the mean NIS of the last consistency window (1 if the model fits)
    """

    samples: int
    time_s: float
    inertia: ParameterEstimate
    viscous_friction: ParameterEstimate
    coulomb_friction: ParameterEstimate | None
    converged: bool
    converged_at_s: float | None
    parameters_released_at_s: float | None
    window_nis: float

    @property
    def parameters(self) -> tuple[ParameterEstimate, ...]:
        """J, B_v (and F_c)."""
        out = (self.inertia, self.viscous_friction)
        return out if self.coulomb_friction is None else (*out, self.coulomb_friction)


@dataclass(frozen=True)
class IdentificationResult:
    """The estimates along the data, at its end, their uncertainty and the consistency evidence.

    Attributes
    ----------
    time_s : the time of each sample on the gyro's clock (k T, lost samples counted), shape (N,)
    inertia_kgm2, inertia_std_kgm2 : J and its filter σ after each sample's update
    viscous_friction_Nms_per_rad, viscous_friction_std_Nms_per_rad : the same for B_v
    innovation_rad_s : y_k minus the predicted x1, per sample
    sample_period_s : T
    innovation_std_rad_s : sqrt(S_k), the filter's predicted innovation σ
    coulomb_friction_Nm, coulomb_friction_std_Nm : F_c and its σ (None without the term)
    structure : the model
    tuning : the filter's tuning
    inertia, viscous_friction, coulomb_friction : the final estimates
        (:class:`ParameterEstimate`)
    reference_structure : the model the model error compares with (None: not estimated)
    consistency : the adequacy verdict and its evidence
    converged_at_s : when the convergence criterion first held (None: never)
    parameters_released_at_s : when the parameters started to be updated
    initial_guess : J, B_v (and F_c) the filter started from
    """

    time_s: np.ndarray
    inertia_kgm2: np.ndarray
    inertia_std_kgm2: np.ndarray
    viscous_friction_Nms_per_rad: np.ndarray
    viscous_friction_std_Nms_per_rad: np.ndarray
    innovation_rad_s: np.ndarray
    sample_period_s: float
    innovation_std_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    coulomb_friction_Nm: np.ndarray | None = None
    coulomb_friction_std_Nm: np.ndarray | None = None
    structure: ModelStructure = field(default_factory=ModelStructure)
    tuning: EkfTuning = field(default_factory=EkfTuning)
    inertia: ParameterEstimate | None = None
    viscous_friction: ParameterEstimate | None = None
    coulomb_friction: ParameterEstimate | None = None
    reference_structure: ModelStructure | None = None
    consistency: ConsistencyReport | None = None
    converged_at_s: float | None = None
    parameters_released_at_s: float | None = None
    initial_guess: dict[str, float] = field(default_factory=dict)

    @property
    def final_inertia_kgm2(self) -> float:
        """J at the last sample."""
        return float(self.inertia_kgm2[-1])

    @property
    def final_inertia_std_kgm2(self) -> float:
        """Its filter σ at the last sample."""
        return float(self.inertia_std_kgm2[-1])

    @property
    def final_viscous_friction_Nms_per_rad(self) -> float:
        """B_v at the last sample."""
        return float(self.viscous_friction_Nms_per_rad[-1])

    @property
    def final_viscous_friction_std_Nms_per_rad(self) -> float:
        """Its filter σ at the last sample."""
        return float(self.viscous_friction_std_Nms_per_rad[-1])

    @property
    def parameters(self) -> tuple[ParameterEstimate, ...]:
        """The final estimates: J, B_v (and F_c)."""
        return tuple(p for p in (self.inertia, self.viscous_friction, self.coulomb_friction) if p is not None)

    def document(self) -> dict[str, Any]:
        """JSON-ready summary: the model, the estimates and what their uncertainties are, the verdict."""
        return {
            "model": {
                "delay": self.structure.delay.value,
                "coulomb": self.structure.coulomb,
                "parameterization": self.tuning.parameterization.value,
                "discretization": self.tuning.discretization.value,
                "measurement_std_rad_s": self.tuning.measurement_std_rad_s,
            },
            "estimates": {p.name: p.document() for p in self.parameters},
            "model_error_reference": None if self.reference_structure is None else self.reference_structure.label,
            "consistency": None if self.consistency is None else self.consistency.document(),
            "converged_at_s": self.converged_at_s,
            "parameters_released_at_s": self.parameters_released_at_s,
            "initial_guess": dict(self.initial_guess),
            "samples": int(self.time_s.size),
            "sample_period_s": self.sample_period_s,
        }


class _History:
    """Per-sample rows [theta (p), the upper triangle of its covariance, nu, S], grown by doubling,
    and each sample's time in sample periods (lost samples included)."""

    def __init__(self, p: int, capacity: int) -> None:
        self.p = p
        self._iu = np.triu_indices(p)
        self._flat = np.ravel_multi_index(self._iu, (p, p))
        self.width = p + self._flat.size + 2
        self.rows = np.empty((max(capacity, 16), self.width))
        self.periods = np.empty(self.rows.shape[0], dtype=np.int64)
        self.n = 0

    def append(self, theta: np.ndarray, cov: np.ndarray, nu: float, S: float, period: int) -> None:
        if self.n == self.rows.shape[0]:
            self.rows = np.concatenate([self.rows, np.empty_like(self.rows)])
            self.periods = np.concatenate([self.periods, np.empty_like(self.periods)])
        self.periods[self.n] = period
        row = self.rows[self.n]
        p = self.p
        row[:p] = theta
        row[p : self.width - 2] = cov.ravel()[self._flat]
        row[-2] = nu
        row[-1] = S
        self.n += 1

    def physical(self, parameterization: Parameterization, start: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(values, standard deviations) of J, B_v (F_c) for rows start .., shape (N, p) each."""
        rows = self.rows[start : self.n]
        p = self.p
        theta = rows[:, :p]
        cov = np.zeros((rows.shape[0], p, p))
        cov[:, self._iu[0], self._iu[1]] = rows[:, p : self.width - 2]
        cov[:, self._iu[1], self._iu[0]] = rows[:, p : self.width - 2]
        values, G = physical_parameters(theta, parameterization)
        var = np.einsum("nij,njk,nik->ni", G, cov, G)
        return values, np.sqrt(np.maximum(var, 0.0))


class OnlineIdentifier:
    r"""J, B_v (and F_c) of one axis from a stream of samples, with the model error beside.

    Feed it ``(current_ref_A, rate_rad_s)`` of each sample in order (row k of
    a log: the rate measured before the current of row k acts); poll
    :meth:`estimate`. A second filter with :func:`reference_structure_for`
    runs on the same samples for the model error unless
    ``estimate_model_error`` is False (half the cost).

    Parameters
    ----------
    model : the known parameters (Table 1)
    sample_period_s : T
    initial_inertia_kgm2, initial_viscous_friction_Nms_per_rad : the guesses (> 0)
    structure : the model (default: eq 15, the paper's lag)
    tuning : the filters' tuning
    criterion : when to call it converged
    consistency : the adequacy tests' settings
    estimate_model_error : run the reference model's filter
    reference_structure : that model (default :func:`reference_structure_for`)
    initial_coulomb_Nm : the guess of F_c (with the Coulomb term)
    capacity_s : history preallocated for this much data (it grows beyond)

    Raises
    ------
    IdentificationError
        Bad guesses or settings (from the filter's constructor).
    FilterDivergedError
        From :meth:`feed`: a filter diverged; the identifier is then
        finished and every later call raises it again.
    """

    def __init__(
        self,
        model: AxisModel,
        sample_period_s: float,
        initial_inertia_kgm2: float,
        initial_viscous_friction_Nms_per_rad: float,
        *,
        structure: ModelStructure | None = None,
        tuning: EkfTuning | None = None,
        criterion: ConvergenceCriterion | None = None,
        consistency: ConsistencySettings | None = None,
        estimate_model_error: bool = True,
        reference_structure: ModelStructure | None = None,
        initial_coulomb_Nm: float = 0.0,
        capacity_s: float = 10.0,
    ) -> None:
        self.structure = ModelStructure() if structure is None else structure
        self.tuning = EkfTuning() if tuning is None else tuning
        self.criterion = ConvergenceCriterion() if criterion is None else criterion
        self.consistency_settings = ConsistencySettings() if consistency is None else consistency
        self.model = model
        self.sample_period_s = float(sample_period_s)
        self.initial_guess = {"J_kgm2": float(initial_inertia_kgm2), "B_v_Nms_per_rad": float(initial_viscous_friction_Nms_per_rad)}
        if self.structure.coulomb:
            self.initial_guess["F_c_Nm"] = float(initial_coulomb_Nm)
        self._guess = (initial_inertia_kgm2, initial_viscous_friction_Nms_per_rad, initial_coulomb_Nm)
        self._filter: ParameterEKF | None = None
        self._reference: ParameterEKF | None = None
        self.reference_structure = (
            (reference_structure or reference_structure_for(self.structure)) if estimate_model_error else None
        )
        # the filters are built at the first sample (they start from its rate);
        # this one checks the arguments now
        ParameterEKF(model, sample_period_s, initial_inertia_kgm2, initial_viscous_friction_Nms_per_rad,
                     self.tuning, structure=self.structure, initial_coulomb_Nm=initial_coulomb_Nm)  # fmt: skip
        T = self.sample_period_s
        p = 3 if self.structure.coulomb else 2
        self._history = _History(p, round(capacity_s / T))
        self._every = max(1, round(0.01 / T))  # the convergence check runs every 10 ms of data
        self._drift_n = max(2, round(self.criterion.drift_window_s / T))
        self._min_n = round(self.criterion.min_time_s / T)
        self._window_n = max(1, round(self.consistency_settings.window_s / T))
        # the estimates at the checks since the parameters were released, one drift window's worth
        self._checkpoints: deque[np.ndarray] = deque(maxlen=self._drift_n // self._every + 1)
        self._converged = False
        self._converged_at: int | None = None
        self._failure: FilterDivergedError | None = None
        self._held_A = 0.0  # the current applied from the last sample fed
        self._periods = 0  # sample periods since the first sample (lost ones included)

    # -- feeding ------------------------------------------------------------------

    @property
    def samples(self) -> int:
        """Samples consumed."""
        return self._history.n

    def _start(self, rate_rad_s: float) -> None:
        J0, B0, F0 = self._guess
        args = (self.model, self.sample_period_s, J0, B0, self.tuning)
        self._filter = ParameterEKF(*args, rate_rad_s, structure=self.structure, initial_coulomb_Nm=F0)
        if self.reference_structure is not None:
            self._reference = ParameterEKF(*args, rate_rad_s, structure=self.reference_structure, initial_coulomb_Nm=F0)

    def feed(self, current_ref_A: float, rate_rad_s: float, lost_before: int = 0) -> None:
        """One sample: its measured rate and the current reference applied from it to the next.

        Parameters
        ----------
        current_ref_A : u_k, applied from this sample to the next
        rate_rad_s : y_k, measured before u_k acts
        lost_before : gyro samples lost between the previous sample and this
            one (the log's ``lost_samples``). Nothing was sent for them, so
            the drive held the previous current over ``lost_before + 1``
            periods: the filters predict that many times before this update.
            Fed as one period apart, a loss reads as a jump in the rate that
            the model cannot make (the consistency test then blames the model,
            and J comes out low).

        Raises
        ------
        FilterDivergedError
            A filter diverged (now or before).
        IdentificationError
            ``lost_before`` negative.
        """
        if self._failure is not None:
            raise self._failure
        if lost_before < 0:
            raise IdentificationError(f"lost_before must be >= 0, got {lost_before!r}")
        if self._filter is None:
            self._start(float(rate_rad_s))
            lost_before = 0  # no earlier sample: nothing was held
        ekf = self._filter
        assert ekf is not None
        try:
            for _ in range(lost_before):
                ekf.predict(self._held_A)
                if self._reference is not None:
                    self._reference.predict(self._held_A)
            self._periods += lost_before
            nu = ekf.update(rate_rad_s)
            self._history.append(ekf.theta_view, ekf.theta_covariance_view, nu, ekf.innovation_variance_rad2_s2, self._periods)
            ekf.predict(current_ref_A)
            if self._reference is not None:
                self._reference.step(current_ref_A, rate_rad_s)
        except FilterDivergedError as exc:
            self._failure = exc
            raise
        self._held_A = current_ref_A
        self._periods += 1
        n = self._history.n
        if n % self._every == 0:
            self._check_convergence(n)

    def feed_block(
        self, current_ref_A: np.ndarray, rate_rad_s: np.ndarray, lost_before: np.ndarray | None = None
    ) -> None:
        """Several samples in order (a consumer catching up); ``lost_before`` as in :meth:`feed`.

        Raises
        ------
        IdentificationError
            Arrays of different lengths, not one-dimensional or not finite;
            a negative or fractional lost count.
        FilterDivergedError
            A filter diverged.
        """
        u = np.asarray(current_ref_A, dtype=float)
        y = np.asarray(rate_rad_s, dtype=float)
        _check_arrays(u, y)
        lost = [0] * u.size if lost_before is None else _lost_counts(lost_before, u.size)
        for uk, yk, nk in zip(u.tolist(), y.tolist(), lost, strict=True):
            self.feed(uk, yk, nk)

    # -- polling --------------------------------------------------------------------

    def _check_convergence(self, n: int) -> None:
        ekf = self._filter
        assert ekf is not None
        if ekf.parameters_released_at < 0:
            self._converged = False
            return
        # sigma now; the drift from the estimates at the checks (every 10 ms) over the window
        now, cov = ekf.parameters()
        self._checkpoints.append(now)
        if len(self._checkpoints) < self._checkpoints.maxlen:  # type: ignore[operator]
            self._converged = False
            return
        values = np.array(self._checkpoints)
        c = self.criterion
        scale = np.abs(now)
        if self.structure.coulomb:
            scale[2] = max(scale[2], c.coulomb_scale_Nm)
        drift = values.max(axis=0) - values.min(axis=0)
        std = np.sqrt(np.maximum(np.diag(cov), 0.0))
        self._converged = n >= self._min_n and bool(
            np.all(std <= c.relative_std * scale) and np.all(drift <= c.relative_drift * scale)
        )
        if self._converged and self._converged_at is None:
            self._converged_at = int(self._history.periods[n - 1]) + 1

    @property
    def converged(self) -> bool:
        """The convergence criterion held at its last check (every 10 ms of data)."""
        return self._converged

    @property
    def converged_at_s(self) -> float | None:
        """When the criterion first held (None: not yet), on the gyro's clock (lost samples included)."""
        return None if self._converged_at is None else self._converged_at * self.sample_period_s

    def _estimates(self) -> tuple[ParameterEstimate, ...]:
        ekf = self._filter
        if ekf is None:
            raise IdentificationError("no sample has been fed yet")
        values, cov = ekf.parameters()
        if self._reference is not None:
            ref, _ = self._reference.parameters()
            errors = np.abs(values - ref)
            source = self._reference.structure.label
        else:
            errors = np.full(values.size, math.nan)
            source = ""
        std = np.sqrt(np.maximum(np.diag(cov), 0.0))
        return tuple(
            ParameterEstimate(PARAMETER_NAMES[j], float(values[j]), float(std[j]), float(errors[j]), source)
            for j in range(values.size)
        )

    def estimate(self) -> LiveEstimate:
        """The current estimate (cheap enough to poll every few ms).

        Raises
        ------
        IdentificationError
            If no sample has been fed.
        FilterDivergedError
            If a filter diverged.
        """
        if self._failure is not None:
            raise self._failure
        est = self._estimates()
        ekf = self._filter
        assert ekf is not None
        h = self._history
        w = min(self._window_n, h.n)
        rows = h.rows[h.n - w : h.n]
        nis = float(np.mean(rows[:, -2] ** 2 / rows[:, -1])) if w else math.nan
        T = self.sample_period_s
        return LiveEstimate(
            h.n, self._periods * T, est[0], est[1], est[2] if len(est) > 2 else None, self._converged,
            self.converged_at_s, self._released_at_s(), nis,
        )  # fmt: skip

    def _released_at_s(self) -> float | None:
        """When the filter released the parameters (None: never), on the gyro's clock."""
        released = self._filter.parameters_released_at if self._filter is not None else -1
        return None if released < 0 else float(self._history.periods[released]) * self.sample_period_s

    def result(self) -> IdentificationResult:
        """Everything so far: the histories, the final estimates, the consistency verdict.

        Raises
        ------
        IdentificationError
            If no sample has been fed.
        FilterDivergedError
            If a filter diverged, has a non-finite or non-positive-definite
            covariance now, or ends with an estimate on its bound.
        """
        if self._failure is not None:
            raise self._failure
        est = self._estimates()
        ekf = self._filter
        assert ekf is not None
        filters = [ekf] if self._reference is None else [ekf, self._reference]
        for f in filters:
            f.check()
            if f.at_bound():
                raise FilterDivergedError(
                    f"the filter ({f.structure.label}) diverged: {', '.join(f.at_bound())} ended on its bound of "
                    f"{self.tuning.parameter_bounds_fraction} times the guess"
                )
        h = self._history
        values, stds = h.physical(ekf.parameterization)
        rows = h.rows[: h.n]
        T = self.sample_period_s
        coulomb = self.structure.coulomb
        report = innovation_consistency(rows[:, -2], rows[:, -1], T, self.consistency_settings)
        return IdentificationResult(
            time_s=h.periods[: h.n] * T,
            inertia_kgm2=values[:, 0].copy(),
            inertia_std_kgm2=stds[:, 0].copy(),
            viscous_friction_Nms_per_rad=values[:, 1].copy(),
            viscous_friction_std_Nms_per_rad=stds[:, 1].copy(),
            innovation_rad_s=rows[:, -2].copy(),
            sample_period_s=T,
            innovation_std_rad_s=np.sqrt(rows[:, -1]),
            coulomb_friction_Nm=values[:, 2].copy() if coulomb else None,
            coulomb_friction_std_Nm=stds[:, 2].copy() if coulomb else None,
            structure=self.structure,
            tuning=self.tuning,
            inertia=est[0],
            viscous_friction=est[1],
            coulomb_friction=est[2] if coulomb else None,
            reference_structure=self.reference_structure,
            consistency=report,
            converged_at_s=self.converged_at_s,
            parameters_released_at_s=self._released_at_s(),
            initial_guess=dict(self.initial_guess),
        )


def _check_arrays(u: np.ndarray, y: np.ndarray) -> None:
    if u.ndim != 1 or y.ndim != 1:
        raise IdentificationError(
            f"current_ref_A and rate_rad_s must be one-dimensional, got shapes {u.shape} and {y.shape}"
        )
    if u.size != y.size:
        raise IdentificationError(f"current_ref_A and rate_rad_s must have the same length, got {u.size} and {y.size}")
    if not (np.isfinite(u).all() and np.isfinite(y).all()):
        raise IdentificationError("current_ref_A and rate_rad_s must be finite (no NaN or inf)")


def _lost_counts(lost_before: np.ndarray, n: int) -> list[int]:
    lost = np.asarray(lost_before, dtype=float)
    if lost.shape != (n,):
        raise IdentificationError(f"lost_before must have one count per sample ({n}), got shape {lost.shape}")
    if not (np.isfinite(lost).all() and (lost >= 0).all() and (lost == np.round(lost)).all()):
        raise IdentificationError("lost_before must be whole numbers >= 0 (samples lost before each sample)")
    return [int(v) for v in lost.tolist()]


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
    *,
    structure: ModelStructure | None = None,
    initial_coulomb_Nm: float = 0.0,
    criterion: ConvergenceCriterion | None = None,
    consistency: ConsistencySettings | None = None,
    estimate_model_error: bool = True,
    lost_before: np.ndarray | None = None,
) -> IdentificationResult:
    """Run the CD-EKF over recorded data of one axis (:class:`OnlineIdentifier` over a log).

    Parameters
    ----------
    model : the known parameters (Table 1)
    sample_period_s : T
    current_ref_A : u_k, the current reference applied from sample k to k+1, shape (N,)
    rate_rad_s : y_k, the gyro rate of sample k (before u_k acts), shape (N,)
    initial_inertia_kgm2, initial_viscous_friction_Nms_per_rad : initial guesses (> 0)
    tuning : see :class:`~identification.ekf.EkfTuning`
    progress : called as ``progress(k, N)`` every ``progress_every`` samples and at the end
    structure : the model (default: eq 15, the paper's lag)
    initial_coulomb_Nm : the guess of F_c (with the Coulomb term)
    criterion, consistency : see :class:`ConvergenceCriterion`, :class:`~identification.consistency.ConsistencySettings`
    estimate_model_error : also run the reference model for the model error
    lost_before : the gyro samples lost before each sample (the log's
        ``lost_samples``; default none), see :meth:`OnlineIdentifier.feed`

    Returns
    -------
    IdentificationResult

    Raises
    ------
    IdentificationError
        If the arrays are not one-dimensional, finite and of the same length
        (at least 2 samples), or a guess is not > 0.
    FilterDivergedError
        If a filter diverged (never a result).
    """
    u = np.asarray(current_ref_A, dtype=float)
    y = np.asarray(rate_rad_s, dtype=float)
    _check_arrays(u, y)
    if u.size < 2:
        raise IdentificationError(f"at least 2 samples are needed, got {u.size}")
    if progress_every < 1:
        raise IdentificationError(f"progress_every must be >= 1, got {progress_every!r}")
    ident = OnlineIdentifier(
        model, sample_period_s, initial_inertia_kgm2, initial_viscous_friction_Nms_per_rad,
        structure=structure, tuning=tuning, criterion=criterion, consistency=consistency,
        estimate_model_error=estimate_model_error, initial_coulomb_Nm=initial_coulomb_Nm,
        capacity_s=u.size * float(sample_period_s),
    )  # fmt: skip
    n = u.size
    lost = [0] * n if lost_before is None else _lost_counts(lost_before, n)
    for k, (uk, yk, nk) in enumerate(zip(u.tolist(), y.tolist(), lost, strict=True)):
        ident.feed(uk, yk, nk)
        if progress is not None and ((k + 1) % progress_every == 0 or k + 1 == n):
            progress(k + 1, n)
    return ident.result()
