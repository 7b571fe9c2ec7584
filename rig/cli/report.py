"""``gimbal-rig report RUN_DIR``: figures and an HTML page of a finished run."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser("report", help="plots and an HTML page of a finished run (any run directory)")
    sp.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory under runs/")
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from rig.jobs.report import report_run

    out = report_run(args.run_dir)
    print(f"wrote {out.page}" + "".join(f", {p.name}" for p in out.figures))
    return 0
