"""``gimbal-rig scan``: the bench bring-up check a technician runs first."""

from __future__ import annotations

import argparse
import json
import sys

from rig.cli import common

#: The reference of ``--current-check`` without a value [A].
DEFAULT_CHECK_A = 0.2


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser(
        "scan",
        help="the nodes on the bus, what each drive is and says, and whether each axis can be "
        "configured for the rig's cycle",
    )
    common.add_config(sp)
    sp.add_argument("--json", action="store_true", help="print the report as JSON")
    sp.add_argument(
        "--current-check", type=float, nargs="?", const=DEFAULT_CHECK_A, default=None, metavar="A",
        help="enable each axis in turn, command this current reference (default "
        f"{DEFAULT_CHECK_A} A) and read the actual current back",
    )  # fmt: skip
    sp.add_argument("--listen", type=common.seconds, default=0.3, help="seconds to wait for answers (default 0.3)")
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from rig.jobs.scan import report_json, report_lines, scan_rig

    cfg = common.load_config(args)
    limit = cfg.rig.limits.current_limit_A
    if args.current_check is not None and not 0.0 < args.current_check <= limit:
        print(
            f"gimbal-rig scan: --current-check {args.current_check} A must be > 0 and <= the rig's "
            f"[rig.limits] current_limit_A = {limit} A",
            file=sys.stderr,
        )
        return 2
    report, where = scan_rig(cfg, args.current_check, args.listen)
    if args.json:
        print(json.dumps(report_json(report, where), indent=2))
    else:
        for line in report_lines(report, where):
            print(line)
    return 0 if report.ok else 1
