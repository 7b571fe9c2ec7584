"""The loop's pure-CPU cycle cost, the project's beside the floor's (``benchmarks/loop_floor.py``).

Both run their real cycle code in batches on input that is already there,
so that no cycle waits:

- the gyro is one end of a ``SOCK_SEQPACKET`` socket pair filled with a
  batch of datagrams before the batch (each read returns exactly one, as a
  pty does at the rate); the project reads it through
  :class:`drivers.stim300.Stim300Gyro` (its descriptor path), the floor with
  ``os.read``;
- the CAN side is a pseudo-terminal: the project's
  :class:`drivers.cia402.CurrentAmplifierPair` on its SLCAN bus, brought up
  for real against the emulator's drives (which are then stopped; the bench
  keeps the adapter's end of the pty and drains it between batches), the
  floor on the same kind of pty;
- the project's cycle is :class:`rig.loop.cycle.ControlLoop` with the
  designed controller, the sample recorder, and the real-time settings (the
  poll before each sample).

A cycle's cost is the time between consecutive samples' decoding (median
over every batch). The system calls both make per cycle (a poll and a read
of the gyro, a write and a read on the CAN pty) are timed alone on the same
descriptors and subtracted: what is left is the pure-CPU cycle. Target: the
project's <= 5 µs. The project's cycle runs compiled
(:mod:`rig.loop.fastcycle`, the scalar step) and as the Python cycle with
its step in each form (``controller.runtime.StepForm``); the step alone is
timed in both forms.
Also printed: the latency from the datagram decoded to the SYNC sent within
the cycle, the same span the real-time figures of ``bench_loop.py`` measure,
without the machine's wake-ups in it.

    python benchmarks/bench_cycle.py [--batches N] [--batch N]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import socket
import statistics
import sys
import tempfile
import time
import tty
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import can
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # the sibling modules, run as a script

import loop_floor  # noqa: E402
from bench_emulator import _designed  # noqa: E402

from controller.runtime import RuntimeController, StepForm  # noqa: E402
from drivers.cia402 import CurrentAmplifierPair, open_bus  # noqa: E402
from drivers.stim300 import Stim300Gyro  # noqa: E402
from drivers.stim300.codec import encode_rate_datagram  # noqa: E402
from rig.config.rigfile import DEFAULT  # noqa: E402
from rig.emulator.config import EmulatorConfig  # noqa: E402
from rig.emulator.emulator import Emulator  # noqa: E402
from rig.emulator.slcan import SlcanAdapter  # noqa: E402
from rig.loop.cycle import ControlLoop, StopReason  # noqa: E402
from rig.realtime import apply_realtime, default_cpus  # noqa: E402
from rig.session.can_trace import CanTrace  # noqa: E402
from rig.session.hardware import amplifier_config  # noqa: E402
from rig.session.runlog import SampleRecorder, read_samples  # noqa: E402
from rig.session.session import REALTIME_SPIN_S, loop_settings  # noqa: E402

_SNDBUF_FORCE = getattr(socket, "SO_SNDBUFFORCE", 32)


class _DescriptorPort:
    """The socket end as the gyro's port: what ``Stim300Gyro`` uses of a pyserial port."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.fd = sock.fileno()
        self.timeout: float | None = None
        self.port = "seqpacket"

    @property
    def in_waiting(self) -> int:
        return 0

    def read(self, size: int = 1) -> bytes:
        return self.sock.recv(size)

    def reset_input_buffer(self) -> None:
        with contextlib.suppress(BlockingIOError):
            while self.sock.recv(64, socket.MSG_DONTWAIT):
                pass

    def close(self) -> None:
        self.sock.close()


def _gyro_pair(batch: int) -> tuple[socket.socket, socket.socket]:
    w, r = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for s in (w, r):
        with contextlib.suppress(OSError):  # root may exceed the default limit
            s.setsockopt(socket.SOL_SOCKET, _SNDBUF_FORCE, 64 * 1024 * 1024)
        s.setblocking(False)
    return w, r


def _fill(w: socket.socket, batch: int, start: int) -> None:
    for c in range(start, start + batch):
        w.send(encode_rate_datagram((0, 0, 0), counter=c & 0xFF))


def _drain(fd: int) -> None:
    with contextlib.suppress(BlockingIOError):
        while os.read(fd, 65536):
            pass


class _Enabled:
    """The pair in its cyclic phase, as the loop needs it: enabled already (so
    each batch's ``run`` does not bring it up again), its safe stop left to the end."""

    def __init__(self, pair: CurrentAmplifierPair) -> None:
        self.pair = pair
        self.az, self.el = pair.az, pair.el  # their statusword bit 11, as the loop reads it

    def cyclic_pair(self) -> CurrentAmplifierPair:
        """The pair itself, for the compiled cycle (rig.loop.fastcycle)."""
        return self.pair

    def enable(self) -> None:
        pass

    def send_currents(self, current_az_A: float, current_el_A: float) -> None:
        self.pair.send_currents(current_az_A, current_el_A)

    def receive(self) -> None:
        self.pair.receive()

    def disable(self) -> None:
        pass

    def stop_heartbeat(self) -> None:
        pass


def _median_interval_us(t: np.ndarray) -> float:
    return float(np.median(np.diff(t))) * 1e6


def project_cycle_us(
    batches: int, batch: int, form: StepForm = StepForm.AUTO, compiled: bool = True, traced: bool = False
) -> tuple[float, float, float]:
    """The project's cycle, its system calls alone, and its datagram decoded -> SYNC sent
    (median µs each), the step in ``form``, the compiled cycle where it applies
    (``compiled``; it needs the scalar form) or the Python cycle; with ``traced``
    the frames also go into a run's CAN trace (as a session's default rig file has it)."""
    with tempfile.TemporaryDirectory(prefix="bench-cycle-trace-") as d:
        trace = CanTrace(Path(d)) if traced else None
        try:
            return _project_cycle_us(batches, batch, form, compiled, trace)
        finally:
            if trace is not None:
                trace.close()


def _project_cycle_us(
    batches: int, batch: int, form: StepForm, compiled: bool, trace: CanTrace | None
) -> tuple[float, float, float]:
    cfg = DEFAULT
    amp_cfg = replace(amplifier_config(cfg), tpdo_timeout_s=0.0)  # the bench sends no TPDO
    adapter = SlcanAdapter("bench-cycle")
    adapter.start()
    emu = Emulator(EmulatorConfig(), bus=can.Bus(interface="virtual", channel="bench-cycle", ignore_config=True))
    emu.start()
    bus = open_bus("slcan", adapter.path, cfg.can.bitrate)
    pair = CurrentAmplifierPair(bus, amp_cfg, trace)
    pair.enable()  # the real bring-up, against the emulated drives
    adapter_end = os.dup(adapter.fileno())  # keeps the pty open once the adapter stops
    adapter.stop()
    emu.stop()
    os.set_blocking(adapter_end, False)
    _drain(adapter_end)
    w, r = _gyro_pair(batch)
    gyro = Stim300Gyro(_DescriptorPort(r), cfg.gyro_mapping())
    k, lim = _designed(), cfg.rig.limits
    controller = RuntimeController(
        k.A, k.B, k.C, k.D, cfg.rig.sample_time_s, lim.current_limit_A, lim.slew_limit_A_per_s, form=form
    )
    settings = replace(loop_settings(cfg), spin_before_sample_s=REALTIME_SPIN_S, compiled_cycle=compiled)
    intervals: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-cycle-") as d:
        recorder = SampleRecorder(Path(d))
        loop = ControlLoop(gyro, _Enabled(pair), controller, settings, recorder, None, gyro.wait_for_input)
        for b in range(batches):
            _fill(w, batch, b * batch)
            result = loop.run(batch * cfg.rig.sample_time_s)
            _drain(adapter_end)
            if result.reason is not StopReason.COMPLETED:
                raise RuntimeError(f"project cycle: {result.reason.value}: {result.detail}")
            if compiled and form is StepForm.SCALAR and result.cycle != "compiled":
                raise RuntimeError(f"project cycle: not compiled ({result.cycle_note})")
        recorder.close()
        samples = read_samples(Path(d))
        t = np.asarray(samples["time_s"])
        latency_us = float(np.median(np.asarray(samples["latency_s"]))) * 1e6
    for b in range(batches):
        intervals.append(_median_interval_us(t[b * batch + 1 : (b + 1) * batch]))
    syscalls = _syscalls_us(w, r, bus.fileno_or_none(), adapter_end, batch)  # type: ignore[attr-defined]
    pair.stop_heartbeat()
    pair.close()
    bus.shutdown()
    os.close(adapter_end)
    w.close()
    gyro.close()
    return statistics.median(intervals), syscalls, latency_us


def floor_cycle_us(batches: int, batch: int) -> tuple[float, float, float]:
    """The floor's cycle, the same system calls alone, and its datagram decoded -> SYNC
    sent (median µs each)."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    for fd in (master, slave):
        os.set_blocking(fd, False)
    w, r = _gyro_pair(batch)
    intervals = []
    latencies: list[np.ndarray] = []
    for b in range(batches):
        _fill(w, batch, b * batch)
        t_decoded, t_sent, _, _ = loop_floor.cycle(slave, r.fileno(), 2000.0, batch)
        _drain(master)
        intervals.append(_median_interval_us(np.frombuffer(t_decoded)[1:]))
        latencies.append(np.frombuffer(t_sent) - np.frombuffer(t_decoded))
    syscalls = _syscalls_us(w, r, slave, master, batch)
    for fd in (master, slave):
        os.close(fd)
    w.close()
    r.close()
    return statistics.median(intervals), syscalls, float(np.median(np.concatenate(latencies))) * 1e6


def _syscalls_us(w: socket.socket, r: socket.socket, can_fd: int | None, can_other_end: int, batch: int) -> float:
    """One cycle's system calls alone: poll and read of the gyro, write and read on the CAN pty."""
    assert can_fd is not None
    frames = b"t20140F000000\rt20240F000000\rt0800\r"
    poll = select.poll()
    poll.register(r.fileno(), select.POLLIN)
    gyro_fd = r.fileno()
    per: list[float] = []
    clock = time.perf_counter
    for b in range(20):
        _fill(w, batch, b * batch)
        t = [0.0] * (batch + 1)
        t[0] = clock()
        for i in range(batch):
            poll.poll(0)
            os.read(gyro_fd, 4096)
            os.write(can_fd, frames)
            try:  # noqa: SIM105 (as the cycles do it)
                os.read(can_fd, 65536)
            except BlockingIOError:
                pass
            t[i + 1] = clock()
        per.append(float(np.median(np.diff(t))) * 1e6)
        _drain(can_other_end)
    return statistics.median(per)


def step_us(form: StepForm, n: int = 20000) -> float:
    """The run-time step alone in a tight loop (``step_values``), µs per step (best of 5)."""
    cfg = DEFAULT
    k, lim = _designed(), cfg.rig.limits
    c = RuntimeController(k.A, k.B, k.C, k.D, cfg.rig.sample_time_s, lim.current_limit_A, lim.slew_limit_A_per_s, form=form)
    step = c.step_values
    e = [1e-3, -2e-3]
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            step(e)
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


@contextlib.contextmanager
def _realtime(priority: int) -> Iterator[str]:
    """The measuring thread at SCHED_FIFO on the loop's CPU while the block runs (others' load kept off)."""
    policy, param, affinity = os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    try:
        yield apply_realtime(priority or None, default_cpus()[0]).description
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)
            os.sched_setaffinity(0, affinity)


def summary_lines(batches: int = 50, batch: int = 100, rt_priority: int = 50) -> list[str]:
    """The pure-CPU cycle of the project (its step in both forms) and of the floor, and the step alone."""
    with _realtime(rt_priority) as rt:
        floor_cycle, floor_sys, floor_latency = floor_cycle_us(batches, batch)
        projects = {
            (form, compiled, traced): project_cycle_us(batches, batch, form, compiled, traced)
            for form, compiled, traced in (
                (StepForm.SCALAR, True, False), (StepForm.SCALAR, True, True),
                (StepForm.SCALAR, False, False), (StepForm.ARRAYS, False, False),
            )
        }  # fmt: skip
        steps = {form: step_us(form) for form in (StepForm.SCALAR, StepForm.ARRAYS)}
    floor_cpu = floor_cycle - floor_sys
    lines = []
    for (form, compiled, traced), (project_cycle, project_sys, _) in projects.items():
        project_cpu = project_cycle - project_sys
        kind = ("compiled cycle" if compiled else "Python cycle") + (" with the CAN trace" if traced else "")
        # The system calls are timed alone from Python: the compiled cycle makes
        # them from C, without the interpreter's calls, so its difference can
        # come out below zero; the whole cycle is the figure to compare then.
        lines.append(
            f"{kind}, step in {form.value} form: whole cycle (system calls included) project "
            f"{project_cycle:.1f} µs, floor {floor_cycle:.1f} µs, ratio {project_cycle / floor_cycle:.2f}x; "
            f"pure-CPU (minus the system calls timed alone from Python, {project_sys:.1f} / {floor_sys:.1f} µs) "
            f"project {project_cpu:.1f} µs, floor {floor_cpu:.1f} µs; median over {batches} batches of "
            f"{batch} cycles" + (" (target: project pure-CPU <= 5 µs)" if compiled and not traced else "")
        )
    for compiled in (True, False):
        project_latency = projects[StepForm.SCALAR, compiled, False][2]
        lines.append(
            f"datagram decoded -> SYNC sent within the cycle (the write included), "
            f"{'compiled' if compiled else 'Python'} cycle: project {project_latency:.1f} µs, floor "
            f"{floor_latency:.1f} µs, ratio {project_latency / floor_latency:.2f}x; median of every cycle"
        )
    lines.append(
        f"run-time step alone, tight loop: scalar form {steps[StepForm.SCALAR]:.2f} µs, "
        f"array form {steps[StepForm.ARRAYS]:.2f} µs (the cycle runs the scalar form: cold, in real time, "
        f"numpy's dispatch costs several times its warm figure); measured at {rt}"
    )
    return lines


def summary_line(batches: int = 50, batch: int = 100, rt_priority: int = 50) -> str:
    """:func:`summary_lines` as one string."""
    return "\n".join(summary_lines(batches, batch, rt_priority))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batches", type=int, default=50, help="batches (the median is the figure)")
    p.add_argument("--batch", type=int, default=100, help="cycles per batch")
    p.add_argument("--rt-priority", type=int, default=50, help="SCHED_FIFO priority while measuring (0: none)")
    a = p.parse_args()
    for line in summary_lines(a.batches, a.batch, a.rt_priority):
        print(line)


if __name__ == "__main__":
    main()
