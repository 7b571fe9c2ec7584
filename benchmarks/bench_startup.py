"""Start-up benchmark: the master's heartbeat across many start-ups, under CPU load.

The drives disable themselves (EMCY 0x8130) when the master's heartbeat is
silent for the consumer time (0.2 s by default). Between enabling the drives
and the first cycles nothing may hold the GIL long enough to delay it (a full
garbage collection there took 46-199 ms). This runs ``--runs`` consecutive
sessions (default 50) of ``--seconds`` each against the emulator as its own
process (``gimbal-rig emulate --transport slcan --realtime``, which records
the time of every master heartbeat it receives), with ``--hogs`` CPU-hog
processes (default 2) busy meanwhile, and prints:

- the worst gap between two master heartbeats of each session (from its
  first heartbeat to its last), as median / p95 / max over the sessions,
  against the heartbeat period and the drives' consumer time;
- the sessions that stopped other than "completed", and the EMCYs among them.

The sessions run as ``gimbal-rig run`` does (the real-time policy of a rig:
SCHED_FIFO when the system allows it). Between two sessions the script waits
the consumer time and a little: a session's end stops the heartbeat, the
drives report that loss (EMCY 0x8130) one consumer time later, and a session
started before would take that report for its own.

    python benchmarks/bench_startup.py [--runs N] [--hogs N] [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from rig.config.emulator import on_separate_emulator  # noqa: E402
from rig.config.rigfile import default_config_text, load_config  # noqa: E402
from rig.emulator.process import separate_emulator  # noqa: E402
from rig.jobs.design import design_to_directory  # noqa: E402
from rig.jobs.run import run_controller  # noqa: E402
from rig.session.session import RealtimePolicy, Session  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=50, help="consecutive start-ups (default 50)")
    p.add_argument("--hogs", type=int, default=2, help="CPU-hog processes running meanwhile (default 2)")
    p.add_argument("--seconds", type=float, default=0.3, help="loop duration of each session (default 0.3)")
    a = p.parse_args()
    hogs = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], stdout=subprocess.DEVNULL)
        for _ in range(a.hogs)
    ]
    windows: list[tuple[float, float]] = []
    reasons: Counter[str] = Counter()
    emcy: list[str] = []
    try:
        with tempfile.TemporaryDirectory(prefix="bench-startup-") as d:
            work = Path(d)
            rig = work / "rig.toml"
            rig.write_text(default_config_text())
            base = load_config(rig)
            controller = design_to_directory(base, work / "design", plots=False).controller_path
            events = work / "events.json"
            args = ["--transport", "slcan", "--realtime", "--config", str(rig), "--events-out", str(events)]
            with separate_emulator(args, cwd=ROOT) as emu:
                cfg = on_separate_emulator(base, emu.can["interface"], emu.can["channel"], emu.gyro_port)
                policy = RealtimePolicy.for_rig(cfg)
                print(f"{a.runs} start-ups of {a.seconds:g} s, {a.hogs} CPU hogs; emulator: {emu.realtime}", flush=True)
                for i in range(a.runs):
                    t0 = time.monotonic()
                    out = run_controller(Session(cfg, work / "runs", realtime=policy), controller, a.seconds, label=f"startup-{i}")
                    windows.append((t0, time.monotonic()))
                    r = out.result
                    reasons[r.reason.value] += 1
                    if "EMCY" in r.detail or "0x8130" in r.detail:
                        emcy.append(f"start-up {i}: {r.reason.value}: {r.detail}")
                    time.sleep(cfg.can.consumer_timeout_s + 0.2)
            beats = np.asarray(json.loads(events.read_text())["heartbeat_times_s"])
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    worst = []
    for t0, t1 in windows:
        mine = beats[(beats >= t0) & (beats <= t1)]
        if mine.size >= 2:
            worst.append(float(np.diff(mine).max()))
    w = np.asarray(worst)
    period, consumer = cfg.can.heartbeat_period_s, cfg.can.consumer_timeout_s
    print(
        f"worst master-heartbeat gap per start-up over {w.size} start-ups: median {np.median(w) * 1e3:.1f} ms, "
        f"p95 {np.percentile(w, 95) * 1e3:.1f} ms, max {w.max() * 1e3:.1f} ms "
        f"(period {period * 1e3:g} ms, drives' consumer time {consumer * 1e3:g} ms)"
    )
    print("stop reasons: " + ", ".join(f"{k} {v}" for k, v in reasons.most_common()))
    print(f"EMCY: {len(emcy)}" + "".join(f"\n    {e}" for e in emcy))
    return 0 if not emcy and w.size and w.max() < consumer else 1


if __name__ == "__main__":
    sys.exit(main())
