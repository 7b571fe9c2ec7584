"""``gimbal-rig scan`` against the built-in emulator in each drive profile."""

from __future__ import annotations

import dataclasses
import json

import pytest

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair, DriveAxisConfig
from drivers.cia402.scan import scan
from rig.cli.main import main
from rig.config.rigfile import DEFAULT, RigConfig, to_toml
from rig.emulator.config import EmulatorConfig, Transport
from rig.emulator.emulator import Emulator
from rig.emulator.profiles import PROFILES
from rig.jobs.scan import report_lines, scan_rig

ALL = ["lenient", *PROFILES]
VENDOR = {"lenient": 0, **{name: p.vendor_id for name, p in PROFILES.items()}}


def rig_with(profile: str, rate_hz: float = 1000.0) -> RigConfig:
    return dataclasses.replace(
        DEFAULT,
        rig=dataclasses.replace(DEFAULT.rig, sample_rate_hz=rate_hz),
        emulator=dataclasses.replace(DEFAULT.emulator, drive_profile=profile),
    )


@pytest.mark.slow
@pytest.mark.parametrize("profile", ALL)
def test_scan_reports_each_drive_and_checks_its_current(profile: str) -> None:
    report, where = scan_rig(rig_with(profile), current_check_A=0.25)
    assert "built-in emulator" in where
    assert [n.node_id for n in report.nodes] == [1, 2] and not report.missing_axes
    for node, axis in zip(report.nodes, ("az", "el"), strict=True):
        assert node.device_type == 0x0002_0192 and node.vendor_id == VENDOR[profile]
        assert "cst" in node.modes
        assert node.cia402_state == "switch on disabled" and node.error_register == 0
        assert node.rated_torque_mNm == (7986 if profile == "rated-current" else 10900)
        assert node.rated_current_mA == (None if profile == "epos4" else 5000)
        assert node.axis is not None and node.axis.axis == axis
        if profile == "rated-current":  # the default basis is refused, with the numbers
            assert not node.axis.configurable and "+36.5 %" in node.axis.detail
            assert node.axis.current is None
            continue
        assert node.axis.configurable, node.axis.detail
        check = node.axis.current
        assert check is not None and check.ok, check
        assert check.actual_A == pytest.approx(0.5, rel=0.01) and check.commanded_A == pytest.approx(0.5)
    assert report.ok is (profile != "rated-current")
    lines = report_lines(report, where)
    assert lines[-1] == ("result: NOT ok" if profile == "rated-current" else "result: ok")


@pytest.mark.slow
@pytest.mark.parametrize("profile", [p for p, d in PROFILES.items() if d.min_cycle_us > 500])
def test_scan_says_which_cycle_the_drive_takes(profile: str) -> None:
    report, _ = scan_rig(rig_with(profile, 2000.0))
    for node in report.nodes:
        assert node.axis is not None and not node.axis.configurable
        assert "the shortest it accepts is 1000 µs" in node.axis.detail
    assert not report.ok


@pytest.mark.slow
def test_scan_without_the_current_check_enables_nothing() -> None:
    report, _ = scan_rig(rig_with("generic"))
    assert all(n.axis is not None and n.axis.configurable and n.axis.current is None for n in report.nodes)


def test_scan_names_a_missing_axis_and_a_node_that_is_no_axis() -> None:
    emu = Emulator(EmulatorConfig(sample_rate_Hz=1000.0, transport=Transport.IN_PROCESS, drive_profile="generic")).start()
    try:
        assert emu.link is not None
        pair = CurrentAmplifierPair(
            emu.link.master, AmplifierConfig(az=DriveAxisConfig(1), el=DriveAxisConfig(3), cycle_period_s=0.001)
        )
        report = scan(pair, listen_s=0.2)
        pair.close()
        emu.link.master.shutdown()
    finally:
        emu.stop()
    assert [n.node_id for n in report.nodes] == [1, 2]
    assert report.nodes[1].axis is None and report.nodes[1].vendor_id == 0  # on the bus, not an axis
    assert report.missing_axes == ["el (node 3)"] and not report.ok


@pytest.mark.slow
def test_scan_command_prints_a_table_and_json(tmp_path, capsys) -> None:
    path = tmp_path / "rig.toml"
    path.write_text(to_toml(rig_with("epos4")))
    assert main(["scan", "--config", str(path), "--current-check"]) == 0
    table = capsys.readouterr().out
    assert "0x000000FB" in table and "current check: 0.4 A commanded, actual 0.4 A" in table
    assert main(["scan", "--config", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["ok"] is True and data["cycle_period_s"] == 0.001
    assert [n["node_id"] for n in data["nodes"]] == [1, 2]
    assert data["nodes"][0]["rated_current_mA"] is None  # the EPOS4-like drive has no 0x6075
    assert data["nodes"][0]["axis"]["configurable"] is True
    path.write_text(to_toml(rig_with("rated-current")))
    assert main(["scan", "--config", str(path)]) == 1
    assert "NOT configurable" in capsys.readouterr().out


def test_an_axis_whose_dictionary_cannot_be_read_is_not_ok() -> None:
    emu = Emulator(EmulatorConfig(sample_rate_Hz=1000.0, transport=Transport.IN_PROCESS, drive_profile="generic")).start()
    try:
        assert emu.link is not None
        del emu.el.node.object_dictionary[0x1018]  # a device without the mandatory identity object
        pair = CurrentAmplifierPair(emu.link.master, AmplifierConfig(cycle_period_s=0.001))
        report = scan(pair, listen_s=0.2)
        pair.close()
        emu.link.master.shutdown()
    finally:
        emu.stop()
    el = report.nodes[1]
    assert el.axis is not None and not el.axis.configurable
    assert "node 2: reading 0x1018 sub 1 refused, abort 0x06020000" in el.axis.detail
    assert not report.ok


@pytest.mark.slow
def test_scan_says_the_current_is_unverified_on_the_epos4_like_drive() -> None:
    """Rated-torque basis, no 0x6075: the check's agreement is the drive's own torque constant's."""
    report, where = scan_rig(rig_with("epos4"), current_check_A=0.25)
    assert report.ok  # a warning, not a stop
    lines = report_lines(report, where)
    warnings = [line for line in lines if line.startswith("  WARNING: current unverified")]
    assert len(warnings) == 2 and "K_t = 2.18 Nm/A" in warnings[0]
    assert all(n.axis is not None and n.axis.current is not None and n.axis.current.warning for n in report.nodes)
    generic, _ = scan_rig(rig_with("generic"), current_check_A=0.25)
    assert not any("unverified" in line for line in report_lines(generic, where))


_SIGTERM_DURING_CURRENT_CHECK = """
import signal
from drivers.cia402.pair import CurrentAmplifierPair
from rig.config.rigfile import DEFAULT
from rig.jobs.scan import scan_rig

calls, stops = [], []
send, disable = CurrentAmplifierPair.send_currents, CurrentAmplifierPair.disable

def send_then_terminate(self, az, el):
    calls.append((az, el))
    if len(calls) == 20:  # azimuth enabled and driven at 0.2 A
        signal.raise_signal(signal.SIGTERM)
    send(self, az, el)

def recorded_disable(self):
    report = disable(self)
    stops.append(report)
    return report

CurrentAmplifierPair.send_currents = send_then_terminate
CurrentAmplifierPair.disable = recorded_disable
try:
    scan_rig(DEFAULT, current_check_A=0.2, listen_s=0.05)
except KeyboardInterrupt:
    print("interrupted after", len(calls), "cycles; disabled:", stops[0].confirmed,
          [d.statusword for d in stops[0].drives])
"""


def test_sigterm_during_the_current_check_disables_the_drives_before_the_process_ends() -> None:
    """The default action of SIGTERM ended the process with azimuth enabled and driven; it is
    Ctrl-C now, and the current check's disable runs (statusword read back by SDO)."""
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-c", _SIGTERM_DURING_CURRENT_CHECK], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert done.stdout.strip() == "interrupted after 20 cycles; disabled: True [576, 576]"  # 0x0240
