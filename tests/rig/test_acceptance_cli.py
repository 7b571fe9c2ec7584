"""``gimbal-rig accept`` as a command: exit status, one-line errors before anything runs, Ctrl-C."""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rig.reports.frd_file import read_frd

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "rig.cli.main", "accept"]


@pytest.mark.slow
def test_accept_passes_the_default_rig_with_exit_status_0(tmp_path: Path) -> None:
    ok = subprocess.run([*CLI, "--runs", str(tmp_path), "--serial", "SN-1"], cwd=ROOT, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.count("PASS  ") == 5 and "acceptance PASSED under policy production" in ok.stdout, ok.stdout
    assert "period 3" in ok.stderr  # progress per period on the terminal
    (run_dir,) = tmp_path.glob("*-accept")
    assert {"junit.xml", "S_o.npz", "acceptance.json", "report.md", "figure9.png"} <= {p.name for p in run_dir.iterdir()}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--frequencies", "0", "400", "5"], "--frequencies: 0 Hz must be in (0, 1000) Hz (Nyquist)"),
        (["--frequencies", "-1", "400", "5"], "--frequencies: -1 Hz must be in (0, 1000) Hz (Nyquist)"),
        (["--frequencies", "2", "1500", "3"], "--frequencies: 1500 Hz must be in (0, 1000) Hz (Nyquist)"),
        (["--frequencies", "nan", "400", "5"], "--frequencies: nan Hz must be in (0, 1000) Hz (Nyquist)"),
        (["--frequencies", "1", "400", "2.5"], "--frequencies: N = '2.5' must be a whole number of frequencies >= 1"),
        (["--frequencies", "1", "400", "0"], "--frequencies: N = 0 must be >= 1 and <= 1000"),
        (["--frequencies", "1", "400", "1000000000000"], "--frequencies: N = 1000000000000 must be >= 1 and <= 1000"),
        (["--frequencies", "one", "400", "5"], "--frequencies: 'one' is not a frequency in Hz"),
        (["--frequencies", "300", "900", "5"], "multisine: f_min 300 Hz gives a period of 7 samples (at least 8)"),
        (["--amplitude", "-1"], "--amplitude: -1 must be a finite number > 0"),
        (["--amplitude", "inf", "--method", "stepped"], "--amplitude: inf must be a finite number > 0"),
        (["--rp-limit", "0"], "--rp-limit: 0 must be a finite number > 0"),
        (["--rp-limit", "1000"], "--rp-limit: rp_limit = 1000.0 is out of range: must be > 0 and <= 1.05"),
        (["--amplitude", "0.1"], "--amplitude sets the stepped sine's amplitude: use it with --method stepped"),
    ],
)
@pytest.mark.slow
def test_bad_input_is_one_line_before_anything_runs(tmp_path: Path, args: list[str], message: str) -> None:
    bad = subprocess.run([*CLI, "--runs", str(tmp_path), *args], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip() == f"gimbal-rig accept: {message}", bad.stderr
    assert not any(tmp_path.iterdir())  # no run directory, no design, no loop


def _sigint_as_at_a_terminal() -> None:
    # a background shell starts children with SIGINT ignored (no KeyboardInterrupt then)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_ctrl_c_mid_sweep_stops_safely_and_keeps_the_partial_measurement_marked_incomplete(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [*CLI, "--runs", str(tmp_path), "--method", "stepped"], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_as_at_a_terminal,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        deadline = time.monotonic() + 120
        seen = []
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            seen.append(line)
            if "[8/" in line:  # the 7th stepped-sine dwell has begun: some columns are in
                break
        else:
            raise AssertionError("".join(seen))
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "acceptance FAILED (incomplete: the loop stopped: interrupted" in out
    (run_dir,) = tmp_path.glob("*-accept")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "interrupted" and summary["safe_stop_ok"] is True
    for axis in ("az", "el"):
        assert summary["emulated_drives_after_stop"][axis]["current_ref_A"] == 0.0
    doc = json.loads((run_dir / "acceptance.json").read_text())
    assert doc["complete"] is False and doc["interrupted"] is True and doc["passed"] is False
    assert [c["verdict"] for c in doc["checks"]][:2] == ["skipped", "failed"]
    frd = read_frd(run_dir / "S_o.npz")
    assert not frd.complete
    measured = np.isfinite(frd.frd.frdata[0, 0, :])
    assert 3 <= measured.sum() < 30 and np.all(np.isnan(frd.frd.frdata[:, 1, :]))  # az's column only, in part
    assert "# Acceptance: FAILED (incomplete measurement)" in (run_dir / "report.md").read_text()
    assert (run_dir / "junit.xml").exists()


def test_the_help_states_the_defaults_the_options_take() -> None:
    from rig.cli.main import build_parser
    from rig.config.acceptance import AcceptanceSection

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    actions = {a.dest: a.help or "" for a in sub.choices["accept"]._actions}
    a = AcceptanceSection()
    assert (a.stepped_amplitude_rad_s, a.rp_limit) == (0.2, 1.05)
    assert "stepped_amplitude_rad_s, 0.2," in actions["amplitude"]
    assert "rp_limit, 1.05)" in actions["rp_limit"]


@pytest.mark.slow
def test_a_rig_file_with_other_weights_than_the_design_is_refused(tmp_path: Path) -> None:
    """The acceptance judges S_o with the rig file's W_e and W_1: a looser
    epsilon (0.1 for 0.01) takes a unit with 1.7 times the friction from NP
    1.26 to 0.96 (its sampled loop, 0.01 Hz to Nyquist), a pass of eq 23 the
    design's own weight refuses."""
    from rig.config.rigfile import default_config_text

    design = subprocess.run(
        [sys.executable, "-m", "rig.cli.main", "design", "--out", str(tmp_path / "d"), "--no-plots", "--no-compare"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert design.returncode == 0, design.stderr
    controller = tmp_path / "d" / "controller.json"
    rig = tmp_path / "rig.toml"
    text = default_config_text()
    assert text.count("epsilon = 0.01\n") == 1
    rig.write_text(text.replace("epsilon = 0.01\n", "epsilon = 0.1\n"))
    runs = tmp_path / "runs"
    bad = subprocess.run(
        [*CLI, "--config", str(rig), "--runs", str(runs), "--controller", str(controller)], cwd=ROOT, capture_output=True, text=True
    )  # fmt: skip
    assert bad.returncode == 2
    assert bad.stderr.strip() == (
        f"gimbal-rig accept: controller artifact {controller} was designed with other weights than the rig's: "
        "performance.epsilon 0.01 (the rig: 0.1); the acceptance judges S_o with the rig's weights and the design's "
        "certificate covers its own: design again with these weights, or restore the ones it was designed with"
    ), bad.stderr
    assert not runs.exists()


@pytest.mark.slow
def test_a_controller_designed_for_another_plant_is_accepted_only_against_that_plant(tmp_path: Path) -> None:
    plant = tmp_path / "plant-parameters.json"
    entry = {"inertia_kgm2": 0.2, "inertia_std_kgm2": 1e-4, "viscous_friction_Nms_per_rad": 1.3, "viscous_friction_std_Nms_per_rad": 1e-3}
    plant.write_text(json.dumps({"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"az": entry}}))
    design = subprocess.run(
        [sys.executable, "-m", "rig.cli.main", "design", "--plant", str(plant), "--out", str(tmp_path / "d"), "--no-plots", "--no-compare"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert design.returncode == 0, design.stderr
    controller = tmp_path / "d" / "controller.json"
    runs = tmp_path / "runs"
    # against the rig file's azimuth (Table 2): its nominal loop is not the design's
    bad = subprocess.run([*CLI, "--runs", str(runs), "--controller", str(controller)], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip() == (
        f"gimbal-rig accept: controller artifact {controller} was designed for another plant: "
        "azimuth inertia_kgm2 0.2 (the rig: 0.1736), azimuth viscous_friction_Nms_per_rad 1.3 (the rig: 1.15); "
        "give the plant-parameter file its design used (--plant) or design for this rig"
    ), bad.stderr
    assert not runs.exists()
    # with its plant file the artifact passes that check; the grid's refusal comes next
    ok = subprocess.run(
        [*CLI, "--runs", str(runs), "--controller", str(controller), "--plant", str(plant), "--frequencies", "250", "400", "1"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert ok.returncode == 2 and "another plant" not in ok.stderr and "band" in ok.stderr, ok.stderr
