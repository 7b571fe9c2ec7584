"""The swept-sine measurement of the output sensitivity S_o and the tests on it
(paper §7, eq 26–27; the singular-value tests of eq 23–25).

With r = 0 and an output disturbance d injected into the feedback
(y_fb = rate + d), the loop's feedback signal is y_fb = S_o d (eq 27). A
stepped sine on d_az alone gives the first column (S_o11, S_o21), on d_el
alone the second. At each frequency the sine runs ``settle`` samples for the
transient to die out, then ``measure`` samples from which the complex
amplitudes of d_j and of each y_fb,i are fitted::

    S_o,ij(f) = Y_i(f) / D_j(f),     y_fb,i = r_i - e_i (from the sample log)

The tests then use the measured matrix in place of the model's:

- nominal performance (eq 23):  max_f sigma_max(W_e S_o) < 1
- robust stability (eq 24):     max_f sigma_max(W_1 T_o) < 1,  T_o = I - S_o
- robust performance (eq 25):   max_f [sigma_max(W_e S_o) + sigma_max(W_1 T_o)]

taken over the measured frequencies only: a peak between them is not seen,
so the grid should be dense where the design report puts the peaks.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import control as ct
import numpy as np

from controller.robustness import response
from rig.analysis.sampled_loop import tone_amplitudes
from rig.loop.injection import Sine, Zero
from rig.procedures.scheduler import Axis, Dwell, Procedure, Retune, SampleWindow, SetDisturbance

AXES: tuple[Axis, Axis] = ("az", "el")


@dataclass(frozen=True)
class SweptSinePlan:
    """The frequencies, level and timing of one S_o measurement.

    Each frequency f runs ``max(settle_periods / f, settle_min_s)`` to settle,
    then ``max(measure_periods / f, measure_min_s)`` to measure.
    """

    frequencies_hz: tuple[float, ...]
    amplitude_rad_s: float
    sample_time_s: float
    settle_periods: float = 2.0
    settle_min_s: float = 0.2
    measure_periods: float = 5.0
    measure_min_s: float = 0.25

    def __post_init__(self) -> None:
        nyquist = 0.5 / self.sample_time_s
        if not self.frequencies_hz:
            raise ValueError("a swept sine needs at least one frequency")
        for f in self.frequencies_hz:
            if not 0.0 < f < nyquist:
                raise ValueError(f"swept-sine frequency {f!r} Hz must be in (0, {nyquist:g}) Hz (Nyquist)")
        if not self.amplitude_rad_s > 0.0:
            raise ValueError(f"swept-sine amplitude must be > 0 rad/s, got {self.amplitude_rad_s!r}")

    def settle_samples(self, f_hz: float) -> int:
        return math.ceil(max(self.settle_periods / f_hz, self.settle_min_s) / self.sample_time_s)

    def measure_samples(self, f_hz: float) -> int:
        return math.ceil(max(self.measure_periods / f_hz, self.measure_min_s) / self.sample_time_s)

    @property
    def duration_s(self) -> float:
        """Simulated (or real) time of the whole measurement, both axes."""
        per_axis = sum(self.settle_samples(f) + self.measure_samples(f) for f in self.frequencies_hz)
        return len(AXES) * per_axis * self.sample_time_s


def log_frequencies(f_min_hz: float, f_max_hz: float, n: int) -> tuple[float, ...]:
    """``n`` frequencies evenly spaced in log between the two, rounded to 4 digits."""
    return tuple(float(f"{f:.4g}") for f in np.geomspace(f_min_hz, f_max_hz, n))


def swept_sine(plan: SweptSinePlan) -> Procedure:
    """The procedure: a stepped sine on d_az (d_el = 0), then on d_el (d_az = 0).

    The sine keeps its phase across the frequency steps (``Retune``); each
    dwell is labelled ``(axis, frequency_hz)``.
    """
    T = plan.sample_time_s
    for axis in AXES:
        sine = Sine(plan.amplitude_rad_s, plan.frequencies_hz[0], T)
        yield SetDisturbance(axis, sine)
        for i, f in enumerate(plan.frequencies_hz):
            if i:
                yield Retune(sine, f)
            yield Dwell(plan.settle_samples(f) + plan.measure_samples(f), (axis, f))
        yield SetDisturbance(axis, Zero())


@dataclass(frozen=True)
class SensitivityMeasurement:
    """The measured S_o(e^{j 2 pi f T}).

    Attributes
    ----------
    frequencies_hz : (nf,)
    S_o : (nf, 2, 2) complex; ``S_o[k, i, j]`` from d_j to y_fb,i
    saturated : (nf, 2) bool; the current was limited at some sample of the
        dwell (settling included) of column j at f
    lost_samples : (nf, 2) int; gyro samples lost in that dwell (the fit's
        time base t = n T does not hold across a gap)
    """

    frequencies_hz: np.ndarray
    S_o: np.ndarray
    saturated: np.ndarray
    lost_samples: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(nf, 2): the dwell neither saturated nor lost a sample."""
        return ~self.saturated & (self.lost_samples == 0)

    def frd(self) -> ct.FrequencyResponseData:
        """As python-control's FRD (2 x 2, frequencies in rad/s)."""
        return ct.frd(np.moveaxis(self.S_o, 0, -1), 2 * np.pi * self.frequencies_hz)

    def sigma(self) -> np.ndarray:
        """Singular values (nf, 2), largest first."""
        return np.linalg.svd(self.S_o, compute_uv=False)


def measure_sensitivity(
    samples: np.ndarray, windows: Sequence[SampleWindow], plan: SweptSinePlan
) -> SensitivityMeasurement:
    """S_o from the run's sample log and the procedure's dwell windows.

    Raises
    ------
    ValueError
        A frequency of the plan has no complete window for an axis, or a
        window lies outside the log.
    """
    T = plan.sample_time_s
    by_label: dict[Hashable, SampleWindow] = {w.label: w for w in windows}
    nf = len(plan.frequencies_hz)
    S = np.zeros((nf, 2, 2), complex)
    saturated = np.zeros((nf, 2), bool)
    lost = np.zeros((nf, 2), int)
    y_fb = [samples[f"reference_{a}_rad_s"] - samples[f"error_{a}_rad_s"] for a in AXES]
    sat = samples["saturated_az"].astype(bool) | samples["saturated_el"].astype(bool)
    for k, f in enumerate(plan.frequencies_hz):
        for j, axis in enumerate(AXES):
            w = by_label.get((axis, f))
            if w is None:
                raise ValueError(f"swept sine: no measurement of {axis} at {f:g} Hz in the run")
            start, stop = w.start + plan.settle_samples(f), w.stop
            if stop > len(samples) or start >= stop:
                raise ValueError(f"swept sine: window {w} outside the {len(samples)} samples logged")
            (D,) = tone_amplitudes(samples[f"disturbance_{axis}_rad_s"][start:stop], [f], T)
            for i in range(2):
                (Y,) = tone_amplitudes(y_fb[i][start:stop], [f], T)
                S[k, i, j] = Y / D
            saturated[k, j] = bool(np.any(sat[w.start : stop]))
            lost[k, j] = int(np.sum(samples["lost_samples"][w.start : stop]))
    return SensitivityMeasurement(np.asarray(plan.frequencies_hz, float), S, saturated, lost)


@dataclass(frozen=True)
class MeasuredRobustness:
    """The singular-value tests on a measured S_o (module docstring).

    Attributes
    ----------
    ws, wt : (nf,) sigma_max(W_e S_o) and sigma_max(W_1 T_o) at each frequency
    """

    frequencies_hz: np.ndarray
    ws: np.ndarray
    wt: np.ndarray

    @property
    def rp(self) -> np.ndarray:
        return self.ws + self.wt

    def peak(self, values: np.ndarray) -> tuple[float, float]:
        """(peak, frequency in Hz) of one of ``ws``, ``wt``, ``rp``."""
        k = int(np.argmax(values))
        return float(values[k]), float(self.frequencies_hz[k])


def weighted_tests(
    measurement: SensitivityMeasurement, performance_weight: ct.StateSpace, uncertainty_weight: ct.StateSpace
) -> MeasuredRobustness:
    """sigma_max(W_e S_o), sigma_max(W_1 T_o) at the measured frequencies (weights at s = j w)."""
    w = 2 * np.pi * measurement.frequencies_hz
    S = measurement.S_o
    T = np.eye(2) - S

    We = np.moveaxis(response(performance_weight, w), -1, 0)  # (nf, 2, 2)
    W1 = np.moveaxis(response(uncertainty_weight, w), -1, 0)
    ws = np.linalg.svd(We @ S, compute_uv=False)[:, 0]
    wt = np.linalg.svd(W1 @ T, compute_uv=False)[:, 0]
    return MeasuredRobustness(measurement.frequencies_hz, ws, wt)


__all__ = [
    "AXES",
    "MeasuredRobustness",
    "SensitivityMeasurement",
    "SweptSinePlan",
    "log_frequencies",
    "measure_sensitivity",
    "swept_sine",
    "weighted_tests",
]
