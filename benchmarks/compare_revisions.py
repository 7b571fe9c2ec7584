"""The loop benchmark of an earlier revision beside this checkout's, in one run.

Checks ``REV`` out into a temporary git worktree, runs its
``benchmarks/bench_loop.py`` and this checkout's with the same arguments, one
after the other on the same machine (each with its own code first on
``PYTHONPATH``, the same interpreter and packages), and prints the figures
both print side by side with their ratio: per real-time rate the latency from
the datagram to the SYNC (p50, p99, p99.9) and the missed samples, and the
lockstep speed. Each run's whole output follows the table.

Only the project's own figure is compared (newer revisions also print the
floor's and ratios to it: those are left out here). Lower latencies are
better, a higher lockstep speed is better.

    python benchmarks/compare_revisions.py REV [bench_loop arguments...]
    python benchmarks/compare_revisions.py 027cd65 --seconds 20 --rates 2000 --lockstep-runs 5
"""

from __future__ import annotations

import os
import re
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
    before_name, now_name = _short(rev, ROOT), _short("HEAD", ROOT)
    dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    if dirty.strip():
        now_name += "+changes"
    with tempfile.TemporaryDirectory(prefix="gimbal-rig-rev-") as tmp:
        checkout = Path(tmp) / before_name
        subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(checkout), rev], cwd=ROOT, check=True)
        try:
            print(f"running bench_loop {' '.join(args)} at {before_name} ...", flush=True)
            out_before = _run(checkout, args)
            print(f"running bench_loop {' '.join(args)} at {now_name} ...", flush=True)
            out_now = _run(ROOT, args)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(checkout)], cwd=ROOT, check=False)
    before, now = figures(out_before), figures(out_now)
    print(f"\n{'figure':<34} {before_name:>12} {now_name:>14} {'now/before':>10}")
    for key in sorted(set(before) | set(now), key=lambda k: (k == "lockstep", k)):
        what = key.split()[-1]
        name = "lockstep speed, x real time" if key == "lockstep" else f"{key} {_UNITS.get(what, '')}"
        b, n = before.get(key), now.get(key)
        ratio = f"{n / b:.2f}" if b and n is not None else "-"
        print(f"{name:<34} {'-' if b is None else f'{b:g}':>12} {'-' if n is None else f'{n:g}':>14} {ratio:>10}")
    for name, out in ((before_name, out_before), (now_name, out_now)):
        print(f"\n== {name}\n{out.rstrip()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
