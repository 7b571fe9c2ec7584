"""rig.realtime: SCHED_FIFO, CPU affinity and mlockall, with one line saying what happened.

Each test runs the function in a fresh thread, because policy and affinity
are per thread on Linux and must not leak into the rest of the test run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

from rig.realtime import RealtimeOutcome, apply_realtime, current_cpu, default_cpus

T = TypeVar("T")


def in_thread(fn: Callable[[], T]) -> T:
    box: list[T] = []
    errors: list[BaseException] = []

    def target() -> None:
        try:
            box.append(fn())
        except BaseException as exc:
            errors.append(exc)

    t = threading.Thread(target=target)
    t.start()
    t.join()
    if errors:
        raise errors[0]
    return box[0]


def test_affinity_is_applied_and_described() -> None:
    cpu = default_cpus()[1]

    def pin() -> tuple[RealtimeOutcome, set[int]]:
        return apply_realtime(priority=None, cpu=cpu), os.sched_getaffinity(0)

    outcome, seen = in_thread(pin)
    assert seen == {cpu}
    assert outcome.cpus == frozenset({cpu})
    assert outcome.fifo_priority is None
    assert outcome.description == f"pinned to CPU {cpu}"
    assert os.sched_getaffinity(0) != {cpu} or len(os.sched_getaffinity(0)) == 1  # the caller untouched


def test_fifo_priority_is_set_or_the_refusal_is_one_clear_line() -> None:
    def fifo() -> tuple[RealtimeOutcome, int, int]:
        out = apply_realtime(priority=10)
        return out, os.sched_getscheduler(0), os.sched_getparam(0).sched_priority

    outcome, policy, prio = in_thread(fifo)
    if outcome.fifo_priority is not None:
        assert (policy, prio) == (os.SCHED_FIFO, 10)
        assert outcome.description == "SCHED_FIFO priority 10"
    else:
        assert policy == os.SCHED_OTHER
        assert outcome.description == "real-time priority not permitted (EPERM): running at normal priority"
    assert "\n" not in outcome.description


def test_nothing_requested_says_so() -> None:
    outcome = apply_realtime(priority=None, cpu=None)
    assert outcome == RealtimeOutcome(None, None, False, "no real-time settings requested: normal priority, any CPU")


def test_configuration_errors_raise() -> None:
    with pytest.raises(ValueError, match="outside SCHED_FIFO"):
        apply_realtime(priority=1000)
    with pytest.raises(ValueError, match="does not exist"):
        apply_realtime(priority=None, cpu=10_000)


def test_default_cpus_are_allowed_and_different_when_possible() -> None:
    loop_cpu, emu_cpu = default_cpus()
    allowed = os.sched_getaffinity(0)
    assert {loop_cpu, emu_cpu} <= allowed
    assert (loop_cpu != emu_cpu) == (len(allowed) > 1)


def test_memory_locking_in_a_separate_process() -> None:
    # mlockall(MCL_FUTURE) would stay in force for the rest of the test run: a child does it.
    code = (
        "from rig.realtime import apply_realtime\n"
        "o = apply_realtime(priority=None, lock_memory=True)\n"
        "locked = [l for l in open('/proc/self/status') if l.startswith('VmLck:')][0].split()[1]\n"
        "print(o.memory_locked, int(locked) > 0, o.description)\n"
    )
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root
    ).stdout
    ok, vm_locked, description = out.strip().split(" ", 2)
    if ok == "True":
        assert vm_locked == "True" and description == "memory locked"
    else:
        assert description.startswith("memory locking not permitted (") or description.startswith(
            "memory locking failed"
        )


def test_current_cpu_is_one_the_thread_may_run_on() -> None:
    def where() -> tuple[int | None, set[int]]:
        os.sched_setaffinity(0, {default_cpus()[1]})
        return current_cpu(), os.sched_getaffinity(0)

    cpu, allowed = in_thread(where)
    assert cpu is not None and allowed == {cpu}


def test_a_lockstep_session_runs_its_threads_on_one_cpu_and_gives_the_affinity_back() -> None:
    # Lockstep is sequential: spread over two cores it loses 15-20 µs a sample
    # to GIL hand-overs (rig.session.hardware.open_rig).
    from rig.config.rigfile import DEFAULT
    from rig.emulator.config import TimeMode
    from rig.session.hardware import open_rig

    def session() -> tuple[set[int], dict[str, set[int]], str, set[int], set[int]]:
        before = os.sched_getaffinity(0)
        with open_rig(DEFAULT, TimeMode.LOCKSTEP) as hw:
            hw.amplifiers.start_heartbeat()
            inside = os.sched_getaffinity(0)
            threads = {t.name: os.sched_getaffinity(t.native_id or 0) for t in threading.enumerate()
                       if t.native_id is not None and t is not threading.main_thread()}
            description = hw.description
        return before, threads, description, inside, os.sched_getaffinity(0)

    before, threads, description, inside, after = in_thread(session)
    assert len(inside) == 1
    (cpu,) = inside
    assert description.endswith(f", pinned to CPU {cpu})") or len(before) == 1
    session_threads = {n: a for n, a in threads.items() if n.startswith(("Notifier", "master-heartbeat", "emulator"))}
    assert len(session_threads) >= 3  # the notifier, the heartbeat, the emulator's housekeeping
    assert all(a == {cpu} for a in session_threads.values()), session_threads
    assert after == before


def test_the_cycles_hand_over_gives_other_threads_their_turn() -> None:
    """A thread that needs the GIL gets it at the cycle's hand-over, not only
    at the interpreter's switch interval. The interval is set far beyond the
    test's length, so without the hand-over the other thread cannot run at
    all while the busy cycles hold the GIL; with it, it runs between cycles."""
    import sys
    import threading
    import time

    from rig.loop.cycle import hand_over_gil

    def turns_of_another_thread(hand_over: bool) -> int:
        turns = 0
        started, done = threading.Event(), threading.Event()

        def other() -> None:
            nonlocal turns
            started.set()
            while not done.is_set():
                turns += 1
                time.sleep(0)  # gives the GIL back, then waits for it

        t = threading.Thread(target=other)
        t.start()
        started.wait()
        before = turns
        busy = 0
        for _ in range(20000):
            for _ in range(50):  # a cycle's pure-Python work, which never releases the GIL
                busy += 1
            if hand_over:
                hand_over_gil()
        during = turns - before
        done.set()
        t.join()
        return during

    interval = sys.getswitchinterval()
    sys.setswitchinterval(100.0)
    try:
        without = turns_of_another_thread(False)
        with_hand_over = turns_of_another_thread(True)
    finally:
        sys.setswitchinterval(interval)
    assert without == 0
    assert with_hand_over > 100, with_hand_over


def test_threads_started_below_the_loop_run_one_priority_lower_and_the_caller_gets_its_own_back() -> None:
    from rig.realtime import threads_below

    def started_below() -> tuple[int, int, int, int]:
        seen: list[tuple[int, int]] = []
        with threads_below(20):
            t = threading.Thread(target=lambda: seen.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)))
            t.start()
            t.join()
        return (*seen[0], os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)

    policy, prio, own_policy, own_prio = in_thread(started_below)
    assert (own_policy, own_prio) == (os.SCHED_OTHER, 0)
    if in_thread(lambda: apply_realtime(10)).fifo_priority is not None:  # SCHED_FIFO allowed here
        assert (policy, prio) == (os.SCHED_FIFO, 19)
    else:
        assert policy == os.SCHED_OTHER  # refused: normal priority, still below a loop at 20


def test_other_cpus_are_the_affinity_set_without_the_loops() -> None:
    from rig.realtime import other_cpus

    allowed = os.sched_getaffinity(0)
    cpu = min(allowed)
    others = other_cpus(cpu)
    assert (others or frozenset()) == frozenset(allowed - {cpu})
