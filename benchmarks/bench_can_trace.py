"""Cost of the CAN trace on the cycle.

1. ``CanTrace.record`` per frame in a tight loop (the pack into the ring), and
   ``CanTrace.record_shared`` (the off-cycle frames: SDO, NMT, heartbeats; a
   lock and a list, never on the cycle's thread);
2. the traced cyclic link's extra cost per cycle: the in-process lockstep
   rig (2 RPDOs + SYNC sent, 2 TPDO1s handed on per cycle), wall time per
   sample of a whole session with the trace off and in BLF, alternated,
   medians of ``--runs`` runs of ``--seconds`` of rig time each.

    python benchmarks/bench_can_trace.py [--runs N] [--seconds S]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--seconds", type=float, default=2.0)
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
