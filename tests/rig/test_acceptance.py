"""Acceptance on the built-in emulator, in lockstep: what a verdict means.

The measured S_o is checked against an independent analytic one (each axis'
rational part ZOH-sampled by python-control, its delay a whole number of
samples z^-m, the loop closed by ct.feedback), not against the project's own
sampled-loop code. Perturbed gimbals that a grid steps over fail on
stability, naming the frequency; a unit inside the uncertainty set passes
under ``production`` and fails under ``paper``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import control as ct
import numpy as np
import pytest

from controller.robustness import response
from rig.config.acceptance import CheckId, Method, Verdict, VerdictPolicy
from rig.config.rigfile import DEFAULT, RigConfig
from rig.jobs.accept import AcceptanceOptions, AcceptanceResult, run_acceptance
from rig.jobs.accept_plan import FrequencyOption
from rig.jobs.design import design_to_directory
from rig.reports.frd_file import read_frd
from rig.session.session import Session

T_S = DEFAULT.rig.sample_time_s
#: The STIM300's angle random walk; the 0x90 datagram's 2^-14 deg/s quantization is on by default.
REALISTIC_NOISE = dict(gyro_arw_deg_sqrt_h=0.15)
#: The built-in rig with the emulated drives' heartbeat consumer at 5 s instead of 0.2 s: in lockstep
#: the loop outruns the wall clock, and on a loaded machine a process paused for 0.2 s would end a
#: 30-s sweep in the drives' heartbeat EMCY; that supervision is tested elsewhere, not here.
RIG = dataclasses.replace(DEFAULT, can=dataclasses.replace(DEFAULT.can, consumer_timeout_s=5.0))


@pytest.fixture(scope="module")
def designed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return design_to_directory(DEFAULT, tmp_path_factory.mktemp("design"), plots=False).controller_path


def with_truth(cfg: RigConfig = RIG, az: dict | None = None, el: dict | None = None, **both: object) -> RigConfig:
    """The emulator's truth with some keys set (``both``: on both axes)."""
    e = cfg.emulator
    new_az = dataclasses.replace(e.az, **{**both, **(az or {})})
    new_el = dataclasses.replace(e.el, **{**both, **(el or {})})
    return dataclasses.replace(cfg, emulator=dataclasses.replace(e, az=new_az, el=new_el))


def accept(cfg: RigConfig, tmp_path: Path, designed: Path, **options: object) -> AcceptanceResult:
    return run_acceptance(Session(cfg, tmp_path), designed, AcceptanceOptions(**options))  # type: ignore[arg-type]


def independent_sensitivity(cfg: RigConfig, controller: ct.StateSpace, f_hz: np.ndarray) -> np.ndarray:
    """S_o of the emulated loop with python-control alone (module docstring)."""
    axes = []
    for a in (cfg.emulator.az, cfg.emulator.el):
        s = ct.tf("s")
        wg, xi = a.gyro_natural_frequency_rad_s, a.gyro_damping
        g = a.amplifier_gain_A_per_A * a.torque_constant_Nm_per_A / (a.inertia_kgm2 * s + a.viscous_friction_Nms_per_rad)
        g = g * wg**2 / (s**2 + 2 * xi * wg * s + wg**2)
        m = round(a.delay_s / T_S)
        assert math.isclose(m * T_S, a.delay_s)  # a whole number of samples: z^-m is exact
        axes.append(ct.ss(ct.sample_system(g, T_S, "zoh") * ct.tf([1], [1] + [0] * m, T_S)))
    plant = ct.append(*axes)
    S = ct.feedback(ct.ss([], [], [], np.eye(2), T_S), plant * controller)
    return np.moveaxis(response(S, 2 * np.pi * f_hz), -1, 0)


def assert_within_the_accuracy(result: AcceptanceResult, cfg: RigConfig) -> tuple[float, float]:
    """0.3 dB and 2 degrees of the analytic S_o wherever |S_o| > -30 dB; the worst (dB, deg)."""
    from rig.config.artifact_file import load_artifact

    m = result.measurement
    assert m is not None
    controller = load_artifact(result.run.run_dir / "controller.json").discrete
    exact = independent_sensitivity(cfg, controller, m.frequencies_hz)
    worst_db = worst_deg = 0.0
    for i in range(2):
        keep = np.abs(exact[:, i, i]) > 10 ** (-30 / 20)
        ratio = m.S_o[keep, i, i] / exact[keep, i, i]
        db, deg = np.abs(20 * np.log10(np.abs(ratio))), np.abs(np.degrees(np.angle(ratio)))
        assert db.max() < 0.3 and deg.max() < 2.0, (i, db.max(), deg.max())
        worst_db, worst_deg = max(worst_db, float(db.max())), max(worst_deg, float(deg.max()))
    return worst_db, worst_deg


def verdicts(result: AcceptanceResult) -> list[Verdict]:
    return [c.verdict for c in result.checks]


# --- the default gimbal ------------------------------------------------------------
@pytest.mark.slow
def test_the_default_gimbal_passes_both_policies_and_the_multisine_meets_the_accuracy_in_realistic_noise(
    tmp_path: Path, designed: Path
) -> None:
    cfg = with_truth(**REALISTIC_NOISE)
    result = accept(cfg, tmp_path, designed, unit_serial="SN-0042", operator="A. Tester", station="bench 3")
    assert result.plan.method is Method.MULTISINE  # the default
    assert verdicts(result) == [Verdict.PASSED] * 5, result.checks
    assert result.verdicts == {"paper": True, "production": True} and result.passed
    assert [c.id for c in result.checks] == list(CheckId)
    assert result.measurement_time_s <= 16.0  # the multisine's rig time (15.6 s: a 1.25 s period, from 0.8 Hz)
    m = result.measurement
    assert m is not None and m.frequencies_hz.size == 500 and m.frequencies_hz[0] == 0.8
    assert np.all(np.diff(m.frequencies_hz) > 0)
    assert_within_the_accuracy(result, cfg)
    # the figures carry their uncertainty, and the default is far from every limit
    figures = result.evaluation.figures
    assert 0.80 < figures["NP"].value < 0.85 and 0 < figures["NP"].std < 0.01  # design: 0.828 at 1.7 Hz
    assert 0.97 < figures["RP"].value < 1.02 and figures["RP"].verdict is Verdict.PASSED
    # the design's computation delay the emulator has not (0.82 without noise); with 500 bins sharing the
    # current the top bins are noisy and the sup of noisy points is biased up: its interval reaches below 0.9
    assert figures["in set"].value > 0.7 and figures["in set"].interval[0] < 0.9


@pytest.mark.slow
def test_the_stepped_sine_meets_the_accuracy_in_realistic_noise_and_passes(tmp_path: Path, designed: Path) -> None:
    cfg = with_truth(**REALISTIC_NOISE)
    grid = FrequencyOption(0.5, 400.0, 24)
    result = accept(cfg, tmp_path, designed, method=Method.STEPPED, frequencies=grid)
    assert verdicts(result) == [Verdict.PASSED] * 5, result.checks
    m = result.measurement
    assert m is not None and m.frequencies_hz.size > 24 and np.all(np.isfinite(m.S_o))
    # the refinement added points near an unresolved peak, measured on both axes
    refined = {(w.label.axis, w.label.frequency_hz) for w in result.run.procedure.windows  # type: ignore[union-attr]
               if w.label.kind.name == "TONE" and w.label.refined}  # fmt: skip
    on_az, on_el = ({f for a, f in refined if a == axis} for axis in (0, 1))
    assert on_az and on_az == on_el
    assert_within_the_accuracy(result, cfg)
    # whole periods, snapped to samples: every dwell's frequency is c / (N T)
    for w in result.run.procedure.windows:  # type: ignore[union-attr]
        seg = w.label
        if seg.kind.name == "TONE":
            n = w.stop - w.start - seg.settle_samples
            assert math.isclose(seg.frequency_hz * n * T_S, seg.cycles, rel_tol=1e-9)


# --- what a grid steps over -------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("damping", [0.01, 0.005])
def test_a_light_50_hz_mode_fails_stability_naming_its_frequency(tmp_path: Path, designed: Path, damping: float) -> None:
    cfg = with_truth(az=dict(resonance_hz=50.0, resonance_damping=damping, resonance_peak_gain=3.0))
    result = accept(cfg, tmp_path, designed)
    stable = result.checks[0]
    assert stable.verdict is Verdict.FAILED and stable.decides
    assert result.evidence is not None and 49.0 < (result.evidence.frequency_hz or 0) < 51.0
    assert "NOT STABLE at 49." in stable.detail or "NOT STABLE at 50." in stable.detail
    assert result.verdicts == {"paper": False, "production": False}
    assert [c.verdict for c in result.checks[2:]] == [Verdict.SKIPPED] * 3


@pytest.mark.slow
def test_the_stepped_sine_steps_over_the_50_hz_mode_and_still_fails_stability(tmp_path: Path, designed: Path) -> None:
    cfg = with_truth(az=dict(resonance_hz=50.0, resonance_damping=0.005, resonance_peak_gain=3.0))
    result = accept(cfg, tmp_path, designed, method=Method.STEPPED)
    grid = result.plan.frequencies_hz
    assert not any(abs(f - 50.0) < 2.0 for f in grid)  # no point within 2 Hz of the mode
    assert result.checks[0].verdict is Verdict.FAILED
    assert result.evidence is not None and 49.0 < (result.evidence.frequency_hz or 0) < 51.0
    assert not result.passed


@pytest.mark.slow
def test_a_light_170_hz_mode_between_the_stepped_points_makes_the_measurement_invalid(tmp_path: Path, designed: Path) -> None:
    """An elevation mode at 170 Hz (damping 0.005, gain 4) between the stepped
    grid's 149.5 and 207.5 Hz: stable, so it rings and dies out after each
    tone, and every check on the grid's points passed under both policies
    (RS 0.44 on the grid against 0.78 true, the unit 2.6 outside the set).
    The ringing gives its frequency and decay (tau = 1/(zeta w_n) = 0.187 s):
    with no measured point within 1/(4 pi tau) of it, S_o's peak there is
    not measured, and the measurement is not valid."""
    cfg = with_truth(el=dict(resonance_hz=170.0, resonance_damping=0.005, resonance_peak_gain=4.0))
    result = accept(cfg, tmp_path, designed, method=Method.STEPPED)
    assert result.verdicts == {"paper": False, "production": False} and not result.passed
    assert result.evidence is not None
    (mode,) = result.evidence.modes
    assert mode.axis == 1 and 169.5 < mode.frequency_hz < 171.0
    assert mode.time_constant_s == pytest.approx(1 / (0.005 * 2 * math.pi * 170.0), rel=0.1)
    valid = result.checks[1]
    assert valid.id is CheckId.VALID and valid.verdict is Verdict.FAILED and valid.decides
    assert re.fullmatch(
        r"a lightly damped mode at 170\.\d Hz on el \(decay time constant 0\.1\d\d s\) rings between the measured "
        r"149\.\d and 207\.\d Hz: S_o's peak there is not measured; measure again with a frequency within 0\.4\d Hz "
        r"of it \(the multisine's bins, or --frequencies\)",
        valid.detail,
    ), valid.detail
    assert [c.verdict for c in result.checks[2:]] == [Verdict.SKIPPED] * 3
    # the multisine's 0.8 Hz bins resolve it: measured, the unit is found outside the set
    multisine = accept(cfg, tmp_path, designed)
    assert multisine.checks[1].verdict is Verdict.PASSED
    by_id = {c.id: c for c in multisine.checks}
    assert by_id[CheckId.IN_SET].verdict is Verdict.FAILED and multisine.evaluation.figures["in set"].value > 2.0
    assert not multisine.passed


@pytest.mark.slow
def test_three_times_the_delay_limit_cycles_against_the_clamp_and_fails_stability(tmp_path: Path, designed: Path) -> None:
    cfg = with_truth(delay_s=3 * 4.5e-3)
    result = accept(cfg, tmp_path, designed)
    stable = result.checks[0]
    assert stable.verdict is Verdict.FAILED
    assert result.evidence is not None and 10.0 < (result.evidence.frequency_hz or 0) < 20.0
    assert "clamped" in stable.detail and result.evidence.unexpected_saturated_fraction > 0.2
    assert not result.verdicts["paper"] and not result.verdicts["production"]


# --- the two policies ---------------------------------------------------------------
@pytest.mark.slow
def test_ten_percent_more_inertia_passes_production_and_fails_paper(tmp_path: Path, designed: Path) -> None:
    cfg = with_truth(az=dict(inertia_kgm2=1.1 * 0.1736), el=dict(inertia_kgm2=1.1 * 0.063), **REALISTIC_NOISE)
    result = accept(cfg, tmp_path, designed)
    assert result.policy is VerdictPolicy.PRODUCTION and result.passed
    assert result.verdicts == {"paper": False, "production": True}
    by_id = {c.id: c for c in result.checks}
    assert by_id[CheckId.PAPER].verdict is Verdict.FAILED and not by_id[CheckId.PAPER].decides
    rp = result.evaluation.figures["RP"]
    assert 1.08 < rp.value < 1.13  # 1.105 on its S_o
    assert by_id[CheckId.NOMINAL_PERFORMANCE].passed and 0.88 < result.evaluation.figures["NP"].value < 0.92
    assert by_id[CheckId.IN_SET].passed and result.evaluation.figures["in set"].value < 0.9
    text = (result.run.run_dir / "report.md").read_text()
    assert text.startswith("# Acceptance: PASSED") and "under `paper`: FAIL, under `production`: PASS" in text
    # the same unit under the paper's policy
    paper = accept(cfg, tmp_path, designed, policy=VerdictPolicy.PAPER)
    assert not paper.passed and paper.verdicts == {"paper": False, "production": True}
    assert (paper.run.run_dir / "report.md").read_text().startswith("# Acceptance: FAILED")


@pytest.mark.slow
def test_twice_the_delay_is_stable_but_outside_the_set_and_fails_both_policies(tmp_path: Path, designed: Path) -> None:
    result = accept(with_truth(delay_s=2 * 4.5e-3), tmp_path, designed)
    by_id = {c.id: c for c in result.checks}
    assert by_id[CheckId.STABLE].passed and by_id[CheckId.VALID].passed
    assert by_id[CheckId.NOMINAL_PERFORMANCE].verdict is Verdict.FAILED  # NP 1.75
    assert by_id[CheckId.IN_SET].verdict is Verdict.FAILED and result.evaluation.figures["in set"].value > 2.0
    assert by_id[CheckId.PAPER].verdict is Verdict.FAILED
    assert result.verdicts == {"paper": False, "production": False}
    for check in (by_id[CheckId.NOMINAL_PERFORMANCE], by_id[CheckId.IN_SET]):
        assert " at " in check.detail and "Hz" in check.detail  # where it failed


# --- the records and files ----------------------------------------------------------
@pytest.mark.slow
def test_the_report_carries_the_records_the_frd_file_and_junit_cases_with_their_times(
    tmp_path: Path, designed: Path
) -> None:
    result = accept(RIG, tmp_path, designed, unit_serial="SN-7", operator="op", station="st-1")
    run_dir = result.run.run_dir
    doc = json.loads((run_dir / "acceptance.json").read_text())
    rec = doc["records"]
    assert (rec["unit_serial"], rec["operator"], rec["station"]) == ("SN-7", "op", "st-1")
    assert rec["software_version"] and rec["git_commit"] and len(rec["rig_file_sha256"]) == 64
    assert rec["started"] and rec["duration_s"] > 0
    assert len(doc["checks"]) == 5 and doc["verdicts"] == {"paper": True, "production": True}
    # S_o.npz, read back by python-control
    frd_file = read_frd(run_dir / "S_o.npz")
    m = result.measurement
    assert m is not None and isinstance(frd_file.frd, ct.FrequencyResponseData)
    assert frd_file.frd.ninputs == 2 and frd_file.frd.noutputs == 2 and frd_file.complete
    np.testing.assert_allclose(frd_file.frd.omega, 2 * np.pi * m.frequencies_hz)
    k = 17
    np.testing.assert_allclose(frd_file.frd.eval(2 * np.pi * m.frequencies_hz[k]), m.S_o[k], rtol=1e-12)
    np.testing.assert_allclose(np.moveaxis(frd_file.std, -1, 0), m.std)
    # JUnit: five cases with their times, the records as properties
    suite = ET.parse(run_dir / "junit.xml").getroot().find("testsuite")
    assert suite is not None and suite.get("tests") == "5" and suite.get("failures") == "0"
    assert suite.get("timestamp") == rec["started"] and suite.get("hostname") == "st-1"
    props = {p.get("name"): p.get("value") for p in suite.iter("property")}
    assert props["unit_serial"] == "SN-7" and props["git_commit"] == rec["git_commit"] and props["method"] == "multisine"
    cases = list(suite.iter("testcase"))
    assert len(cases) == 5 and all(float(c.get("time") or "-1") >= 0 for c in cases)
    assert sum(float(c.get("time") or 0) for c in cases) > 0
    assert [c.get("classname") for c in cases].count("gimbal-rig.acceptance.informational") == 1  # eq 23-25 under production
    text = (run_dir / "report.md").read_text()
    assert "S_o11 deg" in text and "unit serial number: SN-7" in text and "figure9.png" in text
    assert (run_dir / "figure9.png").stat().st_size > 10_000


@pytest.mark.slow
def test_a_descending_frequency_list_gives_the_measurement_and_verdict_of_the_ascending_one(
    tmp_path: Path, designed: Path
) -> None:
    # 15 points from 0.8 to 300 Hz: the fewest with the 13 inside the band of the design's peaks
    up = accept(RIG, tmp_path, designed, method=Method.STEPPED, frequencies=FrequencyOption.parse(["0.8", "300", "15"], 2000.0))
    down = accept(RIG, tmp_path, designed, method=Method.STEPPED, frequencies=FrequencyOption.parse(["300", "0.8", "15"], 2000.0))
    assert up.measurement is not None and down.measurement is not None
    np.testing.assert_array_equal(up.measurement.frequencies_hz, down.measurement.frequencies_hz)
    np.testing.assert_allclose(down.measurement.S_o, up.measurement.S_o, rtol=1e-9, atol=1e-12)
    assert verdicts(up) == verdicts(down) and up.verdicts == down.verdicts
    for name in ("NP", "RS", "RP", "in set"):
        assert down.evaluation.figures[name].value == pytest.approx(up.evaluation.figures[name].value, rel=1e-9)


# --- measurements that are not valid --------------------------------------------------
@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"frequencies": FrequencyOption(250.0, 400.0, 1)}, r"multisine, --frequencies: frequencies 250\.\.250 Hz"),
        (
            {"method": Method.STEPPED, "frequencies": FrequencyOption(2.0, 400.0, 30)},
            r"stepped sine, --frequencies: frequencies 2\.\.400 Hz \(\d+ in the band\) do not cover 0\.86\d\.\.264\.\d Hz",
        ),
    ],
)
def test_a_grid_that_misses_the_band_of_the_designs_peaks_is_refused_before_the_loop_runs(
    tmp_path: Path, designed: Path, options: dict, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        accept(RIG, tmp_path, designed, **options)
    assert not list(tmp_path.glob("*/samples"))  # no loop ran
    # measured all the same, the run is no valid measurement and says why
    result = accept(RIG, tmp_path, designed, **options, require_band=False)
    valid = result.checks[1]
    assert not result.passed and valid.verdict is Verdict.FAILED
    assert re.search(message.split(": ", 1)[1], valid.detail), valid.detail


def junit_kinds(run_dir: Path) -> list[str]:
    suite = ET.parse(run_dir / "junit.xml").getroot().find("testsuite")
    assert suite is not None
    out = []
    for case in suite.iter("testcase"):
        kinds = [child.tag for child in case if child.tag in ("failure", "error", "skipped")]
        out.append(kinds[0] if kinds else "passed")
    return out


@pytest.mark.slow
def test_an_excitation_that_saturates_the_current_is_no_valid_measurement_but_no_instability(
    tmp_path: Path, designed: Path
) -> None:
    # 1 rad/s at 20-40 Hz asks for about 6.6 A on az; the limit is 4 A (el: 2.3 A)
    result = accept(RIG, tmp_path, designed, method=Method.STEPPED, frequencies=FrequencyOption(20.0, 40.0, 2),
                    amplitude_rad_s=1.0, require_band=False)  # fmt: skip
    stable, valid = result.checks[:2]
    assert stable.verdict is Verdict.PASSED, stable.detail  # predicted at the limit: its residual is no evidence
    assert valid.verdict is Verdict.FAILED and "az at 20 Hz: saturated" in valid.detail
    # under production eq 23-25 only informs: its case passes with the outcome in system-out
    assert junit_kinds(result.run.run_dir) == ["passed", "failure", "passed", "skipped", "skipped"]


def test_a_safety_stop_is_an_incomplete_measurement_and_the_report_has_every_check(
    tmp_path: Path, designed: Path
) -> None:
    limits = dataclasses.replace(RIG.rig.limits, max_saturation_s=0.002)
    cfg = dataclasses.replace(RIG, rig=dataclasses.replace(RIG.rig, limits=limits))
    result = accept(cfg, tmp_path, designed, method=Method.STEPPED, frequencies=FrequencyOption(20.0, 20.0, 1),
                    amplitude_rad_s=3.0, require_band=False)  # fmt: skip
    assert result.incomplete.startswith("the loop stopped: current saturated too long")
    stable, valid = result.checks[:2]
    assert stable.verdict is Verdict.SKIPPED and stable.detail.startswith("not shown")
    assert valid.verdict is Verdict.FAILED and "incomplete" in valid.detail
    doc = json.loads((result.run.run_dir / "acceptance.json").read_text())
    assert doc["passed"] is False and doc["complete"] is False and len(doc["checks"]) == 5
    assert "# Acceptance: FAILED (incomplete measurement)" in (result.run.run_dir / "report.md").read_text()


# --- a 1 kHz rig with one sample of computation delay ---------------------------------
def rig_file_at_1_khz_with_one_sample_of_delay(tmp_path: Path) -> Path:
    """A 1 kHz rig with the delay-aware design, on the built-in emulator.

    In lockstep the emulator applies each command at the SYNC right after the
    sample it was computed from: no computation delay. A rig whose command
    lands one sample later (what the design assumes, computation_delay_samples
    = 1) is emulated by adding that sample to the truth's transport delay of
    the current reference, 4.5 -> 5.5 ms: the two delays are in series.
    """
    import re

    from rig.config.rigfile import default_config_text

    text = default_config_text().replace("sample_rate_hz = 2000.0", "sample_rate_hz = 1000.0")
    text = text.replace('method = "paper"', 'method = "delay-aware"')
    text = text.replace("consumer_timeout_s = 0.2", "consumer_timeout_s = 5.0")  # as RIG: lockstep on a loaded machine
    text, n = re.subn(r"^delay_s = 0\.0045$", "delay_s = 0.0055", text, flags=re.MULTILINE)
    assert n == 2  # [emulator.az] and [emulator.el]
    path = tmp_path / "rig-1khz.toml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test_at_1_khz_the_delay_aware_controller_passes_with_rp_at_most_1_and_the_papers_does_not(tmp_path: Path) -> None:
    """NP < 1, RS < 1 and RP <= 1 (not the default 1.05) on the measured S_o;
    the paper's controller on the same rig misses RP <= 1, and its own
    certificate (1.033) no longer covers the set."""
    from controller.delay_aware import DesignMethod
    from rig.config.artifact_file import load_artifact
    from rig.config.emulator import emulator_config
    from rig.config.rigfile import load_config

    cfg = load_config(rig_file_at_1_khz_with_one_sample_of_delay(tmp_path))
    assert emulator_config(cfg).truth.az.delay_s == 0.0055
    outcomes = {}
    for method in (DesignMethod.DELAY_AWARE, DesignMethod.PAPER):
        path = design_to_directory(cfg, tmp_path / method.value, plots=False, method=method).controller_path
        art = load_artifact(path)
        assert (art.design_method, art.sample_time_s, art.computation_delay_samples) == (method.value, 1e-3, 1)
        outcomes[method] = run_acceptance(Session(cfg, tmp_path / "runs"), path, AcceptanceOptions(rp_limit=1.0))
    da = outcomes[DesignMethod.DELAY_AWARE]
    assert da.verdicts == {"paper": True, "production": True}, da.checks
    figures = da.evaluation.figures
    assert 0.6 < figures["NP"].value < 0.7 and 0.5 < figures["RS"].value < 0.7 and 0.85 < figures["RP"].value < 0.95
    report = json.loads((da.run.run_dir / "acceptance.json").read_text())
    assert report["design"] == {"method": "delay-aware", "computation_delay_samples": 1, "computation_delay_fraction": 0.0}
    assert "delay-aware method, designed for 1 sample(s) of computation delay" in (da.run.run_dir / "report.md").read_text()
    paper = outcomes[DesignMethod.PAPER]
    by_id = {c.id: c for c in paper.checks}
    assert by_id[CheckId.PAPER].verdict is Verdict.FAILED
    assert [f.name for f in paper.evaluation.figures.values() if f.verdict is not Verdict.PASSED] == ["RP"]
    assert 1.0 < paper.evaluation.figures["RP"].value < 1.05  # design: 1.033
    assert by_id[CheckId.IN_SET].verdict is Verdict.FAILED and "certificate RP 1.03" in by_id[CheckId.IN_SET].detail
    assert paper.verdicts == {"paper": False, "production": False}
