"""The files an acceptance run leaves: the FRD file python-control reads, the JUnit XML, the records."""

from __future__ import annotations

import hashlib
import re
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import control as ct
import numpy as np
import pytest

from rig.config.acceptance import Check, CheckId, Verdict, VerdictPolicy, policy_passes
from rig.config.records import StationRecord, collect_record, git_commit, rig_file_digest
from rig.config.rigfile import DEFAULT, default_config_text, load_config
from rig.reports.frd_file import load_frd, read_frd, save_frd
from rig.reports.junit import write_junit

T_S = DEFAULT.rig.sample_time_s


def test_the_frd_file_is_python_controls_frd_sorted_with_its_data(tmp_path: Path) -> None:
    f = np.array([100.0, 1.0, 10.0])  # unsorted on purpose
    S = np.stack([np.array([[a, 0.01j], [-0.02, 2 * a]]) for a in (1.0 + 1j, 0.01 + 0j, 0.5 - 0.5j)])
    std = np.full(S.shape, 1e-3)
    std[0, 0, 0] = 5e-3
    path = tmp_path / "S_o.npz"
    save_frd(path, f, S, std, complete=True, sample_time_s=T_S)
    frd = load_frd(path)
    assert isinstance(frd, ct.FrequencyResponseData) and (frd.noutputs, frd.ninputs) == (2, 2)
    np.testing.assert_allclose(frd.omega, 2 * np.pi * np.array([1.0, 10.0, 100.0]))
    # python-control's own evaluation at a stored frequency is the stored matrix
    np.testing.assert_allclose(frd.eval(2 * np.pi * 100.0), S[0])
    np.testing.assert_allclose(frd.eval(2 * np.pi * 1.0), S[1])
    assert frd.input_labels == ["d_az", "d_el"] and frd.output_labels == ["y_fb_az", "y_fb_el"]
    data = read_frd(path)
    assert data.std[0, 0, -1] == 5e-3 and data.complete and data.sample_time_s == T_S
    # and without this project: numpy alone
    raw = np.load(path)
    assert raw["S_o"].shape == (3, 2, 2) and raw["S_o"].dtype == complex and list(raw["frequency_hz"]) == [1.0, 10.0, 100.0]


def test_a_partial_measurement_is_stored_marked_incomplete(tmp_path: Path) -> None:
    S = np.full((2, 2, 2), np.nan + 0j)
    S[:, :, 0] = 0.5  # only the first column was measured
    path = tmp_path / "S_o.npz"
    save_frd(path, np.array([1.0, 2.0]), S, np.zeros(S.shape), complete=False, sample_time_s=T_S)
    data = read_frd(path)
    assert not data.complete and np.isnan(data.frd.frdata[0, 1, 0])


def record() -> StationRecord:
    return StationRecord("SN-1", "op", "bench", "0.1.0", "abc", "built-in default", "0" * 64, "2025-01-01T00:00:00+00:00", 3.0)


def test_junit_counts_the_policys_checks_and_reports_the_others_as_information(tmp_path: Path) -> None:
    checks = [
        Check(CheckId.STABLE, "closed loop stable", Verdict.PASSED, "fine", True, 0.12),
        Check(CheckId.VALID, "measurement valid", Verdict.PASSED, "fine", True, 0.01),
        Check(CheckId.PAPER, "eq 23-25", Verdict.FAILED, "RP 1.105 at 7 Hz", False, 0.2),
        Check(CheckId.NOMINAL_PERFORMANCE, "NP", Verdict.MARGINAL, "NP 0.99 ± 0.02", True, 0.0),
        Check(CheckId.IN_SET, "in set", Verdict.ERROR, "evaluation failed", True, 0.0),
    ]
    path = tmp_path / "junit.xml"
    write_junit(path, checks, record(), 12.5, {"policy": "production"})
    suite = ET.parse(path).getroot().find("testsuite")
    assert suite is not None
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors"), suite.get("skipped")) == ("5", "1", "1", "0")
    assert suite.get("time") == "12.500" and suite.get("hostname") == "bench"
    cases = list(suite.iter("testcase"))
    assert [c.get("time") for c in cases] == ["0.120", "0.010", "0.200", "0.000", "0.000"]
    info = cases[2]
    assert info.get("classname") == "gimbal-rig.acceptance.informational" and info.find("failure") is None
    assert "informational (FAIL): RP 1.105" in (info.findtext("system-out") or "")
    marginal = cases[3].find("failure")
    assert marginal is not None and (marginal.get("message") or "").startswith("marginal: ")
    props = {p.get("name"): p.get("value") for p in suite.iter("property")}
    assert props["unit_serial"] == "SN-1" and props["policy"] == "production"


def test_a_failed_verdict_with_only_a_skipped_deciding_check_is_a_junit_failure(tmp_path: Path) -> None:
    inconclusive = "not shown: the residual was not read (procedure cut short)"
    checks = [
        Check(CheckId.STABLE, "closed loop stable", Verdict.SKIPPED, inconclusive, True),
        Check(CheckId.VALID, "measurement valid", Verdict.PASSED, "fine", True),
        Check(CheckId.PAPER, "eq 23-25", Verdict.SKIPPED, "not evaluated", False),
        Check(CheckId.NOMINAL_PERFORMANCE, "NP", Verdict.SKIPPED, "not evaluated: not shown stable", True),
        Check(CheckId.IN_SET, "in set", Verdict.SKIPPED, "not evaluated: not shown stable", True),
    ]
    assert not policy_passes(checks, VerdictPolicy.PRODUCTION)
    path = tmp_path / "junit.xml"
    write_junit(path, checks, record(), 1.0, {})
    suite = ET.parse(path).getroot().find("testsuite")
    assert suite is not None
    assert (suite.get("failures"), suite.get("errors"), suite.get("skipped")) == ("3", "0", "0")
    stable = next(suite.iter("testcase")).find("failure")
    assert stable is not None and stable.get("message") == "not shown: " + inconclusive


def test_the_records_name_the_commit_and_the_rig_files_digest(tmp_path: Path) -> None:
    commit = git_commit()
    assert commit == "unknown" or re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", commit)
    here = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True)
    if here.returncode == 0:
        assert commit.startswith(here.stdout.strip())
    assert git_commit(tmp_path) == "unknown"  # not a checkout
    rig = tmp_path / "rig.toml"
    rig.write_text(default_config_text())
    what, digest = rig_file_digest(load_config(rig))
    assert what == str(rig) and digest == hashlib.sha256(rig.read_bytes()).hexdigest()
    assert rig_file_digest(DEFAULT)[0] == "built-in default"
    rec = collect_record(load_config(rig), "SN-9", "", "", 1.7e9, 4.2)
    assert (rec.unit_serial, rec.operator, rec.station) == ("SN-9", "", "")  # the rig file's (empty) defaults
    assert rec.started.startswith("2023-11-14T") and rec.duration_s == 4.2
    assert any(line.startswith("unit serial number: SN-9") for line in rec.lines())


AXES = """
[axes.az]
inertia_kgm2 = 0.1736
viscous_friction_Nms_per_rad = 1.15

[axes.el]
inertia_kgm2 = 0.063
viscous_friction_Nms_per_rad = 0.61
node_id = 2
"""


def load_error(rig: Path) -> Exception:
    try:
        load_config(rig)
    except Exception as exc:  # the error is what is read
        return exc
    raise AssertionError("loaded")


def test_the_rig_files_current_step_stands_in_only_up_to_a_percent_of_the_limit(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(AXES + "\n[acceptance]\ncurrent_step_A = 0.04\n[rig.limits]\ncurrent_limit_A = 4.0\n")
    assert load_config(rig).acceptance.current_step_A == pytest.approx(0.04)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("policy = 'strict'", r"\[acceptance\] policy = 'strict' has the wrong type: must be one of 'paper', 'production'"),
        ("method = 'chirp'", r"\[acceptance\] method = 'chirp' has the wrong type: must be one of 'multisine', 'stepped'"),
        ("current_fraction = 1.5", r"\[acceptance\] current_fraction = 1.5 is out of range: must be > 0 and <= 1"),
        # limits that would switch the paper's tests off, an accuracy that would let any noise pass
        ("multisine_f_min_hz = 0.001", r"\[acceptance\] multisine_f_min_hz = 0.001 is out of range: must be >= 0.1$"),
        ("np_limit = 1000.0", r"\[acceptance\] np_limit = 1000.0 is out of range: must be > 0 and <= 1$"),
        ("rs_limit = 1.2", r"\[acceptance\] rs_limit = 1.2 is out of range: must be > 0 and <= 1$"),
        ("rp_limit = 1.06", r"\[acceptance\] rp_limit = 1.06 is out of range: must be > 0 and <= 1.05$"),
        ("accuracy_db = 40.0", r"\[acceptance\] accuracy_db = 40.0 is out of range: must be > 0 and <= 1$"),
        ("accuracy_deg = 10000.0", r"\[acceptance\] accuracy_deg = 10000.0 is out of range: must be > 0 and <= 6$"),
        (
            "current_step_A = 50.0",
            r"\[acceptance\] current_step_A = 50 is out of range: must be >= 0 and <= 0.04 "
            r"\(1 % of \[rig.limits\] current_limit_A = 4\)$",
        ),
    ],
)
def test_a_bad_acceptance_setting_is_one_error_naming_the_key(tmp_path: Path, line: str, message: str) -> None:
    from rig.errors import ConfigError

    rig = tmp_path / "rig.toml"
    rig.write_text(AXES + f"\n[acceptance]\n{line}\n")
    with pytest.raises(ConfigError, match=message):
        load_config(rig)
    assert "\n" not in str(load_error(rig))
    rig.write_text(AXES + "\n[acceptance]\npolicy = 'paper'\nmethod = 'stepped'\nstation = 'bench 2'\n")
    a = load_config(rig).acceptance
    assert (a.policy.value, a.method.value, a.station) == ("paper", "stepped", "bench 2")
