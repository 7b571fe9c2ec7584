"""The loop benchmark of an earlier revision beside this checkout's, in one run.

Checks ``REV`` out into a temporary git worktree, runs its
``benchmarks/bench_loop.py`` and this checkout's with the same arguments, one
after the other on the same machine (each with its own code first on
``PYTHONPATH``, the same interpreter and packages), and prints the figures
both print side by side with their ratio: per real-time rate the latency from
the datagram to the SYNC (p50, p99, p99.9) and the missed samples, and the
lockstep speed. With ``--repeat N`` the two alternate N times and each figure
is the median of its N runs (every run's value is listed beside it): the tail
of a real-time run varies several-fold from one run to the next on a shared
machine. ``--now-extra "ARGS"`` adds arguments for this checkout's run only
(options the earlier revision does not have, e.g. ``--can-trace off`` to
compare the loop without the CAN trace, which earlier revisions did not
write). Each run's whole output follows the table.

Only the project's own figure is compared (newer revisions also print the
floor's and ratios to it: those are left out here). Lower latencies are
better, a higher lockstep speed is better.

    python benchmarks/compare_revisions.py REV [--repeat N] [--now-extra "ARGS"] [bench_loop arguments...]
    python benchmarks/compare_revisions.py 027cd65 --repeat 3 --seconds 20 --rates 2000 --lockstep-runs 3
"""

from __future__ import annotations

import os
import re
import shlex
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_RATE = re.compile(r"^real time (\d+) Hz")
_LOCKSTEP = re.compile(r"^lockstep 2 kHz: median ([\d.]+) simulated s per wall s")
_MISSED = re.compile(r"missed samples (\d+)")


def _first_number_after(label: str, line: str) -> float | None:
    m = re.search(rf"(?<![\w.]){re.escape(label)} ([\d.]+)", line)
    return float(m.group(1)) if m else None


def figures(output: str) -> dict[str, float]:
    """The comparable figures of one bench_loop output (absent ones are left out)."""
    found: dict[str, float] = {}
    rate = ""
    for line in output.splitlines():
        if m := _RATE.match(line):
            rate = f"{int(m.group(1)) / 1000:g} kHz"
        if rate and "datagram" in line and "SYNC" in line and f"{rate} p50" not in found:
            for label in ("p50", "p99", "p99.9"):
                value = _first_number_after(label, line)
                if value is not None:
                    found[f"{rate} {label}"] = value
        if rate and (m := _MISSED.search(line)) and f"{rate} missed" not in found:
            found[f"{rate} missed"] = float(m.group(1))
        if m := _LOCKSTEP.match(line):
            found["lockstep"] = float(m.group(1))
    return found


_UNITS = {"p50": "µs datagram -> SYNC", "p99": "µs datagram -> SYNC", "p99.9": "µs datagram -> SYNC", "missed": "samples"}


def _run(checkout: Path, args: list[str]) -> str:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    proc = subprocess.run(
        [sys.executable, str(checkout / "benchmarks" / "bench_loop.py"), *args],
        cwd=checkout, env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if proc.returncode != 0:
        raise SystemExit(f"bench_loop in {checkout} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc.stdout


def _short(rev: str, cwd: Path) -> str:
    return subprocess.run(["git", "rev-parse", "--short", rev], cwd=cwd, capture_output=True, text=True, check=True).stdout.strip()


def main() -> int:
    if len(sys.argv) < 2 or sys.argv[1].startswith("-"):
        print(__doc__.strip().splitlines()[-2].strip(), file=sys.stderr)
        return 2
    rev, args = sys.argv[1], sys.argv[2:]
    repeat = 1
    if args[:1] == ["--repeat"]:
        if len(args) < 2 or not args[1].isdigit() or int(args[1]) < 1:
            print("--repeat needs a whole number >= 1", file=sys.stderr)
            return 2
        repeat, args = int(args[1]), args[2:]
    now_extra: list[str] = []
    if args[:1] == ["--now-extra"]:
        if len(args) < 2:
            print('--now-extra needs its arguments as one string, e.g. --now-extra "--can-trace off"', file=sys.stderr)
            return 2
        now_extra, args = shlex.split(args[1]), args[2:]
    before_name, now_name = _short(rev, ROOT), _short("HEAD", ROOT)
    dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    if dirty.strip():
        now_name += "+changes"
    with tempfile.TemporaryDirectory(prefix="gimbal-rig-rev-") as tmp:
        checkout = Path(tmp) / before_name
        subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(checkout), rev], cwd=ROOT, check=True)
        outs_before: list[str] = []
        outs_now: list[str] = []
        try:
            for i in range(repeat):
                print(f"[{i + 1}/{repeat}] running bench_loop {' '.join(args)} at {before_name} ...", flush=True)
                outs_before.append(_run(checkout, args))
                print(f"[{i + 1}/{repeat}] running bench_loop {' '.join(args + now_extra)} at {now_name} ...", flush=True)
                outs_now.append(_run(ROOT, args + now_extra))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(checkout)], cwd=ROOT, check=False)
    runs_before = [figures(o) for o in outs_before]
    runs_now = [figures(o) for o in outs_now]
    keys = sorted({k for r in runs_before + runs_now for k in r}, key=lambda k: (k == "lockstep", k))
    print(f"\n{'figure (median of ' + str(repeat) + ')':<34} {before_name:>12} {now_name:>14} {'now/before':>10}   runs (before | now)")
    for key in keys:
        what = key.split()[-1]
        name = "lockstep speed, x real time" if key == "lockstep" else f"{key} {_UNITS.get(what, '')}"
        bs = [r[key] for r in runs_before if key in r]
        ns = [r[key] for r in runs_now if key in r]
        b = statistics.median(bs) if bs else None
        n = statistics.median(ns) if ns else None
        ratio = f"{n / b:.2f}" if b and n is not None else "-"
        each = f"{', '.join(f'{v:g}' for v in bs)} | {', '.join(f'{v:g}' for v in ns)}" if repeat > 1 else ""
        print(f"{name:<34} {'-' if b is None else f'{b:g}':>12} {'-' if n is None else f'{n:g}':>14} {ratio:>10}   {each}")
    for i, (ob, on) in enumerate(zip(outs_before, outs_now, strict=True)):
        for name, out in ((before_name, ob), (now_name, on)):
            print(f"\n== {name} (run {i + 1})\n{out.rstrip()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
