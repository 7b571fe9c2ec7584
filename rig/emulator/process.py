"""``gimbal-rig emulate``: the emulator as its own process.

When ready it prints one JSON line on stdout with the endpoints, e.g.
``{"can": {"interface": "slcan", "channel": "/dev/pts/5"}, "gyro": "/dev/pts/6"}``,
then serves until SIGINT or SIGTERM and exits 0.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from types import FrameType

from rig.emulator.config import CanEndpoint, EmulatorConfig, TimeMode, Transport
from rig.emulator.emulator import Emulator

__all__ = ["main", "parse_args"]

#: Builds an EmulatorConfig from a rig file; set by the CLI layer (rig.config).
ConfigLoader = Callable[[Path], EmulatorConfig]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line of ``gimbal-rig emulate``."""
    p = argparse.ArgumentParser(prog="gimbal-rig emulate", description=__doc__)
    p.add_argument("--config", type=Path, help="rig file (TOML); default: the paper's gimbal")
    p.add_argument("--transport", choices=[t.value for t in Transport], default="virtual")
    p.add_argument(
        "--channel", help="CAN channel for virtual/socketcan (default vcan0 for socketcan)"
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", action="store_true", help="free-running gyro clock")
    mode.add_argument("--lockstep", action="store_true", help="one sample per SYNC (default)")
    p.add_argument(
        "--spin-us",
        type=float,
        default=450.0,
        help="real time: busy-wait before each deadline, µs (default 450; 0 = sleep only)",
    )
    return p.parse_args(argv)


def build_config(args: argparse.Namespace, load: ConfigLoader | None = None) -> EmulatorConfig:
    """The emulator configuration from the command line (and the rig file via ``load``)."""
    if args.config is not None:
        if load is None:
            raise SystemExit("gimbal-rig emulate: --config needs the rig-file loader (rig.config)")
        cfg = load(args.config)
    else:
        cfg = EmulatorConfig()
    transport = Transport(args.transport)
    can = cfg.can
    if transport is Transport.SOCKETCAN:
        can = CanEndpoint("socketcan", args.channel or "vcan0", can.bitrate)
    elif transport is Transport.VIRTUAL and args.channel:
        can = CanEndpoint("virtual", args.channel, can.bitrate)
    time_mode = TimeMode.REALTIME if args.realtime else cfg.time_mode
    if args.lockstep:
        time_mode = TimeMode.LOCKSTEP
    return replace(
        cfg, transport=transport, can=can, time_mode=time_mode, realtime_spin_s=args.spin_us * 1e-6
    )


def main(argv: Sequence[str] | None = None, load: ConfigLoader | None = None) -> int:
    """Run the emulator until SIGINT/SIGTERM; print the endpoints as one JSON line."""
    cfg = build_config(parse_args(argv), load)
    done = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        done.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with Emulator(cfg) as emu:
            line = {
                "can": emu.can_endpoint,
                "gyro": emu.gyro_port,
                "time_mode": cfg.time_mode.value,
                "sample_rate_Hz": cfg.sample_rate_Hz,
            }
            sys.stdout.write(json.dumps(line) + "\n")
            sys.stdout.flush()
            while not done.wait(0.2):
                if not emu.running:
                    sys.stderr.write(f"gimbal-rig emulate: loop stopped: {emu.error!r}\n")
                    return 1
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    return 0
