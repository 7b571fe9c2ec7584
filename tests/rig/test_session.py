"""The one session machinery: run directory, log, summary, status line, command-line start-up."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.cli.main import main
from rig.config.rigfile import DEFAULT
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import ControlLoop, LoopSettings
from rig.session.runlog import read_samples
from rig.session.session import RealtimePolicy, Session
from rig.session.status import MAX_WIDTH, StatusLine

T_S = DEFAULT.rig.sample_time_s


@pytest.mark.slow
def test_a_session_run_leaves_the_resolved_rig_file_the_samples_the_log_and_the_summary(tmp_path: Path) -> None:
    session = Session(DEFAULT, tmp_path)
    out = session.run(open_loop_controller(T_S), label="probe", duration_s=0.25, summary={"job": "probe"})
    assert out.run_dir.parent == tmp_path and out.run_dir.name.endswith("-probe")
    assert {p.name for p in out.run_dir.iterdir()} >= {"rig.toml", "samples", "session.log", "summary.json"}
    summary = json.loads((out.run_dir / "summary.json").read_text())
    assert summary == out.summary
    assert summary["samples"] == 500 and summary["stop_reason"] == "completed" and summary["job"] == "probe"
    # the summary's latency figures are over every recorded sample
    latency = np.asarray(read_samples(out.run_dir)["latency_s"])
    assert latency.size == 500
    assert summary["latency_s"]["max"] == pytest.approx(float(latency.max()))
    assert summary["latency_s"]["p50"] == pytest.approx(float(np.percentile(latency, 50)))
    assert "loop stopped: completed" in (out.run_dir / "session.log").read_text()


def test_the_built_in_emulator_runs_without_real_time_and_a_rig_with_it() -> None:
    assert not RealtimePolicy.for_rig(DEFAULT).enabled
    assert RealtimePolicy.for_rig(DEFAULT, priority=60).enabled  # asked for
    assert not RealtimePolicy.for_rig(DEFAULT, requested=False, priority=60).enabled  # --no-rt wins
    import dataclasses

    on_rig = dataclasses.replace(DEFAULT, gyro=dataclasses.replace(DEFAULT.gyro, port="/dev/ttyUSB0"))
    policy = RealtimePolicy.for_rig(on_rig)
    assert policy.enabled and policy.priority == 50 and policy.lock_memory


class _Drive:
    def __init__(self, statusword: int | None) -> None:
        self.statusword = statusword


class _Pair:
    az = _Drive(0x0627)  # operation enabled
    el = _Drive(None)


def test_the_status_line_fits_80_columns_and_shows_the_last_window() -> None:
    loop = ControlLoop(None, None, None, LoopSettings(T_S))  # type: ignore[arg-type]
    s = loop.stats
    s.latencies_s = np.zeros(1 << 10)
    line = StatusLine(loop, _Pair(), io.StringIO())
    # window 1: 1000 samples, error 1 mrad/s on az, latency 100 us, none saturated
    s.samples, s.sum_sq_error_rad_s[:] = 1000, (1000 * 1e-6, 0.0)
    s.latencies_s[:] = 100e-6
    s.last_rate_rad_s[:] = (-123.4567e-3, 9.87654e-3)
    first = line.line()
    assert len(first) <= MAX_WIDTH
    assert first.startswith("t 0.5s OE/? az -123.5 el +9.877 rms 1/0 mrad/s p99 100us lost 0 sat 0%")
    # window 2: 1000 more with error 3 mrad/s, latency 400 us, half saturated, many lost
    s.samples, s.sum_sq_error_rad_s[:] = 2000, (1000 * 1e-6 + 1000 * 9e-6, 0.0)
    s.latencies_s[:] = 400e-6  # the ring holds the newest
    s.saturated_samples, s.lost_samples = 500, 123456
    second = line.line()
    assert len(second) <= MAX_WIDTH
    assert "rms 3/0 mrad/s p99 400us" in second and "sat 50%" in second
    assert "lost 123456" in second


def test_the_command_line_starts_without_the_control_libraries() -> None:
    """``--help`` and ``--version`` are instant: python-control and scipy load only for a command's work."""
    code = "import sys, rig.cli.main; print(sorted(m for m in ('control', 'scipy', 'matplotlib', 'canopen') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.startswith("gimbal-rig ")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--duration", "-1"], "-1 s: must be a finite number of seconds > 0"),
        (["run", "--duration", "nan"], "nan s: must be a finite number of seconds > 0"),
        (["run", "--duration", "inf"], "inf s: must be a finite number of seconds > 0"),
        (["run", "--duration", "ten"], "'ten' is not a number of seconds"),
        (["identify", "--duration", "0"], "0 s: must be a finite number of seconds > 0"),
    ],
)
def test_a_bad_duration_is_one_line(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--cpu", "99"], "--cpu 99: this process may run on CPUs"),
        (["run", "--rt-priority", "1000"], "--rt-priority 1000: must be 0 (none) or 1..99"),
    ],
)
def test_a_cpu_or_priority_the_system_lacks_is_one_line(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*argv, "--runs", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gimbal-rig run: ") and message in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())  # refused before anything ran
