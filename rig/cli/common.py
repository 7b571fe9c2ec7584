"""What the commands share: options, the session from the options, progress lines.

Nothing heavy is imported at module level: ``gimbal-rig --help`` must not
load python-control or scipy.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rig.config.rigfile import RigConfig
    from rig.emulator.config import TimeMode
    from rig.session.session import Session

DEFAULT_RUNS = Path("runs")


def progress(message: str) -> None:
    """One progress line on stderr (stdout keeps the results)."""
    print(f"  .. {message}", file=sys.stderr, flush=True)


def seconds(text: str) -> float:
    """An argparse type: a finite duration > 0, in seconds."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text} s: must be a finite number of seconds > 0")
    return value


def positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    from rig.argparsing import finite_number

    return finite_number(text)


def add_config(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--config", type=Path, default=None, help="rig file (TOML); default: built-in rig")


def add_runs(sp: argparse.ArgumentParser) -> None:
    sp.add_argument(
        "--runs", type=Path, default=DEFAULT_RUNS,
        help=f"where run directories go, one per run (default: {DEFAULT_RUNS})",
    )  # fmt: skip


def add_loop_options(sp: argparse.ArgumentParser) -> None:
    mode = sp.add_mutually_exclusive_group()
    mode.add_argument("--realtime", action="store_true", help="built-in emulator free-runs on its clock")
    mode.add_argument("--lockstep", action="store_true", help="built-in emulator advances one sample per SYNC")
    sp.add_argument(
        "--rt-priority", type=int, default=None, metavar="N",
        help="run the loop at SCHED_FIFO priority N when the system allows it (default 50 on a rig with "
        "hardware or a separate emulator; pins to --cpu, default the first CPU)",
    )  # fmt: skip
    sp.add_argument("--no-rt", action="store_true", help="no real-time priority, CPU pinning or memory locking")
    sp.add_argument(
        "--cpu", type=int, default=None, metavar="N",
        help="pin the loop to CPU N (a separate emulator takes the last CPU by default)",
    )  # fmt: skip


def add_plant(sp: argparse.ArgumentParser, help: str) -> None:
    """``--plant plant-parameters.json`` (from identify): its axes' J and B_v override the rig file's."""
    sp.add_argument("--plant", type=Path, default=None, help=help)


def with_plant(args: argparse.Namespace, cfg: RigConfig) -> RigConfig:
    """``cfg`` with the plant parameters of ``--plant``, if given."""
    if args.plant is None:
        return cfg
    from rig.config.plant_file import with_plant_parameters

    return with_plant_parameters(cfg, args.plant)


def load_config(args: argparse.Namespace) -> RigConfig:
    from rig.config.rigfile import load_config as load

    return load(args.config)


def time_mode(args: argparse.Namespace) -> TimeMode | None:
    from rig.emulator.config import TimeMode

    if getattr(args, "realtime", False):
        return TimeMode.REALTIME
    return TimeMode.LOCKSTEP if getattr(args, "lockstep", False) else None


def session(args: argparse.Namespace, cfg: RigConfig, status: bool = True) -> Session:
    """The session the command's options describe (real-time policy, output root, status line).

    Raises
    ------
    ConfigError
        A real-time priority or CPU the system does not have.
    RigInUseError
        Another session holds the rig.
    """
    import os

    from rig.errors import ConfigError
    from rig.session.session import RealtimePolicy, Session

    priority, cpu = getattr(args, "rt_priority", None), getattr(args, "cpu", None)
    if priority is not None:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not (priority == 0 or lo <= priority <= hi):
            raise ConfigError(f"--rt-priority {priority}: must be 0 (none) or {lo}..{hi}")
    if cpu is not None and cpu not in os.sched_getaffinity(0):
        raise ConfigError(f"--cpu {cpu}: this process may run on CPUs {sorted(os.sched_getaffinity(0))}")
    requested = False if getattr(args, "no_rt", False) else None
    policy = RealtimePolicy.for_rig(cfg, requested, priority, cpu)
    from rig.session.lock import check_rig_free

    check_rig_free(cfg)  # before a design or a run directory; the session locks the rig when it opens it
    return Session(cfg, args.runs, time_mode(args), policy, sys.stderr if status else None, progress)
