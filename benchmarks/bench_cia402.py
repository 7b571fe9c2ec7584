"""Median CPU time of one cyclic send (two RPDO1 and one SYNC) on the virtual bus.

Run: ``.venv/bin/python benchmarks/bench_cia402.py``. The drives are put in
"operation enabled" directly (no peer); a second bus on the channel is drained
between batches so that its queue stays short, as a receiver would.
"""

from __future__ import annotations

import statistics
import time

import can

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair, TorqueScaling


def measure_cyclic_send_us(iterations: int = 20000, with_receiver: bool = True) -> float:
    """Median CPU time [µs] of ``CurrentAmplifierPair.send_currents`` on a virtual bus."""
    channel = "bench-cia402"
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    drain = (
        can.Bus(interface="virtual", channel=channel, ignore_config=True)
        if with_receiver
        else None
    )
    config = AmplifierConfig(tpdo_timeout_s=0.0)
    pair = CurrentAmplifierPair(bus, config)
    scaling = TorqueScaling.from_drive(
        K_a=2.0, K_t=2.18, rated_current_mA=5000, rated_torque_mNm=10900,
        max_current_permille=2000, max_torque_permille=2000,
    )
    for drive in (pair.az, pair.el):  # as enable() leaves them, without a peer
        drive.scaling = scaling
        drive._block = None
    samples = []
    clock = time.thread_time_ns
    try:
        for i in range(iterations):
            current_A = (i % 200 - 100) * 0.01
            t0 = clock()
            pair.send_currents(current_A, -current_A)
            samples.append(clock() - t0)
            if drain is not None and i % 64 == 0:
                while drain.recv(0) is not None:
                    pass
    finally:
        pair.close()
        if drain is not None:
            drain.shutdown()
        bus.shutdown()
    return statistics.median(samples) / 1000.0


def main() -> None:
    alone = measure_cyclic_send_us(with_receiver=False)
    drained = measure_cyclic_send_us(with_receiver=True)
    print(f"cia402 cyclic send (2 RPDO + SYNC), median CPU time: {alone:.1f} us alone, "
          f"{drained:.1f} us with a receiver (target <= 25 us)")


if __name__ == "__main__":
    main()
