"""One session on the rig: the machinery every job shares.

A session run is, in order:

1. a fresh run directory under the session's root, with the resolved rig
   file (every key, as it ran) and a copy of the controller artifact;
2. the real-time policy (:class:`RealtimePolicy`): the loop's CPU pinned,
   SCHED_FIFO and locked memory, before the rig is opened, so that the
   threads the rig and the loop start (notifier, heartbeat, sample writer)
   share the CPU and the priority (a thread at normal priority holding the
   GIL when a busy process preempts it would hold up the others);
3. the rig opened from the rig file (hardware, a separate emulator process,
   or the built-in emulator), a free-running gyro's sample rate checked
   against the rig file's, the sample recorder, the session log
   (``session.log``: every log record of the run, canopen's included);
4. the loop, alone or with a procedure beside it on the scheduler, with the
   status line on the session's stream; Ctrl-C and SIGTERM end it through
   the loop's safe stop;
5. ``summary.json``: the loop's result, latency statistics over every
   recorded sample, the procedure's outcome, what the real-time policy
   obtained, and what the job adds.

``gimbal-rig run``, ``identify``, ``accept`` and ``demo`` and the benchmarks
all go through :meth:`Session.run`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from types import FrameType
from typing import TextIO

import numpy as np

from drivers.errors import BusError
from rig.config.emulator import emulator_config
from rig.config.files import write_json
from rig.config.rigfile import RigConfig, StatusReaction, check_real_time_limits
from rig.config.run_records import TraceFormat
from rig.config.schema import to_toml
from rig.emulator.config import TimeMode
from rig.errors import ConfigError, RecordError
from rig.loop.cycle import (
    ControlLoop,
    LoopResult,
    LoopSettings,
    Recorder,
    StepController,
    StopReason,
    latency_statistics,
)
from rig.loop.gyro_status import FLAGS
from rig.procedures.scheduler import Procedure, ProcedureOutcome, Scheduler
from rig.procedures.tap import SampleTap
from rig.realtime import apply_realtime, default_cpus, other_cpus, threads_below
from rig.session.can_trace import CanTrace
from rig.session.hardware import (
    RigHardware,
    bus_load,
    check_gyro_sample_rate,
    open_rig,
    uses_builtin_emulator,
)
from rig.session.runlog import DTYPE, SampleRecorder, new_run_directory, read_samples
from rig.session.status import StatusLine
from rig.session.stream import SampleStream

__all__ = [
    "NOT_STARTED",
    "REALTIME_SPIN_S",
    "RealtimePolicy",
    "RunOutcome",
    "Session",
    "loop_settings",
    "terminate_as_interrupt",
]

log = logging.getLogger(__name__)

#: ``stop_reason`` of a run refused before its loop started (nothing was enabled)
NOT_STARTED = "not started"

#: Real time: the loop polls the gyro this long before and after a sample is
#: due, so that the CPU is not idle when it arrives (an idle virtual CPU ran
#: the cycle 3-6 times slower here) and 60 % of a 2 kHz period stays free.
REALTIME_SPIN_S = 100e-6

DEFAULT_RT_PRIORITY = 50


@dataclass(frozen=True)
class RealtimePolicy:
    """How the loop's thread runs.

    Attributes
    ----------
    enabled : ask for SCHED_FIFO at ``priority``, pin to ``cpu`` and lock
        memory (when the system allows it; what it obtained goes into the
        summary and onto the status stream)
    priority : SCHED_FIFO priority of the loop's thread (0: pin only)
    cpu : the loop's CPU; None: the first this process may use (a separate
        emulator process takes the last)
    lock_memory : mlockall, so that no page fault on the cycle goes to disk
    """

    enabled: bool = False
    priority: int = DEFAULT_RT_PRIORITY
    cpu: int | None = None
    lock_memory: bool = True

    @classmethod
    def for_rig(
        cls, cfg: RigConfig, requested: bool | None = None, priority: int | None = None, cpu: int | None = None
    ) -> RealtimePolicy:
        """The default policy of a rig: real time on hardware or a separate
        emulator process, never with the built-in emulator (it shares this
        process, and a FIFO loop thread would starve it). ``requested``
        True/False overrides; a priority or CPU given asks for it too."""
        if requested is None:
            requested = priority is not None or cpu is not None or not uses_builtin_emulator(cfg)
        return cls(bool(requested), DEFAULT_RT_PRIORITY if priority is None else priority, cpu)


def loop_settings(cfg: RigConfig) -> LoopSettings:
    """The loop's limits from the rig file's ``[rig.limits]`` and ``[gyro.status]``."""
    lim = cfg.rig.limits
    status = cfg.gyro.status
    stop = frozenset(name for name in FLAGS if getattr(status, name) is StatusReaction.STOP)
    mapping = cfg.gyro_mapping()
    return LoopSettings(
        cfg.rig.sample_time_s,
        gyro_timeout_s=lim.gyro_timeout_s,
        max_lost_s=lim.max_lost_s,
        max_saturation_s=lim.max_saturation_s,
        max_sample_age_s=lim.max_sample_age_s,
        max_stall_s=lim.max_stall_s,
        status_stop=stop,
        used_channels=(int(mapping.az), int(mapping.el)),
        current_limit_A=lim.current_limit_A,
    )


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


@dataclass(frozen=True)
class RunOutcome:
    """What one session run left behind.

    Attributes
    ----------
    run_dir : the run directory (resolved rig file, controller, samples, log, summary)
    result : the loop's result (why it stopped, statistics, safe stop)
    summary : what ``summary.json`` holds
    procedure : the procedure's outcome (dwells on the sample clock), if one ran
    """

    run_dir: Path
    result: LoopResult
    summary: dict[str, object]
    procedure: ProcedureOutcome | None = None


class Session:
    """The rig of a rig file, run by run.

    Parameters
    ----------
    cfg : the rig
    runs_root : where run directories go
    time_mode : the built-in emulator's time mode (None: the rig file's)
    realtime : the loop thread's policy (see :meth:`RealtimePolicy.for_rig`)
    status : where the status line and the real-time line go (None: nowhere)
    progress : one line per dwell of a procedure, and other progress notes

    Raises
    ------
    ConfigError
        The rig file asks the built-in emulator for a fault it cannot inject.
    """

    def __init__(
        self,
        cfg: RigConfig,
        runs_root: Path = Path("runs"),
        time_mode: TimeMode | None = None,
        realtime: RealtimePolicy = RealtimePolicy(),
        status: TextIO | None = None,
        progress: Callable[[str], None] | None = None,
    ) -> None:
        if uses_builtin_emulator(cfg):
            try:  # a fault the built-in emulator cannot inject: refused before any run directory
                emulator_config(cfg).check_faults()
            except ValueError as exc:
                raise ConfigError(f"{cfg.source}: [emulator] faults: {exc}") from None
        self.cfg = cfg
        self.runs_root = Path(runs_root)
        self.time_mode = time_mode
        builtin_mode = TimeMode(cfg.emulator.time_mode) if uses_builtin_emulator(cfg) else TimeMode.REALTIME
        if (time_mode or builtin_mode) is not TimeMode.LOCKSTEP:
            check_real_time_limits(cfg)  # before any run directory or device
        self.realtime = realtime
        self.status = status
        self.progress = progress

    def new_run_directory(self, label: str) -> Path:
        """A fresh run directory with the resolved rig file in it."""
        run_dir = new_run_directory(self.runs_root, label)
        (run_dir / "rig.toml").write_text(f"# resolved rig file of this run (from {self.cfg.source})\n" + to_toml(self.cfg))
        return run_dir

    def run(
        self,
        controller: StepController,
        *,
        label: str = "run",
        duration_s: float | None = None,
        procedure: Procedure | None = None,
        artifact_path: Path | None = None,
        run_dir: Path | None = None,
        summary: Mapping[str, object] | None = None,
        prepare: Callable[[ControlLoop, RigHardware], None] | None = None,
        stream: SampleStream | None = None,
        status_detail: Callable[[], str] | None = None,
    ) -> RunOutcome:
        """One loop run on the rig; returns its run directory and result.

        Parameters
        ----------
        controller : what computes the current from the rate error (the
            run-time controller; the zero-gain one for an open loop)
        label : the run directory's suffix
        duration_s : the loop stops after this long (None: on a stop, or at
            the procedure's end)
        procedure : a generator of steps run beside the loop by the scheduler;
            with a ``duration_s`` it may read back what the loop recorded
            (``Collect``: the rows go through a tap that keeps the run's rows
            in memory on their way to the sample log)
        artifact_path : the controller artifact, copied into the run directory
        run_dir : a run directory made by :meth:`new_run_directory` (default: a new one)
        summary : entries the job adds to ``summary.json``
        prepare : called with the loop and the opened rig before the loop
            starts (tests set injections or fault triggers there)
        stream : every recorded row also goes into this shared-memory stream,
            on its way to the sample log, for a consumer in another process
            (a live identification); the loop only writes a row into it
        status_detail : the status line's figures after the time and the
            drives' states (default: the loop's rates, errors and latency)

        Never raises for what the loop handles (the result says why it
        stopped).

        Raises
        ------
        BusError, GyroPortError
            The rig cannot be opened (nothing was enabled).
        ConfigError
            A free-running gyro sends at another rate than ``[rig]
            sample_rate_hz`` (measured before anything is enabled; see
            :func:`rig.session.hardware.check_gyro_sample_rate`).
        """
        run_dir = run_dir if run_dir is not None else self.new_run_directory(label)
        if artifact_path is not None and artifact_path.resolve() != (run_dir / "controller.json").resolve():
            shutil.copyfile(artifact_path, run_dir / "controller.json")
        settings = loop_settings(self.cfg)
        if self.realtime.enabled:
            settings = replace(settings, spin_before_sample_s=REALTIME_SPIN_S)
        started = time.time()
        # before the pinning below: the CPUs other than the loop's are those of
        # the affinity set as it was
        helpers = self._helper_cpus()
        # SCHED_FIFO before the rig is opened: the threads it starts (the
        # notifier that answers the bring-up's SDOs, the sample writer) hold
        # the GIL at times, and at normal priority any busy process could
        # preempt them holding it, and so delay the master heartbeat.
        with (
            _summary_if_not_started(run_dir, self.cfg, started) as loop_started,
            _session_log(run_dir),
            self._can_trace(run_dir, helpers) as trace,
            self._pinned() as pin_line,
            self._fifo() as fifo_line,
            open_rig(self.cfg, self.time_mode, trace) as hw,
        ):
            log.info("session %s on %s", run_dir.name, hw.description)
            # before anything is enabled: a gyro at another rate than the
            # rig's would run the controller at the wrong rate, unnoticed
            gyro_rate = check_gyro_sample_rate(hw, self.cfg)
            # Real time: nothing but the loop at its priority on its CPU. The
            # sample writer is a process on the other CPUs; the master
            # heartbeat's watch (started here, enable() finds it running)
            # stays on the loop's CPU one priority below it, and the status
            # line at normal priority. A thread of this process on a CPU
            # where another real-time process runs (an emulator) can be
            # preempted holding the GIL, and the loop then waits for it: the
            # watch, awake every 10 ms, cost milliseconds at p99 there.
            recorder = SampleRecorder(run_dir, writer_cpus=helpers)
            sink: Recorder = recorder if stream is None else stream.tee(recorder)
            if self.realtime.enabled and self.realtime.priority:
                # a bus that refuses it now refuses enable() too: the loop reports it
                with threads_below(self.realtime.priority), contextlib.suppress(BusError):
                    hw.amplifiers.start_heartbeat()
            tap = None
            if procedure is not None and duration_s is not None:
                tap = SampleTap(DTYPE, round(duration_s / settings.sample_time_s) + 1, sink)
            loop = ControlLoop(
                hw.gyro, hw.amplifiers, controller, settings, sink if tap is None else tap,
                hw.gyro.discard_input, hw.gyro.wait_for_input,
            )  # fmt: skip
            # Not recording is not running blind: the writer's first error stops the loop.
            recorder.on_error = lambda exc: loop.trip(
                StopReason.RECORD_FAILED, f"sample log in {recorder.dir}: {_os_error_text(exc)}"
            )
            if prepare is not None:
                prepare(loop, hw)
            outcome: ProcedureOutcome | None = None
            try:
                with terminate_as_interrupt(), contextlib.ExitStack() as stack:
                    if self.status is not None:
                        stack.enter_context(StatusLine(loop, hw.amplifiers, self.status, detail=status_detail))
                    rt_line = ", ".join(x for x in (fifo_line, pin_line) if x) or None
                    if rt_line is not None:
                        log.info("real time: %s", rt_line)
                        if self.status is not None:
                            self.status.write(f"{rt_line}\n")
                            self.status.flush()
                    loop_started.set()
                    if procedure is None:
                        result = loop.run(duration_s)
                    else:
                        outcome = Scheduler(loop, self.progress, tap).run(procedure, duration_s)
                        result = outcome.loop
            finally:
                if stream is not None:
                    stream.end()
                record_error = None
                try:
                    recorder.close()
                except OSError as exc:
                    record_error = str(exc)
                    log.info("%s", exc)  # in the summary, and in the stop reason
            log.info("loop stopped: %s %s", result.reason.value, result.detail)
            doc: dict[str, object] = {
                **result.summary(),
                "latency_s": _recorded_latency(run_dir, result),
                "rig": hw.description,
                "started_unix_s": started,
                "sample_rate_hz": self.cfg.rig.sample_rate_hz,
                "gyro_rate_measured_hz": None if gyro_rate is None else gyro_rate.rate_hz,
                "bus_load_estimate": bus_load(self.cfg),
                "rows_written": recorder.rows_written,
                "record_error": record_error,
                "writer_fell_behind": recorder.extra_buffers,
                "emulator_error": repr(hw.emulator.error) if hw.emulator and hw.emulator.error else None,
                "emulated_drives_after_stop": _emulated_drives(hw),
            }
            if artifact_path is not None:
                doc["controller"] = str(artifact_path)
            if rt_line is not None:
                doc["realtime"] = rt_line
            if outcome is not None:
                doc["procedure"] = {
                    "completed": outcome.completed,
                    "error": outcome.error,
                    "dwells": len(outcome.windows),
                    "late_steps": outcome.late_steps,
                }
            doc.update(summary or {})
        trace_error = None
        if trace is not None and trace.summary is not None:  # closed once the drives were safe
            doc["can_trace"] = trace.summary.document()
            trace_error = trace.summary.error
        try:
            write_json(run_dir / "summary.json", doc)
        except OSError as exc:
            # one message for all that was lost (a run directory removed
            # mid-run takes the trace with it): no separate warning before it
            raise RecordError(
                f"summary.json could not be written to {run_dir}: {_os_error_text(exc)}; the loop stopped: "
                f"{result.reason.value}{': ' + result.detail if result.detail else ''}, "
                f"safe stop {'confirmed' if result.safe_stop_ok else 'NOT confirmed'}"
                + (f"; CAN trace: {trace_error}" if trace_error else "")
            ) from exc
        if trace_error:
            log.warning("CAN trace: %s", trace_error)
        return RunOutcome(run_dir, result, doc, outcome)

    @contextlib.contextmanager
    def _can_trace(self, run_dir: Path, helpers: frozenset[int] | None) -> Iterator[CanTrace | None]:
        """The run's CAN trace (None when the rig file turns it off), closed on the way out.

        Entered before the real-time policy, so that its writer thread does not
        run at the loop's priority; in real time the thread moves itself to the
        loop's CPU (see CanTrace) and holds the GIL only between its writes.
        """
        fmt = self.cfg.records.can_trace
        if fmt is TraceFormat.OFF:
            yield None
            return
        trace = CanTrace(
            run_dir, fmt, self.cfg.records.can_trace_ring_frames,
            converter_cpus=set(helpers) if helpers else None,
            writer_cpu=self._loop_cpu() if self.realtime.enabled else None,
        )  # fmt: skip
        try:
            yield trace
        finally:
            trace.close()

    def _helper_cpus(self) -> frozenset[int] | None:
        """Real time: the CPUs other than the loop's, for its helper threads (None: none, or not real time)."""
        if not self.realtime.enabled:
            return None
        return other_cpus(self._loop_cpu())

    def _loop_cpu(self) -> int:
        """The loop's CPU in real time: the policy's, else the first one this process may use."""
        return self.realtime.cpu if self.realtime.cpu is not None else default_cpus()[0]

    @contextlib.contextmanager
    def _pinned(self) -> Iterator[str | None]:
        """The calling thread on the policy's CPU while the block runs (threads started meanwhile inherit it)."""
        if not self.realtime.enabled:
            yield None
            return
        cpu = self._loop_cpu()
        affinity = os.sched_getaffinity(0)
        try:
            yield apply_realtime(None, cpu).description
        finally:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, affinity)

    @contextlib.contextmanager
    def _fifo(self) -> Iterator[str | None]:
        """The calling thread at SCHED_FIFO with locked memory while the block runs."""
        p = self.realtime
        if not p.enabled or not (p.priority or p.lock_memory):
            yield None
            return
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        try:
            # Threads the loop starts inherit its priority: the master heartbeat
            # (started by enable()) must not wait behind normal-priority work,
            # and at equal SCHED_FIFO priority it never preempts the loop. A
            # procedure's thread lowers itself (rig.procedures.scheduler).
            yield apply_realtime(p.priority or None, None, lock_memory=p.lock_memory).description
        finally:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, param)
            if p.lock_memory:
                _munlockall()


@contextlib.contextmanager
def _summary_if_not_started(run_dir: Path, cfg: RigConfig, started_unix_s: float) -> Iterator[threading.Event]:
    """A ``summary.json`` for a run refused before its loop started (the body sets the event then).

    A refusal (the gyro at another rate, a bus that cannot be opened, Ctrl-C
    during the bring-up) leaves the run directory with the resolved rig file
    and the session log: the summary says why nothing ran, and that the
    drives were never enabled (only the loop enables them).
    """
    loop_started = threading.Event()
    try:
        yield loop_started
    except BaseException as exc:
        if not loop_started.is_set():
            detail = "interrupted before the loop started" if isinstance(exc, KeyboardInterrupt) else _os_error_text(exc)
            doc = {
                "stop_reason": NOT_STARTED,
                "stop_detail": detail,
                "drives_enabled": False,
                "rig": cfg.source,
                "started_unix_s": started_unix_s,
                "sample_rate_hz": cfg.rig.sample_rate_hz,
            }
            try:
                write_json(run_dir / "summary.json", doc)
            except OSError as write_error:  # the refusal itself is what the caller reports
                log.warning("summary.json could not be written to %s: %s", run_dir, _os_error_text(write_error))
        raise


def _os_error_text(exc: BaseException) -> str:
    """An OS error in a few words ("No such file or directory: 'x'"), anything else as it prints."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror + (f": {exc.filename!r}" if exc.filename else "")
    return str(exc) or type(exc).__name__


def _munlockall() -> None:
    import ctypes
    import ctypes.util

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(ctypes.util.find_library("c")).munlockall()


def _recorded_latency(run_dir: Path, result: LoopResult) -> dict[str, float]:
    """Latency statistics over every recorded sample (the loop's own cover
    its in-memory window only, which a long run outgrows)."""
    try:
        latency = np.asarray(read_samples(run_dir)["latency_s"])
    except (OSError, ValueError):
        return result.latency_s
    return latency_statistics(latency) if latency.size else result.latency_s


def _emulated_drives(hw: RigHardware) -> dict[str, dict[str, object]] | None:
    if hw.emulator is None:
        return None
    return {
        axis: {"state": d.state.name, "current_ref_A": d.current_ref_A}
        for axis, d in (("az", hw.emulator.az), ("el", hw.emulator.el))
    }


_LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


@contextlib.contextmanager
def _session_log(run_dir: Path) -> Iterator[None]:
    """Every log record of the run (INFO and up, any logger) into ``run_dir/session.log``."""
    handler = logging.FileHandler(run_dir / "session.log", encoding="utf-8")
    handler.setFormatter(logging.Formatter(_LOG_FORMAT))
    handler.setLevel(logging.INFO)
    root = logging.getLogger()
    previous = root.level
    if root.level > logging.INFO or root.level == logging.NOTSET:
        root.setLevel(logging.INFO)
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.setLevel(previous)
        handler.close()
