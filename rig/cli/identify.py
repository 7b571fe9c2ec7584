"""``gimbal-rig identify``: excite one axis with a current sine, estimate J and B_v with the EKF."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.cli import common


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser("identify", help="excite one axis with a current sine (open loop), estimate J and B_v with the EKF")
    common.add_config(sp)
    sp.add_argument("--axis", choices=("az", "el"), default="az", help="axis to excite (default az)")
    sp.add_argument("--duration", type=common.seconds, default=10.0, help="seconds of excitation (default 10)")
    sp.add_argument("--amplitude-A", dest="amplitude_A", type=common.positive, default=0.5, help="current amplitude, A (default 0.5)")
    sp.add_argument("--frequency-hz", dest="frequency_hz", type=common.positive, default=4.0, help="excitation frequency, Hz (default 4)")
    sp.add_argument(
        "--plant", type=Path, default=None,
        help="plant-parameters file to write, or to merge this axis into (default: in the run directory)",
    )  # fmt: skip
    common.add_runs(sp)
    common.add_loop_options(sp)
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from rig.jobs.identify import identify_session, summary_lines
    from rig.loop.cycle import StopReason

    cfg = common.load_config(args)
    print(f"gimbal-rig identify {args.axis} on the {cfg.source} rig")
    outcome = identify_session(
        common.session(args, cfg), args.axis, args.duration, args.amplitude_A, args.frequency_hz,
        plant_path=args.plant,
    )
    for line in summary_lines(outcome):
        print(line)
    print(f"wrote {outcome.plant_path}, {outcome.plot_path}; run directory {outcome.run_dir}")
    if outcome.loop.reason is StopReason.INTERRUPTED:
        return 130
    return 1 if outcome.loop.fault else 0
