"""The floor: the least a Python client can do for the loop's cycle on the same wire.

A minimal client written for this comparison only, sharing no code with the
project (no drivers, no python-can, no numpy on the cycle): it opens the
emulator's SLCAN pseudo-terminal and gyro pseudo-terminal with ``os.open``,
starts the drives with one NMT frame (so that they send their TPDOs as they
do for the project), and then, for every gyro datagram:

1. raw ``os.read`` of the gyro pty (blocked in ``select`` until shortly
   before the next datagram is due, then polled, as the project's loop does);
2. the CRC-32/MPEG-2 of the datagram checked (``binascii.crc32`` on the
   bit-mirrored bytes: the fastest check Python has);
3. a fixed gain from the two rates to two target torques;
4. both RPDO1 frames and the SYNC as LAWICEL text from precomputed tables,
   the master heartbeat every ``heartbeat_every`` cycles, in one ``os.write``;
5. what the adapter sent back (acknowledgements, TPDOs) read and dropped.

It runs at SCHED_FIFO, pinned to a CPU, with its memory locked, as the
project's loop does. Per sample it keeps the time the datagram was decoded
(datagrams read together share the first one's, as the project's samples
do), the time the frames were written and the datagram counter, and saves them
(``--out FILE.npz``: ``t_decoded_s``, ``t_sent_s``, ``counter``, and the
missed samples counted from counter gaps).

    python benchmarks/loop_floor.py --slcan /dev/pts/N --gyro /dev/pts/M --rate 2000 \
        --seconds 60 --cpu 0 --rt-priority 50 --out floor.npz
"""

from __future__ import annotations

import argparse
import binascii
import ctypes
import ctypes.util
import os
import select
import sys
import time
import tty
from array import array

_MIRROR = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))
_DATAGRAM = 18
_ID = 0x90
_RAD_S_PER_RAW = 3.141592653589793 / 180.0 / 16384.0
_GAIN_UNITS_PER_RAD_S = -200.0  # a fixed gain: units of 0x6071 per rad/s of rate
_LIMIT = 1000  # |target torque| clamp, units of 0x6071
_SPIN_S = 100e-6  # poll this long before and after a sample is due (the project's loop does)


def _torque_text_table() -> list[bytes]:
    """``table[t + _LIMIT]`` is the LAWICEL text of RPDO1's four data bytes
    (controlword 0x000F, target torque t, both little-endian) for t in -LIMIT..LIMIT."""
    return [b"0F00" + b"%02X%02X" % (t & 0xFF, (t >> 8) & 0xFF) for t in range(-_LIMIT, _LIMIT + 1)]


def _open_raw(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    return fd


def _realtime(priority: int, cpu: int) -> str:
    parts = []
    try:
        os.sched_setaffinity(0, {cpu})
        parts.append(f"pinned to CPU {cpu}")
    except OSError as exc:
        parts.append(f"not pinned ({exc.strerror})")
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            parts.append(f"SCHED_FIFO priority {priority}")
        except OSError as exc:
            parts.append(f"normal priority ({exc.strerror})")
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    parts.append("memory locked" if libc.mlockall(3) == 0 else "memory not locked")
    return ", ".join(parts)


def run(
    slcan: str, gyro: str, rate_hz: float, seconds: float, node_ids: tuple[int, int] = (1, 2),
    master_id: int = 0x7F, heartbeat_every: int = 100,
) -> tuple[array, array, array, int]:
    """The floor's cycle for ``seconds``; (decoded times, sent times, counters, missed samples)."""
    can_fd = _open_raw(slcan)
    gyro_fd = _open_raw(gyro)
    # Open the adapter (close first, as python-can's slcan does), 1 Mbit/s, then NMT start all nodes.
    os.write(can_fd, b"C\rS8\rO\r")
    time.sleep(0.05)
    os.write(can_fd, b"t00020100\r")
    time.sleep(0.2)
    for fd in (can_fd, gyro_fd):
        while select.select([fd], [], [], 0.0)[0]:
            if not os.read(fd, 65536):
                break
    try:
        return cycle(can_fd, gyro_fd, rate_hz, round(seconds * rate_hz), node_ids, master_id, heartbeat_every)
    finally:
        os.write(can_fd, b"C\r")
        os.close(can_fd)
        os.close(gyro_fd)


def cycle(
    can_fd: int, gyro_fd: int, rate_hz: float, n: int, node_ids: tuple[int, int] = (1, 2),
    master_id: int = 0x7F, heartbeat_every: int = 100,
) -> tuple[array, array, array, int]:
    """``n`` cycles on open descriptors (non-blocking); (decoded times, sent times, counters, missed)."""
    table = _torque_text_table()
    head_az = b"t%03X4" % (0x200 + node_ids[0])
    head_el = b"\rt%03X4" % (0x200 + node_ids[1])
    tail = b"\rt0800\r"
    tail_hb = tail + b"t%03X105\r" % (0x700 + master_id)
    T = 1.0 / rate_hz
    t_decoded = array("d", bytes(8 * n))
    t_sent = array("d", bytes(8 * n))
    counters = array("i", bytes(4 * n))
    clock = time.monotonic
    read, write = os.read, os.write
    crc32, mirror = binascii.crc32, _MIRROR
    poll = select.poll()
    poll.register(gyro_fd, select.POLLIN)
    wait = poll.poll
    sel, fds = select.select, [gyro_fd]
    scale = _RAD_S_PER_RAW * _GAIN_UNITS_PER_RAD_S
    lim = _LIMIT
    missed = 0
    last = -1
    pending = b""
    due = 0.0
    countdown = 1
    k = 0
    deadline_first = clock() + 2.0
    while k < n:
        # wait as the project's loop does: blocked until shortly before the sample, then polling
        if k:
            block_s = due - _SPIN_S - clock()
            if block_s > 0.0:
                sel(fds, (), (), block_s)  # select: µs resolution (poll's is 1 ms)
            spin_until = due + _SPIN_S
            while not wait(0) and clock() < spin_until:
                pass
        try:
            chunk = read(gyro_fd, 4096)
        except BlockingIOError:
            sel(fds, (), (), 0.05)  # beyond the spin: block for it
            if clock() > deadline_first and k == 0:
                raise TimeoutError("no gyro datagram") from None
            continue
        data = pending + chunk if pending else chunk
        now = 0.0
        while len(data) >= _DATAGRAM:
            if data[0] != _ID:
                data = data[1:]
                continue
            m = data[:_DATAGRAM].translate(mirror)
            if (crc32(m[:14] + b"\x00\x00") ^ 0xFFFFFFFF) != int.from_bytes(m[14:], "little"):
                data = data[1:]
                continue
            dg, data = data[:_DATAGRAM], data[_DATAGRAM:]
            if not now:  # datagrams read together share their decoding time, as the project's do
                now = clock()
            counter = dg[11]
            if last >= 0:
                missed += (counter - last - 1) & 0xFF
            last = counter
            # az = +Z (bytes 7..9), el = +Y (bytes 4..6): signed 24-bit big-endian
            rz = int.from_bytes(dg[7:10], "big", signed=True)
            ry = int.from_bytes(dg[4:7], "big", signed=True)
            ta = int(rz * scale)
            te = int(ry * scale)
            ta = lim if ta > lim else -lim if ta < -lim else ta
            te = lim if te > lim else -lim if te < -lim else te
            countdown -= 1
            if countdown:
                write(can_fd, head_az + table[ta + lim] + head_el + table[te + lim] + tail)
            else:
                countdown = heartbeat_every
                write(can_fd, head_az + table[ta + lim] + head_el + table[te + lim] + tail_hb)
            sent = clock()
            if k < n:  # datagrams that came together: the last ones past n are dropped
                t_decoded[k] = now
                t_sent[k] = sent
                counters[k] = counter
            k += 1
            due = now + T
            try:  # noqa: SIM105 (suppress() costs more on the cycle) -- the adapter's answers, dropped
                read(can_fd, 65536)
            except BlockingIOError:
                pass
        pending = data
    return t_decoded, t_sent, counters, missed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--slcan", required=True, help="the emulator's SLCAN pty")
    p.add_argument("--gyro", required=True, help="the emulator's gyro pty")
    p.add_argument("--rate", type=float, default=2000.0, help="sample rate, Hz")
    p.add_argument("--seconds", type=float, default=60.0, help="duration")
    p.add_argument("--cpu", type=int, default=0, help="the CPU to pin to")
    p.add_argument("--rt-priority", type=int, default=50, help="SCHED_FIFO priority (0: none)")
    p.add_argument("--out", required=True, help="where to save the per-sample times (.npz)")
    a = p.parse_args()
    rt = _realtime(a.rt_priority, a.cpu)
    t_decoded, t_sent, counters, missed = run(a.slcan, a.gyro, a.rate, a.seconds)
    import numpy as np  # off the cycle

    np.savez(a.out, t_decoded_s=np.frombuffer(t_decoded), t_sent_s=np.frombuffer(t_sent),
             counter=np.frombuffer(counters, dtype=np.int32), missed=missed, realtime=rt)  # fmt: skip
    sys.stdout.write(rt + "\n")


if __name__ == "__main__":
    main()
