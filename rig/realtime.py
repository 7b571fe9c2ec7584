"""Real-time priority, CPU affinity and locked memory for the calling thread.

The loop and the emulator ask for these when the system allows them and
carry on at normal priority when it does not (a container without
CAP_SYS_NICE, a laptop): :func:`apply_realtime` never raises for a refusal,
it says what it did in one human line for the caller to print.

On Linux ``sched_setscheduler(0, ...)`` and ``sched_setaffinity(0, ...)``
act on the calling *thread*; threads started afterwards inherit both, so
call it before starting the notifier, heartbeat and bridge threads if they
are to share the policy and the core.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import os
from collections.abc import Iterator
from dataclasses import dataclass

__all__ = [
    "RealtimeOutcome",
    "apply_realtime",
    "current_cpu",
    "default_cpus",
    "other_cpus",
    "threads_below",
]

# <sys/mman.h>
_MCL_CURRENT = 1
_MCL_FUTURE = 2


@dataclass(frozen=True)
class RealtimeOutcome:
    """What :func:`apply_realtime` obtained.

    Attributes
    ----------
    fifo_priority : the SCHED_FIFO priority in force, None if none was set
    cpus : the CPUs the thread may run on afterwards, None if unchanged
    memory_locked : mlockall succeeded
    description : one line for a human ("SCHED_FIFO priority 50, pinned to CPU 1, ...")
    """

    fifo_priority: int | None
    cpus: frozenset[int] | None
    memory_locked: bool
    description: str


def default_cpus() -> tuple[int, int]:
    """Two different CPUs of this process's affinity set: (loop, emulator).

    With a single CPU both are that CPU (the caller then shares it).
    """
    allowed = sorted(os.sched_getaffinity(0))
    return allowed[0], allowed[-1]


def other_cpus(cpu: int) -> frozenset[int] | None:
    """The CPUs of this process's affinity set other than ``cpu``; None if there is none."""
    others = frozenset(os.sched_getaffinity(0)) - {cpu}
    return others or None


@contextlib.contextmanager
def threads_below(priority: int) -> Iterator[None]:
    """While the block runs, the calling thread is at SCHED_FIFO ``priority - 1``
    (at normal priority for ``priority`` 1 or a refusal), so that the threads
    it starts inherit that: above every normal thread, below the loop (which
    preempts them, and is never kept waiting by them at its own priority);
    then its own policy is back.
    """
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    below = priority - 1
    try:
        if below >= os.sched_get_priority_min(os.SCHED_FIFO) and below > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(below))
    except OSError:
        pass  # not allowed: normal priority, still below the loop
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)


def current_cpu() -> int | None:
    """The CPU the calling thread is running on now; None where Linux's
    ``/proc/thread-self/stat`` is not there to say."""
    try:
        with open("/proc/thread-self/stat") as f:
            stat = f.read()
        # "pid (comm) state ppid ...": comm may hold spaces and parentheses,
        # so count from the last ")"; "processor" is field 39 of proc(5).
        return int(stat[stat.rindex(")") + 2 :].split()[39 - 3])
    except (OSError, ValueError, IndexError):
        return None


def _why(exc: OSError) -> tuple[str, str]:
    code = exc.errno if exc.errno is not None else 0
    name = errno.errorcode.get(code, str(code))
    return "not permitted" if code in (errno.EPERM, errno.EACCES) else f"failed: {exc.strerror}", name


def apply_realtime(
    priority: int | None = 50, cpu: int | None = None, lock_memory: bool = False
) -> RealtimeOutcome:
    """Ask for SCHED_FIFO at ``priority``, pin to ``cpu``, optionally mlockall.

    Parameters
    ----------
    priority : SCHED_FIFO priority (1..99); None leaves the policy alone
    cpu : the one CPU to run on; None leaves the affinity alone
    lock_memory : mlockall(MCL_CURRENT | MCL_FUTURE), so that no page fault
        on the hot path goes to disk

    Returns
    -------
    RealtimeOutcome : what was obtained, with a one-line description

    Raises
    ------
    ValueError
        ``priority`` outside the system's SCHED_FIFO range, or ``cpu``
        not a CPU this process may use (a configuration error, not a refusal)
    """
    parts: list[str] = []
    fifo: int | None = None
    if priority is not None:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not lo <= priority <= hi:
            raise ValueError(f"real-time priority {priority} outside SCHED_FIFO's {lo}..{hi}")
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            fifo = priority
            parts.append(f"SCHED_FIFO priority {priority}")
        except OSError as exc:
            what, name = _why(exc)
            parts.append(f"real-time priority {what} ({name}): running at normal priority")
    cpus: frozenset[int] | None = None
    if cpu is not None:
        # Not this thread's current set: a thread pinned once may be moved again.
        n_cpus = os.cpu_count() or 1
        if not 0 <= cpu < n_cpus:
            raise ValueError(f"CPU {cpu} does not exist (CPUs 0..{n_cpus - 1})")
        try:
            os.sched_setaffinity(0, {cpu})
            cpus = frozenset(os.sched_getaffinity(0))
            parts.append(f"pinned to CPU {cpu}")
        except OSError as exc:
            what, name = _why(exc)
            parts.append(f"CPU affinity {what} ({name}): not pinned")
    locked = False
    if lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            locked = True
            parts.append("memory locked")
        else:
            code = ctypes.get_errno()
            what, name = _why(OSError(code, os.strerror(code)))
            parts.append(f"memory locking {what} ({name}): pages may be swapped")
    if not parts:
        parts.append("no real-time settings requested: normal priority, any CPU")
    return RealtimeOutcome(fifo, cpus, locked, ", ".join(parts))
