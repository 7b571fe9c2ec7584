"""The parts of an acceptance measurement, one by one, on synthetic data and the design's model.

Signals with known answers: a 2x2 matrix the multisine estimator must
separate, a tone with a lost sample, noise that must not read as
instability and a sinusoid that must, a figure whose limit is inside its
uncertainty.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from controller.design import run_design
from controller.weights import performance_weight, uncertainty_weight
from rig.analysis.criteria import Band, Curve, Figure, predicted_peaks, worst
from rig.analysis.frf import FrequencyResponse, assemble_tones, estimate_tone, multisine_estimate
from rig.analysis.loop_model import LoopModel, nominal_sampled_plant
from rig.analysis.measurement import Accuracy, Segment, SegmentKind
from rig.analysis.refine import refinement_frequencies
from rig.analysis.stability import StabilityThresholds, stability_evidence
from rig.config.acceptance import Verdict
from rig.config.rigfile import DEFAULT
from rig.jobs.accept_checks import validity
from rig.procedures.multisine import design_multisine, grid_bins, low_crest_phases, schroeder_phases
from rig.procedures.stepped_sine import SteppedSinePlan, snap, tones
from rig.session.runlog import DTYPE

T_S = DEFAULT.rig.sample_time_s
SPEC = DEFAULT.design_spec()


@pytest.fixture(scope="module")
def model() -> LoopModel:
    plant = nominal_sampled_plant((SPEC.azimuth, SPEC.elevation), T_S, 1)
    return LoopModel.of(plant, run_design(SPEC).discrete)


# --- multisine design ---------------------------------------------------------------
def test_the_grid_is_every_bin_of_the_period_or_a_log_thinned_subset() -> None:
    N, bins = grid_bins(2.0, 400.0, None, T_S)
    assert N == 1000 and bins[0] == 1 and bins[-1] == 200 and bins.size == 200
    N, bins = grid_bins(0.5, 400.0, 40, T_S)
    assert N == 4000 and bins.size == 40 and bins[0] == 1 and bins[-1] == 800 and np.all(np.diff(bins) > 0)


@pytest.mark.parametrize(
    ("f_min", "f_max", "message"),
    [
        (0.0, 400.0, r"multisine frequency 0\.0 Hz must be in \(0, 1000\) Hz"),
        (2.0, 1000.0, r"1000\.0 Hz must be in \(0, 1000\) Hz \(Nyquist\)"),
        (float("nan"), 400.0, "nan Hz must be in"),
        (500.0, 400.0, "f_max 400 Hz is below f_min 500 Hz"),
        (400.0, 900.0, "a period of 5 samples"),
        (0.001, 400.0, r"multisine: f_min 0\.001 Hz gives a period of 1000 s \(at most 10 s: f_min >= 0\.1 Hz\)"),
    ],
)
def test_a_bad_multisine_grid_is_refused_with_its_reason(f_min: float, f_max: float, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        grid_bins(f_min, f_max, None, T_S)


def test_low_crest_phases_beat_schroeder_and_random_phases() -> None:
    N, bins = grid_bins(2.0, 400.0, None, T_S)
    mags = 1.0 / (1.0 + bins / 20.0)  # a shaped spectrum, as a current's is

    def crest(phases: np.ndarray) -> float:
        X = np.zeros(N // 2 + 1, complex)
        X[bins] = mags * np.exp(1j * phases)
        x = np.fft.irfft(X, N)
        return float(np.max(np.abs(x)) / np.std(x))

    rng = np.random.default_rng(1)
    random = np.median([crest(rng.uniform(0, 2 * np.pi, bins.size)) for _ in range(20)])
    best = crest(low_crest_phases(mags, bins, N))
    assert best <= crest(schroeder_phases(bins.size)) and best < 0.7 * random and best < 2.0


@pytest.mark.slow
def test_the_multisine_keeps_the_predicted_current_under_the_stated_fraction(model: LoopModel) -> None:
    plan = design_multisine(model, 2.0, 400.0, None, current_limit_A=4.0, slew_limit_A_per_s=20000.0, current_fraction=0.5)
    assert plan.predicted_peak_current_A.max() == pytest.approx(2.0, rel=1e-6)
    assert plan.settle_periods >= 1 and plan.periods == 3 and plan.duration_s <= 5.0
    # the same current at every bin: d_k |K S_o(f_k)| is flat on each axis
    KS = model.current_gain(plan.frequencies_hz)
    for j in range(2):
        level = plan.amplitudes_rad_s[j] * np.abs(KS[:, j, j])
        np.testing.assert_allclose(level, level[0], rtol=1e-9)
    # whole periods, the two experiments' sign pattern
    d_az, d_el = plan.injection(0), plan.injection(1)
    N, reps = plan.period_samples, plan.settle_periods + plan.periods
    assert d_az.size == d_el.size == 2 * reps * N
    np.testing.assert_allclose(d_az[:N], d_az[N : 2 * N])
    np.testing.assert_allclose(d_el[reps * N : (reps + 1) * N], -d_el[:N])
    np.testing.assert_allclose(d_az[reps * N : (reps + 1) * N], d_az[:N])


@pytest.mark.slow
def test_a_lower_fraction_scales_the_excitation_down(model: LoopModel) -> None:
    full = design_multisine(model, 2.0, 400.0, 50, 4.0, 20000.0, 1.0)
    quarter = design_multisine(model, 2.0, 400.0, 50, 4.0, 20000.0, 0.25)
    np.testing.assert_allclose(quarter.amplitudes_rad_s, full.amplitudes_rad_s / 4, rtol=1e-6)


# --- stepped sine --------------------------------------------------------------------
@pytest.mark.parametrize("f_hz", [0.5, 0.593, 7.75, 123.4, 399.0, 999.0])
def test_a_tone_is_whole_periods_of_whole_samples_below_nyquist(f_hz: float) -> None:
    t = snap(f_hz, 0.05, T_S)
    assert t.cycles >= 1 and t.samples * T_S >= 0.05 - T_S
    assert math.isclose(t.frequency_hz * t.samples * T_S, t.cycles, rel_tol=1e-12)
    assert abs(t.frequency_hz - f_hz) / f_hz < 0.01 and t.frequency_hz < 1000.0


def test_the_sweep_runs_from_the_top_and_drops_duplicates() -> None:
    plan = SteppedSinePlan((5.0, 400.0, 1.0, 400.0), 0.05, T_S)
    assert [round(t.frequency_hz) for t in tones(plan)] == [400, 5, 1]


def test_the_stepped_amplitude_follows_the_predicted_current(model: LoopModel) -> None:
    plan = SteppedSinePlan((1.0, 30.0), 0.5, T_S, current_fraction=0.5, current_limit_A=4.0)
    assert plan.amplitude(model, 0, 1.0) == 0.5  # the current is cheap at 1 Hz
    a30 = plan.amplitude(model, 0, 30.0)  # |K S_o| about 6.7 A per rad/s: 2 A at 0.3 rad/s
    assert a30 < 0.5
    assert a30 * np.max(np.abs(model.current_gain(np.array([30.0]))[0][:, 0])) == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(frequencies_hz=(10.0, 1000.0)), r"1000\.0 Hz must be in \(0, 1000\) Hz \(Nyquist\)"),
        (dict(frequencies_hz=(-1.0,)), r"-1\.0 Hz must be in"),
        (dict(frequencies_hz=(float("nan"),)), "nan Hz must be in"),
        (dict(frequencies_hz=()), "at least one stepped-sine frequency"),
        (dict(amplitude_rad_s=0.0), "amplitude must be > 0 rad/s"),
    ],
)
def test_a_stepped_plan_out_of_range_is_refused_with_its_reason(kwargs: dict, message: str) -> None:
    args = dict(frequencies_hz=(10.0,), amplitude_rad_s=0.05, sample_time_s=T_S) | kwargs
    with pytest.raises(ValueError, match=message):
        SteppedSinePlan(**args)


# --- estimation ----------------------------------------------------------------------
def rows_of(n: int) -> np.ndarray:
    return np.zeros(n, dtype=DTYPE)


def test_a_tone_dwell_with_a_lost_sample_is_flagged_and_its_column_estimated_exactly() -> None:
    n, settle, cycles = 1000, 100, 9  # 18 Hz
    f = cycles / (n - settle) / T_S
    k = np.arange(n)
    log = rows_of(n)
    d = 0.1 * np.sin(2 * np.pi * f * k * T_S + 0.3)
    log["disturbance_el_rad_s"] = d
    log["error_el_rad_s"] = -0.5 * d  # S_o22 = 0.5
    log["error_az_rad_s"] = -0.25 * np.roll(d, 0)  # S_o12 = 0.25
    log["lost_samples"][500] = 1
    seg = Segment(SegmentKind.TONE, 1, f, settle, cycles)
    est = estimate_tone(log, seg, 0, n)
    np.testing.assert_allclose(est.column, [0.25, 0.5], atol=1e-12)
    assert est.lost_samples == 1 and not est.saturated


def test_stale_and_status_flagged_rows_in_a_measured_window_make_the_point_invalid() -> None:
    n, settle, cycles = 1000, 100, 9  # 18 Hz
    f = cycles / (n - settle) / T_S
    log = rows_of(n)
    d = 0.1 * np.sin(2 * np.pi * f * np.arange(n) * T_S)
    log["disturbance_az_rad_s"] = log["disturbance_el_rad_s"] = d  # each tone reads its own axis' d
    log["error_az_rad_s"] = -0.5 * d
    log["stale"][300:303] = 1.0  # a stall: three rows recorded, nothing sent for them
    log["gyro_status"][700] = 0x20  # outside operating conditions, counted (WARN) and acted on
    seg = Segment(SegmentKind.TONE, 0, f, settle, cycles)
    est = estimate_tone(log, seg, 0, n)
    assert (est.stale_samples, est.status_samples, est.lost_samples) == (3, 1, 0)
    m = assemble_tones([est, estimate_tone(log, Segment(SegmentKind.TONE, 1, f, settle, cycles), 0, n)])
    assert m.stale[0].tolist() == [3, 3] and not m.valid.any()
    verdict, detail = validity(m, "", Accuracy())
    assert verdict is Verdict.FAILED
    assert f"az at {f:.4g} Hz: 3 stale samples (not acted on)" in detail
    log["stale"][:] = 0.0
    m = assemble_tones([estimate_tone(log, Segment(SegmentKind.TONE, j, f, settle, cycles), 0, n) for j in (0, 1)])
    assert f"el at {f:.4g} Hz: 1 samples with a gyro status flag" in validity(m, "", Accuracy())[1]


def test_the_multisine_separates_the_2x2_matrix_and_its_spread_is_the_noise() -> None:
    N, bins, P = 200, np.arange(1, 40), 4
    rng = np.random.default_rng(3)
    S_true = np.array([[0.8, 0.1j], [-0.2, 0.5 + 0.5j]])
    m = [np.fft.irfft(np.r_[0, np.exp(1j * rng.uniform(0, 6.28, bins.size)), np.zeros(N // 2 + 1 - 40)] * N / 2, N)
         for _ in range(2)]  # fmt: skip
    segments, pieces = [], []
    noise = 1e-3
    for e, sign in enumerate((1.0, -1.0)):
        d = np.stack([m[0], sign * m[1]])
        for p in range(P):
            # y = S d per bin (a static complex gain per bin, applied in frequency)
            D = np.fft.rfft(d, axis=1)
            Y = np.einsum("ij,jk->ik", S_true, D)
            y = np.fft.irfft(Y, N, axis=1) + noise * rng.standard_normal((2, N))
            block = rows_of(N)
            block["disturbance_az_rad_s"], block["disturbance_el_rad_s"] = d
            block["error_az_rad_s"], block["error_el_rad_s"] = -y
            start = sum(len(x) for x in pieces)
            segments.append((Segment(SegmentKind.PERIOD, experiment=e, period=p), start, start + N))
            pieces.append(block)
    log = np.concatenate(pieces)
    est = multisine_estimate(log, segments, bins, N, T_S)
    np.testing.assert_allclose(est.S_o, np.broadcast_to(S_true, est.S_o.shape), atol=2e-3)
    # the stated standard deviation is the spread of the estimate around the truth
    err = np.abs(est.S_o - S_true) / est.std
    assert 0.5 < float(np.sqrt(np.mean(err**2))) < 2.0
    assert est.frequencies_hz[0] == 1 / (N * T_S) and np.all(np.diff(est.frequencies_hz) > 0)


# --- stability evidence on synthetic currents ------------------------------------------
def quiet_run(n_s: float, seed: int, tone: tuple[float, float] | None = None, growth_per_s: float = 0.0) -> tuple[np.ndarray, list]:
    """Quiet start, a long measured middle (one 'tone' dwell at 3 Hz), quiet end: white current noise
    of 9 mA RMS (what the gyro's noise makes of the current here), plus an optional sinusoid."""
    n = round(n_s / T_S)
    rng = np.random.default_rng(seed)
    log = rows_of(n)
    t = np.arange(n) * T_S
    for axis in ("az", "el"):
        log[f"applied_{axis}_A"] = 9e-3 * rng.standard_normal(n)
    if tone is not None:
        f, amp = tone
        log["applied_az_A"] += amp * np.exp(growth_per_s * t) * np.sin(2 * np.pi * f * t)
    q = round(0.25 / T_S)
    middle = n - 2 * q
    cycles = round(3.0 * middle * T_S)
    segs = [
        (Segment(SegmentKind.QUIET_START), 0, q),
        (Segment(SegmentKind.TONE, 0, cycles / (middle * T_S), 0, cycles), q, n - q),
        (Segment(SegmentKind.QUIET_END), n - q, n),
    ]
    return log, segs


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(8))
def test_noise_alone_is_no_instability(seed: int) -> None:
    log, segs = quiet_run(6.0, seed)
    ev = stability_evidence(log, segs, T_S, StabilityThresholds(2.5e-3), 4.0, lambda s: 0.0)
    assert ev.stable and ev.conclusive, ev.detail()


def test_a_quantization_limit_cycle_below_the_allowance_is_no_instability() -> None:
    log, segs = quiet_run(6.0, 0, tone=(10.7, 1.2e-3))  # one step q/2 around the first level
    assert stability_evidence(log, segs, T_S, StabilityThresholds(2.5e-3), 4.0, lambda s: 0.0).stable


def test_a_narrowband_oscillation_above_the_allowance_fails_naming_its_frequency() -> None:
    log, segs = quiet_run(6.0, 0, tone=(47.3, 20e-3))
    ev = stability_evidence(log, segs, T_S, StabilityThresholds(2.5e-3), 4.0, lambda s: 0.0)
    assert not ev.stable and ev.frequency_hz is not None and abs(ev.frequency_hz - 47.3) < 0.5
    assert "47." in ev.detail()


def test_a_growing_oscillation_below_the_allowance_fails_on_growth() -> None:
    # 0.3 mA growing 60 %/s: about 4 mA at the end, below the 5 mA allowance, above q
    log, segs = quiet_run(6.0, 0, tone=(63.0, 0.3e-3), growth_per_s=math.log(1.6))
    ev = stability_evidence(log, segs, T_S, StabilityThresholds(2.5e-3), 4.0, lambda s: 0.0)
    assert not ev.stable and ev.growth is not None and ev.growth[0] > 2.0
    assert any("grew" in r for r in ev.reasons) and abs((ev.frequency_hz or 0) - 63.0) < 1.0


def test_clamping_where_the_design_predicts_no_limit_is_an_oscillation_against_the_clamp() -> None:
    log, segs = quiet_run(6.0, 0, tone=(14.0, 4.5))
    u = log["applied_az_A"]
    log["saturated_az"] = np.abs(u) > 4.0
    log["applied_az_A"] = np.clip(u, -4.0, 4.0)
    ev = stability_evidence(log, segs, T_S, StabilityThresholds(2.5e-3), 4.0, lambda s: 0.0)
    assert not ev.stable and ev.unexpected_saturated_fraction > 0.2
    # predicted at the limit (an excitation that asks for it), the same clamping is no evidence of its own
    predicted = stability_evidence(log, segs, T_S, StabilityThresholds(2.5e-3), 4.0, lambda s: 5.0)
    assert predicted.unexpected_saturated_fraction == 0.0


# --- the band a measurement must cover -------------------------------------------------
def measured(model: LoopModel, f_hz: np.ndarray) -> FrequencyResponse:
    """The design's S_o at f, as if measured with 0.1 % noise."""
    S = model.sensitivity(f_hz)
    nf = f_hz.size
    return FrequencyResponse(f_hz, S, 1e-3 * np.abs(S), np.zeros((nf, 2), bool), np.zeros((nf, 2), int))


def test_the_measured_band_must_reach_an_octave_around_the_designs_peaks(model: LoopModel) -> None:
    We, W1 = performance_weight(SPEC.weights.performance), uncertainty_weight(SPEC.weights)
    peaks = predicted_peaks(model.sensitivity, We, W1, 2000.0)
    # the design report's sampled-data peaks: NP 1.72 Hz, RS 132 Hz, RP 7.75 Hz
    assert peaks["NP"] == pytest.approx(1.724, rel=0.01)
    assert peaks["RS"] == pytest.approx(132.4, rel=0.01)
    assert peaks["RP"] == pytest.approx(7.75, rel=0.01)
    band = Band.around(peaks, 2000.0)
    assert band.f_min_hz == pytest.approx(0.862, rel=0.01) and band.f_max_hz == pytest.approx(264.8, rel=0.01)
    assert band.points_needed == 13  # 5 per decade over 2.49 decades

    one = measured(model, np.array([250.0]))
    verdict, detail = validity(one, "", Accuracy(), band)
    assert verdict is Verdict.FAILED
    assert re.search(r"frequencies 250\.\.250 Hz \(1 in the band\) do not cover 0\.86\d\.\.26[45]\.\d Hz with at least 13", detail)
    # the default multisine grid (0.8..400 Hz, every bin) covers it; the former 2..400 Hz and a thin grid do not
    N, bins = grid_bins(0.8, 400.0, None, T_S)
    verdict, detail = validity(measured(model, bins / (N * T_S)), "", Accuracy(), band)
    assert verdict is Verdict.PASSED and "they cover 0.86" in detail
    N, bins = grid_bins(2.0, 400.0, None, T_S)
    assert band.shortfall(bins / (N * T_S)).startswith("frequencies 2..400 Hz (132 in the band) do not cover 0.861..264.7 Hz")
    N, bins = grid_bins(0.8, 400.0, 10, T_S)
    assert "frequencies 0.8..400 Hz (8 in the band) do not cover" in band.shortfall(bins / (N * T_S))


# --- figures and refinement -------------------------------------------------------------
def test_a_limit_inside_the_uncertainty_is_marginal() -> None:
    assert Figure("RP", 1.04, 0.01, 7.0, 1.05, strict=False).verdict is Verdict.MARGINAL
    assert Figure("RP", 1.02, 0.01, 7.0, 1.05, strict=False).verdict is Verdict.PASSED
    assert Figure("RP", 1.08, 0.01, 7.0, 1.05, strict=False).verdict is Verdict.FAILED
    assert Figure("NP", 0.5, math.nan, 2.0, 1.0).verdict is Verdict.MARGINAL  # uncertainty unknown
    assert "MARGINAL" in Figure("RP", 1.04, 0.01, 7.0, 1.05, strict=False).text()
    assert worst([Figure("a", 0.5, 0.0, 1, 1), Figure("b", 0.99, 0.01, 1, 1)]) is Verdict.MARGINAL


def test_marginal_is_judged_on_the_sups_interval_over_every_point() -> None:
    f = np.array([10.0, 20.0, 30.0])
    # the peak 0.99 is tight, but 0.985 + 2 * 0.02 = 1.025 at 20 Hz reaches past the limit 1
    noisy = Curve("NP", np.array([0.90, 0.985, 0.99]), np.array([0.001, 0.02, 0.001]))
    fig = noisy.figure(f, 1.0)
    assert (fig.value, fig.at_hz) == (0.99, 30.0)
    assert fig.interval == pytest.approx((0.988, 1.025), abs=1e-12)
    assert fig.verdict is Verdict.MARGINAL
    assert "the sup over the frequencies in [0.9880, 1.0250]" in fig.text() and "MARGINAL" in fig.text()
    assert fig.to_json()["interval"] == pytest.approx([0.988, 1.025])
    # all below: passed; the lower end beyond the limit: failed; one point: the peak's own interval
    assert noisy.figure(f, 1.03).verdict is Verdict.PASSED
    assert noisy.figure(f, 0.98).verdict is Verdict.FAILED
    for value, limit, verdict in ((1.04, 1.05, Verdict.MARGINAL), (1.02, 1.05, Verdict.PASSED), (1.08, 1.05, Verdict.FAILED)):
        one = Curve("RP", np.array([value]), np.array([0.01])).figure(np.array([7.0]), limit, strict=False)
        assert one.verdict is Figure("RP", value, 0.01, 7.0, limit, strict=False).verdict is verdict
        assert one.text() == Figure("RP", value, 0.01, 7.0, limit, strict=False).text()


def test_a_sharp_peak_is_refined_and_a_flat_one_or_noise_is_not() -> None:
    f = np.geomspace(10, 100, 9)
    sharp = np.exp(-(np.log(f / 31.6) ** 2) / 0.005)
    flat = 1.0 - 0.001 * np.abs(np.log(f / 31.6))
    new = refinement_frequencies(f, np.stack([sharp]), 0.017)
    assert len(new) == 2 and new[0] < 31.6 < new[1]
    assert refinement_frequencies(f, np.stack([flat]), 0.017) == []
    assert refinement_frequencies(f, np.stack([sharp]), 0.017, noise=np.full(f.size, 0.6)) == []


def test_the_accuracy_budget() -> None:
    a = Accuracy()
    assert a.relative == pytest.approx(math.radians(2.0))  # 2 deg is tighter than 0.3 dB (3.5 %)
    assert a.floor == pytest.approx(10 ** (-1.5))
    with pytest.raises(ValueError, match="magnitude_db must be > 0"):
        Accuracy(magnitude_db=0.0)


def test_a_ringing_transient_that_dies_out_is_a_stable_mode_not_an_instability() -> None:
    # 50 mA at 17 Hz from 2.1 s on, dying with a 0.08 s time constant (a lightly damped, stable loop)
    log, segs = quiet_run(6.0, 0)
    t = np.arange(len(log)) * T_S
    after = t >= 2.1
    log["applied_az_A"][after] += 50e-3 * np.exp(-(t[after] - 2.1) / 0.08) * np.sin(2 * np.pi * 17.0 * (t[after] - 2.1))
    ev = stability_evidence(log, segs, T_S, StabilityThresholds(2.5e-3), 4.0, lambda s: 0.0)
    assert ev.stable, ev.detail()
    assert any("dies out" in n and " Hz on az" in n for n in ev.notes)


@pytest.mark.parametrize("periods", [3, 5])
def test_the_coverage_of_a_spread_over_few_periods_holds_its_confidence(periods: int) -> None:
    """A multisine bin's S_o is the mean of P periods and its standard deviation
    their complex spread over sqrt(P) (2 (P - 1) degrees of freedom). Simulated
    with circular Gaussian noise, a real part's error exceeds coverage_for(dof)
    times its standard deviation as often as a known sigma's exceeds 2 (4.55 %);
    with a factor of 2 it did 11.6 % of the time at 3 periods, 8.0 % at 5."""
    rng = np.random.default_rng(7)
    trials = 200_000
    noise = (rng.standard_normal((trials, periods)) + 1j * rng.standard_normal((trials, periods))) / math.sqrt(2)
    mean = noise.mean(axis=1)
    complex_std = np.sqrt(np.sum(np.abs(noise - mean[:, None]) ** 2, axis=1) / (periods - 1) / periods)
    real_std = complex_std / math.sqrt(2)  # circular noise: half the variance in each part
    accuracy = Accuracy()
    k = accuracy.coverage_for(2 * (periods - 1))
    assert k == pytest.approx({3: 2.869, 5: 2.366}[periods], abs=1e-3)
    known_sigma = 2 * (1 - 0.9772498680518208)  # P(|N(0,1)| > 2)
    outside = float(np.mean(np.abs(mean.real) > k * real_std))
    assert outside == pytest.approx(known_sigma, abs=0.003)
    with_two = float(np.mean(np.abs(mean.real) > 2 * real_std))
    assert with_two == pytest.approx({3: 0.116, 5: 0.080}[periods], abs=0.004)
    assert accuracy.coverage_for(math.inf) == 2.0
