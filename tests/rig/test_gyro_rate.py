"""A free-running gyro at another rate than the rig file's is refused before
anything is enabled; at the right rate, and in lockstep, the session runs.

The emulator's gyro free-runs in real time at ``[emulator]
gyro_sample_rate_hz``: a STIM300 set to 1 kHz (or 250 Hz) under the 2 kHz
rig file, without the master knowing.
"""

from __future__ import annotations

import dataclasses
import json
import re
import tomllib
from pathlib import Path

import pytest
import tomli_w

from rig.cli.main import main
from rig.config.rigfile import DEFAULT, RigConfig, default_config_text
from rig.emulator.config import TimeMode
from rig.errors import ConfigError
from rig.jobs.run import open_loop_controller
from rig.session.hardware import GYRO_RATE_TOLERANCE
from rig.session.session import Session
from tests.rig.loop_helpers import T_S


def measured_rate_hz(message: str) -> float:
    """The rate a refusal says was measured (a measurement: 999 or 1001 Hz for the emulator's 1000)."""
    found = re.search(r"gyro \S+: (\d+) Hz measured over \d+ datagrams", message)
    assert found is not None, message
    return float(found.group(1))


def with_gyro_at(rate_hz: float) -> RigConfig:
    return dataclasses.replace(DEFAULT, emulator=dataclasses.replace(DEFAULT.emulator, gyro_sample_rate_hz=rate_hz))


@pytest.mark.parametrize("gyro_hz", [1000.0, 250.0])
def test_a_gyro_at_another_rate_is_refused_before_anything_is_enabled(tmp_path: Path, gyro_hz: float) -> None:
    prepared: list[object] = []
    session = Session(with_gyro_at(gyro_hz), tmp_path / "runs", TimeMode.REALTIME)
    with pytest.raises(ConfigError) as refused:
        session.run(open_loop_controller(T_S), duration_s=0.05, prepare=lambda loop, hw: prepared.append(loop))
    message = str(refused.value)
    assert gyro_hz / GYRO_RATE_TOLERANCE <= measured_rate_hz(message) <= gyro_hz * GYRO_RATE_TOLERANCE, message
    assert "[rig] sample_rate_hz = 2000: set the gyro's sample rate to 2000 Hz, " in message
    assert f"or [rig] sample_rate_hz = {gyro_hz:g} (with a controller designed for it)" in message
    assert "\n" not in message
    assert prepared == []  # no loop was made: the drives were never enabled
    # the run directory says so too (it held the rig file and the log, and no summary)
    (run_dir,) = (tmp_path / "runs").iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert (summary["stop_reason"], summary["stop_detail"], summary["drives_enabled"]) == ("not started", message, False)
    assert main(["report", str(run_dir)]) == 0  # a page that says why nothing ran
    assert "not started" in (run_dir / "report.html").read_text()


def test_a_gyro_at_the_rig_rate_passes_and_the_measured_rate_is_in_the_summary(tmp_path: Path) -> None:
    out = Session(with_gyro_at(2000.0), tmp_path / "runs", TimeMode.REALTIME).run(
        open_loop_controller(T_S), duration_s=0.05
    )
    assert out.result.safe_stop_ok
    assert out.summary["gyro_rate_measured_hz"] == pytest.approx(2000.0, rel=0.05)


def test_in_lockstep_the_gyro_has_no_rate_of_its_own_and_is_not_measured(tmp_path: Path) -> None:
    # the emulator's gyro answers each SYNC: its gyro_sample_rate_hz does not apply
    out = Session(with_gyro_at(1000.0), tmp_path / "runs", TimeMode.LOCKSTEP).run(
        open_loop_controller(T_S), duration_s=0.05
    )
    assert out.result.samples == 100
    assert out.summary["gyro_rate_measured_hz"] is None


def test_the_command_refuses_in_one_line_naming_both_rates_and_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = tomllib.loads(default_config_text())
    table["emulator"]["gyro_sample_rate_hz"] = 1000.0
    rig = tmp_path / "rig.toml"
    rig.write_text(tomli_w.dumps(table))
    code = main(["run", "--config", str(rig), "--realtime", "--duration", "0.05", "--runs", str(tmp_path / "runs")])
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("gimbal-rig")]
    assert code == 2, err
    assert len(err) == 1 and "[rig] sample_rate_hz = 2000" in err[0], err
    # a measurement in real time beside other tests: within the check's own band around 1000 Hz
    assert 1000.0 / GYRO_RATE_TOLERANCE <= measured_rate_hz(err[0]) <= 1000.0 * GYRO_RATE_TOLERANCE, err
