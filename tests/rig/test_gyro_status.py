"""The STIM300 status byte: a defined reaction per flag, counted, recorded, from the rig file."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from rig.cli.main import main
from rig.config.rigfile import DEFAULT, StatusReaction, default_config_text
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import StopReason
from rig.loop.gyro_status import FLAGS, GyroStatusPolicy
from rig.session.runlog import read_samples
from rig.session.session import Session, loop_settings
from tests.rig.loop_helpers import T_S

X, Y, Z = 0x01, 0x02, 0x04


def default_policy() -> GyroStatusPolicy:
    s = loop_settings(DEFAULT)  # az = +Z, el = +Y: channel X is not used
    return GyroStatusPolicy(s.status_stop, s.used_channels)


@pytest.mark.parametrize(
    ("status", "stops", "counted"),
    [
        (0x80, "system integrity error", {"system_integrity"}),
        (0x40, "start-up", {"startup"}),
        (0x20, None, {"outside_operating_conditions"}),  # warn by default
        (0x10 | Z, "overload, channel Z", {"overload"}),
        (0x10 | X, None, {"overload"}),  # only channel X, which measures no axis
        (0x08 | Y, "channel error, channel Y", {"channel_error"}),
        (0x08 | X | Y, "channel error, channel X/Y", {"channel_error"}),
        (0x08 | X, None, {"channel_error"}),
        (Y, "channel error, channel Y", {"channel_error"}),  # channel bits alone: an error there
        (0x20 | 0x80, "system integrity error", {"system_integrity", "outside_operating_conditions"}),
    ],
)
def test_the_default_reaction_of_each_flag(status: int, stops: str | None, counted: set[str]) -> None:
    policy = default_policy()
    why = policy.take(status)
    if stops is None:
        assert why is None
    else:
        assert why == f"gyro status 0x{status:02X} ({stops})"
    assert {k for k, v in policy.counts.items() if v} == counted
    assert policy.flagged_samples == 1


def test_the_defaults_are_safe_and_named_in_the_rig_file() -> None:
    s = DEFAULT.gyro.status
    assert s.system_integrity is StatusReaction.STOP
    assert s.startup is StatusReaction.STOP
    assert s.overload is StatusReaction.STOP and s.channel_error is StatusReaction.STOP
    assert s.outside_operating_conditions is StatusReaction.WARN
    assert set(FLAGS) == {f.name for f in dataclasses.fields(s)}
    assert "[gyro.status]\n# bit 7, system integrity error (one of 'stop', 'warn')\nsystem_integrity = \"stop\"\n" in (
        default_config_text()
    )


def test_an_unknown_flag_name_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown gyro status flag 'integrity'"):
        GyroStatusPolicy({"integrity"})


def with_faults(*faults: str, **status: StatusReaction):  # type: ignore[no-untyped-def]
    emulator = dataclasses.replace(DEFAULT.emulator, faults=faults)
    gyro = dataclasses.replace(DEFAULT.gyro, status=dataclasses.replace(DEFAULT.gyro.status, **status))
    return dataclasses.replace(DEFAULT, emulator=emulator, gyro=gyro)


@pytest.mark.slow
def test_a_system_integrity_error_stops_before_the_flagged_sample_is_acted_on(tmp_path: Path) -> None:
    out = Session(with_faults("gyro-status=0x80@1000"), tmp_path).run(open_loop_controller(T_S), duration_s=2.0)
    r = out.result
    assert r.reason is StopReason.GYRO_STATUS
    assert r.detail.startswith("gyro status 0x80 (system integrity error) at counter ")
    assert r.samples == 1000 and r.safe_stop_ok  # samples 0..999 acted on, 1000 not
    assert out.summary["gyro_status"] == {"flagged_samples": 1, "system_integrity": 1}
    for drive in out.summary["emulated_drives_after_stop"].values():  # type: ignore[union-attr]
        assert drive["state"] != "OPERATION_ENABLED" and drive["current_ref_A"] == 0.0


@pytest.mark.slow
def test_a_warned_flag_is_acted_on_counted_and_recorded(tmp_path: Path) -> None:
    out = Session(with_faults("gyro-status=0x20@1000"), tmp_path).run(open_loop_controller(T_S), duration_s=1.0)
    assert out.result.reason is StopReason.COMPLETED, out.result.detail
    assert out.summary["gyro_status"] == {"flagged_samples": 1000, "outside_operating_conditions": 1000}
    y = read_samples(out.run_dir)
    assert np.all(y["gyro_status"][:1000] == 0) and np.all(y["gyro_status"][1000:] == 0x20)
    summary = json.loads((out.run_dir / "summary.json").read_text())
    assert summary["gyro_status"]["outside_operating_conditions"] == 1000


@pytest.mark.slow
def test_the_rig_file_can_make_a_stopping_flag_a_warning(tmp_path: Path) -> None:
    cfg = with_faults("gyro-status=0x40@100", startup=StatusReaction.WARN)
    out = Session(cfg, tmp_path).run(open_loop_controller(T_S), duration_s=0.25)
    assert out.result.reason is StopReason.COMPLETED
    assert out.summary["gyro_status"] == {"flagged_samples": 400, "startup": 400}


@pytest.mark.slow
def test_gyro_status_reactions_from_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "rig.toml"
    text = default_config_text().replace("faults = []", 'faults = ["gyro-status=0x80@200"]')
    rig.write_text(text.replace('system_integrity = "stop"', 'system_integrity = "warn"'))
    assert main(["run", "--config", str(rig), "--duration", "0.2", "--runs", str(tmp_path / "runs")]) == 0
    (run_dir,) = (tmp_path / "runs").glob("*-run")
    assert json.loads((run_dir / "summary.json").read_text())["gyro_status"] == {
        "flagged_samples": 200,
        "system_integrity": 200,
    }
    assert "stopped: completed" in capsys.readouterr().out
