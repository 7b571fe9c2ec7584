"""CPU time of the STIM300 gyro path: decoding one 0x90 datagram, one parser feed.

Run: ``.venv/bin/python benchmarks/bench_stim300.py``. A combined drivers
benchmark imports :func:`measure_decode_us` and :func:`measure_feed_us`.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable

from drivers.stim300 import (
    AxisMapping,
    Stim300Gyro,
    Stim300Parser,
    decode_rate_datagram,
    encode_rate_datagram,
    open_serial_port,
)

DATAGRAM = encode_rate_datagram((123456, -654321, 6553600), status=0, counter=17, latency_us=500)


def _median_cpu_us(step: Callable[[], object], iterations: int, repeats: int) -> float:
    """Median over ``repeats`` of the CPU time per call, averaged over ``iterations``."""
    per_call = []
    for _ in range(repeats):
        t0 = time.process_time_ns()
        for _ in range(iterations):
            step()
        per_call.append((time.process_time_ns() - t0) / iterations / 1000.0)
    return statistics.median(per_call)


def measure_decode_us(iterations: int = 20000, repeats: int = 7) -> float:
    """Median CPU time (µs) of ``decode_rate_datagram`` on one 18-byte datagram."""
    return _median_cpu_us(lambda: decode_rate_datagram(DATAGRAM), iterations, repeats)


def measure_feed_us(iterations: int = 20000, repeats: int = 7) -> float:
    """Median CPU time (µs) of one ``Stim300Parser.feed`` of one whole datagram."""
    parser = Stim300Parser()
    feed = parser.feed
    result = _median_cpu_us(lambda: feed(DATAGRAM), iterations, repeats)
    if parser.samples != iterations * repeats:
        raise RuntimeError(f"parser accepted {parser.samples} of {iterations * repeats} datagrams")
    return result


def measure_pty_read_us(iterations: int = 2000, repeats: int = 5) -> float:
    """Median wall time (µs) of ``Stim300Gyro.read`` for a datagram already on a pty.

    Includes the system calls (``in_waiting``, ``read``) and the mapping to
    :class:`~drivers.roles.RateSample`; the write to the pty is not timed.
    """
    master, slave = os.openpty()
    port, _ = open_serial_port(os.ttyname(slave))
    gyro = Stim300Gyro(port, AxisMapping())
    try:
        per_call = []
        for _ in range(repeats):
            total_ns = 0
            for _ in range(iterations):
                os.write(master, DATAGRAM)
                while port.in_waiting < len(DATAGRAM):  # let it arrive (not timed)
                    pass
                t0 = time.perf_counter_ns()
                gyro.read(1.0)
                total_ns += time.perf_counter_ns() - t0
            per_call.append(total_ns / iterations / 1000.0)
        return statistics.median(per_call)
    finally:
        gyro.close()
        os.close(master)
        os.close(slave)


def main() -> None:
    print(f"stim300 decode_rate_datagram (one 0x90 datagram): {measure_decode_us():6.2f} µs CPU")
    print(f"stim300 Stim300Parser.feed (one 0x90 datagram):   {measure_feed_us():6.2f} µs CPU")
    print(f"stim300 Stim300Gyro.read on a pty (one datagram): {measure_pty_read_us():6.2f} µs wall")


if __name__ == "__main__":
    main()
