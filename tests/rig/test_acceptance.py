"""Acceptance: the swept-sine S_o measurement (eq 27) on the emulator and the tests of eq 23-25 on it."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from controller.design import run_design
from controller.weights import performance_weight, uncertainty_weight
from rig.analysis.sampled_loop import emulated_sensitivity
from rig.config.emulator import emulator_config
from rig.config.rigfile import DEFAULT, RigConfig, default_config_text
from rig.jobs.accept import run_acceptance
from rig.jobs.design import design_to_directory
from rig.loop.cycle import ControlLoop, StopReason
from rig.procedures.scheduler import Scheduler
from rig.procedures.swept_sine import (
    SweptSinePlan,
    log_frequencies,
    measure_sensitivity,
    swept_sine,
    weighted_tests,
)
from rig.session.hardware import open_rig
from rig.session.runlog import SampleRecorder, read_samples
from rig.session.session import Session, loop_settings
from tests.rig.loop_helpers import controller_from

ROOT = Path(__file__).resolve().parents[1]
T_S = DEFAULT.rig.sample_time_s
# short dwells: the emulator is noiseless, a few periods suffice
QUICK = dict(settle_periods=2.0, settle_min_s=0.1, measure_periods=3.0, measure_min_s=0.1)


@pytest.fixture(scope="module")
def designed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return design_to_directory(DEFAULT, tmp_path_factory.mktemp("design"), plots=False).controller_path


def with_truth(cfg: RigConfig, **scale: float) -> RigConfig:
    """The emulator's truth with some parameters of both axes scaled."""
    e = cfg.emulator
    axes = {
        name: dataclasses.replace(getattr(e, name), **{k: getattr(getattr(e, name), k) * v for k, v in scale.items()})
        for name in ("az", "el")
    }
    return dataclasses.replace(cfg, emulator=dataclasses.replace(e, **axes))


def test_the_measured_sensitivity_is_the_sampled_loops_within_a_tenth_of_a_db(tmp_path: Path) -> None:
    discrete = run_design(DEFAULT.design_spec()).discrete
    plan = SweptSinePlan(log_frequencies(2.0, 400.0, 9), 0.05, T_S, **QUICK)
    with open_rig(DEFAULT) as hw:
        rec = SampleRecorder(tmp_path)
        loop = ControlLoop(hw.gyro, hw.amplifiers, controller_from(discrete), loop_settings(DEFAULT), rec)
        outcome = Scheduler(loop).run(swept_sine(plan), plan.duration_s + 5.0)
        rec.close()
    assert outcome.completed and outcome.late_steps == 0 and outcome.loop.reason is StopReason.REQUESTED
    assert [w.label for w in outcome.windows] == [(a, f) for a in ("az", "el") for f in plan.frequencies_hz]
    m = measure_sensitivity(read_samples(tmp_path), outcome.windows, plan)
    truth = emulator_config(DEFAULT).truth
    analytic = emulated_sensitivity(truth.az, truth.el, discrete, m.frequencies_hz)
    for i in range(2):
        ratio = m.S_o[:, i, i] / analytic[:, i, i]
        assert np.max(np.abs(20 * np.log10(np.abs(ratio)))) < 0.1, (i, 20 * np.log10(np.abs(ratio)))
        assert np.max(np.abs(np.degrees(np.angle(ratio)))) < 1.0
    # The axes are not coupled in the default truth. What the off-diagonal
    # terms show is the floor of the measurement: after its sweep the az loop
    # sits in a limit cycle of one step of the drive's torque quantization
    # (1/1000 of rated torque, 2.5 mA; 0.25 mrad/s of rate), below -40 dB here.
    assert np.max(np.abs(m.S_o[:, 0, 1])) < 0.01 and np.max(np.abs(m.S_o[:, 1, 0])) < 0.01
    assert not m.saturated.any()
    assert m.frd().frdata.shape == (2, 2, 9)
    # the tests on the measured S_o are those of the analytic S_o at the same frequencies
    spec = DEFAULT.design_spec()
    We, W1 = performance_weight(spec.weights.performance), uncertainty_weight(spec.weights)
    measured = weighted_tests(m, We, W1)
    exact = weighted_tests(dataclasses.replace(m, S_o=analytic), We, W1)
    np.testing.assert_allclose(measured.ws, exact.ws, rtol=0.01)
    np.testing.assert_allclose(measured.wt, exact.wt, rtol=0.01)


def test_acceptance_passes_on_the_default_emulator_and_reports(tmp_path: Path, designed: Path) -> None:
    plan = SweptSinePlan(log_frequencies(1.0, 400.0, 12), 0.05, T_S, **QUICK)
    result = run_acceptance(Session(DEFAULT, tmp_path), designed, plan)
    assert result.passed, [c for c in result.checks if not c.passed]
    assert [c.name for c in result.checks] == [
        "the loop ran the whole sweep",
        "measurement valid: no current saturation, no lost gyro sample",
        "nominal performance: max sigma(W_e S_o) < 1",
        "robust stability: max sigma(W_1 T_o) < 1",
        "robust performance: max sigma(W_e S_o) + sigma(W_1 T_o) <= 1.05",
    ]
    assert result.tests is not None
    np_peak, _ = result.tests.peak(result.tests.ws)
    rp_peak, _ = result.tests.peak(result.tests.rp)
    assert 0.75 < np_peak < 0.83  # the design's sampled-data NP is 0.828, at 1.7 Hz
    assert 0.95 < rp_peak < 1.0015  # design: 1.0014 at 7.75 Hz, between grid points here
    run_dir = result.run.run_dir
    report = json.loads((run_dir / "acceptance.json").read_text())
    assert report["passed"] is True and len(report["checks"]) == 5
    assert report["deviation_from_prediction_db"]["emulator truth (analytic)"] < 0.2
    assert np.asarray(report["measurement"]["S_o_real"]).shape == (12, 2, 2)
    suite = ET.parse(run_dir / "junit.xml").getroot().find("testsuite")
    assert suite is not None and suite.get("tests") == "5" and suite.get("failures") == "0"
    assert suite.get("errors") == "0" and suite.get("skipped") == "0"
    assert (run_dir / "figure9.png").stat().st_size > 10_000
    text = (run_dir / "report.md").read_text()
    assert text.startswith("# Acceptance: PASSED") and text.count("| pass |") == 5
    assert "| 1 | -4" in text  # |S_o11| at 1 Hz, about -42 dB
    assert len(read_samples(run_dir)) == result.run.result.samples


def test_a_gimbal_outside_the_uncertainty_set_fails_acceptance(tmp_path: Path, designed: Path) -> None:
    # twice the transport delay: more phase lag than eq 20-21 allow
    plan = SweptSinePlan(log_frequencies(2.0, 300.0, 10), 0.05, T_S, **QUICK)
    result = run_acceptance(Session(with_truth(DEFAULT, delay_s=2.0), tmp_path), designed, plan)
    assert not result.passed
    failed = {c.name.split(":")[0] for c in result.checks if not c.passed}
    assert failed == {"nominal performance", "robust performance"}
    suite = ET.parse(result.run.run_dir / "junit.xml").getroot().find("testsuite")
    assert suite is not None and suite.get("failures") == "2"
    failures = [case.find("failure") for case in suite.iter("testcase")]
    messages = [f.get("message") for f in failures if f is not None]
    assert len(messages) == 2 and all(m is not None and " at " in m and "Hz" in m for m in messages)
    assert json.loads((result.run.run_dir / "acceptance.json").read_text())["passed"] is False


def junit_cases(run_dir: Path) -> list[tuple[str, str]]:
    """(name, outcome) of each test case: passed, failure, error or skipped."""
    suite = ET.parse(run_dir / "junit.xml").getroot().find("testsuite")
    assert suite is not None
    out = []
    for case in suite.iter("testcase"):
        kinds = [child.tag for child in case if child.tag in ("failure", "error", "skipped")]
        out.append((case.get("name") or "", kinds[0] if kinds else "passed"))
    return out


def test_a_sweep_that_saturates_the_current_is_not_taken_as_s_o(tmp_path: Path, designed: Path) -> None:
    # 1 rad/s at 20-40 Hz asks for about 6.6 A; the limit is 4 A
    plan = SweptSinePlan((20.0, 40.0), 1.0, T_S, **QUICK)
    result = run_acceptance(Session(DEFAULT, tmp_path), designed, plan)
    validity = result.checks[1]
    assert validity.name.startswith("measurement valid") and not validity.passed
    assert "az at 20 Hz: saturated" in validity.detail and "el at 40 Hz" not in validity.detail  # el: 2.3 A
    assert not result.passed
    # the tests on an invalid S_o are not taken as passed or failed: skipped
    assert [kind for _, kind in junit_cases(result.run.run_dir)] == [
        "passed", "failure", "skipped", "skipped", "skipped",
    ]  # fmt: skip


def test_a_safety_stop_fails_the_sweep_and_the_report_still_has_every_check(tmp_path: Path, designed: Path) -> None:
    # saturation allowed for 2 ms only, and a sweep that saturates: the loop stops itself
    limits = dataclasses.replace(DEFAULT.rig.limits, max_saturation_s=0.002)
    cfg = dataclasses.replace(DEFAULT, rig=dataclasses.replace(DEFAULT.rig, limits=limits))
    plan = SweptSinePlan((20.0,), 3.0, T_S, **QUICK)
    result = run_acceptance(Session(cfg, tmp_path), designed, plan)
    ran = result.checks[0]
    assert not ran.passed and "current saturated too long" in ran.detail
    cases = junit_cases(result.run.run_dir)
    assert len(cases) == 5 and [kind for _, kind in cases] == ["failure"] + ["skipped"] * 4
    report = json.loads((result.run.run_dir / "acceptance.json").read_text())
    assert report["passed"] is False and [c["verdict"] for c in report["checks"]] == ["failed"] + ["skipped"] * 4
    assert "# Acceptance: FAILED" in (result.run.run_dir / "report.md").read_text()


def test_a_dwell_with_a_lost_gyro_sample_is_not_a_valid_measurement() -> None:
    # a synthetic log: S_o = 0.5 on the diagonal, and one lost sample in el's dwell
    from rig.procedures.scheduler import SampleWindow
    from rig.session.runlog import DTYPE

    plan = SweptSinePlan((50.0,), 0.1, T_S, **QUICK)
    n = plan.settle_samples(50.0) + plan.measure_samples(50.0)
    log = np.zeros(2 * n, dtype=DTYPE)
    k = np.arange(n)
    d = 0.1 * np.sin(2 * np.pi * 50.0 * k * T_S)
    log["disturbance_az_rad_s"][:n], log["error_az_rad_s"][:n] = d, -0.5 * d
    log["disturbance_el_rad_s"][n:], log["error_el_rad_s"][n:] = d, -0.5 * d
    log["lost_samples"][n + n // 2] = 1
    windows = [SampleWindow(("az", 50.0), 0, n), SampleWindow(("el", 50.0), n, 2 * n)]
    m = measure_sensitivity(log, windows, plan)
    np.testing.assert_allclose(m.S_o[0], [[0.5, 0.0], [0.0, 0.5]], atol=1e-12)
    assert m.lost_samples.tolist() == [[0, 1]]
    assert m.valid.tolist() == [[True, False]]


def test_the_default_sweep_measures_where_the_design_puts_its_peaks(designed: Path) -> None:
    from controller.artifact import load_artifact
    from rig.jobs.accept import default_plan

    grid = default_plan(DEFAULT).frequencies_hz
    assert len(grid) == 20 and grid[0] == 1.0 and grid[-1] == 400.0
    peaks = load_artifact(designed).robustness["discrete"]
    with_peaks = default_plan(DEFAULT, designed).frequencies_hz
    for key in ("nominal_performance", "robust_stability", "robust_performance"):
        f = peaks[f"{key}_peak_hz"]
        assert any(abs(g - f) <= 0.02 * f for g in with_peaks), (key, f)
    assert set(grid) <= set(with_peaks) and list(with_peaks) == sorted(with_peaks)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(frequencies_hz=(10.0, 1000.0)), r"1000\.0 Hz must be in \(0, 1000\) Hz \(Nyquist\)"),
        (dict(frequencies_hz=()), "at least one frequency"),
        (dict(amplitude_rad_s=0.0), "amplitude must be > 0 rad/s"),
    ],
)
def test_a_plan_out_of_range_is_refused_with_its_reason(kwargs: dict, message: str) -> None:
    args = dict(frequencies_hz=(10.0,), amplitude_rad_s=0.05, sample_time_s=T_S) | kwargs
    with pytest.raises(ValueError, match=message):
        SweptSinePlan(**args)


def test_gimbal_rig_accept_exit_codes(tmp_path: Path) -> None:
    cli = [sys.executable, "-m", "rig.cli.main", "accept", "--runs", str(tmp_path)]
    ok = subprocess.run([*cli, "--frequencies", "2", "300", "5"], cwd=ROOT, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.count("PASS  ") == 5 and "acceptance PASSED" in ok.stdout, ok.stdout
    bad = subprocess.run([*cli, "--frequencies", "2", "1500", "3"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "(Nyquist)" in bad.stderr


def rig_file_at_1_khz_with_one_sample_of_delay(tmp_path: Path) -> Path:
    """A 1 kHz rig with the delay-aware design, on the built-in emulator.

    In lockstep the emulator applies each command at the SYNC right after the
    sample it was computed from: no computation delay. A rig whose command
    lands one sample later (what the design assumes, computation_delay_samples
    = 1) is emulated by adding that sample to the truth's transport delay of
    the current reference, 4.5 -> 5.5 ms: the two delays are in series.
    """
    import re

    text = default_config_text().replace("sample_rate_hz = 2000.0", "sample_rate_hz = 1000.0")
    text = text.replace('method = "paper"', 'method = "delay-aware"')
    text, n = re.subn(r"^delay_s = 0\.0045$", "delay_s = 0.0055", text, flags=re.MULTILINE)
    assert n == 2  # [emulator.az] and [emulator.el]
    path = tmp_path / "rig-1khz.toml"
    path.write_text(text)
    return path


def test_at_1_khz_the_delay_aware_controller_passes_the_papers_criteria_on_the_emulator(tmp_path: Path) -> None:
    """NP < 1, RS < 1 and RP <= 1 (not the default 1.05) on the measured S_o,
    on 8 grid frequencies plus the design's NP, RS and RP peak frequencies;
    the paper's controller on the same rig misses RP <= 1."""
    from controller.artifact import load_artifact
    from controller.delay_aware import DesignMethod
    from rig.config.rigfile import load_config
    from rig.jobs.accept import AcceptanceCriteria, default_plan

    cfg = load_config(rig_file_at_1_khz_with_one_sample_of_delay(tmp_path))
    assert emulator_config(cfg).truth.az.delay_s == 0.0055
    criteria = AcceptanceCriteria(rp_limit=1.0)
    outcomes = {}
    for method in (DesignMethod.DELAY_AWARE, DesignMethod.PAPER):
        path = design_to_directory(cfg, tmp_path / method.value, plots=False, method=method).controller_path
        art = load_artifact(path)
        assert (art.design_method, art.sample_time_s, art.computation_delay_samples) == (method.value, 1e-3, 1)
        plan = dataclasses.replace(default_plan(cfg, path, points=8), **QUICK)
        peaks = art.robustness["discrete"]
        for key in ("nominal_performance", "robust_stability", "robust_performance"):
            f = peaks[f"{key}_peak_hz"]
            assert any(abs(g - f) <= 0.02 * f for g in plan.frequencies_hz), (key, f)
        outcomes[method] = run_acceptance(Session(cfg, tmp_path / "runs"), path, plan, criteria)
    da = outcomes[DesignMethod.DELAY_AWARE]
    assert da.passed, [c for c in da.checks if not c.passed]
    assert da.tests is not None
    (np_peak, _), (rs_peak, _), (rp_peak, _) = (da.tests.peak(v) for v in (da.tests.ws, da.tests.wt, da.tests.rp))
    assert 0.6 < np_peak < 0.7 and 0.5 < rs_peak < 0.7 and 0.85 < rp_peak < 0.95  # design: 0.676, 0.633, 0.877
    report = json.loads((da.run.run_dir / "acceptance.json").read_text())
    assert report["design"] == {"method": "delay-aware", "computation_delay_samples": 1, "computation_delay_fraction": 0.0}
    assert "delay-aware method, designed for 1 sample(s) of computation delay" in (da.run.run_dir / "report.md").read_text()
    paper = outcomes[DesignMethod.PAPER]
    assert [c.name.split(":")[0] for c in paper.checks if not c.passed] == ["robust performance"]
    assert paper.tests is not None and 1.0 < paper.tests.peak(paper.tests.rp)[0] < 1.05  # design: 1.033
