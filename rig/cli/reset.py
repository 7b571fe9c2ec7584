"""``gimbal-rig reset``: show each drive's error history; reset a drive in fault when asked.

Nothing is reset without the operator's explicit yes: ``--yes``, or the
answer to a question asked at a terminal. Without either, the history is
shown and nothing changed. Exit status 0 when no drive is in fault at the
end, 1 when one is (or could not be read, or was not reset), 2 for bad input.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

from rig.cli import common

if TYPE_CHECKING:
    from rig.jobs.reset import DriveErrors


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser(
        "reset",
        help="each drive's error history (statusword, 0x603F, 0x1003); a fault reset of a drive in fault "
        "only when asked (--yes, or a question at a terminal), never on its own",
    )
    common.add_config(sp)
    sp.add_argument(
        "--yes", action="store_true",
        help="reset every drive in fault (and, with --clear-history, empty each history) without asking",
    )  # fmt: skip
    sp.add_argument(
        "--clear-history", action="store_true",
        help="with the reset, empty the drive's error history 0x1003 (write 0 to sub 0)",
    )  # fmt: skip
    sp.set_defaults(handler=main)


def _ask(question: str) -> bool:
    """A yes/no question at the terminal; anything but y/yes is no."""
    try:
        answer = input(f"{question} [y/N] ")
    except EOFError:
        return False
    return answer.strip().lower() in ("y", "yes")


def main(args: argparse.Namespace) -> int:
    from rig.jobs.reset import ResetReport, candidates, inspect_and_reset, report_lines

    cfg = common.load_config(args)
    interactive = sys.stdin.isatty()
    declined: list[str] = []

    def decide(drives: list[DriveErrors]) -> Sequence[str]:
        # runs with the rig open: show what is there, then the operator decides
        for line in report_lines(ResetReport("", drives), after=False):
            print(line)
        todo = candidates(drives, args.clear_history)
        if not todo:
            return []
        what = "fault reset" + (" and error history cleared" if args.clear_history else "")
        if args.yes:
            return [d.axis for d in todo]
        if not interactive:
            declined.extend(d.name for d in todo)
            return []
        chosen = []
        for d in todo:
            state = d.before.state.value if d.before is not None else "?"
            if _ask(f"{what} for {d.name}, now {state}?"):
                chosen.append(d.axis)
            else:
                declined.append(d.name)
        return chosen

    report = inspect_and_reset(cfg, decide, args.clear_history)
    for line in report_lines(report, before=False):
        print(line)
    if declined:
        how = "answer yes" if interactive else "pass --yes (or run it at a terminal to be asked)"
        print(f"not reset: {', '.join(declined)}; to reset, {how}")
    print(f"drives on {report.where}: " + ("none in fault" if report.ok else "NOT all ready"))
    return 0 if report.ok else 1
