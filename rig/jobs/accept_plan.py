"""What an acceptance run injects: the method's plan from the rig file, the
options and the design's predicted loop."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np

from controller.artifact import ControllerArtifact
from controller.weights import performance_weight, uncertainty_weight
from rig.analysis.criteria import Band, predicted_peaks
from rig.analysis.frf import FrequencyResponse, assemble_tones, estimate_tone, multisine_estimate
from rig.analysis.loop_model import LoopModel, nominal_sampled_plant
from rig.analysis.measurement import Accuracy, Segment, SegmentKind
from rig.analysis.refine import peak_figures
from rig.config.acceptance import Method
from rig.config.rigfile import RigConfig
from rig.procedures.multisine import MultisinePlan, design_multisine, grid_bins, multisine
from rig.procedures.scheduler import Procedure
from rig.procedures.stepped_sine import (
    SteppedSinePlan,
    log_frequencies,
    planned_duration_s,
    stepped_sine,
)

Segments = list[tuple[Segment, int, int]]

#: The most frequencies --frequencies may ask for (the rig file's stepped_points is bounded the same).
MAX_POINTS = 1000


@dataclass(frozen=True)
class FrequencyOption:
    """``--frequencies F_MIN F_MAX N``: the ends in either order."""

    f_min_hz: float
    f_max_hz: float
    points: int

    @classmethod
    def parse(cls, values: list[str], sample_rate_hz: float) -> FrequencyOption:
        """Raises ValueError naming the bad value and what is allowed."""
        nyquist = sample_rate_hz / 2.0
        ends = []
        for text in values[:2]:
            try:
                f = float(text)
            except ValueError:
                raise ValueError(f"--frequencies: {text!r} is not a frequency in Hz") from None
            if not (math.isfinite(f) and 0.0 < f < nyquist):
                raise ValueError(f"--frequencies: {text} Hz must be in (0, {nyquist:g}) Hz (Nyquist)")
            ends.append(f)
        try:
            n = int(values[2])
        except ValueError:
            raise ValueError(f"--frequencies: N = {values[2]!r} must be a whole number of frequencies >= 1") from None
        if not 1 <= n <= MAX_POINTS:
            raise ValueError(f"--frequencies: N = {n} must be >= 1 and <= {MAX_POINTS}")
        lo, hi = sorted(ends)
        return cls(lo, hi, n)

    def check(self, method: Method, sample_time_s: float) -> None:
        """What else the method needs of them (a multisine: a period of at least 8 samples).

        Raises
        ------
        ValueError
            Naming the value and what is allowed.
        """
        if method is Method.MULTISINE:
            grid_bins(self.f_min_hz, self.f_max_hz, self.points, sample_time_s)


def accuracy_of(cfg: RigConfig) -> Accuracy:
    a = cfg.acceptance
    return Accuracy(a.accuracy_db, a.accuracy_deg, a.accuracy_floor_db)


def computation_delay(artifact: ControllerArtifact) -> float:
    """The computation delay the design assumed, in sample periods (whole samples and a fraction)."""
    return artifact.computation_delay_samples + artifact.computation_delay_fraction


def nominal_plant(cfg: RigConfig, artifact: ControllerArtifact) -> ct.StateSpace:
    """The nominal plant sampled as the rig runs it: held input, exact delay, the
    artifact's computation delay."""
    spec = cfg.design_spec()
    return nominal_sampled_plant((spec.azimuth, spec.elevation), artifact.sample_time_s, computation_delay(artifact))


def predicted_loop(cfg: RigConfig, artifact: ControllerArtifact) -> LoopModel:
    """The design's loop: :func:`nominal_plant` with the artifact's controller."""
    return LoopModel.of(nominal_plant(cfg, artifact), artifact.discrete)


def default_stepped_frequencies(cfg: RigConfig, artifact: ControllerArtifact) -> tuple[float, ...]:
    """The rig file's log grid, with the frequencies where the design report puts
    the NP, RS and RP peaks added (unless a grid point is within 2 % of one)."""
    a = cfg.acceptance
    f_max = a.stepped_f_max_fraction * cfg.rig.sample_rate_hz
    freqs = list(log_frequencies(a.stepped_f_min_hz, f_max, a.stepped_points))
    figures = artifact.robustness.get("discrete") or {}
    for key in ("nominal_performance", "robust_stability", "robust_performance"):
        f = figures.get(f"{key}_peak_hz")
        near = isinstance(f, float) and any(abs(g - f) <= 0.02 * f for g in freqs)
        if isinstance(f, float) and a.stepped_f_min_hz <= f <= f_max and not near:
            freqs.append(float(f"{f:.4g}"))
    return tuple(sorted(freqs))


def required_band(cfg: RigConfig, model: LoopModel) -> Band:
    """The band the measured grid must cover (rig.analysis.criteria.Band): around
    the peaks of NP, RS and RP that the design's loop predicts."""
    spec = cfg.design_spec()
    We, W1 = performance_weight(spec.weights.performance), uncertainty_weight(spec.weights)
    return Band.around(predicted_peaks(model.sensitivity, We, W1, cfg.rig.sample_rate_hz), cfg.rig.sample_rate_hz)


def _check_band(band: Band, f_hz: np.ndarray, what: str, required: bool) -> None:
    why = band.shortfall(f_hz) if required else ""
    if why:
        raise ValueError(f"{what}: {why}")


@dataclass(frozen=True)
class MethodPlan:
    """One method, ready to run and to be read back."""

    method: Method
    text: str
    duration_s: float  # planned loop time (a stepped sine's refinement comes on top)
    procedure: Callable[[], Procedure]
    predicted_peak_A: Callable[[Segment], float]
    estimate: Callable[[np.ndarray, Segments, bool], FrequencyResponse]
    max_predicted_peak_A: float = 0.0  # the largest current the plan is predicted to ask for
    multisine: MultisinePlan | None = None
    stepped: SteppedSinePlan | None = None
    frequencies_hz: tuple[float, ...] = ()
    band: Band | None = None  # the band the measured frequencies must cover

    def to_json(self) -> dict[str, object]:
        doc: dict[str, object] = {"method": self.method.value, "text": self.text, "planned_loop_time_s": self.duration_s}
        if self.band is not None:
            doc["required_band_hz"] = [self.band.f_min_hz, self.band.f_max_hz]
            doc["required_points"] = self.band.points_needed
        if self.multisine is not None:
            p = self.multisine
            doc.update({
                "period_samples": p.period_samples, "bins": list(p.bins), "periods": p.periods,
                "settle_periods": p.settle_periods, "amplitudes_rad_s": p.amplitudes_rad_s[:, 0].tolist(),
                "predicted_peak_current_A": p.predicted_peak_current_A.tolist(),
                "predicted_crest_factor": p.predicted_crest_factor.tolist(), "current_fraction": p.current_fraction,
            })  # fmt: skip
        if self.stepped is not None:
            doc.update({"frequencies_hz": list(self.frequencies_hz), "amplitude_rad_s": self.stepped.amplitude_rad_s})
        return doc


def method_plan(
    cfg: RigConfig,
    artifact: ControllerArtifact,
    model: LoopModel,
    method: Method,
    frequencies: FrequencyOption | None,
    amplitude_rad_s: float | None,
    current_tolerance_A: float,
    require_band: bool = True,
) -> MethodPlan:
    """The plan of ``method`` (rig file defaults, options over them).

    ``require_band`` False: a grid that misses :func:`required_band` is
    planned all the same (a diagnostic measurement: its validity check fails).

    Raises
    ------
    ValueError
        Frequencies or an amplitude out of range, a grid that does not cover
        :func:`required_band`, a predicted loop that is unstable or never settles.
    """
    if not model.stable():
        raise ValueError("the design's predicted loop (nominal plant, sampled) is unstable: nothing to accept")
    a, T = cfg.acceptance, cfg.rig.sample_time_s
    accuracy = accuracy_of(cfg)
    limits = cfg.rig.limits
    band = required_band(cfg, model)
    source = "--frequencies" if frequencies else "the rig file's [acceptance] grid"
    if method is Method.MULTISINE:
        f_min = frequencies.f_min_hz if frequencies else a.multisine_f_min_hz
        f_max = frequencies.f_max_hz if frequencies else a.multisine_f_max_fraction * cfg.rig.sample_rate_hz
        points = frequencies.points if frequencies else None
        N, bins = grid_bins(f_min, f_max, points, T)
        _check_band(band, bins / (N * T), f"multisine, {source}", require_band)
        ms = design_multisine(
            model, f_min, f_max, points, limits.current_limit_A, limits.slew_limit_A_per_s, a.current_fraction,
            a.multisine_periods, accuracy, current_tolerance_A=current_tolerance_A,
        )  # fmt: skip
        f = ms.frequencies_hz
        peak = float(ms.predicted_peak_current_A.max())
        text = (
            f"multisine, {f.size} frequencies {f[0]:g}..{f[-1]:g} Hz on both axes at once, 2 experiments x "
            f"({ms.settle_periods} settling + {ms.periods} measured) periods of {ms.period_s:g} s, "
            f"predicted peak current {peak:.2f} A ({100 * a.current_fraction:g} % of the limit)"
        )

        def estimate_ms(rows: np.ndarray, segs: Segments, complete: bool) -> FrequencyResponse:
            periods = [s for s in segs if s[0].kind is SegmentKind.PERIOD]
            return multisine_estimate(rows, periods, ms.bins, ms.period_samples, T, complete)

        def peak_ms(seg: Segment) -> float:
            return peak if seg.kind in (SegmentKind.SETTLE, SegmentKind.PERIOD) else 0.0

        return MethodPlan(
            method, text, ms.duration_s, lambda: multisine(ms), peak_ms, estimate_ms, peak, multisine=ms, band=band
        )  # fmt: skip
    freqs = default_stepped_frequencies(cfg, artifact)
    if frequencies is not None:
        freqs = log_frequencies(frequencies.f_min_hz, frequencies.f_max_hz, frequencies.points)
    _check_band(band, np.asarray(freqs), f"stepped sine, {source}", require_band)
    if amplitude_rad_s is None:  # the rig file's amplitude at most, the current at the fraction at most
        plan = SteppedSinePlan(
            freqs, a.stepped_amplitude_rad_s, T, accuracy, current_fraction=a.current_fraction,
            current_limit_A=limits.current_limit_A,
        )  # fmt: skip
    else:
        plan = SteppedSinePlan(freqs, amplitude_rad_s, T, accuracy)
    amplitude = plan.amplitude_rad_s
    spec = cfg.design_spec()
    We, W1 = performance_weight(spec.weights.performance), uncertainty_weight(spec.weights)

    def refine_on(f: np.ndarray, S: np.ndarray) -> np.ndarray:
        return peak_figures(f, S, We, W1)

    def noise_shape(f: np.ndarray, output: int) -> np.ndarray:
        return np.abs(model.sensitivity(f)[:, output, output])

    def estimate_st(rows: np.ndarray, segs: Segments, complete: bool) -> FrequencyResponse:
        tones = [
            estimate_tone(rows, s, start, stop, noise_shape) for s, start, stop in segs if s.kind is SegmentKind.TONE
        ]
        if not tones:
            raise ValueError("stepped sine: no complete dwell in the run")
        return assemble_tones(tones, complete)

    def peak_st(seg: Segment) -> float:
        if seg.kind is not SegmentKind.TONE:
            return 0.0
        gain = model.current_gain(np.array([seg.frequency_hz]))[0]
        return float(np.max(np.abs(gain[:, seg.axis]))) * seg.amplitude_rad_s

    duration = planned_duration_s(plan, model, current_tolerance_A)
    largest = max(
        float(np.max(np.abs(model.current_gain(np.array([f]))[0][:, j]))) * plan.amplitude(model, j, f)
        for f in freqs for j in (0, 1)
    )  # fmt: skip
    level = (
        f"of at most {amplitude:g} rad/s (current at most {100 * a.current_fraction:g} % of the limit)"
        if plan.current_fraction is not None else f"of {amplitude:g} rad/s"
    )  # fmt: skip
    text = (
        f"stepped sine {level} on d_az, then d_el, {len(freqs)} frequencies "
        f"{min(freqs):g}..{max(freqs):g} Hz (whole periods; points added near unresolved peaks)"
    )
    return MethodPlan(
        method, text, duration, lambda: stepped_sine(plan, model, refine_on, current_tolerance_A), peak_st,
        estimate_st, largest, stepped=plan, frequencies_hz=tuple(sorted(freqs)), band=band,
    )  # fmt: skip


__all__ = [
    "FrequencyOption",
    "MethodPlan",
    "accuracy_of",
    "computation_delay",
    "default_stepped_frequencies",
    "method_plan",
    "nominal_plant",
    "predicted_loop",
    "required_band",
]
