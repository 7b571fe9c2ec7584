"""Loop stalls against the emulator as its own process: no false drive fault, no stale burst, the stall recorded.

The emulator runs as ``gimbal-rig emulate --transport slcan --realtime`` (its
gyro free-running on a pty, its drives behind an SLCAN pty); the loop runs
here through a ``Session`` with a rig's real-time policy. At sample
``--at`` (default 1000, 0.5 s in) a scheduled call holds the loop's thread
for each stall length (as a page fault or another process would), while the
gyro keeps sending. Each row is one run of ``--seconds`` (default 1.5):

- the stop reason (expected: completed up to ``[rig.limits] max_stall_s``,
  raised to 0.2 s for the first rows, with ``[can] consumer_timeout_s`` raised
  to 0.5 s so that the drives' heartbeat watch lets such a stall pass; "loop
  stalled" beyond the default 0.1 s);
- the stall as recorded in the sample log (the age of the first sample after
  it, the samples dropped as stale from there);
- the commands sent in the 5 ms after the stall (a replayed backlog sent ~10
  times that), lost samples, whether the drives confirmed the safe stop.

Exit status 0 when every row is as expected.

    python scripts/stall_matrix.py [--stalls-ms 20 50 100 150] [--at N] [--seconds S] [--no-rt]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rig.config.emulator import on_separate_emulator
from rig.config.rigfile import DEFAULT, RigConfig, default_config_text
from rig.emulator.process import separate_emulator
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import StopReason
from rig.session.runlog import read_samples
from rig.session.session import RealtimePolicy, Session


def _run(cfg: RigConfig, runs: Path, stall_s: float, at: int, seconds: float, realtime: bool) -> dict[str, object]:
    def prepare(loop, hw):  # type: ignore[no-untyped-def]
        loop.at_sample(at, lambda: time.sleep(stall_s))

    policy = RealtimePolicy.for_rig(cfg, None if realtime else False)
    out = Session(cfg, runs, realtime=policy).run(
        open_loop_controller(cfg.rig.sample_time_s), label="stall", duration_s=seconds, prepare=prepare
    )
    r = out.result
    y = read_samples(out.run_dir)
    stale = y["stale"] == 1
    sent = (y["time_s"] + y["latency_s"])[~stale]
    burst = 0
    if at - 1 < sent.size:
        first = int(np.searchsorted(sent, sent[at - 1] + stall_s * 0.9))
        if first < sent.size:
            burst = int(np.searchsorted(sent, sent[first] + 0.005) - first)
    # the injected stall as the sample log has it: the first stale row at the stall, and the stale rows after it
    # (read from the log: the result keeps only the first stalls, and a loaded machine makes small ones before)
    behind_ms, dropped = None, 0
    for start in range(at - 2, min(at + 3, len(y))):  # the longest run of stale rows beginning there
        run = 0
        while start + run < len(y) and stale[start + run]:
            run += 1
        if run > dropped:
            behind_ms, dropped = float(y["age_s"][start]) * 1e3, run
    time.sleep(cfg.can.consumer_timeout_s + 0.2)  # the drives' report of the heartbeat's end is not the next run's
    return {
        "reason": r.reason,
        "detail": r.detail,
        "behind_ms": behind_ms,
        "dropped": dropped,
        "stale": r.stale_samples,
        "burst": burst,
        "lost": r.lost_samples,
        "safe": r.safe_stop_ok,
        "rows": len(y),
        "samples": r.samples,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--stalls-ms", type=float, nargs="+", default=[20.0, 50.0, 100.0, 150.0])
    p.add_argument("--at", type=int, default=1000, help="the sample at which the loop stalls (default 1000)")
    p.add_argument("--seconds", type=float, default=1.5, help="each run's duration (default 1.5)")
    p.add_argument("--no-rt", action="store_true", help="no SCHED_FIFO for the loop or the emulator")
    a = p.parse_args()
    T = DEFAULT.rig.sample_time_s
    header = (
        f"{'stall':>7} {'max_stall_s':>11} {'stop reason':<22} {'exp':<4} {'recorded':>9} {'dropped':>8} "
        f"{'stale':>6} {'in 5 ms after':>13} {'lost':>5} {'safe stop':>10}"
    )
    bad = 0
    with tempfile.TemporaryDirectory(prefix="stall-matrix-") as d:
        work = Path(d)
        rig = work / "emulator.toml"
        rig.write_text(default_config_text())
        args = ["--transport", "slcan", "--realtime", "--config", str(rig)] + (["--rt-priority", "0"] if a.no_rt else [])
        with separate_emulator(args) as emu:
            base = on_separate_emulator(DEFAULT, emu.can["interface"], emu.can["channel"], emu.gyro_port)
            print(header)
            print("-" * len(header))
            rows = [(s / 1e3, 0.2) for s in a.stalls_ms] + [(max(a.stalls_ms) / 1e3, base.rig.limits.max_stall_s)]
            for stall_s, max_stall_s in rows:
                cfg = replace(base, rig=replace(base.rig, limits=replace(base.rig.limits, max_stall_s=max_stall_s)))
                if max_stall_s != base.rig.limits.max_stall_s:
                    # riding the stall through: the drives' heartbeat watch must let it pass
                    # (consumer_timeout_s - heartbeat_period_s - 10 ms > max_stall_s, as the rig file demands)
                    cfg = replace(cfg, can=replace(cfg.can, consumer_timeout_s=0.5))
                res = _run(cfg, work / "runs", stall_s, a.at, a.seconds, not a.no_rt)
                expected = StopReason.COMPLETED if stall_s < max_stall_s else StopReason.STALLED
                behind = res["behind_ms"]
                # at most the samples inside the age bound (2 periods) come faster than one a period
                burst_ok = int(res["burst"]) <= round(0.005 / T) + 2 + 4  # type: ignore[call-overload]
                ok = (
                    res["reason"] is expected
                    and isinstance(behind, float)
                    and behind >= stall_s * 1e3
                    and burst_ok
                    and res["lost"] == 0
                    and res["safe"] is True
                    and res["rows"] == res["samples"]
                )
                bad += not ok
                reason = res["reason"]
                assert isinstance(reason, StopReason)
                print(
                    f"{stall_s * 1e3:>5.0f}ms {max_stall_s:>10g}s {reason.value:<22} {'ok' if ok else 'NO':<4} "
                    f"{'-' if behind is None else f'{behind:.1f} ms':>9} {res['dropped']:>8} {res['stale']:>6} "
                    f"{res['burst']:>13} {res['lost']:>5} {'confirmed' if res['safe'] else 'NO':>10}",
                    flush=True,
                )
                if not ok:
                    print(f"    {res['detail']}", flush=True)
    print(f"{len(rows) - bad}/{len(rows)} rows as expected")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
