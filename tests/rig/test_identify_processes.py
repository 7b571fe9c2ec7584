"""An identification session against a separate emulator process over SLCAN.

``gimbal-rig emulate --transport slcan --lockstep`` with a STIM300-class gyro,
and ``gimbal-rig identify`` in another process, both axes at 2 kHz, the EKF
live in its consumer process: the whole path across processes (SLCAN on a
pseudo-terminal, the gyro's pty, the shared-memory stream, the consumer),
reproducible because the emulator waits for each SYNC. What must hold: no
gyro sample missed (the counter steps by one), the session stopped by the
procedure on convergence long before its limit, the model adequate, the
estimates within the lag's 1 % of the truth and the truth inside the
stated uncertainty.

The same session in real time (``--realtime``: SCHED_FIFO, the consumer on
idle CPU) is ``benchmarks/bench_identify.py``: on a shared machine its timing
depends on the other load, so it prints its figures rather than assert them.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from rig.config.rigfile import default_config_text
from rig.session.runlog import read_samples

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "rig.cli.main"]
TRUTH = {"az": (0.1736, 1.15), "el": (0.063, 0.61)}


def rig(can: str = "", gyro: str = "") -> dict:
    text = tomllib.loads(default_config_text())
    for axis in ("az", "el"):
        text["emulator"][axis]["gyro_arw_deg_sqrt_h"] = 0.15
    if can:
        text["can"]["interface"], text["can"]["channel"], text["gyro"]["port"] = "slcan", can, gyro
    return text


@pytest.mark.slow
def test_an_identification_over_slcan_misses_no_sample_and_stops_on_convergence(tmp_path: Path) -> None:
    emu_file = tmp_path / "emulator.toml"
    emu_file.write_text(tomli_w.dumps(rig()))
    emulator = subprocess.Popen(
        [*CLI, "emulate", "--transport", "slcan", "--lockstep", "--config", str(emu_file)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        assert emulator.stdout is not None
        endpoints = json.loads(emulator.stdout.readline())
        rig_file = tmp_path / "rig.toml"
        rig_file.write_text(tomli_w.dumps(rig(endpoints["can"]["channel"], endpoints["gyro"])))
        runs = tmp_path / "runs"
        proc = subprocess.run(
            [*CLI, "identify", "--config", str(rig_file), "--duration", "30", "--no-rt", "--runs", str(runs)],
            cwd=ROOT, capture_output=True, text=True, timeout=240,
        )  # fmt: skip
    finally:
        emulator.send_signal(signal.SIGTERM)
        emulator.wait(timeout=10)
    (run_dir,) = runs.glob("*-identify-az-el")
    summary = json.loads((run_dir / "summary.json").read_text())
    data = read_samples(run_dir)
    # no missed sample: none lost, the gyro counter steps by one throughout
    assert summary["lost_samples"] == 0 and np.all(np.diff(data["counter"]) % 256 == 1), summary
    assert summary["safe_stop_ok"] is True and summary["stop_reason"] == "requested", summary["stop_detail"]
    live = summary["identification"]
    assert live["stopped_on_convergence"] is True and live["error"] is None, live
    assert data.size < 5 * 2000  # stopped by the procedure on convergence, not at the 30 s limit
    assert proc.returncode == 0, proc.stdout + proc.stderr
    plant = json.loads((run_dir / "plant-parameters.json").read_text())
    for axis, (J, B) in TRUTH.items():
        entry = plant["axes"][axis]
        assert entry["adequacy"] == "adequate", entry["data"]["identification"]["consistency"]
        assert abs(entry["inertia_kgm2"] / J - 1) < 0.01 and abs(entry["viscous_friction_Nms_per_rad"] / B - 1) < 0.01, entry
        assert abs(entry["inertia_kgm2"] - J) <= entry["inertia_total_uncertainty_kgm2"], entry
        assert abs(entry["viscous_friction_Nms_per_rad"] - B) <= entry["viscous_friction_total_uncertainty_Nms_per_rad"], entry
        assert entry["data"]["identification"]["converged_at_s"] <= 3.0
