"""``gimbal-rig check-polarity``: does each axis' motor turn the gimbal the way its gyro channel says?"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

from rig.cli import common

if TYPE_CHECKING:
    from rig.config.rigfile import RigConfig
    from rig.session.session import Session


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser(
        "check-polarity",
        help="open loop, a small current doublet per axis: each motor must move its own gyro channel, "
        "positive (catches a reversed motor and swapped axes before a loop is closed)",
    )
    common.add_config(sp)
    common.add_runs(sp)
    add_pulse_options(sp)
    sp.add_argument("--json", action="store_true", help="print the verdicts as JSON")
    common.add_loop_options(sp)
    sp.set_defaults(handler=main)


def add_pulse_options(sp: argparse.ArgumentParser) -> None:
    """The doublet's current and length (also on ``run`` and ``accept`` with ``--check-polarity``)."""
    sp.add_argument(
        "--polarity-current", type=common.positive, default=None, metavar="A",
        help="the polarity check's current, A (default 5 %% of [rig.limits] current_limit_A)",
    )  # fmt: skip
    sp.add_argument(
        "--polarity-pulse", type=common.seconds, default=None, metavar="S",
        help="each half of its doublet, s (default 0.02)",
    )  # fmt: skip


def add_require_option(sp: argparse.ArgumentParser) -> None:
    """``--check-polarity``: the polarity check first, and nothing closed-loop unless it passes."""
    sp.add_argument(
        "--check-polarity", action="store_true",
        help="run the polarity check first (gimbal-rig check-polarity) and stop, exit 1, if an axis fails it",
    )  # fmt: skip
    add_pulse_options(sp)


def check_pulse_options(args: argparse.Namespace, cfg: RigConfig) -> None:
    """Refuse an unusable ``--polarity-current`` / ``--polarity-pulse`` before anything runs (ConfigError)."""
    from rig.jobs.polarity import DEFAULT_PULSE_S, polarity_plan

    polarity_plan(cfg, args.polarity_current, args.polarity_pulse if args.polarity_pulse is not None else DEFAULT_PULSE_S)


def run_check(args: argparse.Namespace, session: Session, prog: str, as_json: bool = False) -> bool:
    """Run the polarity check on ``session``; print its lines (or JSON); True if every axis is ok.

    Raises
    ------
    ConfigError
        an unusable current or pulse (one line, before anything runs)
    """
    from rig.jobs.polarity import DEFAULT_PULSE_S, check_polarity

    pulse_s = args.polarity_pulse if args.polarity_pulse is not None else DEFAULT_PULSE_S
    outcome = check_polarity(session, args.polarity_current, pulse_s)
    if as_json:
        print(json.dumps({"ok": outcome.ok, "run_dir": str(outcome.run_dir), "axes": [v.document() for v in outcome.verdicts]}, indent=2))
    else:
        for line in outcome.lines():
            print(line)
        print(f"polarity: {'ok' if outcome.ok else 'NOT ok'} (run directory {outcome.run_dir})")
    if not outcome.ok:
        failed = next((v.detail for v in outcome.verdicts if not v.ok), "the loop stopped before the check ended")
        print(f"{prog}: polarity check failed: {failed}", file=sys.stderr)
    return outcome.ok


def main(args: argparse.Namespace) -> int:
    cfg = common.load_config(args)
    check_pulse_options(args, cfg)
    session = common.session(args, cfg, status=False)
    return 0 if run_check(args, session, "gimbal-rig check-polarity", args.json) else 1
