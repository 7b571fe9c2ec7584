"""``gimbal-rig design``: design, verify, reduce and discretize the controller."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.cli import common


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser("design", help="design, verify, reduce and discretize the controller")
    common.add_config(sp)
    sp.add_argument("--design", type=int, choices=(1, 2), default=None, help="default: the rig file's (2)")
    sp.add_argument("--rho", type=float, default=None, help="default: the rig file's (1e-4)")
    sp.add_argument(
        "--out", type=Path, default=None,
        help="output directory (default: a new run directory <runs>/<stamp>-design)",
    )  # fmt: skip
    common.add_runs(sp)
    sp.add_argument("--no-plots", action="store_true")
    sp.add_argument(
        "--plant", type=Path, default=None,
        help="plant-parameters.json from identify: its axes' J and B_v override the rig file's",
    )  # fmt: skip
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from rig.jobs.design import design_to_directory, summary_lines
    from rig.session.runlog import new_run_directory

    cfg = common.load_config(args)
    if args.plant is not None:
        from rig.config.plant_file import with_plant_parameters

        cfg = with_plant_parameters(cfg, args.plant)
        common.progress(f"design inputs: {cfg.source}")
    out_dir = args.out if args.out is not None else new_run_directory(args.runs, "design")
    out = design_to_directory(cfg, out_dir, args.design, args.rho, not args.no_plots, common.progress)
    for line in summary_lines(out.result):
        print(line)
    print(f"wrote {out.controller_path}, {out.report_path}" + "".join(f", {p}" for p in out.plot_paths))
    return 0
