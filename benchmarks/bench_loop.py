"""Loop benchmark: the real-time loop beside the floor on the same wire, the pure-CPU cycle, lockstep speed.

1. Real time at 1 kHz and at 2 kHz, ``--seconds`` each (default 60), two
   clients one after the other, each against its own emulator process
   (``gimbal-rig emulate --transport slcan --realtime --cpu LAST
   --timing-out FILE``: SCHED_FIFO, pinned to the last CPU, its gyro on a
   pty, the time of every datagram it writes saved):

   - the project: the loop through a ``Session`` on a rig file naming the
     SLCAN pty and the gyro pty, SCHED_FIFO pinned to the first CPU;
   - the floor: ``benchmarks/loop_floor.py``, a minimal client of the same
     cycle that shares no code with the project (raw ``os.read`` of the
     gyro pty, CRC check, a fixed gain, both RPDOs and the SYNC from
     LAWICEL tables in one ``os.write``), at the same priority, CPU and
     waiting strategy.

   Printed per rate, project | floor | ratio: p50, p99, p99.9 (and max) of
   the latency from the datagram read and decoded to the SYNC sent, and
   end to end from the emulator's write of the datagram to the SYNC sent
   (the kernel's delivery included; same CLOCK_MONOTONIC in both
   processes), and the missed samples (counter gaps). Both clients take
   the read's time for every datagram of one read (the project's rows
   carry the arrival, estimated a period apart in a backlog, and the age
   at the read: their sum). When the kernel delivers late, a read finds
   two or more datagrams: the samples read behind another are counted for
   both; the floor acts on each, the project drops those older than its
   stale limit (counted, left out of the figures: no SYNC was sent for
   them). Targets: p50 and p99 within 1.5x the floor, no missed sample.
2. The pure-CPU cycle of both (``benchmarks/bench_cycle.py``). Target: the
   project's <= 5 µs.
3. Lockstep speed at 2 kHz: simulated seconds per wall second of the whole
   loop on the in-process emulator (target >= 12), the median of
   ``--lockstep-runs`` runs (``benchmarks/bench_emulator.measure_lockstep_speed``).

The machine's other load shows in every figure; the ratios are measured
within one run.

    python benchmarks/bench_loop.py [--seconds S] [--rates 1000 2000] [--lockstep-seconds S] [--lockstep-runs N]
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

from rig.config.rigfile import RigConfig, default_config_text, load_config  # noqa: E402
from rig.jobs.design import design_to_directory  # noqa: E402
from rig.jobs.run import run_controller  # noqa: E402
from rig.realtime import default_cpus  # noqa: E402
from rig.session.session import RealtimePolicy, Session  # noqa: E402


def _replace_once(text: str, old: str, new: str) -> str:
    if text.count(old) != 1:
        raise RuntimeError(f"default rig file: {old!r} expected exactly once")
    return text.replace(old, new)


#: the loop's CAN trace (``--can-trace``): the rig file's default, or as asked
CAN_TRACE = {"format": "blf"}


def rig_text(rate_hz: float, slcan: str = "", gyro: str = "") -> str:
    """The default rig file at ``rate_hz``; with endpoints: the separate emulator's."""
    text = _replace_once(default_config_text(), "sample_rate_hz = 2000.0", f"sample_rate_hz = {rate_hz:.1f}")
    text = _replace_once(text, 'can_trace = "blf"', f'can_trace = "{CAN_TRACE["format"]}"')
    if slcan:
        text = _replace_once(text, 'interface = "virtual"', 'interface = "slcan"')
        text = _replace_once(text, 'channel = "gimbal-rig"', f'channel = "{slcan}"')
        text = _replace_once(text, 'port = ""', f'port = "{gyro}"')
    return text


def _start_emulator(
    rate_hz: float, work: Path, rt_priority: int, timing_out: Path
) -> tuple[subprocess.Popen[str], dict[str, object], str]:
    """``gimbal-rig emulate --transport slcan --realtime`` on the last CPU, stamping every datagram."""
    _, emu_cpu = default_cpus()
    emu_file = work / f"emulator-{rate_hz:.0f}.toml"
    emu_file.write_text(rig_text(rate_hz))
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "emulate", "--transport", "slcan", "--realtime",
         "--config", str(emu_file), "--cpu", str(emu_cpu), "--rt-priority", str(rt_priority),
         "--timing-out", str(timing_out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError(f"emulator did not start: {proc.stderr.read()}")
    info = json.loads(line)
    emu_rt = proc.stderr.readline().strip().removeprefix("gimbal-rig emulate: ")
    return proc, info, emu_rt


def _stop_emulator(proc: subprocess.Popen[str]) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def end_to_end_s(writes_s: np.ndarray, decoded_s: np.ndarray, counters: np.ndarray, sent_s: np.ndarray) -> np.ndarray:
    """Per sample: from the emulator's write of its datagram to the SYNC leaving.

    The emulator stamps every datagram it writes (``--timing-out``), in
    order, datagram i with counter ``i mod 256``; a sample's datagram is the
    last one written before it was decoded with the sample's counter.
    CLOCK_MONOTONIC is the same clock in both processes.
    """
    # 1 ms of slack: a write stamped after its reader decoded it still matches
    # (writes of one counter are 256 samples apart)
    last = np.searchsorted(writes_s, decoded_s + 1e-3, side="right") - 1
    index = last - ((last - counters.astype(np.int64)) & 0xFF)
    ok = index >= 0
    return sent_s[ok] - writes_s[index[ok]]


def read_behind(read_s: np.ndarray) -> int:
    """Samples read behind another in one read (a late delivery: the reader
    found two or more datagrams), from each sample's read time."""
    return int(np.count_nonzero(np.diff(read_s) < 1e-6))


def realtime_run(rate_hz: float, seconds: float, work: Path, rt_priority: int, controller: Path) -> dict[str, object]:
    """The project's loop (a Session on the separate emulator), SCHED_FIFO on the first CPU."""
    loop_cpu, _ = default_cpus()
    timing = work / f"writes-project-{rate_hz:.0f}.npy"
    proc, info, emu_rt = _start_emulator(rate_hz, work, rt_priority, timing)
    try:
        can_info = info["can"]
        assert isinstance(can_info, dict)
        loop_file = work / f"loop-{rate_hz:.0f}.toml"
        loop_file.write_text(rig_text(rate_hz, can_info["channel"], str(info["gyro"])))
        session = Session(load_config(loop_file), work / "runs", realtime=RealtimePolicy(True, rt_priority, loop_cpu))
        outcome = run_controller(session, controller, seconds, label=f"bench-{rate_hz:.0f}")
    finally:
        _stop_emulator(proc)
    r = outcome.result
    rows = _samples(outcome.run_dir)
    read_s = np.asarray(rows["time_s"]) + np.asarray(rows["age_s"])
    acted_on = np.isfinite(np.asarray(rows["latency_s"]))  # a stale sample was dropped: no SYNC for it
    # The row's time is the datagram's arrival, which for a datagram read in
    # a backlog is estimated a period apart before the read; the floor's is
    # when it read and decoded it. Both are taken from the read here: the
    # age of a late datagram is in the end-to-end figure, for both.
    decoded = read_s[acted_on]
    rows = rows[acted_on]
    sent = np.asarray(rows["time_s"]) + np.asarray(rows["latency_s"])
    e2e = end_to_end_s(np.load(timing), decoded, np.asarray(rows["counter"]), sent)
    return {
        "samples": r.samples,
        "expected": round(seconds * rate_hz),
        "missed": r.lost_samples,
        "stop": r.reason.value + (f": {r.detail}" if r.detail else ""),
        "latency_s": sent - decoded,
        "end_to_end_s": e2e,
        "backlog": read_behind(read_s),
        "stale": r.stale_samples,
        "stalls": r.stall_count,
        "rt": outcome.summary.get("realtime", ""),
        "emulator_rt": emu_rt,
    }


def floor_run(rate_hz: float, seconds: float, work: Path, rt_priority: int) -> dict[str, object]:
    """The floor (``benchmarks/loop_floor.py``) as its own process on the same CPU and priority."""
    loop_cpu, _ = default_cpus()
    timing = work / f"writes-floor-{rate_hz:.0f}.npy"
    out = work / f"floor-{rate_hz:.0f}.npz"
    proc, info, emu_rt = _start_emulator(rate_hz, work, rt_priority, timing)
    try:
        can_info = info["can"]
        assert isinstance(can_info, dict)
        done = subprocess.run(
            [sys.executable, str(ROOT / "benchmarks" / "loop_floor.py"), "--slcan", str(can_info["channel"]),
             "--gyro", str(info["gyro"]), "--rate", str(rate_hz), "--seconds", str(seconds),
             "--cpu", str(loop_cpu), "--rt-priority", str(rt_priority), "--out", str(out)],
            cwd=ROOT, capture_output=True, text=True, timeout=seconds + 60,
        )  # fmt: skip
    finally:
        _stop_emulator(proc)
    if done.returncode != 0:
        raise RuntimeError(f"floor client failed: {done.stderr.strip()}")
    f = np.load(out)
    decoded, sent = f["t_decoded_s"], f["t_sent_s"]
    return {
        "samples": decoded.size,
        "expected": round(seconds * rate_hz),
        "missed": int(f["missed"]),
        "stop": "completed",
        "latency_s": sent - decoded,
        "end_to_end_s": end_to_end_s(np.load(timing), decoded, f["counter"], sent),
        "backlog": read_behind(decoded),
        "rt": str(f["realtime"]),
        "emulator_rt": emu_rt,
    }


_PERCENTILES = (50.0, 99.0, 99.9)


def _figures(x: np.ndarray) -> np.ndarray:
    return np.percentile(x, _PERCENTILES) if x.size else np.full(len(_PERCENTILES), np.nan)


def report(rate_hz: float, seconds: float, project: dict[str, object], floor: dict[str, object]) -> list[str]:
    """The lines of one rate: each figure of the project beside the floor's, and their ratio."""
    lines = [f"real time {rate_hz:.0f} Hz, {seconds:g} s over SLCAN + gyro pty (project | floor | ratio):"]
    for key, what in (("latency_s", "datagram decoded -> SYNC sent"), ("end_to_end_s", "datagram written -> SYNC sent")):
        a, b = project[key], floor[key]
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray)
        fa, fb = _figures(a), _figures(b)
        parts = [
            f"p{q:g} {va * 1e6:.1f} | {vb * 1e6:.1f} µs | {va / vb:.2f}x" for q, va, vb in zip(_PERCENTILES, fa, fb, strict=True)
        ]
        lines.append(f"    {what}: " + "; ".join(parts) + f"; max {a.max() * 1e6:.0f} | {b.max() * 1e6:.0f} µs")
    lines.append(
        f"    missed samples {project['missed']} | {floor['missed']}; samples {project['samples']}/{project['expected']} "
        f"| {floor['samples']}/{floor['expected']}; samples read behind another in one read "
        f"{project['backlog']} | {floor['backlog']}; project stale samples dropped {project['stale']} "
        f"in {project['stalls']} stalls; project stop: {project['stop']} "
        "(targets: p50 and p99 within 1.5x the floor, no missed sample)"
    )
    lines.append(f"    project: {project['rt']}; floor: {floor['rt']}; emulator: {project['emulator_rt']}")
    return lines


def _samples(run_dir: Path) -> np.ndarray:
    from rig.session.runlog import read_samples

    return read_samples(run_dir)


def lockstep_speeds(seconds: float, runs: int) -> list[float]:
    """Whole-loop lockstep speed of ``runs`` runs, simulated s per wall s."""
    from bench_emulator import measure_lockstep_speed

    return [measure_lockstep_speed(seconds) for _ in range(runs)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seconds", type=float, default=60.0, help="real-time duration per rate and client (default 60)")
    p.add_argument("--lockstep-seconds", type=float, default=10.0, help="simulated lockstep duration")
    p.add_argument("--lockstep-runs", type=int, default=5, help="lockstep runs (the median is the figure)")
    p.add_argument("--rates", type=float, nargs="*", default=[1000.0, 2000.0], help="real-time rates, Hz (none: lockstep only)")
    p.add_argument("--rt-priority", type=int, default=50, help="SCHED_FIFO priority of every side")
    p.add_argument("--can-trace", choices=("blf", "asc", "log", "off"), default="blf", help="the loop's CAN trace (default blf)")
    a = p.parse_args()
    CAN_TRACE["format"] = a.can_trace
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as d:
        work = Path(d)
        for rate in a.rates:
            t0 = time.monotonic()
            design = design_to_directory(load_config_text(rig_text(rate), work / f"design-{rate:.0f}.toml"),
                                         work / f"design-{rate:.0f}", plots=False)  # fmt: skip
            project = realtime_run(rate, a.seconds, work, a.rt_priority, design.controller_path)
            floor = floor_run(rate, a.seconds, work, a.rt_priority)
            for line in report(rate, a.seconds, project, floor):
                print(line, flush=True)
            print(f"    {time.monotonic() - t0:.0f} s wall", flush=True)
    cycle = pure_cpu_cycle()
    print(cycle, flush=True)
    speeds = lockstep_speeds(a.lockstep_seconds, a.lockstep_runs)
    print(
        f"lockstep 2 kHz: median {np.median(speeds):.1f} simulated s per wall s over {len(speeds)} runs "
        f"of {a.lockstep_seconds:g} s ({', '.join(f'{v:.1f}' for v in speeds)}; target >= 12)"
    )


def load_config_text(text: str, path: Path) -> RigConfig:
    """The rig file ``text``, written to ``path`` and loaded."""
    path.write_text(text)
    return load_config(path)


def pure_cpu_cycle() -> str:
    """The pure-CPU cycle line of ``benchmarks/bench_cycle.py`` (project and floor)."""
    from bench_cycle import summary_line

    return summary_line()


if __name__ == "__main__":
    main()
