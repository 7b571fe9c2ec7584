"""The sample writer as its own process: ``python -m rig.session.block_writer SHARED DIR BLOCK_BYTES CPUS``.

:class:`rig.session.runlog.SampleRecorder` of a real-time session starts it
on the CPUs other than the loop's, at normal priority. The blocks lie in the
shared file ``SHARED`` (in memory, ``/dev/shm``), ``BLOCK_BYTES`` each; on
stdin come commands ``<iii`` (slot, block index, rows; slot -1: the end),
and for each block written the process answers ``<ii`` (slot, rows; -1 when
it failed, the reason on stderr) on stdout, which gives the slot back.
No thread of the loop's process does file work, so none can be preempted
holding the GIL while the loop waits for it. Blocks handed over before the
loop's process ended (even by kill -9) are still written: the commands are
in the pipe, the rows in the shared file.
"""

from __future__ import annotations

import contextlib
import os
import struct
import sys
from pathlib import Path

_COMMAND = struct.Struct("<iii")
_REPLY = struct.Struct("<ii")


def _read_exactly(fd: int, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = os.read(fd, n - len(data))
        if not chunk:
            return b""  # the parent is gone
        data += chunk
    return data


def main(argv: list[str]) -> int:
    shared, directory, block_bytes, cpus = argv[0], Path(argv[1]), int(argv[2]), argv[3]
    if cpus:  # first (the parent started it there already): numpy's import is not the loop CPU's work
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {int(c) for c in cpus.split(",")})
    from rig.session.runlog import DTYPE, npy_header, write_block
    fd = os.open(shared, os.O_RDONLY)
    # open here and mapped by the parent: the name is not needed any more, and
    # nothing is left in /dev/shm whatever ends either process
    with contextlib.suppress(OSError):
        os.unlink(shared)
    headers: dict[int, bytes] = {}
    status = 0
    while True:
        command = _read_exactly(0, _COMMAND.size)
        if not command:
            break
        slot, index, rows = _COMMAND.unpack(command)
        if slot < 0:
            break
        try:
            header = headers.get(rows)
            if header is None:
                header = headers[rows] = npy_header(rows)
            write_block(directory, index, header, os.pread(fd, rows * DTYPE.itemsize, slot * block_bytes))
            written = rows
        except OSError as exc:
            sys.stderr.write(f"block {index}: {exc}\n")
            written, status = -1, 1
        os.write(1, _REPLY.pack(slot, written))
    os.close(fd)
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
