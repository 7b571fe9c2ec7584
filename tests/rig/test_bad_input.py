"""The bad-input corpus: every case is refused in one line on stderr with exit status 2,
before anything is enabled or measured: no traceback, no hang, no run directory.

Cases are built from a table of bad rig files (each given to every command
that reads one), bad option values per command, and bad companion files
(controller artifacts, plant files, output paths).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import pytest
import tomli_w

from rig.cli.main import main
from rig.config.rigfile import default_config_text

DEEP = 200_000  # nesting depth of the "nested too deeply" files
HANG_S = 20  # a case that takes longer hangs


@dataclass(frozen=True)
class Case:
    name: str
    argv: Callable[[Path], list[str]]  # from the folder of bad files
    expect: str  # a part of the one line


def _rig(change: Callable[[dict], None]) -> str:  # type: ignore[type-arg]
    table = tomllib.loads(default_config_text())
    change(table)
    return tomli_w.dumps(table)


def _set(path: str, value: object) -> Callable[[dict], None]:  # type: ignore[type-arg]
    def change(table: dict) -> None:  # type: ignore[type-arg]
        *head, key = path.split(".")
        for part in head:
            table = table[part]
        table[key] = value

    return change


def _text(default: str, old: str, new: str) -> str:
    assert default.count(old) >= 1, old
    return default.replace(old, new, 1)


DEFAULT_TEXT = default_config_text()

#: bad rig files: name -> (content or a maker of the path, what the line says)
RIG_FILES: dict[str, tuple[str | bytes | None, str]] = {
    "not-utf8": (b"\xff\xfe[rig]\n", "is not UTF-8 text (byte 0xFF at offset 0)"),
    "latin1-comment": (DEFAULT_TEXT.encode() + "# r\xe9glage\n".encode("latin-1"), "is not UTF-8 text (byte 0xE9"),
    "deep-array": ("a = " + "[" * DEEP + "]" * DEEP + "\n", "nested too deeply"),
    "deep-table": ("x = " + "{a = " * 2000 + "1" + "}" * 2000 + "\n", "rig file"),
    "not-toml": ("[rig\nsample_rate_hz = \n", "not valid TOML"),
    "duplicate-key": ("[rig]\nsample_rate_hz = 1000.0\nsample_rate_hz = 2000.0\n", "not valid TOML"),
    "empty": ("", "missing key 'inertia_kgm2' in [axes.az]"),
    "J-1e300": (_rig(_set("axes.az.inertia_kgm2", 1e300)), "[axes.az] inertia_kgm2 = 1e+300 is out of range"),
    "J-1e-300": (_rig(_set("axes.el.inertia_kgm2", 1e-300)), "[axes.el] inertia_kgm2 = 1e-300 is out of range"),
    "J-negative": (_rig(_set("axes.az.inertia_kgm2", -1.0)), "inertia_kgm2 = -1.0 is out of range"),
    "J-string": (_rig(_set("axes.az.inertia_kgm2", "heavy")), "inertia_kgm2 = 'heavy' has the wrong type"),
    "J-nan": (_text(DEFAULT_TEXT, "inertia_kgm2 = 0.1736", "inertia_kgm2 = nan"), "inertia_kgm2 = nan is out of range"),
    "J-inf": (_text(DEFAULT_TEXT, "inertia_kgm2 = 0.1736", "inertia_kgm2 = inf"), "inertia_kgm2 = inf is out of range"),
    "B-1e300": (_rig(_set("axes.el.viscous_friction_Nms_per_rad", 1e300)), "viscous_friction_Nms_per_rad = 1e+300"),
    "rho-1e300": (_rig(_set("design.rho", 1e300)), "[design] rho = 1e+300 is out of range"),
    "rho-1e-300": (_rig(_set("design.rho", 1e-300)), "[design] rho = 1e-300 is out of range"),
    "epsilon-1e-300": (_rig(_set("design.performance_weight.epsilon", 1e-300)), "epsilon = 1e-300 is out of range"),
    "peak-1e300": (_rig(_set("design.performance_weight.peak_M_s", 1e300)), "peak_M_s = 1e+300 is out of range"),
    "bandwidth-1e300": (_rig(_set("design.performance_weight.bandwidth_hz", 1e300)), "bandwidth_hz = 1e+300"),
    "intensity-1e300": (_rig(_set("design.measurement_intensity", 1e300)), "measurement_intensity = 1e+300"),
    "Kt-1e300": (_rig(_set("plant.torque_constant_Nm_per_A", 1e300)), "torque_constant_Nm_per_A = 1e+300"),
    "wg-1e-300": (_rig(_set("plant.gyro_natural_frequency_rad_s", 1e-300)), "gyro_natural_frequency_rad_s = 1e-300"),
    "truth-J-1e300": (_rig(_set("emulator.az.inertia_kgm2", 1e300)), "[emulator.az] inertia_kgm2 = 1e+300"),
    "truth-resonance-1e300": (_rig(_set("emulator.el.resonance_hz", 1e300)), "resonance_hz = 1e+300"),
    "truth-bias-1e300": (_rig(_set("emulator.az.gyro_bias_rad_s", 1e300)), "gyro_bias_rad_s = 1e+300"),
    "uncertainty-1e300": (
        _rig(_set("design.uncertainty.azimuth_numerator", [1e300, 1.0])),
        "azimuth_numerator = [1e+300, 1.0] must have at most 20 coefficients within +-1e15",
    ),
    "uncertainty-unstable": (
        _rig(_set("design.uncertainty.elevation_denominator", [1.0, -1.0, 1.0])),
        "is not stable",
    ),
    "comparison-rate-1e300": (_rig(_set("design.comparison_rates_hz", [1e300])), "rates must be 1..1e5 Hz"),
    "prewarp-above-nyquist": (_rig(_set("design.prewarp_hz", 1000.0)), "prewarp_hz = 1000.0 must be below the Nyquist frequency"),
    "sample-rate-3000": (_rig(_set("rig.sample_rate_hz", 3000.0)), "sample_rate_hz = 3000.0 is out of range"),
    "sample-rate-nan": (_text(DEFAULT_TEXT, "sample_rate_hz = 2000.0", "sample_rate_hz = nan"), "sample_rate_hz = nan"),
    "node-id-0": (_rig(_set("axes.az.node_id", 0)), "node_id = 0 is out of range"),
    "node-id-huge": (_text(DEFAULT_TEXT, "node_id = 1", "node_id = 1000000000000000000000000000000"), "is out of range"),
    "node-ids-equal": (_rig(_set("axes.el.node_id", 1)), "az.node_id and el.node_id must differ"),
    "master-is-an-axis": (_rig(_set("can.master_node_id", 1)), "[can] master_node_id = 1 is also [axes.az] node_id"),
    "bitrate-500k": (_rig(_set("can.bitrate", 500_000)), "[can] bitrate = 500000 is too low for the cycle"),
    "bitrate-10M": (_rig(_set("can.bitrate", 10_000_000)), "bitrate = 10000000 is out of range"),
    "tpdo-every-sync-at-2kHz": (_rig(_set("can.tpdo_every_n_sync", 1)), "of the bus at worst-case stuffing"),
    "tpdo-every-0": (_rig(_set("can.tpdo_every_n_sync", 0)), "tpdo_every_n_sync = 0 is out of range"),
    "consumer-below-heartbeat": (_rig(_set("can.consumer_timeout_s", 0.01)), "must exceed heartbeat_period_s"),
    "baud-too-low": (_rig(_set("gyro.baudrate", 115200)), "[gyro] baudrate = 115200 cannot carry 2000 datagrams/s"),
    "gyro-channel-W": (_rig(_set("gyro.azimuth_channel", "+W")), "azimuth_channel = '+W' must be one of"),
    "gyro-channels-same": (_rig(_set("gyro.elevation_channel", "-Z")), "must be different gyro channels"),
    "status-reaction": (_rig(_set("gyro.status.startup", "ignore")), "startup = 'ignore' has the wrong type"),
    "gyro-timeout-short": (_rig(_set("rig.limits.gyro_timeout_s", 0.0001)), "gyro_timeout_s = 0.0001 must be at least 4 sample periods"),
    "gyro-timeout-long": (_rig(_set("rig.limits.gyro_timeout_s", 61.0)), "gyro_timeout_s = 61.0 is out of range"),
    "stall-below-age": (_rig(_set("rig.limits.max_stall_s", 0.001)), "max_stall_s = 0.001 must exceed max_sample_age_s"),
    "old-key": (_text(DEFAULT_TEXT, "max_lost_s = 0.002", "max_lost_samples = 4"), "'max_lost_samples' in [rig.limits] is no longer used"),
    "unknown-key": (_text(DEFAULT_TEXT, "[rig.limits]\n", "[rig.limits]\nmax_fun = 1\n"), "unknown key 'max_fun' in [rig.limits]"),
    "section-is-a-value": (_rig(_set("rig", 3)), "[rig] must be a table"),
    "time-mode": (_rig(_set("emulator.time_mode", "fast")), "time_mode = 'fast' must be 'lockstep' or 'realtime'"),
    "wiring": (_rig(_set("emulator.wiring", "crossed")), "wiring = 'crossed' must be one of 'normal', 'az-reversed', 'el-reversed', 'swapped'"),
    "gyro-rate": (_rig(_set("emulator.gyro_sample_rate_hz", 100.0)), "gyro_sample_rate_hz = 100 must be 0 (the rig's rate) or 125..2000"),
    "fault-text": (_rig(_set("emulator.faults", ["gyro-stop@soon"])), "fault 'gyro-stop@soon': when 'soon'"),
    "fault-kind": (_rig(_set("emulator.faults", ["meteor@1s"])), "unknown kind 'meteor'"),
    "fault-not-a-list": (_rig(_set("emulator.faults", "gyro-stop@1s")), "faults = 'gyro-stop@1s' has the wrong type"),
    "base-motion-lengths": (_rig(_set("emulator.az.base_motion_frequencies_hz", [1.0, 2.0])), "must have the same length"),
    "reduced-order-20": (_rig(_set("design.reduced_order", 20)), "reduced_order = 20 is out of range"),
}
#: files that are not files
SPECIAL = {
    "fifo": "is a FIFO, not a regular file",
    "directory": "cannot be read (Is a directory)",
    "dev-null": "is a character device, not a regular file",
    "missing": "cannot be read (No such file or directory)",
    "huge": "bytes; such a file is at most 16 MiB",
}
RIG_COMMANDS: dict[str, Callable[[Path, Path], list[str]]] = {
    "run": lambda rig, d: ["run", "--config", str(rig), "--runs", str(d / "runs")],
    "design": lambda rig, d: ["design", "--config", str(rig), "--out", str(d / "design-out")],
    "identify": lambda rig, d: ["identify", "--config", str(rig), "--runs", str(d / "runs")],
    "accept": lambda rig, d: ["accept", "--config", str(rig), "--runs", str(d / "runs")],
    "demo": lambda rig, d: ["demo", "--config", str(rig), "--runs", str(d / "runs")],
    "emulate": lambda rig, d: ["emulate", "--config", str(rig)],
    "scan": lambda rig, d: ["scan", "--config", str(rig)],
    "check-polarity": lambda rig, d: ["check-polarity", "--config", str(rig), "--runs", str(d / "runs")],
    "reset": lambda rig, d: ["reset", "--config", str(rig), "--yes"],
}


def _artifact(change: Callable[[dict], None]) -> str:  # type: ignore[type-arg]
    """A valid artifact document with a change (made on first use)."""
    doc = json.loads(_ARTIFACT_TEXT[0])
    change(doc)
    return json.dumps(doc)


_ARTIFACT_TEXT: list[str] = []

ARTIFACTS: dict[str, tuple[Callable[[], str | bytes], str]] = {
    "not-utf8": (lambda: b'{"schema": "\xff"}', "is not UTF-8 text (byte 0xFF at offset 12)"),
    "deep": (lambda: "[" * DEEP + "]" * DEEP, "nested too deeply"),
    "not-json": (lambda: "{schema: 1", "not valid JSON (line 1"),
    "a-list": (lambda: "[1, 2]", "top level must be a table (a JSON object), got list"),
    "other-schema": (lambda: _artifact(_set("schema", "someone/else")), "schema = 'someone/else' is another file's: must be 'gimbal-rig/controller'"),
    "version-2": (lambda: _artifact(_set("schema_version", 2)), "schema_version = 2 is not supported: must be 1"),
    "dt-negative": (lambda: _artifact(_set("sample_time_s", -1.0)), "sample_time_s = -1.0 is out of range: must be > 0 and < 1"),
    "dt-string": (lambda: _artifact(_set("sample_time_s", "fast")), "sample_time_s = 'fast' has the wrong type: must be a number"),
    "dt-1kHz": (lambda: _artifact(_set("sample_time_s", 0.001)), "was discretized at 1 ms (1000 Hz) but the rig samples at 0.5 ms"),
    "A-nan": (lambda: _artifact(lambda d: d["discrete"]["A"][0].__setitem__(0, float("nan"))), "[discrete] A[0][0] = nan is out of range: must be finite"),
    "A-1e300": (lambda: _artifact(lambda d: d["discrete"]["A"][0].__setitem__(0, 1e300)), "controller is unstable"),
    "A-strings": (lambda: _artifact(lambda d: d["discrete"].__setitem__("A", [["a"]])), "[discrete] A[0][0] = 'a' has the wrong type: must be a number"),
    "B-shape": (lambda: _artifact(lambda d: d["discrete"].__setitem__("B", [[1.0]])), "must be A n×n, B n×2"),
    "no-C": (lambda: _artifact(lambda d: d["discrete"].pop("C")), "missing key 'C' in [discrete] (output matrix C, 2 x n, a list of rows); a controller artifact must state it"),
    "sign": (lambda: _artifact(_set("sign_convention", "u = -K e")), "sign_convention"),
    "delay": (lambda: _artifact(_set("computation_delay_samples", -1)), "computation_delay_samples = -1 is out of range: must be >= 0"),
}
PLANTS: dict[str, tuple[str | bytes, str]] = {
    "not-utf8": (b"\x80{}", "is not UTF-8 text (byte 0x80 at offset 0)"),
    "deep": ("{" * 1 + '"a": ' + "[" * DEEP + "]" * DEEP + "}", "nested too deeply"),
    "not-json": ("nope", "not valid JSON"),
    "schema": ('{"schema": "x"}', "schema = 'x' is another file's: must be 'gimbal-rig/plant-parameters'"),
    "version-1": (
        '{"schema": "gimbal-rig/plant-parameters", "schema_version": 1, "axes": {"az": {"J_kgm2": 0.2}}}',
        "schema_version = 1 is not supported: must be 2 (version 1 spelled J_kgm2 and B_v_Nms_per_rad: identify again, "
        "or rename them inertia_kgm2 and viscous_friction_Nms_per_rad, their _std_ keys the same, and set schema_version 2)",
    ),
}


def _plant(axis: dict[str, object]) -> str:
    entry = {
        "inertia_kgm2": 0.17,
        "inertia_std_kgm2": 1e-4,
        "viscous_friction_Nms_per_rad": 1.1,
        "viscous_friction_std_Nms_per_rad": 1e-3,
        **axis,
    }
    return json.dumps({"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"az": entry}})


PLANTS.update(
    {
        "J-1e300": (_plant({"inertia_kgm2": 1e300}), "[axes.az] inertia_kgm2 = 1e+300 is out of range: must be >= 1e-06 and <= 10000"),
        "J-nan": (_plant({"inertia_kgm2": float("nan")}), "[axes.az] inertia_kgm2 = nan is out of range: must be >= 1e-06 and <= 10000"),
        "J-zero": (_plant({"inertia_kgm2": 0}), "[axes.az] inertia_kgm2 = 0.0 is out of range: must be >= 1e-06 and <= 10000"),
        "B-string": (_plant({"viscous_friction_Nms_per_rad": "1.1"}), "[axes.az] viscous_friction_Nms_per_rad = '1.1' has the wrong type: must be a number"),
        "std-negative": (_plant({"inertia_std_kgm2": -1.0}), "[axes.az] inertia_std_kgm2 = -1.0 is out of range: must be >= 0"),
        "old-key": (_plant({"J_kgm2": 0.17}), "'J_kgm2' in [axes.az] is no longer used: write inertia_kgm2"),
        "unknown-key": (_plant({"inertia_kgm": 0.17}), "unknown key 'inertia_kgm' in [axes.az]; allowed: adequacy, coulomb_friction_Nm, "),
        "axis-roll": ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"roll": {}}}', "unknown key 'roll' in [axes]; allowed: az, el"),
        "no-axis": ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {}}', "[axes] must have 'az' and/or 'el'"),
    }
)


def _options(d: Path) -> list[tuple[str, list[str], str]]:
    """(name, argv, what the line says) for bad option values; ``d`` holds the helper files."""
    file = str(d / "a-file")
    ro = "/proc/gimbal-rig-runs"  # no one may make a folder there, root included
    cases = [
        ("run-duration-negative", ["run", "--duration", "-1"], "-1 s: must be a finite number of seconds > 0"),
        ("run-duration-nan", ["run", "--duration", "nan"], "nan s: must be a finite number of seconds > 0"),
        ("run-duration-inf", ["run", "--duration", "inf"], "inf s: must be a finite number of seconds > 0"),
        ("run-duration-zero", ["run", "--duration", "0"], "0 s: must be a finite number of seconds > 0"),
        ("run-duration-text", ["run", "--duration", "ten"], "'ten' is not a number of seconds"),
        ("run-duration-1e400", ["run", "--duration", "1e400"], "1e400 s: must be a finite number"),
        ("run-duration-below-a-sample", ["run", "--duration", "1e-9", "--runs", str(d / "runs")], "shorter than one sample period"),
        ("run-cpu-99", ["run", "--cpu", "99"], "--cpu 99: this process may run on CPUs"),
        ("polarity-current-above-limit", ["check-polarity", "--polarity-current", "10", "--runs", str(d / "runs")], "polarity check current 10.0 A must be > 0 and <= the rig's [rig.limits] current_limit_A = 4 A"),
        ("polarity-pulse-long", ["check-polarity", "--polarity-pulse", "5", "--runs", str(d / "runs")], "polarity check pulse 5.0 s must be 0.001 s (two samples) to 0.2 s"),
        ("run-polarity-current-above-limit", ["run", "--check-polarity", "--polarity-current", "10", "--runs", str(d / "runs")], "polarity check current 10.0 A"),
        ("polarity-current-negative", ["check-polarity", "--polarity-current", "-1"], "-1"),
        ("run-cpu-negative", ["run", "--cpu", "-1"], "--cpu -1: this process may run on CPUs"),
        ("run-cpu-text", ["run", "--cpu", "one"], "argument --cpu: invalid int value: 'one'"),
        ("run-priority-1000", ["run", "--rt-priority", "1000"], "--rt-priority 1000: must be 0 (none) or 1..99"),
        ("run-priority-negative", ["run", "--rt-priority", "-5"], "--rt-priority -5: must be 0 (none) or 1..99"),
        ("run-realtime-and-lockstep", ["run", "--realtime", "--lockstep"], "not allowed with argument"),
        ("run-unknown-option", ["run", "--fast"], "unrecognized arguments: --fast"),
        ("run-runs-is-a-file", ["run", "--runs", file], f"runs folder {file}: a file is in the way"),
        ("run-runs-under-a-file", ["run", "--runs", file + "/runs"], f"runs folder {file}/runs: cannot be made"),
        ("run-runs-unwritable", ["run", "--runs", ro], f"runs folder {ro}: cannot be made"),
        ("identify-axis", ["identify", "--axis", "roll"], "--axis 'roll': must be az, el or both"),
        ("identify-duration-short", ["identify", "--duration", "0.5", "--runs", str(d / "runs")], "duration 0.5 s must be longer than the convergence criterion's minimum time 0.5 s"),
        ("identify-duration-nan", ["identify", "--duration", "nan"], "nan s: must be a finite number"),
        ("identify-amplitude-nan", ["identify", "--amplitude-A", "nan"], "excitation amplitude nan A on az must be > 0"),
        ("identify-amplitude-zero", ["identify", "--amplitude-A", "0"], "excitation amplitude 0.0 A on az must be > 0"),
        ("identify-amplitude-above-limit", ["identify", "--amplitude-A", "100", "--runs", str(d / "runs")], "excitation amplitude 100 A on az would exceed the rig's current limit 4 A ([rig.limits] current_limit_A)"),
        ("identify-amplitude-1e300", ["identify", "--amplitude-A", "1e300", "--runs", str(d / "runs")], "would exceed the rig's current limit 4 A"),
        ("identify-frequency-nan", ["identify", "--frequency-az-hz", "nan"], "excitation frequency nan Hz on az must be > 0 and below the Nyquist frequency 1000 Hz"),
        ("identify-frequency-negative", ["identify", "--frequency-el-hz=-4"], "excitation frequency -4.0 Hz on el must be > 0"),
        ("identify-frequency-above-nyquist", ["identify", "--frequency-az-hz", "1500", "--runs", str(d / "runs")], "1500.0 Hz on az must be > 0 and below the Nyquist frequency 1000 Hz"),
        ("identify-plant-is-a-directory", ["identify", "--plant", str(d / "directory"), "--runs", str(d / "runs")], "is a directory, a file name is expected"),
        ("identify-plant-folder-missing", ["identify", "--plant", str(d / "nowhere" / "p.json"), "--runs", str(d / "runs")], "does not exist"),
        ("identify-plant-malformed", ["identify", "--plant", str(d / "plant-not-json"), "--runs", str(d / "runs")], "not valid JSON"),
        ("identify-runs-is-a-file", ["identify", "--runs", file], "a file is in the way"),
        ("identify-cpu-99", ["identify", "--cpu", "99"], "--cpu 99"),
        ("design-rho-nan", ["design", "--rho", "nan"], "nan: must be a finite number > 0"),
        ("design-rho-zero", ["design", "--rho", "0"], "0: must be a finite number > 0"),
        ("design-rho-negative", ["design", "--rho", "-1"], "-1: must be a finite number > 0"),
        ("design-rho-1e300", ["design", "--rho", "1e300", "--out", str(d / "design-out")], "rho = 1e+300: no controller"),
        ("design-design-3", ["design", "--design", "3"], "argument --design: invalid choice: 3"),
        ("design-out-is-a-file", ["design", "--out", file], f"output folder {file}: a file is in the way"),
        ("design-out-unwritable", ["design", "--out", ro], f"output folder {ro}: cannot be made"),
        ("design-runs-is-a-file", ["design", "--runs", file], "a file is in the way"),
        ("accept-rp-limit-nan", ["accept", "--rp-limit", "nan"], "--rp-limit: nan must be a finite number > 0"),
        ("accept-rp-limit-zero", ["accept", "--rp-limit", "0"], "--rp-limit: 0 must be a finite number > 0"),
        ("accept-rp-limit-inf", ["accept", "--rp-limit", "inf"], "--rp-limit: inf must be a finite number > 0"),
        ("accept-amplitude-nan", ["accept", "--method", "stepped", "--amplitude", "nan"], "--amplitude: nan must be a finite number > 0"),
        ("accept-amplitude-negative", ["accept", "--method", "stepped", "--amplitude", "-0.05"], "--amplitude: -0.05 must be a finite number > 0"),
        ("accept-runs-is-a-file", ["accept", "--runs", file], "a file is in the way"),
        ("accept-cpu-99", ["accept", "--cpu", "99"], "--cpu 99"),
        ("accept-priority-1000", ["accept", "--rt-priority", "1000"], "--rt-priority 1000"),
        ("demo-runs-is-a-file", ["demo", "--runs", file], "a file is in the way"),
        ("emulate-transport", ["emulate", "--transport", "carrier-pigeon"], "argument --transport: invalid choice"),
        ("emulate-fault", ["emulate", "--fault", "meteor@1s"], "unknown kind 'meteor'"),
        ("emulate-fault-no-when", ["emulate", "--fault", "gyro-stop"], "no '@WHEN'"),
        ("emulate-adapter-loss-without-slcan", ["emulate", "--transport", "socketcan", "--fault", "adapter-loss@1s"], "needs the emulator as its own process on the SLCAN transport"),
        ("emulate-cpu-99", ["emulate", "--realtime", "--cpu", "99"], "CPU 99"),
        ("emulate-priority-1000", ["emulate", "--realtime", "--rt-priority", "1000"], "priority 1000"),
        ("emulate-spin-negative", ["emulate", "--realtime", "--spin-us", "-5"], "argument --spin-us: -5 µs: must be 0 to 10000"),
        ("init-into-a-missing-folder", ["init", str(d / "nowhere" / "rig.toml")], "the folder"),
        ("init-onto-a-directory", ["init", str(d / "directory"), "--force"], "is a directory, a file name is expected"),
        ("init-unwritable", ["init", ro + "/rig.toml"], "does not exist"),
        ("init-exists", ["init", file], "exists; use --force to overwrite"),
        ("report-not-a-run", ["report", str(d / "directory")], "is not a run directory"),
        ("report-a-file", ["report", file], "is not a run directory"),
        ("reset-unknown-option", ["reset", "--force"], "unrecognized arguments: --force"),
        ("reset-yes-with-a-value", ["reset", "--yes=1"], "argument --yes: ignored explicit argument '1'"),
        ("no-command", [], "the following arguments are required: COMMAND"),
        ("unknown-command", ["fly"], "invalid choice: 'fly'"),
        ("unknown-global-option", ["--turbo", "run"], "unrecognized arguments: --turbo"),
    ]
    for name in ARTIFACTS:
        cases.append((f"run-controller-{name}", ["run", "--controller", str(d / f"artifact-{name}.json"), "--runs", str(d / "runs")], ARTIFACTS[name][1]))
    for name in ("not-utf8", "deep", "other-schema"):
        cases.append((f"accept-controller-{name}", ["accept", "--controller", str(d / f"artifact-{name}.json"), "--runs", str(d / "runs")], ARTIFACTS[name][1]))
    for name, expect in SPECIAL.items():
        cases.append((f"run-controller-{name}", ["run", "--controller", str(d / name), "--runs", str(d / "runs")], expect))  # one reader for every file
    for name, (_, expect) in PLANTS.items():
        cases.append((f"design-plant-{name}", ["design", "--plant", str(d / f"plant-{name}.json"), "--out", str(d / "design-out")], expect))
    for name, expect in SPECIAL.items():
        cases.append((f"design-plant-{name}", ["design", "--plant", str(d / name), "--out", str(d / "design-out")], expect))
    return cases


def _rig_cases() -> list[tuple[str, Callable[[Path], list[str]], str]]:
    cases = []
    for command, argv in RIG_COMMANDS.items():
        for name, (_, expect) in RIG_FILES.items():
            cases.append((f"{command}-rig-{name}", lambda d, a=argv, n=name: a(d / f"rig-{n}.toml", d), expect))
        for name, expect in SPECIAL.items():
            cases.append((f"{command}-rig-{name}", lambda d, a=argv, n=name: a(d / n, d), expect))
    # a fault the built-in emulator cannot inject: refused when the rig is opened, before anything is enabled
    adapter = "fault 'adapter-loss@1s' needs the emulator as its own process"
    for command in ("run", "identify"):
        cases.append((f"{command}-rig-adapter-loss-built-in", lambda d, a=RIG_COMMANDS[command]: a(d / "rig-adapter-loss.toml", d), adapter))
    return cases


@pytest.fixture(scope="module")
def bad(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("bad-input")
    for name, (content, _) in RIG_FILES.items():
        path = d / f"rig-{name}.toml"
        path.write_bytes(content if isinstance(content, bytes) else str(content).encode())
    (d / "rig-adapter-loss.toml").write_text(_rig(_set("emulator.faults", ["adapter-loss@1s"])))
    os.mkfifo(d / "fifo")
    (d / "directory").mkdir()
    os.symlink("/dev/null", d / "dev-null")
    with open(d / "huge", "wb") as f:
        f.truncate(17 << 20)  # sparse: nothing is written
    (d / "a-file").write_text("not a folder\n")
    from rig.config.rigfile import DEFAULT
    from rig.jobs.design import design_to_directory

    _ARTIFACT_TEXT.append(design_to_directory(DEFAULT, d / "good-design", plots=False).controller_path.read_text())
    for name, (make, _) in ARTIFACTS.items():
        content = make()
        (d / f"artifact-{name}.json").write_bytes(content if isinstance(content, bytes) else content.encode())
    for name, (content, _) in PLANTS.items():
        (d / f"plant-{name}.json").write_bytes(content if isinstance(content, bytes) else content.encode())
    (d / "plant-not-json").write_text("nope")
    return d


class _HangError(Exception):
    pass


@contextlib.contextmanager
def _no_hang(seconds: int) -> Iterator[None]:
    def on_alarm(signum: int, frame: FrameType | None) -> None:
        raise _HangError(f"no answer within {seconds} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _refused_in_one_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    policy, affinity = os.sched_getscheduler(0), os.sched_getaffinity(0)
    with _no_hang(HANG_S):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code  # type: ignore[assignment]
    # a refusal leaves the process as it was (no real-time priority half applied)
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0)) == (policy, affinity)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("  .. ")]  # progress lines are not errors
    assert code == 2, (code, err)
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith("gimbal-rig"), err
    return lines[0]


ALL_CASES = _rig_cases()


def _outputs(d: Path) -> set[str]:
    """What commands may leave behind: run directories and design outputs."""
    return {str(p.relative_to(d)) for sub in ("runs", "design-out") if (d / sub).exists() for p in (d / sub).rglob("*")} | {
        sub for sub in ("runs", "design-out") if (d / sub).exists() and any((d / sub).iterdir())
    }


@pytest.mark.parametrize(("name", "argv", "expect"), ALL_CASES, ids=[c[0] for c in ALL_CASES])
def test_a_bad_rig_file_is_refused_in_one_line(
    bad: Path, capsys: pytest.CaptureFixture[str], name: str, argv: Callable[[Path], list[str]], expect: str
) -> None:
    before = _outputs(bad)
    line = _refused_in_one_line(argv(bad), capsys)
    assert expect in line, line
    assert _outputs(bad) == before  # nothing ran, nothing was written


OPTION_NAMES = [c[0] for c in _options(Path("/x"))]


# the one case that takes seconds (it is the first to start the identify job)
_SLOW_OPTIONS = {"identify-runs-is-a-file"}


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in _SLOW_OPTIONS else n for n in OPTION_NAMES]
)
def test_a_bad_option_or_companion_file_is_refused_in_one_line(bad: Path, capsys: pytest.CaptureFixture[str], name: str) -> None:
    (argv, expect) = {n: (a, e) for n, a, e in _options(bad)}[name]
    before = _outputs(bad)
    line = _refused_in_one_line(argv, capsys)
    assert expect in line, line
    assert _outputs(bad) == before  # nothing ran, nothing was written


def test_the_corpus_has_at_least_150_cases() -> None:
    assert len(ALL_CASES) + len(OPTION_NAMES) >= 150
