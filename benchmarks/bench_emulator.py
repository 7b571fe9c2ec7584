"""Emulator benchmark: lockstep cost per sample, whole-loop lockstep speed,
real-time datagram interval error.

1. Lockstep, the emulator alone: its handling of one cycle on the in-process
   link (two RPDO1 frames, SYNC with TPDO when due, housekeeping, one plant
   step, one datagram into the in-process serial line), the frames handed to
   its handler as the master's ``send`` does, so that only the emulator's own
   work is timed. Target: <= 30 µs per sample.
2. Lockstep, the whole loop: ``rig.loop.cycle.ControlLoop`` with the designed
   controller, the real drivers and the emulator on its in-process link, as
   ``gimbal-rig run`` opens it (``rig.session.hardware.open_rig``): simulated seconds
   per wall second at 2 kHz (:func:`measure_lockstep_speed`; the wall time
   includes the drives' bring-up). Target: >= 10x real time.
3. Real time at 2 kHz: the emulator free-runs as its own process
   (``python -m rig.emulator --realtime``: SCHED_FIFO when allowed, pinned to
   the last CPU); the error of each interval from 500 µs is reported as
   p50 / p99 / max at both ends: the emulator's own write times (its clock)
   and a reader on the gyro pty that stamps every read (SCHED_FIFO, first
   CPU; it adds the pty's kernel worker and its own wake-up, and datagrams
   that arrive together share one stamp). Target: p99 <= 100 µs.

Each lockstep figure is the median of ``--runs`` runs.

    python benchmarks/bench_emulator.py [--samples N] [--loop-seconds S] [--runs R] [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from functools import cache
from pathlib import Path

import can
import control as ct
import numpy as np

from controller.design import run_design
from controller.runtime import RuntimeController
from drivers.cia402.codec import MODE_CST, RPDO1_COB_BASE, SYNC_COB_ID, DriveState, encode_rpdo1
from rig.config.rigfile import DEFAULT
from rig.emulator.config import EmulatorConfig, TimeMode, Transport
from rig.emulator.emulator import Emulator
from rig.loop.cycle import ControlLoop, StopReason
from rig.realtime import apply_realtime, default_cpus
from rig.session.hardware import open_rig
from rig.session.session import loop_settings


def _drain(path: str, stop: threading.Event, stamps: list[float] | None) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_NOCTTY)
    try:
        buf = 0
        while not stop.is_set():
            r, _, _ = select.select([fd], [], [], 0.05)
            if r:
                data = os.read(fd, 4096)
                if stamps is not None:
                    now = time.monotonic()
                    buf += len(data)
                    while buf >= 18:
                        stamps.append(now)
                        buf -= 18
    finally:
        os.close(fd)


def lockstep(samples: int) -> float:
    """Seconds of emulator work per lockstep sample, on the in-process link."""
    cfg = EmulatorConfig(transport=Transport.IN_PROCESS)
    emu = Emulator(cfg)
    assert emu.link is not None
    port = emu.link.serial
    for d in (emu.az, emu.el):  # enabled in CST, operational, as after the master's bring-up
        d.boot()
        d.node.nmt.state = "OPERATIONAL"
        d._mode = MODE_CST
        d.state = DriveState.OPERATION_ENABLED
    msgs = [
        can.Message(
            arbitration_id=RPDO1_COB_BASE + 1, data=encode_rpdo1(0x0F, 300), is_extended_id=False
        ),
        can.Message(
            arbitration_id=RPDO1_COB_BASE + 2, data=encode_rpdo1(0x0F, -300), is_extended_id=False
        ),
        can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False),
    ]
    handle = emu._serve  # what the link's master end calls inside send()
    t0 = time.perf_counter()
    for _ in range(samples):
        for m in msgs:
            handle(m)
        if port.in_waiting > 2048:  # the reader's work is not the emulator's: drop in bulk
            port.reset_input_buffer()
    per_sample = (time.perf_counter() - t0) / samples
    assert emu.gyro.sent == samples, (emu.gyro.sent, emu.gyro.dropped_overflow)
    assert emu.error is None, emu.error
    emu.stop()
    emu.link.master.shutdown()  # the master end is the drivers' to shut (none here)
    return per_sample


@cache
def _designed() -> ct.StateSpace:
    """The default rig's discrete controller (designed once per process)."""
    return run_design(DEFAULT.design_spec()).discrete


def measure_lockstep_speed(seconds: float) -> float:
    """Whole-loop lockstep speed: simulated seconds per wall second.

    The default rig (2 kHz) with its designed controller on the built-in
    emulator in lockstep, opened as ``gimbal-rig run`` opens it; the wall time
    is the loop's (bring-up of the drives included).

    Parameters
    ----------
    seconds : simulated duration of the run
    """
    cfg = DEFAULT
    k, lim = _designed(), cfg.rig.limits
    controller = RuntimeController(
        k.A, k.B, k.C, k.D, cfg.rig.sample_time_s, lim.current_limit_A, lim.slew_limit_A_per_s
    )
    with open_rig(cfg, TimeMode.LOCKSTEP) as hw:
        loop = ControlLoop(hw.gyro, hw.amplifiers, controller, loop_settings(cfg))
        hw.gyro.discard_input()
        result = loop.run(seconds)
    if result.reason is not StopReason.COMPLETED:
        raise RuntimeError(f"lockstep loop stopped early: {result.reason.value}: {result.detail}")
    return result.samples * cfg.rig.sample_time_s / result.wall_time_s


def realtime(seconds: float) -> tuple[np.ndarray, np.ndarray, int, str, str]:
    """Interval errors of the emulator running as its own process, at both ends.

    The emulator (SCHED_FIFO, pinned to the last CPU) saves the time of each
    datagram write (``--timing-out``); the reader here, at SCHED_FIFO on the
    first CPU as the loop would be, stamps each read. Returns the absolute
    interval errors at the writer and at the reader, the datagrams read, and
    both sides' real-time lines.
    """
    loop_cpu, emu_cpu = default_cpus()
    with tempfile.TemporaryDirectory() as d:
        timing = Path(d) / "writes.npy"
        proc = subprocess.Popen(
            [sys.executable, "-m", "rig.emulator", "--realtime", "--transport", "virtual", "--channel", "bench-realtime",
             "--cpu", str(emu_cpu), "--timing-out", str(timing)],
            cwd=Path(__file__).resolve().parents[1],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        try:
            assert proc.stdout is not None and proc.stderr is not None
            info = json.loads(proc.stdout.readline())
            emu_rt = proc.stderr.readline().strip().removeprefix("gimbal-rig emulate: ")
            stamps: list[float] = []
            reader_rt: list[str] = []
            stop = threading.Event()

            def read() -> None:
                reader_rt.append(apply_realtime(50, loop_cpu).description)
                _drain(info["gyro"], stop, stamps)

            reader = threading.Thread(target=read, daemon=True)
            reader.start()
            time.sleep(seconds)
            stop.set()
            reader.join()
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(5)
        writes = np.load(timing)
    T = 1.0 / info["sample_rate_Hz"]
    at_reader = np.abs(np.diff(np.asarray(stamps[10:])) - T)
    at_writer = np.abs(np.diff(writes[10:]) - T)
    return at_writer, at_reader, len(stamps), emu_rt, reader_rt[0]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--samples", type=int, default=20000, help="lockstep samples (emulator alone)")
    p.add_argument("--loop-seconds", type=float, default=20.0, help="simulated seconds (whole loop)")
    p.add_argument("--runs", type=int, default=3, help="runs per lockstep figure (median)")
    p.add_argument("--seconds", type=float, default=30.0, help="real-time duration")
    a = p.parse_args()
    costs = [lockstep(a.samples) for _ in range(a.runs)]
    print(
        f"lockstep, emulator alone: median {statistics.median(costs) * 1e6:.1f} µs per sample "
        f"(model + datagram + CAN; runs: {', '.join(f'{c * 1e6:.1f}' for c in costs)}), "
        "target <= 30 µs"
    )
    speeds = [measure_lockstep_speed(a.loop_seconds) for _ in range(a.runs)]
    per_sample_us = DEFAULT.rig.sample_time_s / statistics.median(speeds) * 1e6
    print(
        f"lockstep, whole loop at 2 kHz over {a.loop_seconds:g} s: median "
        f"{statistics.median(speeds):.1f}x real time ({per_sample_us:.1f} µs per sample; runs: "
        f"{', '.join(f'{s:.1f}x' for s in speeds)}), target >= 10x"
    )
    if a.seconds <= 0:
        return
    at_writer, at_reader, n, emu_rt, reader_rt = realtime(a.seconds)
    for where, err in (("written by the emulator", at_writer), ("read by the reader", at_reader)):
        p50, p99 = np.percentile(err, [50, 99]) * 1e6
        print(
            f"real time 2 kHz, {a.seconds:g} s, {n} datagrams read ({n / a.seconds:.1f}/s), interval "
            f"error {where}: p50 {p50:.1f} µs, p99 {p99:.1f} µs, max {err.max() * 1e6:.1f} µs"
            " (target p99 <= 100 µs)"
        )
    print(f"    emulator: {emu_rt}; reader: {reader_rt}")

if __name__ == "__main__":
    main()
