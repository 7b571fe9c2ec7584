"""``gimbal-rig emulate``: the emulator as its own process, for another process to reach.

With no ``--transport`` it serves SocketCAN where the kernel has it and the
channel exists (``vcan0``, or the rig file's ``[can] channel``), else a
serial-line CAN adapter (SLCAN) on a pseudo-terminal; the gyro is always a
pseudo-terminal. When ready it prints one JSON line on stdout with the
endpoints, e.g.
``{"can": {"interface": "slcan", "channel": "/dev/pts/5"}, "gyro": "/dev/pts/6"}``,
and says on stderr which rig-file settings reach them; then it serves until
SIGINT or SIGTERM and exits 0. A transport it cannot serve is one line on
stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import FrameType

import can
import numpy as np

from drivers.cia402 import socketcan_problem
from rig.argparsing import OneLineParser, finite_number
from rig.emulator.config import CanEndpoint, EmulatorConfig, TimeMode, Transport
from rig.emulator.emulator import Emulator
from rig.emulator.faults import parse_faults
from rig.realtime import apply_realtime, default_cpus

__all__ = ["EmulatorProcess", "build_config", "connect_lines", "main", "parse_args", "separate_emulator"]

#: Builds an EmulatorConfig from a rig file; set by the CLI layer (rig.config.rigfile).
ConfigLoader = Callable[[Path], EmulatorConfig]
#: Why a SocketCAN channel cannot be used here, or None (drivers.cia402.socketcan_problem).
SocketcanProbe = Callable[[str], str | None]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line of ``gimbal-rig emulate``."""
    p = OneLineParser(prog="gimbal-rig emulate", description=__doc__)
    p.add_argument("--config", type=Path, help="rig file (TOML); default: the paper's gimbal")
    p.add_argument(
        "--transport", choices=[t.value for t in Transport if t is not Transport.IN_PROCESS], default=None,
        help="slcan: a serial CAN adapter on a pseudo-terminal; socketcan: a SocketCAN channel; "
        "virtual: python-can's bus inside this process, unreachable from another; "
        "default: socketcan where the kernel has it and the channel exists, else slcan",
    )  # fmt: skip
    p.add_argument(
        "--channel",
        help="socketcan: the network interface (default: the rig file's [can] channel when its "
        "interface is socketcan, else vcan0); virtual: the bus name",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", action="store_true", help="free-running gyro clock")
    mode.add_argument("--lockstep", action="store_true", help="one sample per SYNC (default)")
    p.add_argument(
        "--spin-us",
        type=_spin_us,
        default=None,
        help="real time: busy-wait before each deadline, µs "
        f"(default {_SPIN_US_RT:g} with real-time priority, {_SPIN_US:g} without; 0 = sleep only)",
    )
    p.add_argument(
        "--rt-priority",
        type=int,
        default=50,
        help="real time: SCHED_FIFO priority when the system allows it (default 50; 0 = none)",
    )
    p.add_argument(
        "--cpu",
        type=int,
        default=None,
        help="real time: the CPU to pin the process to (default: the last one it may use)",
    )
    p.add_argument(
        "--timing-out",
        type=Path,
        default=None,
        help="real time: on exit, save the monotonic time of every datagram written (.npy)",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND[=VALUE]@WHEN",
        help="inject a fault (repeatable; added to the rig file's [emulator] faults), WHEN a gyro sample "
        "after the first SYNC or seconds with 's': gyro-corrupt=N, gyro-drop=N, gyro-stop, gyro-status=BYTE, "
        "bus-silence, adapter-loss, stall=SECONDS, drive-fault=az|el, emcy=az|el[:CODE]; e.g. gyro-stop@1.5s",
    )
    p.add_argument(
        "--events-out",
        type=Path,
        default=None,
        help="on exit, write what happened as JSON: the faults injected (sample, time), when both drives' "
        "currents were zero after the first, and the master heartbeats' times",
    )
    return p.parse_args(argv)


def _spin_us(text: str) -> float:
    value = finite_number(text, positive=False)
    if not 0.0 <= value <= 10_000.0:
        raise argparse.ArgumentTypeError(f"{text} µs: must be 0 to 10000")
    return value


#: Busy wait before a deadline. Under SCHED_FIFO a sleep wakes ~50 µs late
#: typically, ~200 µs at p99 on a virtual machine; 300 µs of spin covers that
#: and leaves the core free 40 % of the period (the pty's kernel worker and
#: the heartbeat threads need it: at 450 µs the kernel's real-time throttling
#: and starved pty delivery made it worse).
_SPIN_US_RT = 300.0
_SPIN_US = 450.0


def build_config(
    args: argparse.Namespace,
    load: ConfigLoader | None = None,
    probe: SocketcanProbe = socketcan_problem,
) -> tuple[EmulatorConfig, str]:
    """The emulator configuration from the command line (and the rig file via ``load``).

    Returns the configuration and, when no transport was asked for and
    SocketCAN cannot be used, why (``probe``'s answer), else "".
    """
    if args.config is not None:
        if load is None:
            raise SystemExit("gimbal-rig emulate: --config needs the rig-file loader (rig.config.rigfile)")
        cfg = load(args.config)
    else:
        cfg = EmulatorConfig()
    socketcan = args.channel or (cfg.can.channel if cfg.can.interface == "socketcan" else "vcan0")
    why_not_socketcan = ""
    if args.transport is not None:
        transport = Transport(args.transport)
    else:
        problem = probe(socketcan)
        transport = Transport.SLCAN if problem else Transport.SOCKETCAN
        why_not_socketcan = problem or ""
    if transport is Transport.SOCKETCAN:
        can_endpoint = CanEndpoint("socketcan", socketcan, cfg.can.bitrate)
    else:
        virtual = cfg.can.channel if cfg.can.interface == "virtual" else CanEndpoint().channel
        can_endpoint = CanEndpoint("virtual", args.channel or virtual, cfg.can.bitrate)
    time_mode = TimeMode.REALTIME if args.realtime else cfg.time_mode
    if args.lockstep:
        time_mode = TimeMode.LOCKSTEP
    spin_us = args.spin_us if args.spin_us is not None else _SPIN_US
    faults = cfg.faults + parse_faults(args.fault)
    cfg = replace(
        cfg,
        transport=transport,
        can=can_endpoint,
        time_mode=time_mode,
        realtime_spin_s=spin_us * 1e-6,
        faults=faults,
    )
    cfg.check_faults()
    return cfg, why_not_socketcan


def connect_lines(can_endpoint: dict[str, str], gyro_port: str, why_not_socketcan: str = "") -> list[str]:
    """What to tell a person about the endpoints: one or two lines for stderr."""
    interface, channel = can_endpoint["interface"], can_endpoint["channel"]
    if interface == "virtual":
        return [
            f"python-can virtual bus {channel!r}, reachable from this process only (another process "
            f"needs --transport slcan or socketcan); the gyro on {gyro_port}"
        ]
    kind = {"slcan": "SLCAN", "socketcan": "SocketCAN"}.get(interface, interface)
    note = f" ({why_not_socketcan})" if why_not_socketcan else ""
    return [
        f"serving the drives on {kind} {channel} and the gyro on {gyro_port}{note}; Ctrl-C stops",
        f'connect with the rig file\'s [can] interface = "{interface}", channel = "{channel}" '
        f'and [gyro] port = "{gyro_port}"',
    ]


def main(argv: Sequence[str] | None = None, load: ConfigLoader | None = None) -> int:
    """Run the emulator until SIGINT/SIGTERM; print the endpoints as one JSON line."""
    args = parse_args(argv)
    try:
        cfg, why_not_socketcan = build_config(args, load)
    except ValueError as exc:  # a bad rig file or --fault (ConfigError is a ValueError): one line
        sys.stderr.write(f"gimbal-rig emulate: {exc}\n")
        return 2
    if cfg.transport is Transport.SOCKETCAN:
        problem = socketcan_problem(cfg.can.channel)
        if problem is not None:
            sys.stderr.write(
                f"gimbal-rig emulate: cannot serve SocketCAN channel {cfg.can.channel!r}: {problem}; "
                "--transport slcan serves a pseudo-terminal instead\n"
            )
            return 2
    if cfg.time_mode is TimeMode.REALTIME:
        # Before the emulator starts its threads: they inherit policy and CPU.
        try:
            outcome = apply_realtime(
                args.rt_priority or None, args.cpu if args.cpu is not None else default_cpus()[1]
            )
        except ValueError as exc:  # a priority or CPU this system does not have
            sys.stderr.write(f"gimbal-rig emulate: --rt-priority/--cpu: {exc}\n")
            return 2
        sys.stderr.write(f"gimbal-rig emulate: {outcome.description}\n")
        if outcome.fifo_priority is not None and args.spin_us is None:
            cfg = replace(cfg, realtime_spin_s=_SPIN_US_RT * 1e-6)
        # A bridge thread holding the GIL delays the gyro clock by up to the
        # switch interval (5 ms by default) when it does not block first.
        sys.setswitchinterval(1e-4)
    try:
        emu = Emulator(cfg)
    except (can.CanError, OSError, ValueError) as exc:
        sys.stderr.write(f"gimbal-rig emulate: cannot serve the {cfg.transport.value} transport: {exc}\n")
        return 2
    done = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        done.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    if args.timing_out is not None:
        emu.gyro_times_s = []
    if args.events_out is not None:
        emu.heartbeat_times_s = []
    try:
        with emu:
            line = {
                "can": emu.can_endpoint,
                "gyro": emu.gyro_port,
                "time_mode": cfg.time_mode.value,
                "sample_rate_Hz": cfg.sample_rate_Hz,
                "gyro_rate_Hz": 1.0 / cfg.gyro_period_s,
            }
            sys.stdout.write(json.dumps(line) + "\n")
            sys.stdout.flush()
            for text in connect_lines(emu.can_endpoint, emu.gyro_port, why_not_socketcan):
                sys.stderr.write(f"gimbal-rig emulate: {text}\n")
            sys.stderr.flush()
            while not done.wait(0.2):
                if not emu.running:
                    sys.stderr.write(f"gimbal-rig emulate: loop stopped: {emu.error!r}\n")
                    return 1
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if args.timing_out is not None and emu.gyro_times_s is not None:
            np.save(args.timing_out, np.asarray(emu.gyro_times_s))
        if args.events_out is not None:
            _write_events(args.events_out, emu)
    return 0


def _write_events(path: Path, emu: Emulator) -> None:
    """What happened, as JSON (``--events-out``): monotonic times, comparable with the master's on one machine."""
    first = emu.fault_log[0]["time_s"] if emu.fault_log else None
    zero = emu.torque_zero_at_s
    doc = {
        "faults": emu.fault_log,
        "torque_zero_at_s": zero,
        "torque_zero_after_fault_s": zero - first if zero is not None and isinstance(first, float) else None,
        "heartbeat_times_s": emu.heartbeat_times_s or [],
        "overruns": emu.overruns,
        "error": repr(emu.error) if emu.error is not None else None,
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc) + "\n")
    tmp.replace(path)


@dataclass
class EmulatorProcess:
    """A ``gimbal-rig emulate`` process and its endpoints (see :func:`separate_emulator`).

    Attributes
    ----------
    process : the child
    can : the CAN endpoint it printed (``{"interface": "slcan", "channel": "/dev/pts/N"}``)
    gyro_port : the gyro's pty
    realtime : the real-time line it wrote on stderr (policy, CPU), if any
    """

    process: subprocess.Popen[str]
    can: dict[str, str]
    gyro_port: str
    realtime: str = ""
    #: what it wrote on stderr since (read by a thread: a full pipe would stall the emulator)
    stderr_lines: list[str] = field(default_factory=list)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT, wait for the exit (kill after ``timeout_s``); the exit status."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout_s)
        return self.process.returncode


@contextlib.contextmanager
def separate_emulator(args: Sequence[str], cwd: Path | None = None) -> Iterator[EmulatorProcess]:
    """Start ``gimbal-rig emulate ARGS`` with this interpreter, wait for its endpoints, stop it at the end.

    Raises
    ------
    RuntimeError
        The emulator exited before it printed its endpoints (its stderr in the message).
    """
    cmd = [sys.executable, "-m", "rig.cli.main", "emulate", *args]
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    emu: EmulatorProcess | None = None
    try:
        assert proc.stdout is not None and proc.stderr is not None
        line = proc.stdout.readline()
        if not line:
            proc.wait(10)
            raise RuntimeError(f"gimbal-rig emulate exited with {proc.returncode}: {proc.stderr.read().strip()}")
        info = json.loads(line)
        realtime = proc.stderr.readline().strip() if "--realtime" in args else ""
        emu = EmulatorProcess(proc, info["can"], info["gyro"], realtime.removeprefix("gimbal-rig emulate: "))
        stderr, lines = proc.stderr, emu.stderr_lines
        threading.Thread(target=lambda: lines.extend(stderr), name="emulator-stderr", daemon=True).start()
        yield emu
    finally:
        if emu is not None:
            emu.stop()
        elif proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if proc.stdout is not None:
            proc.stdout.close()
