"""Live identification benchmark: a real-time session over SLCAN against a separate emulator process.

The emulator runs as its own process (``gimbal-rig emulate --transport slcan
--realtime``: SCHED_FIFO where allowed, pinned to the last CPU) with the
paper's gimbal and a STIM300-class gyro (0.15 deg/sqrt(h), the datagram's
quantization); ``gimbal-rig identify`` runs here as its own process too, on
a rig file naming the SLCAN pty and the gyro pty, with its default real-time
policy (SCHED_FIFO for the loop's thread, the first CPU), both axes at 2 kHz.
With ``--compare``, a plain ``gimbal-rig run`` session of the same rig time
follows on a fresh emulator, so that the latency with and without the
live EKF can be compared in the same run (the machine may be shared).

Printed, per session: samples, missed samples (gyro counter gaps), the
latency datagram -> SYNC (p50, p99, p99.9, max) from the per-sample record,
cycles later than one period; for the identification: when each axis
converged (in data time), when the loop stopped (rig time), how far the EKF
consumer fell behind and its CPU time per sample. Target: no missed sample,
the session stopped on convergence (the last line says whether it was met).

    python benchmarks/bench_identify.py [--duration S] [--runs N] [--compare]
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "rig.cli.main"]


def _rig(emulator_can: str = "", gyro: str = "") -> dict:
    from rig.config.rigfile import default_config_text

    rig = tomllib.loads(default_config_text())
    for axis in ("az", "el"):
        rig["emulator"][axis]["gyro_arw_deg_sqrt_h"] = 0.15
    if emulator_can:
        rig["can"]["interface"], rig["can"]["channel"], rig["gyro"]["port"] = "slcan", emulator_can, gyro
    return rig


def session_over_slcan(work: Path, args: list[str], label: str) -> dict[str, object]:
    """One command (``identify ...`` or ``run ...``) against a fresh real-time emulator process."""
    emu_file = work / "emulator.toml"
    emu_file.write_text(tomli_w.dumps(_rig()))
    emu = subprocess.Popen(
        [*CLI, "emulate", "--transport", "slcan", "--realtime", "--config", str(emu_file)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert emu.stdout is not None and emu.stderr is not None
        line = emu.stdout.readline()
        if not line:
            raise RuntimeError(f"emulator did not start: {emu.stderr.read()}")
        info = json.loads(line)
        loop_file = work / f"loop-{label}.toml"
        loop_file.write_text(tomli_w.dumps(_rig(info["can"]["channel"], info["gyro"])))
        runs = work / f"runs-{label}"
        proc = subprocess.run(
            [*CLI, *args, "--config", str(loop_file), "--runs", str(runs)],
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    finally:
        emu.send_signal(signal.SIGINT)
        try:
            emu.wait(5)
        except subprocess.TimeoutExpired:
            emu.kill()
    (run_dir,) = runs.glob("*")
    return measured(run_dir, proc.returncode, proc.stdout + proc.stderr)


def measured(run_dir: Path, code: int, output: str) -> dict[str, object]:
    from rig.session.runlog import read_samples

    summary = json.loads((run_dir / "summary.json").read_text())
    data = read_samples(run_dir)
    gaps = int(np.count_nonzero(np.diff(data["counter"]) % 256 != 1)) if data.size > 1 else 0
    lat = np.asarray(data["latency_s"])
    out: dict[str, object] = {
        "exit": code,
        "samples": int(data.size),
        "missed": int(summary["lost_samples"]),
        "counter_gaps": gaps,
        "latency_us": {k: v * 1e6 for k, v in summary["latency_s"].items()},
        "over_one_period": int(np.count_nonzero(lat > 5e-4)),
        "stop": summary["stop_reason"],
        "realtime": summary.get("realtime", ""),
        "output": output,
        "run_dir": str(run_dir),
    }
    ident_file = run_dir / "identification.json"
    if ident_file.exists():
        ident = json.loads(ident_file.read_text())
        out["live"] = ident["live"]
        out["converged_at_s"] = {
            a: e["data"]["identification"]["converged_at_s"] for a, e in ident.get("axes", {}).items()
        }
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--duration", type=float, default=10.0, help="the identification's limit, s (default 10)")
    p.add_argument("--runs", type=int, default=1, help="identification sessions (default 1)")
    p.add_argument("--compare", action="store_true", help="also an open-loop run session of the same rig time")
    p.add_argument("--keep", type=Path, default=None, help="keep the run directories under this directory")
    a = p.parse_args()
    failed = False
    with tempfile.TemporaryDirectory(prefix="bench-identify-") as tmp:
        d = str(a.keep) if a.keep is not None else tmp
        Path(d).mkdir(parents=True, exist_ok=True)
        for i in range(a.runs):
            res = session_over_slcan(Path(d), ["identify", "--duration", str(a.duration)], f"identify-{i}")
            _print("identify (both axes, lag model)", res)
            live = res.get("live") or {}
            assert isinstance(live, dict)
            failed |= res["missed"] != 0 or res["counter_gaps"] != 0 or not live.get("stopped_on_convergence")
            if a.compare:
                rig_s = int(res["samples"]) / 2000  # type: ignore[call-overload]
                plain = session_over_slcan(Path(d), ["run", "--duration", f"{rig_s:.2f}"], f"run-{i}")
                _print(f"run ({rig_s:.2f} s, the same rig time, no EKF)", plain)
    print("target (no missed sample, stopped on convergence): " + ("MISSED" if failed else "met"))


def _print(name: str, res: dict[str, object]) -> None:
    lat = res["latency_us"]
    assert isinstance(lat, dict)
    print(
        f"{name}: exit {res['exit']}, stop {res['stop']}, {res['samples']} samples at 2 kHz, missed {res['missed']} "
        f"(counter gaps {res['counter_gaps']}); latency datagram -> SYNC p50 {lat.get('p50', float('nan')):.0f} µs, "
        f"p99 {lat.get('p99', float('nan')):.0f} µs, p99.9 {lat.get('p99.9', float('nan')):.0f} µs, "
        f"max {lat.get('max', float('nan')):.0f} µs; {res['over_one_period']} cycles later than one period",
        flush=True,
    )
    print(f"    loop: {res['realtime']}", flush=True)
    if "live" in res:
        live = res["live"]
        assert isinstance(live, dict)
        print(
            f"    converged at (data) {res['converged_at_s']}; loop stopped at {int(res['samples']) / 2000:.2f} s "  # type: ignore[call-overload]
            f"of rig time; EKF fed {live['fed_samples']} samples, fell behind {live['fell_behind']} time(s), "
            f"largest backlog {live['max_backlog_s'] * 1e3:.0f} ms; CPU feeding the live filters "
            f"{live['feed_cpu_s']:.2f} s ({live['feed_cpu_s'] / max(live['fed_samples'], 1) * 1e6:.0f} µs a sample, "
            f"both axes), with the model error's pass after it {live['cpu_s']:.2f} s",
            flush=True,
        )
    if res["exit"] != 0:
        print("    " + str(res["output"]).strip().replace("\n", "\n    "), flush=True)


if __name__ == "__main__":
    main()
