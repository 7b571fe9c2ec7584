"""Emulator benchmark: lockstep cost per sample, real-time datagram interval error.

1. Lockstep: the emulator's handling of one cycle (two RPDO1 frames, SYNC with
   TPDO when due, one plant step, one datagram written to the pty), called on the
   emulator object directly so that only the emulator's own work is timed; a
   reader thread drains the pty. Target: <= 30 µs per sample.
2. Real time at 2 kHz: the emulator free-runs as its own process
   (``python -m rig.emulator --realtime``); a reader on the gyro pty
   timestamps every datagram on arrival; the error of each interval from 500 µs
   is reported as p50 / p99 / max. Target: p99 <= 100 µs.

    python benchmarks/bench_emulator.py [--samples N] [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

from drivers.cia402.codec import MODE_CST, RPDO1_COB_BASE, SYNC_COB_ID, DriveState, encode_rpdo1
from rig.emulator.config import CanEndpoint, EmulatorConfig
from rig.emulator.emulator import Emulator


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
    cfg = EmulatorConfig(can=CanEndpoint(channel="bench-lockstep"))
    emu = Emulator(cfg)
    stop = threading.Event()
    reader = threading.Thread(target=_drain, args=(emu.gyro_port, stop, None), daemon=True)
    reader.start()
    time.sleep(0.05)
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
    process = emu.process_message
    t0 = time.perf_counter()
    for _ in range(samples):
        for m in msgs:
            process(m)
    per_sample = (time.perf_counter() - t0) / samples
    assert emu.gyro.sent == samples, (emu.gyro.sent, emu.gyro.dropped_overflow)
    stop.set()
    reader.join()
    emu.stop()
    return per_sample


def realtime(seconds: float) -> tuple[np.ndarray, int]:
    """Arrival-time interval errors of the emulator running as its own process."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.emulator", "--realtime", "--channel", "bench-realtime"],
        cwd=Path(__file__).resolve().parents[1],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        info = json.loads(proc.stdout.readline())
        stamps: list[float] = []
        stop = threading.Event()
        reader = threading.Thread(target=_drain, args=(info["gyro"], stop, stamps), daemon=True)
        reader.start()
        time.sleep(seconds)
        stop.set()
        reader.join()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(5)
    T = 1.0 / info["sample_rate_Hz"]
    intervals = np.diff(np.asarray(stamps[10:]))
    return np.abs(intervals - T), len(stamps)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--samples", type=int, default=20000, help="lockstep samples")
    p.add_argument("--seconds", type=float, default=30.0, help="real-time duration")
    a = p.parse_args()
    cost = lockstep(a.samples)
    print(f"lockstep: {cost * 1e6:.1f} µs per sample (model + datagram + CAN), target <= 30 µs")
    err, n = realtime(a.seconds)
    p50, p99 = np.percentile(err, [50, 99]) * 1e6
    print(
        f"real time 2 kHz, {a.seconds:g} s, {n} datagrams ({n / a.seconds:.1f}/s), interval "
        f"error at the reader: p50 {p50:.1f} µs, p99 {p99:.1f} µs, max {err.max() * 1e6:.1f} µs"
        " (target p99 <= 100 µs)"
    )


if __name__ == "__main__":
    main()
