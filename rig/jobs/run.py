"""`gimbal-rig run`: the stabilization loop on the rig or the emulator.

A session: load (or design) the controller, check that it fits the rig, open
the rig, make the run directory, run the loop with a live status line, write
the summary. Ctrl-C and SIGTERM stop it through the loop's safe stop.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from types import FrameType
from typing import TextIO

import numpy as np

from controller.artifact import ControllerArtifact, check_fits, load_artifact
from controller.runtime import AntiWindup, RuntimeController
from drivers.cia402.codec import decode_state
from rig.config.rigfile import RigConfig
from rig.config.schema import to_toml
from rig.emulator.config import TimeMode
from rig.loop.cycle import ControlLoop, LoopResult, LoopSettings
from rig.session.hardware import RigHardware, open_rig
from rig.session.realtime import apply_realtime, default_cpus
from rig.session.runlog import SampleRecorder, new_run_directory, write_json

# CAN frame lengths for the bus-load estimate: 47 bits of overhead + 8 per
# data byte, plus about 10 % stuffing (an 8-byte frame is 111-135 bits).
_STUFFING = 1.1


#: Real time: the loop polls the gyro this long before and after a sample is
#: due, so that the CPU is not idle when it arrives (an idle virtual CPU ran
#: the cycle 3-6 times slower here) and 60 % of a 2 kHz period stays free.
REALTIME_SPIN_S = 100e-6


def bus_load(cfg: RigConfig) -> float:
    """Fraction of the bus the cyclic traffic takes (SYNC, 2 RPDO, TPDOs)."""
    bits = lambda dlc: (47 + 8 * dlc) * _STUFFING  # noqa: E731
    per_cycle = bits(0) + 2 * bits(4) + 2 * bits(6) / cfg.can.tpdo_every_n_sync
    return per_cycle * cfg.rig.sample_rate_hz / cfg.can.bitrate


def controller_for(cfg: RigConfig, path: Path | None, out_dir: Path) -> Path:
    """The artifact to run: ``path``, or a fresh design of the rig file."""
    if path is not None:
        return path
    from rig.jobs.design import design_to_directory

    return design_to_directory(cfg, out_dir, plots=False).controller_path


def runtime_controller(cfg: RigConfig, artifact: ControllerArtifact, anti_windup: AntiWindup) -> RuntimeController:
    k = artifact.discrete
    lim = cfg.rig.limits
    return RuntimeController(
        k.A, k.B, k.C, k.D, artifact.sample_time_s, lim.current_limit_A, lim.slew_limit_A_per_s, anti_windup
    )


def open_loop_controller(sample_time_s: float) -> RuntimeController:
    """A controller that always commands zero current: the open loop with the
    drives enabled (the reference run of an attenuation measurement)."""
    z = np.zeros((1, 1))
    return RuntimeController(
        z, np.zeros((1, 2)), np.zeros((2, 1)), np.zeros((2, 2)), sample_time_s, 1.0, anti_windup=AntiWindup.NONE
    )


def loop_settings(cfg: RigConfig) -> LoopSettings:
    lim = cfg.rig.limits
    return LoopSettings(cfg.rig.sample_time_s, lim.gyro_timeout_s, lim.max_lost_samples, lim.max_saturation_s)


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM stops the loop like Ctrl-C (through its safe stop)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class StatusLine:
    """Prints the loop's state every ``period_s`` on ``stream`` (a thread)."""

    def __init__(self, loop: ControlLoop, hw: RigHardware, cfg: RigConfig, stream: TextIO, period_s: float = 0.5) -> None:
        self.loop, self.hw, self.cfg, self.stream, self.period_s = loop, hw, cfg, stream, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="status-line", daemon=True)
        self._tty = stream.isatty()

    def __enter__(self) -> StatusLine:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        if self._tty:
            self.stream.write("\n")

    def line(self) -> str:
        s = self.loop.stats
        rms = s.rms_error_rad_s() * 1e3
        rate = s.last_rate_rad_s * 1e3
        states = "/".join(decode_state(d.statusword).name.lower() if d.statusword is not None else "?"
                          for d in (self.hw.amplifiers.az, self.hw.amplifiers.el))
        t = s.samples * self.cfg.rig.sample_time_s
        return (
            f"t {t:7.2f} s | rate az {rate[0]:+8.3f} el {rate[1]:+8.3f} mrad/s | RMS error az {rms[0]:7.3f} "
            f"el {rms[1]:7.3f} mrad/s | latency {s.last_latency_s * 1e6:6.0f} us | lost {s.lost_samples} | "
            f"bus {100 * bus_load(self.cfg):4.1f} % | drives {states}"
        )

    def _run(self) -> None:
        period = self.period_s if self._tty else max(self.period_s, 5.0)
        while not self._stop.wait(period):
            with contextlib.suppress(Exception):
                self.stream.write(("\r" if self._tty else "") + self.line() + ("" if self._tty else "\n"))
                self.stream.flush()


@dataclass(frozen=True)
class RunOutcome:
    run_dir: Path
    result: LoopResult
    summary: dict[str, object]


def run_session(
    cfg: RigConfig,
    controller_path: Path | None = None,
    duration_s: float | None = 10.0,
    runs_root: Path = Path("runs"),
    time_mode: TimeMode | None = None,
    anti_windup: AntiWindup = AntiWindup.OBSERVER,
    status: TextIO | None = None,
    prepare: Callable[[ControlLoop, RigHardware], None] | None = None,
    label: str = "run",
    realtime: bool = False,
    rt_priority: int = 50,
    cpu: int | None = None,
    runner: Callable[[ControlLoop, float | None], LoopResult] | None = None,
) -> RunOutcome:
    """One loop session; returns its run directory and result.

    ``prepare`` may set injections or fault triggers before the loop starts
    (tests use it). ``runner`` runs the loop in place of ``loop.run(duration_s)``
    (a procedure's scheduler does: ``Scheduler(loop).run(procedure, duration_s)``).

    ``realtime``: the calling thread (the loop) asks for SCHED_FIFO at
    ``rt_priority`` and is pinned to ``cpu`` (default: the first CPU it may
    use; a separate emulator process takes the last): pinned before the rig
    is opened, so that the notifier and sample-writer threads share the CPU,
    and real-time only for the loop itself (at its priority they delayed it);
    the thread's policy and affinity are restored afterwards. What was obtained (or why
    not) is one line in the summary's ``"realtime"`` and on ``status``. The
    loop then also busy-polls the gyro for ``REALTIME_SPIN_S`` either side of
    each sample's due time (see ``LoopSettings.spin_before_sample_s``).

    Raises
    ------
    ArtifactError, ConfigError, BusError, GyroPortError
        Before the loop starts (nothing was enabled).
    """
    run_dir = new_run_directory(runs_root, label)
    path = controller_for(cfg, controller_path, run_dir)
    artifact = load_artifact(path)
    check_fits(artifact, cfg.rig.sample_time_s)
    (run_dir / "rig.toml").write_text(
        f"# resolved rig file of this run (from {cfg.source})\n" + to_toml(cfg)
    )
    if path.resolve() != (run_dir / "controller.json").resolve():
        shutil.copyfile(path, run_dir / "controller.json")
    controller = runtime_controller(cfg, artifact, anti_windup)
    settings = loop_settings(cfg)
    if realtime:
        settings = replace(settings, spin_before_sample_s=REALTIME_SPIN_S)
    rt = (rt_priority, cpu) if realtime else None
    return _run_on_rig(
        cfg, path, run_dir, controller, settings, duration_s, time_mode, anti_windup, status,
        prepare, rt, runner,
    )


@contextlib.contextmanager
def _pinned(rt: tuple[int, int | None] | None) -> Iterator[str | None]:
    """The calling thread on ``rt``'s CPU while the block runs (threads started meanwhile inherit it)."""
    if rt is None:
        yield None
        return
    cpu = rt[1] if rt[1] is not None else default_cpus()[0]
    affinity = os.sched_getaffinity(0)
    try:
        yield apply_realtime(None, cpu).description
    finally:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, affinity)


@contextlib.contextmanager
def _fifo(rt: tuple[int, int | None] | None) -> Iterator[str | None]:
    """The calling thread at SCHED_FIFO ``rt[0]`` (0: unchanged) while the block runs."""
    if rt is None or not rt[0]:
        yield None
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        # Threads the loop starts inherit its priority: the master heartbeat
        # (started by enable()) must not wait behind normal-priority work,
        # and at equal SCHED_FIFO priority it never preempts the loop. A
        # procedure's thread lowers itself (rig.procedures.scheduler).
        yield apply_realtime(rt[0], None).description
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)


def _run_on_rig(
    cfg: RigConfig,
    path: Path,
    run_dir: Path,
    controller: RuntimeController,
    settings: LoopSettings,
    duration_s: float | None,
    time_mode: TimeMode | None,
    anti_windup: AntiWindup,
    status: TextIO | None,
    prepare: Callable[[ControlLoop, RigHardware], None] | None,
    rt: tuple[int, int | None] | None,
    runner: Callable[[ControlLoop, float | None], LoopResult] | None,
) -> RunOutcome:
    started = time.time()
    # Every thread of the session shares the loop's CPU, only the loop is
    # real-time: a notifier holding the GIL on another core, preempted there
    # by the emulator, held the loop up for hundreds of µs.
    with _pinned(rt) as pin_line, open_rig(cfg, time_mode) as hw:
        recorder = SampleRecorder(run_dir)
        loop = ControlLoop(
            hw.gyro, hw.amplifiers, controller, settings, recorder, hw.gyro.discard_input,
            hw.gyro.wait_for_input,
        )
        if prepare is not None:
            prepare(loop, hw)
        try:
            with terminate_as_interrupt(), contextlib.ExitStack() as stack:
                if status is not None:
                    stack.enter_context(StatusLine(loop, hw, cfg, status))
                fifo_line = stack.enter_context(_fifo(rt))
                rt_line = ", ".join(x for x in (fifo_line, pin_line) if x) or None
                if status is not None and rt_line is not None:
                    status.write(f"{rt_line}\n")
                    status.flush()
                result = loop.run(duration_s) if runner is None else runner(loop, duration_s)
        finally:
            recorder.close()
        emulated_drives = None
        if hw.emulator is not None:
            emulated_drives = {
                axis: {"state": d.state.name, "current_ref_A": d.current_ref_A}
                for axis, d in (("az", hw.emulator.az), ("el", hw.emulator.el))
            }
        summary = {
            **result.summary(),
            "rig": hw.description,
            "controller": str(path),
            "started_unix_s": started,
            "sample_rate_hz": cfg.rig.sample_rate_hz,
            "anti_windup": anti_windup.value,
            "bus_load_estimate": bus_load(cfg),
            "rows_written": recorder.rows_written,
            "emulator_error": repr(hw.emulator.error) if hw.emulator and hw.emulator.error else None,
            "emulated_drives_after_stop": emulated_drives,
        }
        if rt_line is not None:
            summary["realtime"] = rt_line
    write_json(run_dir / "summary.json", summary)
    return RunOutcome(run_dir, result, summary)

