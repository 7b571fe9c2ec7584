"""``gimbal-rig design``: design, verify, reduce and discretize the controller."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rig.cli import common


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser("design", help="design, verify, reduce and discretize the controller")
    common.add_config(sp)
    sp.add_argument("--design", type=int, choices=(1, 2), default=None, help="default: the rig file's (2)")
    sp.add_argument("--rho", type=common.positive, default=None, help="default: the rig file's (1e-4)")
    sp.add_argument(
        "--rate", type=float, default=None, metavar="HZ",
        help="sample rate to design for (default: the rig file's [rig] sample_rate_hz); "
        "run and accept refuse a controller made for another rate than their rig file's",
    )  # fmt: skip
    sp.add_argument(
        "--method", choices=("paper", "delay-aware", "pade-hold-delay"), default=None,
        help="paper: the paper's (continuous, Tustin); delay-aware: designed in discrete time with the hold and the "
        "computation delay, rho and V tuned; pade-hold-delay: for comparison (default: the rig file's [design] method)",
    )  # fmt: skip
    sp.add_argument(
        "--no-compare", action="store_true",
        help="skip the side-by-side design of the other method (paper <-> delay-aware) in the report",
    )  # fmt: skip
    sp.add_argument(
        "--out", type=Path, default=None,
        help="output directory (default: a new run directory <runs>/<stamp>-design)",
    )  # fmt: skip
    common.add_runs(sp)
    sp.add_argument("--no-plots", action="store_true")
    common.add_plant(sp, "plant-parameters.json from identify: its axes' J and B_v override the rig file's")
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from controller.delay_aware import DesignMethod
    from rig.jobs.design import design_to_directory, summary_lines
    from rig.session.runlog import new_run_directory

    cfg = common.with_plant(args, common.load_config(args))
    if args.plant is not None:
        common.progress(f"design inputs: {cfg.source}")
    if args.rate is not None:
        from rig.config.rigfile import with_sample_rate

        cfg = with_sample_rate(cfg, args.rate)
    method = None if args.method is None else DesignMethod(args.method)
    out_dir = args.out if args.out is not None else new_run_directory(args.runs, "design")
    out = design_to_directory(
        cfg, out_dir, args.design, args.rho, not args.no_plots, common.progress, method, compare=not args.no_compare
    )
    for line in summary_lines(out.result, out.comparison):
        print(line)
    print(f"wrote {out.controller_path}, {out.report_path}" + "".join(f", {p}" for p in out.plot_paths))
    if not out.result.figures_discrete.closed_loop_stable:
        # written for the record; run, accept and export refuse it (check_fits)
        print(
            f"gimbal-rig design: the sampled-data loop this controller closes at {cfg.rig.sample_rate_hz:g} Hz "
            "is unstable: run, accept and export refuse it; design for another rate, delay or method",
            file=sys.stderr,
        )
        return 1
    return 0
