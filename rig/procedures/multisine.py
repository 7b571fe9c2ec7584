"""The periodic multisine measurement of the 2x2 S_o: both axes at once.

Two experiments with an orthogonal sign pattern: A injects (m_az, m_el), B
(m_az, -m_el), so that per bin the 2x2 S_o separates (rig.analysis.frf).
Each signal is periodic with N samples: every DFT bin of the period from
``f_min`` (the period is 1 / f_min, snapped to samples) to ``f_max`` is
excited, or a log-thinned subset. Per axis:

- amplitude per bin from the design's predicted K S_o: the same current at
  every bin (d_k = c / |K S_o(f_k)|), at the largest level c whose
  predicted current (both experiments, both axes) peaks at
  ``current_fraction`` of the current limit and slews at the same fraction
  of the slew limit. The relative error of S_o at a bin is the noise over
  the injected amplitude there; where |K S_o| is small (low frequencies)
  the current is cheap, and a larger d there outweighs the drive's
  quantization wandering at low frequency, which leaks into the lowest bins
  of a period;
- phases: Schroeder's, then iterated (clip the predicted current, keep the
  phases of the result, restore the amplitudes) for a low crest factor of
  the current, which is what meets the limit; then each axis' period is
  started (a circular shift) where its signal and its slope are smallest,
  so that starting, flipping the sign of d_el and stopping jump little;
- the level is then set on the predicted current of the whole procedure,
  transients of the start, the flip and the end included (the design's loop
  simulated on the planned injection).

Settling periods come first and are discarded: as many whole periods as
the design's predicted loop says the transient of the start (or of the sign
flip) needs to add less than a third of the accuracy to a period's
estimate, at least one. Then ``periods`` measured periods, whose spread
gives the noise. Quiet dwells open and close the procedure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rig.analysis.loop_model import LoopModel
from rig.analysis.measurement import Accuracy, Segment, SegmentKind
from rig.loop.injection import Samples, Zero
from rig.procedures.scheduler import Dwell, Procedure, SetDisturbance
from rig.procedures.stepped_sine import check_frequencies

#: The lowest f_min: a 10 s period. The procedure runs at least 2 x (1 + 2) periods
#: (80 s with the default 3 measured ones), and the band of the design's peaks
#: asks for f_min below 0.86 Hz, not for a tenth of it.
MIN_F_MIN_HZ = 0.1
#: Iterations of the crest-factor reduction.
CREST_ITERATIONS = 60
SIGNS = ((1.0, 1.0), (1.0, -1.0))  # experiment A, B: the sign of (d_az, d_el)


@dataclass(frozen=True)
class MultisinePlan:
    """One multisine measurement, ready to run (see :func:`design_multisine`).

    Attributes
    ----------
    period_samples : N
    bins : excited DFT bins of the period (f = bin / (N T)), ascending
    amplitudes_rad_s, phases_rad : (2, len(bins)) per axis: d_j = sum_k a cos(2 pi k n / N + phi)
    periods : measured periods per experiment; settle_periods : discarded before them
    quiet_samples : length of each quiet dwell's measured part; end_settle_samples : before it, at the end
    predicted_peak_current_A : (experiment, axis); predicted_crest_factor : (axis,) of the current
    """

    sample_time_s: float
    period_samples: int
    bins: tuple[int, ...]
    amplitudes_rad_s: np.ndarray
    phases_rad: np.ndarray
    periods: int
    settle_periods: int
    quiet_samples: int
    end_settle_samples: int
    current_limit_A: float
    current_fraction: float
    predicted_peak_current_A: np.ndarray
    predicted_crest_factor: np.ndarray

    @property
    def frequencies_hz(self) -> np.ndarray:
        return np.asarray(self.bins, dtype=float) / (self.period_samples * self.sample_time_s)

    @property
    def period_s(self) -> float:
        return self.period_samples * self.sample_time_s

    @property
    def duration_s(self) -> float:
        """Loop time of the whole procedure."""
        n = 2 * (self.settle_periods + self.periods) * self.period_samples
        return (n + 2 * self.quiet_samples + self.end_settle_samples) * self.sample_time_s

    def signal(self, axis: int) -> np.ndarray:
        """One period of m_axis."""
        X = np.zeros(self.period_samples // 2 + 1, complex)
        X[list(self.bins)] = self.amplitudes_rad_s[axis] * np.exp(1j * self.phases_rad[axis]) * self.period_samples / 2
        return np.fft.irfft(X, self.period_samples)

    def injection(self, axis: int) -> np.ndarray:
        """d_axis over both experiments, settling periods included."""
        m = self.signal(axis)
        reps = self.settle_periods + self.periods
        return np.concatenate([np.tile(SIGNS[e][axis] * m, reps) for e in (0, 1)])


def grid_bins(f_min_hz: float, f_max_hz: float, points: int | None, sample_time_s: float) -> tuple[int, np.ndarray]:
    """(N, bins): the period 1 / f_min snapped to samples and its excited bins up to f_max
    (all of them, or ``points`` of them spread evenly in log).

    Raises
    ------
    ValueError
        A frequency outside (0, Nyquist), f_max below f_min, a period of fewer than 8
        samples or longer than 10 s.
    """
    check_frequencies((f_min_hz, f_max_hz), sample_time_s, "multisine frequency")
    if f_max_hz < f_min_hz:
        raise ValueError(f"multisine: f_max {f_max_hz:g} Hz is below f_min {f_min_hz:g} Hz")
    if f_min_hz < MIN_F_MIN_HZ:
        raise ValueError(
            f"multisine: f_min {f_min_hz:g} Hz gives a period of {1.0 / f_min_hz:g} s "
            f"(at most {1.0 / MIN_F_MIN_HZ:g} s: f_min >= {MIN_F_MIN_HZ:g} Hz)"
        )
    N = round(1.0 / (f_min_hz * sample_time_s))
    if N < 8:
        raise ValueError(f"multisine: f_min {f_min_hz:g} Hz gives a period of {N} samples (at least 8)")
    top = min(math.floor(f_max_hz * N * sample_time_s + 1e-9), (N - 1) // 2)
    every = np.arange(1, top + 1)
    if points is None or points >= every.size:
        return N, every
    if points < 1:
        raise ValueError(f"multisine: {points} points; at least 1")
    n = points
    while True:  # the nearest bins of a log grid, as many distinct ones as asked
        chosen = np.unique(np.clip(np.round(np.geomspace(1, top, n)).astype(int), 1, top))
        if chosen.size >= points or n > 50 * points:
            return N, chosen
        n += 1


def schroeder_phases(n: int) -> np.ndarray:
    """phi_k = -pi k (k + 1) / n: a low crest factor for a flat spectrum."""
    k = np.arange(n)
    return -np.pi * k * (k + 1) / n


def low_crest_phases(magnitudes: np.ndarray, bins: np.ndarray, N: int, iterations: int = CREST_ITERATIONS) -> np.ndarray:
    """Phases of the bins that make sum |c_k| cos(2 pi k n / N + phi_k) peak low
    (Schroeder's, then clip and restore, keeping the best)."""
    phi = schroeder_phases(bins.size)
    best, best_crest = phi, math.inf
    for _ in range(iterations):
        X = np.zeros(N // 2 + 1, complex)
        X[bins] = magnitudes * np.exp(1j * phi)
        x = np.fft.irfft(X, N)
        crest = float(np.max(np.abs(x)) / max(np.std(x), 1e-300))
        if crest < best_crest:
            best, best_crest = phi, crest
        level = 0.9 * np.max(np.abs(x))
        phi = np.angle(np.fft.rfft(np.clip(x, -level, level))[bins])
    return best


def design_multisine(
    model: LoopModel,
    f_min_hz: float,
    f_max_hz: float,
    points: int | None,
    current_limit_A: float,
    slew_limit_A_per_s: float,
    current_fraction: float = 0.5,
    periods: int = 3,
    accuracy: Accuracy | None = None,
    quiet_s: float = 0.25,
    current_tolerance_A: float = 1e-3,
) -> MultisinePlan:
    """The plan (module docstring) from the design's predicted loop.

    Raises
    ------
    ValueError
        Bad frequencies (see :func:`grid_bins`), a fraction outside (0, 1],
        fewer than 2 measured periods, or a predicted loop that never settles.
    """
    T = model.sample_time_s
    accuracy = accuracy if accuracy is not None else Accuracy()
    if not 0.0 < current_fraction <= 1.0:
        raise ValueError(f"multisine current fraction {current_fraction!r} must be in (0, 1]")
    if periods < 2:
        raise ValueError(f"multisine needs at least 2 measured periods (their spread is the noise), got {periods}")
    N, bins = grid_bins(f_min_hz, f_max_hz, points, T)
    f = bins / (N * T)
    KS = model.current_gain(f)  # (bins, 2 currents, 2 inputs)
    phases = np.empty((2, bins.size))
    for j in range(2):  # each axis' phases for its own current
        psi = low_crest_phases(np.abs(KS[:, j, j]), bins, N)
        phases[j] = psi - np.angle(KS[:, j, j])
    unit = np.stack([1.0 / np.maximum(np.abs(KS[:, j, j]), 1e-12) for j in range(2)])  # a flat current spectrum
    for j in range(2):
        phases[j] = _quiet_start(unit[j], phases[j], bins, N)
    peak, crest = _predicted_current(KS, unit, phases, bins, N)
    # per-axis level for its own current in steady state, ...
    own = np.array([max(peak[:, j].max(), 1e-300) for j in range(2)])
    amps = unit * (current_fraction * current_limit_A / own)[:, None]
    settle = _settle_periods(model, amps, phases, bins, N, accuracy)
    quiet = round(quiet_s / T)
    end = _end_settle(model, amps, phases, bins, N, current_tolerance_A)
    plan = MultisinePlan(
        T, N, tuple(int(b) for b in bins), amps, phases, periods, settle, quiet, end,
        current_limit_A, current_fraction, peak, crest,
    )  # fmt: skip
    # ... then one factor so that the whole procedure's current, transients included, meets the fraction
    sim_peak, sim_slew = _simulated_current(model, plan)
    factor = min(current_fraction * current_limit_A / sim_peak, current_fraction * slew_limit_A_per_s / sim_slew)
    steady, _ = _predicted_current(KS, amps * factor, phases, bins, N)
    return replace(plan, amplitudes_rad_s=amps * factor, predicted_peak_current_A=np.maximum(steady, sim_peak * factor))


def _predicted_current(
    KS: np.ndarray, amps: np.ndarray, phases: np.ndarray, bins: np.ndarray, N: int
) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state peak current (experiment, axis) and crest factor per axis."""
    peak = np.zeros((2, 2))
    crest = np.zeros(2)
    for e, signs in enumerate(SIGNS):
        D = np.stack([signs[j] * amps[j] * np.exp(1j * phases[j]) for j in range(2)])  # (2, bins)
        U = np.einsum("kij,jk->ik", KS, D)  # (2 currents, bins)
        for i in range(2):
            X = np.zeros(N // 2 + 1, complex)
            X[bins] = U[i] * N / 2
            u = np.fft.irfft(X, N)
            peak[e, i] = np.max(np.abs(u))
            crest[i] = max(crest[i], peak[e, i] / max(np.std(u), 1e-300))
    return peak, crest


def _quiet_start(magnitudes: np.ndarray, phases: np.ndarray, bins: np.ndarray, N: int) -> np.ndarray:
    """The phases shifted so that the period starts where the signal and its slope are smallest."""
    X = np.zeros(N // 2 + 1, complex)
    X[bins] = magnitudes * np.exp(1j * phases)
    x = np.fft.irfft(X, N)
    slope = np.abs(np.diff(np.r_[x, x[:1]]))
    n = int(np.argmin(np.abs(x) / np.max(np.abs(x)) + slope / max(np.max(slope), 1e-300)))
    return np.asarray(phases + 2 * np.pi * bins * n / N)


def _simulated_current(model: LoopModel, plan: MultisinePlan) -> tuple[float, float]:
    """Peak |u| and peak slew [A/s] of the design's loop over the planned injection, from rest."""
    A, B, C, D = (np.asarray(m) for m in (model.system.A, model.system.B, model.system.C, model.system.D))
    Cu, Du = C[2:], D[2:]
    d = np.stack([plan.injection(0), plan.injection(1)], axis=1)
    d = np.vstack([d, np.zeros((plan.end_settle_samples + plan.quiet_samples, 2))])
    x = np.zeros(A.shape[0])
    u = np.empty((d.shape[0], 2))
    for n, dn in enumerate(d):
        u[n] = Cu @ x + Du @ dn
        x = A @ x + B @ dn
    return float(np.max(np.abs(u))), float(np.max(np.abs(np.diff(u, axis=0)))) / model.sample_time_s


def _steady_state(model: LoopModel, amps: np.ndarray, phases: np.ndarray, bins: np.ndarray, N: int, signs: tuple[float, float]) -> np.ndarray:
    """The loop's state at a period boundary in the multisine's steady state."""
    f = bins / (N * model.sample_time_s)
    x = np.zeros(np.asarray(model.system.A).shape[0])
    for j in range(2):
        for k, fk in enumerate(f):
            # d = a cos(w n + phi) = Im(a e^{j (phi + pi/2)} e^{j w n}); at n = 0
            X = model.state_response(float(fk), j) * amps[j, k] * signs[j]
            x += np.imag(X * np.exp(1j * (phases[j, k] + np.pi / 2)))
    return x


def _settle_periods(
    model: LoopModel, amps: np.ndarray, phases: np.ndarray, bins: np.ndarray, N: int, accuracy: Accuracy
) -> int:
    """Whole periods for the start's transient and for the sign flip's (at least one)."""
    f = bins / (N * model.sample_time_s)
    S = np.abs(model.sensitivity(f))  # (bins, 2, 2)
    tol = np.full((4, bins.size), np.inf)
    for i in range(2):
        for k in range(bins.size):
            tol[i, k] = min(accuracy.transient_tolerance(float(amps[j, k]), float(S[k, i, j])) for j in range(2))
    xa = _steady_state(model, amps, phases, bins, N, SIGNS[0])
    xb = _steady_state(model, amps, phases, bins, N, SIGNS[1])
    zero = np.zeros_like(xa)
    n = max(
        model.settle_samples(zero, -xa, tol, (f, N)),  # from rest
        model.settle_samples(zero, xa - xb, tol, (f, N)),  # the sign of d_el flips
    )
    return max(1, math.ceil(n / N))


def _end_settle(
    model: LoopModel, amps: np.ndarray, phases: np.ndarray, bins: np.ndarray, N: int, current_tolerance_A: float
) -> int:
    """Samples until the current's transient after the injection stops is within the tolerance."""
    xb = _steady_state(model, amps, phases, bins, N, SIGNS[1])
    tol = np.array([np.inf, np.inf, current_tolerance_A, current_tolerance_A])
    return model.settle_samples(np.zeros_like(xb), xb, tol)


def multisine(plan: MultisinePlan) -> Procedure:
    """The procedure (module docstring); each dwell is labelled with its :class:`Segment`."""
    N = plan.period_samples
    per_experiment = plan.settle_periods + plan.periods
    total = 2 + 2 * per_experiment
    index = 1
    yield Dwell(plan.quiet_samples, Segment(SegmentKind.QUIET_START, index=index, total=total))
    yield SetDisturbance("az", Samples(plan.injection(0)))
    yield SetDisturbance("el", Samples(plan.injection(1)))
    for e in (0, 1):
        for p in range(per_experiment):
            index += 1
            settling = p < plan.settle_periods
            kind = SegmentKind.SETTLE if settling else SegmentKind.PERIOD
            period = p if settling else p - plan.settle_periods
            yield Dwell(N, Segment(kind, experiment=e, period=period, index=index, total=total))
    yield SetDisturbance("az", Zero())
    yield SetDisturbance("el", Zero())
    end = Segment(SegmentKind.QUIET_END, settle_samples=plan.end_settle_samples, index=total, total=total)
    yield Dwell(plan.end_settle_samples + plan.quiet_samples, end)


__all__ = ["MultisinePlan", "design_multisine", "grid_bins", "low_crest_phases", "multisine", "schroeder_phases"]
