"""Fault injection as text (rig file, ``gimbal-rig emulate --fault``): the grammar, and where each lands."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import pytest

from rig.config.rigfile import DEFAULT, default_config_text, load_config
from rig.emulator.faults import FaultKind, FaultSpec, parse_fault
from rig.emulator.process import build_config, parse_args
from rig.errors import ConfigError
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import StopReason
from rig.session.runlog import read_samples
from rig.session.session import Session

T_S = DEFAULT.rig.sample_time_s


@pytest.mark.parametrize(
    ("text", "kind", "value", "at_sample", "at_s"),
    [
        ("gyro-stop@1.5s", FaultKind.GYRO_STOP, None, None, 1.5),
        ("gyro-drop=10@2000", FaultKind.GYRO_DROP, 10, 2000, None),
        ("gyro-drop@0", FaultKind.GYRO_DROP, 1, 0, None),
        ("gyro-corrupt=20@1e-1s", FaultKind.GYRO_CORRUPT, 20, None, 0.1),
        ("gyro-status=0x80@1s", FaultKind.GYRO_STATUS, 0x80, None, 1.0),
        ("gyro-status=32@7", FaultKind.GYRO_STATUS, 32, 7, None),
        ("bus-silence@3s", FaultKind.BUS_SILENCE, None, None, 3.0),
        ("adapter-loss@100", FaultKind.ADAPTER_LOSS, None, 100, None),
        ("stall=0.15@2000", FaultKind.STALL, 0.15, 2000, None),
        ("stall@1s", FaultKind.STALL, 0.1, None, 1.0),
        ("drive-fault=el@3s", FaultKind.DRIVE_FAULT, "el", None, 3.0),
        (" emcy=az@5 ", FaultKind.EMCY, "az", 5, None),
    ],
)
def test_a_fault_is_kind_value_and_when(text: str, kind: FaultKind, value: object, at_sample: int | None, at_s: float | None) -> None:
    f = parse_fault(text)
    assert (f.kind, f.value, f.at_sample, f.at_s, f.text) == (kind, value, at_sample, at_s, text.strip())


def test_an_emcy_takes_its_code_and_a_time_is_a_sample_of_the_emulators_clock() -> None:
    f = parse_fault("emcy=el:0x2310@0.5s")
    assert (f.value, f.code) == ("el", 0x2310)
    assert f.sample_index(1 / 2000) == 1000 and f.sample_index(1 / 125) == 62
    assert FaultSpec(FaultKind.GYRO_STOP, None, 17, None, "").sample_index(1e-3) == 17


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("gyro-stop", "no '@WHEN'"),
        ("@1s", "no '@WHEN'"),
        ("gyro-halt@1s", "unknown kind 'gyro-halt'; one of gyro-corrupt, gyro-drop"),
        ("gyro-stop@1.5", "when '1.5' must be a sample number or seconds with 's'"),
        ("gyro-stop@-1s", "when '-1s' must be"),
        ("gyro-stop@nans", "when 'nans' must be"),
        ("gyro-stop@infs", "when 'infs' must be"),
        ("gyro-stop@1e9s", "must be at most 1e6 s"),
        ("gyro-stop@99999999999", "must be at most 1e9"),
        ("gyro-stop=1@1s", "gyro-stop takes no value"),
        ("gyro-drop=0@1s", "datagrams 0 must be 1..1000000"),
        ("gyro-drop=ten@1s", "datagrams 'ten' is not an integer"),
        ("gyro-status@1s", "gyro-status needs the status byte"),
        ("gyro-status=0x100@1s", "status byte 256 must be 0..255"),
        ("stall=0@1s", "must be > 0 and at most 60 s"),
        ("stall=nan@1s", "must be > 0 and at most 60 s"),
        ("stall=1e400@1s", "must be > 0 and at most 60 s"),
        ("stall=x@1s", "stall 'x' is not a number of seconds"),
        ("drive-fault@1s", "drive-fault needs an axis, az or el"),
        ("drive-fault=roll@1s", "drive-fault needs an axis"),
        ("drive-fault=az:0x10@1s", "drive-fault takes an axis only"),
        ("emcy=az:0x10000@1s", "EMCY error code 65536 must be 1..65535"),
    ],
)
def test_a_bad_fault_is_one_line_naming_it(text: str, message: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_fault(text)
    assert str(info.value).startswith(f"fault {text.strip()!r}: ") and message in str(info.value)
    assert "\n" not in str(info.value)


def test_the_rig_file_refuses_a_bad_fault_naming_the_key(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(default_config_text().replace("faults = []", 'faults = ["gyro-stop@soon"]'))
    with pytest.raises(ConfigError, match=r"\[emulator\] fault 'gyro-stop@soon': when 'soon'"):
        load_config(rig)


def test_emulate_adds_its_faults_to_the_rig_files_and_refuses_an_adapter_loss_without_slcan(tmp_path: Path) -> None:
    from rig.config.emulator import emulator_config

    rig = tmp_path / "rig.toml"
    rig.write_text(default_config_text().replace("faults = []", 'faults = ["gyro-stop@2s"]'))

    def load(p: Path):  # type: ignore[no-untyped-def]
        return emulator_config(load_config(p))

    cfg, _ = build_config(parse_args(["--config", str(rig), "--transport", "slcan", "--fault", "adapter-loss@1s"]), load)
    assert [f.text for f in cfg.faults] == ["gyro-stop@2s", "adapter-loss@1s"]
    with pytest.raises(ValueError, match="needs the emulator as its own process on the SLCAN transport"):
        build_config(parse_args(["--transport", "socketcan", "--fault", "adapter-loss@1s"]))


def run(tmp_path: Path, *faults: str, seconds: float = 2.0):  # type: ignore[no-untyped-def]
    cfg = dataclasses.replace(DEFAULT, emulator=dataclasses.replace(DEFAULT.emulator, faults=faults))
    return Session(cfg, tmp_path).run(open_loop_controller(T_S), duration_s=seconds)


@pytest.mark.slow
def test_in_lockstep_a_fault_lands_on_the_loops_sample(tmp_path: Path) -> None:
    """Sample n of the schedule is the loop's sample n: lockstep campaigns are exact."""
    out = run(tmp_path, "gyro-drop=3@1000")
    assert out.result.reason is StopReason.COMPLETED  # 3 lost (1.5 ms) is within max_lost_s (2 ms)
    y = read_samples(out.run_dir)
    (k,) = (y["lost_samples"] > 0).nonzero()[0]
    assert k == 1000 and y["lost_samples"][k] == 3


@pytest.mark.parametrize(
    ("fault", "reason", "at"),
    [
        ("gyro-drop=5@1000", StopReason.LOST_SAMPLES, 1000),
        ("gyro-stop@0.5s", StopReason.GYRO_TIMEOUT, 1000),
        ("gyro-status=0x80@1000", StopReason.GYRO_STATUS, 1000),
        ("gyro-corrupt=9@1000", StopReason.LOST_SAMPLES, 1000),
        # the EMCY comes with sample 1000's datagram: nothing is sent for it
        ("drive-fault=el@1000", StopReason.EMERGENCY, 1000),
        ("emcy=az:0x2310@1000", StopReason.EMERGENCY, 1000),
    ],
)
@pytest.mark.slow
def test_each_fault_from_the_rig_file_ends_in_its_safe_stop(tmp_path: Path, fault: str, reason: StopReason, at: int) -> None:
    out = run(tmp_path, fault)
    r = out.result
    assert r.reason is reason, r.detail
    assert at <= r.samples <= at + 2, (r.samples, r.detail)
    assert r.safe_stop_ok, out.summary["safe_stop"]
    summary = json.loads((out.run_dir / "summary.json").read_text())
    for drive in summary["emulated_drives_after_stop"].values():
        assert drive["state"] != "OPERATION_ENABLED" and drive["current_ref_A"] == 0.0


@pytest.mark.slow
def test_a_silent_bus_trips_the_tpdo_watchdog_in_seconds_and_the_stop_is_not_confirmed(tmp_path: Path) -> None:
    """The drives still obey but say nothing: TPDO1 overdue ([can] tpdo_timeout_s = 0.05 s of wall time
    after the SYNC that was due, i.e. some hundreds of lockstep samples), and no disable can be confirmed."""
    t0 = time.monotonic()
    out = run(tmp_path, "bus-silence@1000", seconds=20.0)  # an upper bound: it trips within a wall-clock 50 ms
    r = out.result
    assert r.reason is StopReason.DRIVE_FAULT, r.detail
    assert "no TPDO1 (0x181) for" in r.detail and "after the SYNC that was due to bring it" in r.detail
    assert 1000 + 10 < r.samples < 40000  # beyond the due SYNC (tpdo_every_n_sync = 10), long before the end
    assert time.monotonic() - t0 < 10.0
    assert not r.safe_stop_ok
    summary = json.loads((out.run_dir / "summary.json").read_text())
    assert summary["safe_stop_ok"] is False
    assert "node 1" in summary["safe_stop"]["failed"] and "node 2" in summary["safe_stop"]["failed"]
    for drive in summary["emulated_drives_after_stop"].values():
        assert drive["state"] != "OPERATION_ENABLED" and drive["current_ref_A"] == 0.0


@pytest.mark.slow
def test_a_stall_of_the_emulator_in_lockstep_holds_the_loop_without_a_false_heartbeat_loss(tmp_path: Path) -> None:
    out = run(tmp_path, "stall=0.3@500", seconds=0.5)
    assert out.result.reason is StopReason.COMPLETED, out.result.detail
    assert out.result.latency_s["max"] >= 0.3  # the SYNC that the stalled emulator held
