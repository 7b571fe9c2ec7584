"""Loop benchmark: real time against a separate emulator process over SLCAN, and lockstep speed.

1. Real time at 1 kHz and at 2 kHz, ``--seconds`` each (default 60): the
   emulator runs as its own process (``gimbal-rig emulate --transport slcan
   --realtime --config FILE --cpu LAST``: SCHED_FIFO, pinned to the last CPU,
   its gyro on a pty), the loop runs here through a ``Session`` on a rig
   file naming the SLCAN pty and the gyro pty, at SCHED_FIFO pinned to the
   first CPU (``realtime=True``). Printed: the latency from datagram
   arrival to SYNC sent, p50 / p99 / p99.9 / max, from the loop's
   per-sample record (the arrival of a sample read in a backlog is
   estimated: its age counts), the same from the datagram's read (as
   before arrivals were estimated), the samples dropped as stale (stalls),
   and the missed samples (counter gaps the loop saw). Targets at 2 kHz:
   p99 <= 200 µs, no missed sample.
2. Lockstep speed at 2 kHz: simulated seconds per wall second of the whole
   loop on the in-process emulator (target >= 10), the median of
   ``--lockstep-runs`` runs. Uses ``benchmarks/bench_emulator.measure_lockstep_speed``.

    python benchmarks/bench_loop.py [--seconds S] [--lockstep-seconds S] [--lockstep-runs N] [--rates 1000 2000]
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # the sibling benchmark module, run as a script

from rig.config.rigfile import default_config_text, load_config  # noqa: E402
from rig.jobs.design import design_to_directory  # noqa: E402
from rig.jobs.run import run_controller  # noqa: E402
from rig.realtime import default_cpus  # noqa: E402
from rig.session.session import RealtimePolicy, Session  # noqa: E402


def _replace_once(text: str, old: str, new: str) -> str:
    if text.count(old) != 1:
        raise RuntimeError(f"default rig file: {old!r} expected exactly once")
    return text.replace(old, new)


def rig_text(rate_hz: float, slcan: str = "", gyro: str = "") -> str:
    """The default rig file at ``rate_hz``; with endpoints: the separate emulator's."""
    text = _replace_once(default_config_text(), "sample_rate_hz = 2000.0", f"sample_rate_hz = {rate_hz:.1f}")
    if slcan:
        text = _replace_once(text, 'interface = "virtual"', 'interface = "slcan"')
        text = _replace_once(text, 'channel = "gimbal-rig"', f'channel = "{slcan}"')
        text = _replace_once(text, 'port = ""', f'port = "{gyro}"')
    return text


def realtime_run(
    rate_hz: float, seconds: float, work: Path, rt_priority: int, timing_out: Path | None = None
) -> dict[str, object]:
    loop_cpu, emu_cpu = default_cpus()
    emu_file = work / f"emulator-{rate_hz:.0f}.toml"
    emu_file.write_text(rig_text(rate_hz))
    controller = design_to_directory(load_config(emu_file), work / f"design-{rate_hz:.0f}", plots=False)
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "emulate", "--transport", "slcan", "--realtime",
         "--config", str(emu_file), "--cpu", str(emu_cpu), "--rt-priority", str(rt_priority)]
        + (["--timing-out", str(timing_out)] if timing_out is not None else []),
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stderr is not None
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"emulator did not start: {proc.stderr.read()}")
        info = json.loads(line)
        emu_rt = proc.stderr.readline().strip()
        loop_file = work / f"loop-{rate_hz:.0f}.toml"
        loop_file.write_text(rig_text(rate_hz, info["can"]["channel"], info["gyro"]))
        session = Session(load_config(loop_file), work / "runs", realtime=RealtimePolicy(True, rt_priority, loop_cpu))
        outcome = run_controller(session, controller.controller_path, seconds, label=f"bench-{rate_hz:.0f}")
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
    r = outcome.result
    lat = _latencies(outcome.run_dir)
    read_to_sync = _read_to_sync(outcome.run_dir)
    T = 1.0 / rate_hz
    return {
        "rate_hz": rate_hz,
        "samples": r.samples,
        "expected": round(seconds * rate_hz),
        "lost": r.lost_samples,
        "stop": r.reason.value + (f": {r.detail}" if r.detail else ""),
        "latency_s": outcome.summary["latency_s"],
        "over_one_period": int(np.count_nonzero(lat > T)),
        "read_to_sync_p99_s": float(np.percentile(read_to_sync, 99)) if read_to_sync.size else float("nan"),
        "stale": r.stale_samples,
        "stalls": r.stall_count,
        "loop_rt": outcome.summary.get("realtime", ""),
        "emulator_rt": emu_rt.removeprefix("gimbal-rig emulate: "),
        "run_dir": str(outcome.run_dir),
    }


def _latencies(run_dir: Path) -> np.ndarray:
    """The per-sample latency column of the run's record, samples acted on only (a stale one is NaN)."""
    from rig.session.runlog import read_samples

    lat = np.asarray(read_samples(run_dir)["latency_s"])
    return lat[np.isfinite(lat)]


def _read_to_sync(run_dir: Path) -> np.ndarray:
    """From the datagram's read to SYNC: the latency less the sample's age when it was read."""
    from rig.session.runlog import read_samples

    y = read_samples(run_dir)
    lat = np.asarray(y["latency_s"]) - np.asarray(y["age_s"])
    return lat[np.isfinite(lat)]


def lockstep_speeds(seconds: float, runs: int) -> list[float]:
    """Whole-loop lockstep speed of ``runs`` runs, simulated s per wall s."""
    from bench_emulator import measure_lockstep_speed

    return [measure_lockstep_speed(seconds) for _ in range(runs)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seconds", type=float, default=60.0, help="real-time duration per rate (default 60)")
    p.add_argument("--lockstep-seconds", type=float, default=10.0, help="simulated lockstep duration")
    p.add_argument("--lockstep-runs", type=int, default=5, help="lockstep runs (the median is the figure)")
    p.add_argument("--rates", type=float, nargs="*", default=[1000.0, 2000.0], help="real-time rates, Hz (none: lockstep only)")
    p.add_argument("--rt-priority", type=int, default=50, help="SCHED_FIFO priority of both sides")
    a = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as d:
        for rate in a.rates:
            t0 = time.monotonic()
            res = realtime_run(rate, a.seconds, Path(d), a.rt_priority)
            lat = res["latency_s"]
            assert isinstance(lat, dict)
            if not lat:
                print(f"real time {rate:.0f} Hz: no sample; stop: {res['stop']}", flush=True)
                continue
            print(
                f"real time {rate:.0f} Hz, {a.seconds:g} s over SLCAN + gyro pty: latency datagram -> SYNC "
                f"p50 {lat['p50'] * 1e6:.1f} µs, p99 {lat['p99'] * 1e6:.1f} µs, "
                f"p99.9 {lat['p99.9'] * 1e6:.1f} µs, max {lat['max'] * 1e6:.0f} µs; "
                f"(from the read: p99 {float(res['read_to_sync_p99_s']) * 1e6:.1f} µs); "
                f"missed samples {res['lost']}; stale samples dropped {res['stale']} in {res['stalls']} stalls; "
                f"{res['samples']}/{res['expected']} samples, "
                f"{res['over_one_period']} cycles later than one period; stop: {res['stop']}"
                + (" (target at 2 kHz: p99 <= 200 µs, 0 missed)" if rate == 2000.0 else ""),
                flush=True,
            )
            print(f"    loop: {res['loop_rt']}; emulator: {res['emulator_rt']}; "
                  f"{time.monotonic() - t0:.0f} s wall", flush=True)  # fmt: skip
    speeds = lockstep_speeds(a.lockstep_seconds, a.lockstep_runs)
    print(
        f"lockstep 2 kHz: median {np.median(speeds):.1f} simulated s per wall s over {len(speeds)} runs "
        f"of {a.lockstep_seconds:g} s ({', '.join(f'{v:.1f}' for v in speeds)}; target >= 10)"
    )


if __name__ == "__main__":
    main()
