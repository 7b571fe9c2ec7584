"""The polarity check: each axis' motor must move its own gyro channel, positive.

On the built-in emulator in lockstep, wired as it should be, with the
azimuth motor reversed, and with the two drives swapped ([emulator]
wiring); the verdict's rules also against synthetic rows (a response shape
written here, not the emulator's).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from rig.cli.main import main
from rig.config.rigfile import DEFAULT, RigConfig, default_config_text
from rig.emulator.config import TimeMode
from rig.errors import ConfigError
from rig.jobs.polarity import check_polarity, polarity_plan
from rig.procedures.polarity import AxisWiring, PolarityPlan, polarity_verdicts
from rig.procedures.scheduler import SampleWindow
from rig.session.runlog import DTYPE
from rig.session.session import Session

T_S = DEFAULT.rig.sample_time_s


def wired(wiring: str) -> RigConfig:
    return dataclasses.replace(DEFAULT, emulator=dataclasses.replace(DEFAULT.emulator, wiring=wiring))


def check(tmp_path: Path, wiring: str):  # type: ignore[no-untyped-def]
    return check_polarity(Session(wired(wiring), tmp_path / "runs", TimeMode.LOCKSTEP))


def assert_stopped_safely(run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["safe_stop_ok"] is True, summary
    for drive in summary["emulated_drives_after_stop"].values():
        assert drive["state"] != "OPERATION_ENABLED" and drive["current_ref_A"] == 0.0, drive


def test_a_correctly_wired_rig_passes_and_each_axis_moved_about_as_the_nominal_plant_says(tmp_path: Path) -> None:
    out = check(tmp_path, "normal")
    assert out.ok, out.lines()
    az, el = out.verdicts
    assert (az.axis, az.node_id, az.channel, el.axis, el.node_id, el.channel) == ("az", 1, "+Z", "el", 2, "+Y")
    # 0.2 A (5 % of 4 A) for 20 ms: K_a K_t i t / J = 0.100 (az), 0.277 (el) rad/s; friction and the
    # gyro's lag take a little off
    assert az.current_A == pytest.approx(0.2) and az.expected_rad_s == pytest.approx(2 * 2.18 * 0.2 * 0.02 / 0.1736)
    for v in (az, el):
        assert 0.7 * v.expected_rad_s < v.own_rad_s <= v.expected_rad_s, v
        assert abs(v.other_rad_s) < 0.1 * v.own_rad_s, v
        assert v.detail.endswith(": ok")
    assert out.result.samples == polarity_plan(DEFAULT).samples + 1  # the procedure's end stopped the loop
    doc = json.loads((out.run_dir / "polarity.json").read_text())
    assert doc["ok"] is True and [a["axis"] for a in doc["axes"]] == ["az", "el"]
    assert_stopped_safely(out.run_dir)


def test_a_reversed_azimuth_motor_is_refused_naming_the_axis_node_channel_and_response(tmp_path: Path) -> None:
    out = check(tmp_path, "az-reversed")
    assert not out.ok
    az, el = out.verdicts
    assert not az.ok and az.own_rad_s < -0.05
    assert az.detail.startswith("axis az (node 1, gyro +Z): +0.2 A for 20 ms moved its channel by -0.0")
    assert "the wrong way: a reversed motor (or phase order), or the wrong sign of [gyro] azimuth_channel" in az.detail
    assert el.ok, el.detail
    assert_stopped_safely(out.run_dir)


def test_swapped_drives_are_refused_on_both_axes(tmp_path: Path) -> None:
    out = check(tmp_path, "swapped")
    assert not out.ok
    for v in out.verdicts:
        assert not v.ok and "az and el swapped" in v.detail, v.detail
        assert abs(v.other_rad_s) > 2 * abs(v.own_rad_s), v
    assert_stopped_safely(out.run_dir)


def _rows(own_az: np.ndarray, other_el: np.ndarray, noise_std: float = 0.0) -> np.ndarray:
    rows = np.zeros(len(own_az), DTYPE)
    rng = np.random.default_rng(1)
    rows["rate_az_rad_s"] = own_az + noise_std * rng.standard_normal(len(own_az))
    rows["rate_el_rad_s"] = other_el
    return rows


PLAN = PolarityPlan(0.2, 40, 40, 60, axes=("az",))
WINDOWS = [
    SampleWindow("az baseline", 0, 40),
    SampleWindow("az push", 40, 80),
    SampleWindow("az brake", 80, 120),
    SampleWindow("az settle", 120, 180),
]
WIRING = {"az": AxisWiring("az", 1, "+Z", 0.1), "el": AxisWiring("el", 2, "+Y", 0.28)}


def _triangle(peak: float) -> np.ndarray:
    # an ideal doublet's rate: up during the push, back down during the brake
    x = np.zeros(180)
    x[40:80] = np.linspace(0, peak, 40)
    x[80:120] = np.linspace(peak, 0, 40)
    return x


@pytest.mark.parametrize(
    ("own_peak", "other_peak", "noise", "ok", "words"),
    [
        (0.09, 0.0, 0.0, True, ": ok"),
        (0.09, 0.04, 0.0, True, ": ok"),  # some coupling: less than half
        (-0.09, 0.0, 0.0, False, "the wrong way"),
        (0.001, 0.25, 0.0, False, "swapped"),
        (0.01, 0.0, 0.0, False, "no response (at least 0.02 rad/s expected)"),
        (0.03, 0.0, 0.005, False, "no response"),  # above 20 % of nominal, within 10 sigma of the noise
    ],
)
def test_the_verdict_rules_on_synthetic_rows(own_peak: float, other_peak: float, noise: float, ok: bool, words: str) -> None:
    (v,) = polarity_verdicts(_rows(_triangle(own_peak), _triangle(other_peak), noise), WINDOWS, PLAN, WIRING, T_S)
    assert v.ok is ok and words in v.detail, v.detail


def test_an_axis_the_run_never_reached_is_not_ok() -> None:
    (v,) = polarity_verdicts(_rows(_triangle(0.09), _triangle(0.0)), WINDOWS[:2], PLAN, WIRING, T_S)
    assert not v.ok and "not checked, the run ended before its pulse" in v.detail


def test_a_current_above_the_limit_or_a_pulse_out_of_range_is_refused_in_one_line() -> None:
    with pytest.raises(ConfigError, match=r"current 5.0 A must be > 0 and <= the rig's \[rig.limits\] current_limit_A = 4 A"):
        polarity_plan(DEFAULT, 5.0)
    with pytest.raises(ConfigError, match=r"pulse 0\.0005 s must be 0\.001 s"):
        polarity_plan(DEFAULT, None, 0.0005)


def _rig_file(tmp_path: Path, wiring: str) -> Path:
    table = tomllib.loads(default_config_text())
    table["emulator"]["wiring"] = wiring
    path = tmp_path / f"rig-{wiring}.toml"
    path.write_text(tomli_w.dumps(table))
    return path


def test_the_command_passes_on_a_correct_rig_and_run_refuses_to_close_the_loop_on_a_reversed_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    runs = tmp_path / "runs"
    assert main(["check-polarity", "--config", str(_rig_file(tmp_path, "normal")), "--runs", str(runs)]) == 0
    assert "polarity: ok" in capsys.readouterr().out
    code = main(
        ["run", "--config", str(_rig_file(tmp_path, "az-reversed")), "--check-polarity", "--controller",
         "/nonexistent.json", "--duration", "0.1", "--runs", str(runs)]
    )  # fmt: skip
    captured = capsys.readouterr()
    assert code == 1, captured.err
    (line,) = [x for x in captured.err.splitlines() if x.startswith("gimbal-rig")]
    assert line.startswith("gimbal-rig run: polarity check failed: axis az (node 1, gyro +Z): ")
    assert "the wrong way" in line
    # the two checks' run directories and no closed-loop one (its controller file was never even read)
    names = [p.name for p in runs.iterdir()]
    assert len(names) == 2 and all("-polarity" in n for n in names), names


def test_a_fault_during_the_check_ends_it_in_the_safe_stop_and_not_ok(tmp_path: Path) -> None:
    # the azimuth drive faults during its own doublet (sample 60 of the run)
    cfg = dataclasses.replace(DEFAULT, emulator=dataclasses.replace(DEFAULT.emulator, faults=("drive-fault=az@60",)))
    out = check_polarity(Session(cfg, tmp_path / "runs", TimeMode.LOCKSTEP))
    assert not out.ok and out.result.fault
    assert out.lines()[-1].startswith("the loop stopped: ")
    assert all(not v.ok and "not checked" in v.detail for v in out.verdicts), out.lines()
    summary = json.loads((out.run_dir / "summary.json").read_text())
    for drive in summary["emulated_drives_after_stop"].values():
        assert drive["state"] != "OPERATION_ENABLED" and drive["current_ref_A"] == 0.0, drive
