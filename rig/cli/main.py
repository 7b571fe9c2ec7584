"""The ``gimbal-rig`` command line: one module per command in this package.

Each command module has ``register(subparsers)`` (its options) and
``main(args) -> int`` (the work, through :mod:`rig.jobs`). Here: the parser,
logging, and the one place that turns a rig, driver or controller error into
one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

from rig.argparsing import OneLineParser
from rig.cli import accept, demo, design, export, identify, init, polarity, report, reset, run, scan

if TYPE_CHECKING:
    from rig.emulator.config import EmulatorConfig

COMMANDS = (init, scan, polarity, reset, design, export, run, identify, accept, demo, report)


def _version() -> str:
    try:
        return metadata.version("gimbal-rig")
    except metadata.PackageNotFoundError:
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="gimbal-rig",
        description="Bench, HIL and acceptance software for a two-axis gimbal (robust LQG/LTR loop).",
    )
    p.add_argument("--version", action="version", version=f"gimbal-rig {_version()}")
    p.add_argument(
        "-v", "--verbose", action="count", default=0,
        help="log to the terminal too: -v informational messages, -vv debugging (each run's session.log has them always)",
    )  # fmt: skip
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.register(sub)
    sub.add_parser("emulate", help="the plant emulator as its own process (gimbal-rig emulate --help)", add_help=False)
    return p


def configure_logging(verbosity: int) -> None:
    """Log records on stderr: warnings and errors, more with -v / -vv."""
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    handler = logging.StreamHandler(sys.stderr)
    handler.setLevel(level)
    handler.setFormatter(logging.Formatter("gimbal-rig: %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [h for h in root.handlers if not getattr(h, "_gimbal_rig", False)]
    handler._gimbal_rig = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(min(level, logging.WARNING))


def _load_emulator_config(path: Path) -> EmulatorConfig:
    # Only with --config: the rig file's schema imports the design library
    # (python-control), which the emulator itself never needs.
    from rig.config.emulator import emulator_config
    from rig.config.rigfile import load_config

    return emulator_config(load_config(path))


def _emulate(argv: list[str]) -> int:
    from rig.emulator.process import main as emulate_main
    from rig.errors import RIG_ERRORS

    try:
        return emulate_main(argv, _load_emulator_config)
    except RIG_ERRORS as exc:
        print(f"gimbal-rig emulate: {exc}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["emulate"]:
        return _emulate(argv[1:])
    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    from rig.errors import RIG_ERRORS

    try:
        code: int = args.handler(args)
        return code
    except RIG_ERRORS as exc:
        print(f"gimbal-rig {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gimbal-rig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
