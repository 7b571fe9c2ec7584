"""Issue 3's figure: decoding one gyro datagram plus one cyclic send (two
RPDOs and SYNC) on the virtual bus, median CPU time; target <= 30 µs together.

    .venv/bin/python benchmarks/bench_drivers.py [--repeats N]

Both parts are measured in this run, several times, and the medians are
printed with their sum.
"""

from __future__ import annotations

import argparse
import statistics

from bench_cia402 import measure_cyclic_send_us
from bench_stim300 import measure_decode_us

TARGET_US = 30.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    decode = [measure_decode_us() for _ in range(args.repeats)]
    send_alone = [measure_cyclic_send_us(with_receiver=False) for _ in range(args.repeats)]
    send_rx = [measure_cyclic_send_us(with_receiver=True) for _ in range(args.repeats)]
    d, s0, s1 = statistics.median(decode), statistics.median(send_alone), statistics.median(send_rx)
    print(f"decode one 0x90 datagram:               median {d:6.2f} µs CPU  (of {args.repeats} runs)")
    print(f"cyclic send, no other node on the bus:  median {s0:6.2f} µs CPU")
    print(f"cyclic send, a receiver on the bus:     median {s1:6.2f} µs CPU  (python-can copies each frame to it)")
    print(f"decode + send (with receiver):          {d + s1:6.2f} µs  target <= {TARGET_US:g} µs: "
          f"{'met' if d + s1 <= TARGET_US else 'NOT met'}")


if __name__ == "__main__":
    main()
