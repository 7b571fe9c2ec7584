"""Wall time of a full design plus analysis (`run_design(DesignSpec())`).

Target: median < 2 s. Run: ``.venv/bin/python benchmarks/bench_design.py [--runs N]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

from controller.design import DesignSpec, run_design

TARGET_S = 2.0


def measure_design_s(runs: int) -> list[float]:
    """Wall time, s, of ``runs`` full designs (synthesis, reduction,
    discretization and the robustness tests of every loop)."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    spec = DesignSpec()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        run_design(spec)
        times.append(time.perf_counter() - start)
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="number of designs (default 7)")
    args = parser.parse_args(argv)
    times = measure_design_s(args.runs)
    median = statistics.median(times)
    print(
        f"run_design(DesignSpec()): median {median:.3f} s, min {min(times):.3f} s, "
        f"max {max(times):.3f} s over {len(times)} runs; target < {TARGET_S:g} s: "
        f"{'met' if median < TARGET_S else 'NOT met'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
