"""``gimbal-rig accept``: the acceptance test (swept-sine S_o and the tests of eq 23-25), with a report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rig.cli import common


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser(
        "accept", help="acceptance test: swept-sine S_o measurement and the tests of eq 23-25 on it, with a report"
    )
    common.add_config(sp)
    sp.add_argument("--controller", type=Path, default=None, help="controller.json; default: design one now")
    common.add_runs(sp)
    sp.add_argument(
        "--frequencies", type=float, nargs=3, default=None, metavar=("F_MIN", "F_MAX", "N"),
        help="N log-spaced frequencies from F_MIN to F_MAX Hz (default 1 Hz to a fifth of the sample rate, 20)",
    )  # fmt: skip
    sp.add_argument("--amplitude", type=float, default=None, help="sine amplitude, rad/s (default 0.05)")
    sp.add_argument("--rp-limit", type=float, default=1.05, help="robust-performance pass limit (default 1.05)")
    common.add_loop_options(sp)
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from rig.jobs.accept import AcceptanceCriteria, default_plan, result_lines, run_acceptance
    from rig.procedures.swept_sine import SweptSinePlan, log_frequencies

    cfg = common.load_config(args)
    plan = None  # the default, with the design's peak frequencies on the grid
    if args.frequencies is not None or args.amplitude is not None:
        plan = default_plan(cfg, args.controller)
        freqs = plan.frequencies_hz
        if args.frequencies is not None:
            f_min, f_max, n = args.frequencies
            freqs = log_frequencies(f_min, f_max, int(n))
        try:
            plan = SweptSinePlan(
                freqs, plan.amplitude_rad_s if args.amplitude is None else args.amplitude, plan.sample_time_s
            )
        except ValueError as exc:
            print(f"gimbal-rig accept: {exc}", file=sys.stderr)
            return 2
    result = run_acceptance(common.session(args, cfg), args.controller, plan, AcceptanceCriteria(rp_limit=args.rp_limit))
    for line in result_lines(result):
        print(line)
    return 0 if result.passed else 1
