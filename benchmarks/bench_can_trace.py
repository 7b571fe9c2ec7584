"""Cost of the CAN trace on the cycle.

1. ``CanTrace.record`` per frame in a tight loop (the pack into the ring), and
   ``CanTrace.record_shared`` (the off-cycle frames: SDO, NMT, heartbeats; a
   lock and a list, never on the cycle's thread);
2. the traced cyclic link's extra cost per cycle: the in-process lockstep
   rig (2 RPDOs + SYNC sent, 2 TPDO1s handed on per cycle), wall time per
   sample of a whole session with the trace off and in BLF, alternated,
   medians of ``--runs`` runs of ``--seconds`` of rig time each;
3. with ``--realtime-seconds S``: the real-time loop at 2 kHz against a
   separate emulator process (``benchmarks/bench_loop.py``'s project run:
   SCHED_FIFO, pinned, SLCAN on a pty), trace off and in BLF alternated
   ``--realtime-runs`` times, the latency from the datagram decoded to the
   SYNC sent (p50, p99, p99.9: medians over the runs), missed and stale
   samples, side by side.

    python benchmarks/bench_can_trace.py [--runs N] [--seconds S] [--realtime-seconds S] [--realtime-runs N]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path

from controller.runtime import AntiWindup
from rig.config.artifact_file import load_artifact
from rig.config.rigfile import DEFAULT
from rig.config.run_records import TraceFormat
from rig.jobs.demo import with_demo_base_motion
from rig.jobs.design import design_to_directory
from rig.jobs.run import runtime_controller
from rig.session.can_trace import CanTrace
from rig.session.session import Session


def record_cost_us(tmp: Path, n: int = 200_000, shared: bool = False) -> float:
    trace = CanTrace(tmp, TraceFormat.LOG, capacity_frames=1 << 18)
    data = bytearray(b"\x0f\x00\x2c\x01")
    record = trace.record_shared if shared else trace.record
    t0 = time.perf_counter()
    for _ in range(n):
        record(1.0, 0x201, data, 0)
    cost = (time.perf_counter() - t0) / n * 1e6
    trace.close()
    return cost


def session_us_per_sample(tmp: Path, fmt: TraceFormat, seconds: float, artifact: Path) -> float:
    cfg = with_demo_base_motion(dataclasses.replace(DEFAULT, records=dataclasses.replace(DEFAULT.records, can_trace=fmt)))
    controller = runtime_controller(cfg, load_artifact(artifact), AntiWindup.OBSERVER)
    out = Session(cfg, tmp / "runs").run(controller, label=f"trace-{fmt.value}", duration_s=seconds)
    return float(out.result.wall_time_s) / out.result.samples * 1e6


def realtime_lines(seconds: float, runs: int, rt_priority: int = 50) -> list[str]:
    """The real-time loop at 2 kHz with the trace off and in BLF, alternated, side by side."""
    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling benchmark, run as a script
    import bench_loop

    rate = 2000.0
    figures: dict[str, list[np.ndarray]] = {"off": [], "blf": []}
    counts: dict[str, list[tuple[int, int, int]]] = {"off": [], "blf": []}
    with tempfile.TemporaryDirectory(prefix="bench-trace-rt-") as d:
        work = Path(d)
        rig = bench_loop.load_config_text(bench_loop.rig_text(rate), work / "design.toml")
        controller = design_to_directory(rig, work / "design", plots=False).controller_path
        for _ in range(runs):
            for fmt in ("off", "blf"):
                bench_loop.CAN_TRACE["format"] = fmt
                r = bench_loop.realtime_run(rate, seconds, work, rt_priority, controller)
                latency = r["latency_s"]
                assert isinstance(latency, np.ndarray)
                figures[fmt].append(np.percentile(latency, [50, 99, 99.9]) * 1e6)
                counts[fmt].append((int(r["missed"]), int(r["stale"]), int(r["stalls"])))  # type: ignore[call-overload]
    off, blf = (np.median(np.array(figures[f]), axis=0) for f in ("off", "blf"))
    parts = [f"p{q} {a:.1f} | {b:.1f} µs ({b / a:.2f}x)" for q, a, b in zip(("50", "99", "99.9"), off, blf, strict=True)]
    lines = [
        f"real time 2 kHz, {runs} x {seconds:g} s each alternated, datagram decoded -> SYNC sent, "
        "trace off | BLF: " + "; ".join(parts),
    ]
    for fmt in ("off", "blf"):
        missed = sum(c[0] for c in counts[fmt])
        stale = sum(c[1] for c in counts[fmt])
        stalls = sum(c[2] for c in counts[fmt])
        lines.append(f"    trace {fmt}: {missed} missed, {stale} stale samples dropped in {stalls} stalls (all runs)")
    return lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--realtime-seconds", type=float, default=0.0, help="real-time runs of this length (0: none)")
    p.add_argument("--realtime-runs", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print(f"record(): {record_cost_us(tmp):.2f} us a frame (tight loop)")
        print(f"record_shared(): {record_cost_us(tmp, shared=True):.2f} us a frame (tight loop, off the cycle)")
        artifact = design_to_directory(DEFAULT, tmp / "design", plots=False).controller_path
        off, blf = [], []
        for _ in range(args.runs):
            off.append(session_us_per_sample(tmp, TraceFormat.OFF, args.seconds, artifact))
            blf.append(session_us_per_sample(tmp, TraceFormat.BLF, args.seconds, artifact))
        m_off, m_blf = statistics.median(off), statistics.median(blf)
        print(
            f"lockstep session, {args.runs} x {args.seconds:g} s alternated: trace off {m_off:.2f} us a sample, "
            f"BLF {m_blf:.2f} us a sample: +{m_blf - m_off:.2f} us a cycle ({m_blf / m_off:.3f}x)"
        )
    if args.realtime_seconds > 0:
        for line in realtime_lines(args.realtime_seconds, args.realtime_runs):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
