"""The gyro-paced stabilization loop.

Each cycle::

    datagram -> rates [rad/s] -> y_fb = rate + d          (eq 8, eq 26)
      -> e = r - y_fb -> controller output u = C x + D e (clamp, slew)
      -> + injected current (identification), clamped again
      -> both RPDOs + SYNC                                  (sent at once)
      -> the controller's next state (anti-windup)          (after the command)
      -> receive what the drives sent (TPDO, EMCY)
      -> log row into a preallocated block

The command leaves as soon as the datagram is decoded: no logging I/O, no
numpy on the way to the SYNC (a ``RuntimeController`` is stepped in floats,
its output before the SYNC and its next state after it: ``output_values``,
``update_state``), no allocation beyond Python floats and small lists, and the
garbage collector collected before the drives are enabled and frozen for the
run. Every exit path (end of the run, a safety condition, Ctrl-C, any
exception) ends in the safe stop: zero current, drives disabled, the master
heartbeat stopped, the reason recorded.

Time. The watchdogs on lost samples and saturation count time on the gyro's
own sample clock (sample periods, lost and dropped samples included): real
time on hardware, the emulated time in lockstep. A gyro silence is wall time
(the read's timeout).

Stalls. A sample's arrival is its decoding time when the reader waited for
it; a backlog read in one go (the loop was held up while samples queued) has
one decoding time for all, so their arrivals are estimated from the previous
sample's, one sample period per counter step, never later than the decoding.
A sample older than ``max_sample_age_s`` when the loop takes it is stale: it
is recorded (``stale`` = 1) but not acted on, nothing is sent for it, and the
loop resynchronizes on the first fresh one; each such stall is in the result.
A stall longer than ``max_stall_s`` is a safe stop ("loop stalled").

Compiled. Where the configuration allows it the steady-state cycles run in
C (:mod:`rig.loop.fastcycle`), bit for bit this cycle's, which takes over
for everything else; ``LoopResult.cycle`` says which ran. This cycle is the
reference.
"""

from __future__ import annotations

import enum
import gc
import logging
import math
import threading
import time
import traceback
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from drivers.errors import (
    AmplifierEmergencyError,
    AmplifierError,
    AmplifierFaultError,
    AmplifierInFaultError,
    BusError,
    GyroError,
    GyroTimeoutError,
)
from drivers.roles import Arrival, DriveLimitFlag, RateGyro, StopReport
from rig.loop import fastcycle
from rig.loop.gyro_status import GyroStatusPolicy
from rig.loop.injection import AxisInjection

_log = logging.getLogger(__name__)

_GIL_A, _GIL_B, _GIL_OUT = np.ones((1, 1)), np.ones(1), np.zeros(1)

#: What a refusal to enable a drive in fault says to do (the loop never resets a drive).
RESET_HINT = "'gimbal-rig reset' shows its error history and resets it on request"


def hand_over_gil() -> None:
    """Release the GIL and take it back (about 0.6 µs): the one point of each
    cycle where the session's other threads (the master heartbeat, an
    in-process emulator's housekeeping, a procedure's scheduler) get their
    turn when nothing in the cycle blocks (lockstep, a gyro read that finds
    its datagram waiting). Without it they wait for the interpreter's switch
    interval (5 ms, about 170 samples of a lockstep run): a procedure's steps
    landed late and a real-time heartbeat went missing. A numpy BLAS call is
    the cheapest call that releases the GIL; ``time.sleep(0)`` is a syscall.
    """
    np.dot(_GIL_A, _GIL_B, out=_GIL_OUT)


class CyclicAmplifiers(Protocol):
    """What the loop needs of the amplifiers (``CurrentAmplifierPair``)."""

    @property
    def az(self) -> DriveLimitFlag: ...
    @property
    def el(self) -> DriveLimitFlag: ...
    def enable(self) -> None: ...
    def send_currents(self, current_az_A: float, current_el_A: float) -> None: ...
    def receive(self) -> None: ...
    def disable(self) -> StopReport: ...
    def stop_heartbeat(self) -> None: ...


class Recorder(Protocol):
    """Where the loop puts each sample's row (``rig.session.runlog.SampleRecorder``)."""

    def record(self, values: tuple[float, ...]) -> None: ...


class StepController(Protocol):
    """What the loop needs of a controller: ``controller.runtime.RuntimeController``,
    or an excitation source in its place (identification).

    A controller that also has ``output_values(errors) -> applied`` and
    ``update_state()`` (lists of floats) with ``computed_values`` and
    ``saturated_values`` (as ``RuntimeController`` has) is stepped through
    those, in two halves around the command: no array on the cycle.
    """

    @property
    def u(self) -> np.ndarray: ...  # the computed (unlimited) output of the last step
    @property
    def saturated(self) -> np.ndarray: ...  # which axes the last step limited

    def step(self, error_rad_s: np.ndarray) -> np.ndarray: ...


class StopReason(enum.Enum):
    COMPLETED = "completed"  # the requested duration ran out
    REQUESTED = "requested"  # stop() from another thread (a scheduler)
    INTERRUPTED = "interrupted"  # Ctrl-C / SIGINT / SIGTERM
    GYRO_TIMEOUT = "gyro timeout"
    LOST_SAMPLES = "lost gyro samples"
    GYRO_ERROR = "gyro error"
    DRIVE_FAULT = "drive fault"
    EMERGENCY = "drive emergency (EMCY)"
    BUS_ERROR = "CAN bus error"
    SATURATION = "current saturated too long"
    GYRO_STATUS = "gyro status flag"
    STALLED = "loop stalled"
    RECORD_FAILED = "sample log could not be written"
    ENABLE_FAILED = "drives could not be enabled"
    EXCEPTION = "exception in the loop"


class _StatsBuffers:
    """The cycle's running figures in ``array.array`` buffers and the numpy views
    of them that :class:`LoopStats` publishes."""

    def __init__(self, n_latencies: int) -> None:
        self.sum_sq = array("d", (0.0, 0.0))
        self.last_rate = array("d", (0.0, 0.0))
        self.latencies = array("d", bytes(8 * n_latencies))
        self.sum_sq_array = np.frombuffer(self.sum_sq)
        self.last_rate_array = np.frombuffer(self.last_rate)
        self.latencies_array = np.frombuffer(self.latencies)


class ScheduledAction:
    """A call the loop makes at a sample boundary (see :meth:`ControlLoop.at_sample`).

    Attributes
    ----------
    sample : the index of the first sample that saw the call's effect (set
        when it ran; None until then, and for good if the loop ended first)
    """

    def __init__(self, at_sample: int, call: Callable[[], None], loop: ControlLoop) -> None:
        self.at_sample = at_sample
        self.call = call
        self.sample: int | None = None
        self._done = threading.Event()
        self._loop = loop

    @property
    def done(self) -> bool:
        """The loop ran the call, or it never will (cancelled, or the loop ended)."""
        return self._done.is_set()

    def wait(self, timeout_s: float | None = None) -> int | None:
        """Block until the loop ran the call (its sample index) or never will (None).

        With a timeout, None also when it has not run yet (see :attr:`done`).
        """
        self._done.wait(timeout_s)
        return self.sample

    def cancel(self) -> None:
        """Withdraw the call if the loop has not made it yet."""
        self._loop._withdraw(self)


class _SafetyTripError(Exception):
    def __init__(self, reason: StopReason, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


@dataclass(frozen=True)
class LoopSettings:
    """Limits the loop enforces (the controller clamps and slew-limits itself).

    Attributes
    ----------
    sample_time_s : the gyro's sample period T
    gyro_timeout_s : safe stop when no sample arrives for this long (wall time)
    max_lost_s : safe stop when the samples lost in a row span more than this
        (gyro time: lost samples x T)
    max_saturation_s : safe stop when a current stays limited longer than this (gyro time)
    max_sample_age_s : a sample older than this (at least 2 T) is dropped, not acted on
    max_stall_s : safe stop when a sample is older than this (the loop stalled)
    first_sample_timeout_s : the gyro timeout of the first sample
    spin_before_sample_s : real time: busy-poll the gyro from this long
        before the next sample is due until as long after (0: just block in
        the read). See ``Stim300Gyro.wait_for_input``; the loop needs
        ``wait_for_input`` then.
    status_stop : the gyro status flags that stop the loop (see
        :class:`rig.loop.gyro_status.GyroStatusPolicy`); the others are counted
    used_channels : the gyro channels (0 = X, 1 = Y, 2 = Z) that measure an axis
    compiled_cycle : see :mod:`rig.loop.fastcycle` (False: the Python cycle only)
    """

    sample_time_s: float
    gyro_timeout_s: float = 0.05
    max_lost_s: float = 0.002
    max_saturation_s: float = 1.0
    max_sample_age_s: float = 0.001
    max_stall_s: float = 0.1
    first_sample_timeout_s: float = 2.0
    spin_before_sample_s: float = 0.0
    status_stop: frozenset[str] = frozenset(("system_integrity", "startup", "overload", "channel_error"))
    used_channels: tuple[int, ...] = (0, 1, 2)
    #: The clamp of a command with an injected current in it (the
    #: controller clamps its own output; the sum is clamped here).
    current_limit_A: float = math.inf
    #: Run the steady-state cycles compiled (:mod:`rig.loop.fastcycle`) where
    #: the configuration allows; False: always the Python cycle (the reference).
    compiled_cycle: bool = True

    @property
    def max_lost_samples(self) -> int:
        """The longest run of lost samples allowed."""
        return math.floor(self.max_lost_s / self.sample_time_s + 1e-9)

    @property
    def stale_after_s(self) -> float:
        """The age beyond which a sample is stale: ``max_sample_age_s``, at least two periods."""
        return max(self.max_sample_age_s, 2.0 * self.sample_time_s)


@dataclass(frozen=True)
class Stall:
    """One stall: the loop fell behind the gyro and dropped the stale samples.

    Attributes
    ----------
    sample : the index of the first stale sample
    counter : its gyro counter
    behind_s : how old that sample was when the loop took it (the stall's length)
    dropped : the stale samples dropped before the loop was back in step
    """

    sample: int
    counter: int
    behind_s: float
    dropped: int

    def summary(self) -> dict[str, object]:
        return {"sample": self.sample, "counter": self.counter, "behind_s": self.behind_s, "dropped": self.dropped}


#: Stalls kept in the result (all are counted; the sample log has every stale row).
MAX_STALLS_KEPT = 100


@dataclass
class LoopStats:
    """Running figures, readable from another thread (the status line)."""

    samples: int = 0
    lost_samples: int = 0
    saturated_samples: int = 0
    #: of those, samples in which a drive reported "internal limit active" (statusword bit 11)
    drive_limited_samples: int = 0
    #: the same per drive
    drive_limited_samples_az: int = 0
    drive_limited_samples_el: int = 0
    stale_samples: int = 0
    stall_count: int = 0
    longest_stall_s: float = 0.0
    stalls: list[Stall] = field(default_factory=list)  # the first MAX_STALLS_KEPT
    sum_sq_error_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(2))
    last_rate_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(2))
    last_latency_s: float = 0.0
    #: the latest latencies, sample k at ``k % latencies_s.size`` (a ring:
    #: the whole run's are in the sample log); NaN for a stale sample
    latencies_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def rms_error_rad_s(self) -> np.ndarray:
        return np.sqrt(self.sum_sq_error_rad_s / max(self.samples - self.stale_samples, 1))


@dataclass(frozen=True)
class LoopResult:
    reason: StopReason
    detail: str
    samples: int
    lost_samples: int
    saturated_time_s: float
    rms_error_rad_s: tuple[float, float]
    latency_s: dict[str, float]
    safe_stop_ok: bool
    wall_time_s: float
    stale_samples: int = 0
    stall_count: int = 0
    longest_stall_s: float = 0.0
    stalls: tuple[Stall, ...] = ()  # the first MAX_STALLS_KEPT
    gyro_status: dict[str, object] = field(default_factory=dict)
    #: what the safe stop confirmed, per drive, and what failed (``StopReport.summary``)
    safe_stop: dict[str, object] = field(default_factory=dict)
    #: of ``saturated_time_s``, how long a drive limited its current itself (statusword bit 11)
    drive_limited_time_s: float = 0.0
    #: the same per axis (``{"az": s, "el": s}``)
    drive_limited_time_by_axis_s: dict[str, float] = field(default_factory=dict)
    #: which cycle ran: "compiled" (with the Python cycle for what it hands
    #: back) or "python", and why not compiled ("" when it was)
    cycle: str = "python"
    cycle_note: str = ""
    #: what the compiled cycle handed to the Python cycle, by kind (``rig.loop.fastcycle.CODES``)
    cycle_handbacks: dict[str, int] = field(default_factory=dict)

    @property
    def fault(self) -> bool:
        return self.reason not in (StopReason.COMPLETED, StopReason.REQUESTED)

    def summary(self) -> dict[str, object]:
        return {
            "stop_reason": self.reason.value,
            "stop_detail": self.detail,
            "samples": self.samples,
            "lost_samples": self.lost_samples,
            "stale_samples": self.stale_samples,
            "stalls": {
                "count": self.stall_count,
                "longest_s": self.longest_stall_s,
                "first": [s.summary() for s in self.stalls],
            },
            "gyro_status": self.gyro_status,
            "saturated_time_s": self.saturated_time_s,
            "drive_limited_time_s": self.drive_limited_time_s,
            "drive_limited_time_by_axis_s": self.drive_limited_time_by_axis_s,
            "rms_error_az_rad_s": self.rms_error_rad_s[0],
            "rms_error_el_rad_s": self.rms_error_rad_s[1],
            "latency_s": self.latency_s,
            "safe_stop_ok": self.safe_stop_ok,
            "safe_stop": self.safe_stop,
            "wall_time_s": self.wall_time_s,
            "cycle": self.cycle,
            "cycle_note": self.cycle_note,
            "cycle_handbacks": self.cycle_handbacks,
        }


#: How many of the latest latencies the loop keeps in memory (8 MiB; 8.7 min
#: at 2 kHz). The sample log keeps every one; a session's summary is over those.
LATENCY_WINDOW = 1 << 20


def latency_statistics(latencies_s: np.ndarray) -> dict[str, float]:
    """p50, p99, p99.9 and max of the latencies of the samples acted on (stale ones are NaN)."""
    latencies_s = latencies_s[np.isfinite(latencies_s)]
    if latencies_s.size == 0:
        return {}
    p50, p99, p999 = np.percentile(latencies_s, [50.0, 99.0, 99.9])
    return {"p50": float(p50), "p99": float(p99), "p99.9": float(p999), "max": float(latencies_s.max())}


class ControlLoop:
    """The stabilization loop on a rate gyro and two current amplifiers.

    Parameters
    ----------
    gyro : the rate source (``Stim300Gyro`` on a serial port or the emulator's pty)
    amplifiers : the two drives (``CurrentAmplifierPair``)
    controller : the run-time controller (limits and anti-windup inside)
    settings : safety limits
    recorder : where samples go (``None``: not recorded)
    discard_stale : called once after the drives are enabled, before the first
        cycle, to drop gyro samples that queued up meanwhile (e.g.
        ``Stim300Gyro.discard_input``): a free-running gyro keeps sending during
        the bring-up, and those samples are stale, not latency to act on
    wait_for_input : ``Stim300Gyro.wait_for_input``, used when
        ``settings.spin_before_sample_s`` > 0, and after scheduled calls to
        see whether newer samples came in meanwhile
    """

    def __init__(
        self,
        gyro: RateGyro,
        amplifiers: CyclicAmplifiers,
        controller: StepController,
        settings: LoopSettings,
        recorder: Recorder | None = None,
        discard_stale: Callable[[], None] | None = None,
        wait_for_input: Callable[[float, float], bool] | None = None,
    ) -> None:
        self.gyro = gyro
        self.amplifiers = amplifiers
        self.controller = controller
        self.settings = settings
        self.recorder = recorder
        self._discard_stale = discard_stale
        self._wait_for_input = wait_for_input if settings.spin_before_sample_s > 0.0 else None
        self._input_waiting = wait_for_input  # with times past: "is a newer sample in?"
        self.az = AxisInjection()
        self.el = AxisInjection()
        self.stats = LoopStats()
        self._stop = threading.Event()
        self._actions: list[ScheduledAction] = []  # sorted by at_sample
        self._actions_lock = threading.Lock()
        self._next_action_sample: float = math.inf  # read by the cycle, once a sample
        # the stop flag and the next action's sample for the compiled cycle, written with them
        self._control = array("d", (0.0, math.inf))
        #: which cycle the last run used ("compiled" or "python") and why not compiled
        self.cycle = "python"
        self.cycle_note = ""
        #: what the compiled cycle handed back to the Python cycle in the last run, by kind
        self.cycle_handbacks: dict[str, int] = {}
        self.finished = threading.Event()  # set when run() has returned or will at once
        self._trip: tuple[StopReason, str] | None = None
        self._stall_start = (0, 0, 0.0)  # (sample, counter, age) of the stall under way
        self._in_stall = False
        self.status_policy = GyroStatusPolicy(settings.status_stop, settings.used_channels)

    def trip(self, reason: StopReason, detail: str) -> None:
        """Stop the loop for a safety reason found outside it (thread-safe), e.g.
        the sample writer's failure: the result then says ``reason``, ``detail``.
        The first trip wins."""
        if self._trip is None:
            self._trip = (reason, detail)
        self._control[0] = 1.0
        self._stop.set()

    def stop(self) -> None:
        """Ask the loop to stop at the next sample boundary (thread-safe)."""
        self._control[0] = 1.0
        self._stop.set()

    def at_sample(self, sample: int, call: Callable[[], None]) -> ScheduledAction:
        """Have the loop make ``call`` between samples ``sample - 1`` and ``sample``
        (thread-safe): sample ``sample`` is the first to see its effect, e.g. a
        new injection signal. A sample index already passed means the next
        boundary; the handle tells which sample it was. Samples count from 0
        at the first sample of :meth:`run`.
        """
        action = ScheduledAction(int(sample), call, self)
        with self._actions_lock:
            if self.finished.is_set():
                action._done.set()  # the loop is over: never run
                return action
            self._actions.append(action)
            self._actions.sort(key=lambda a: a.at_sample)
            self._set_next_action(self._actions[0].at_sample)
        return action

    def _set_next_action(self, sample: float) -> None:
        self._next_action_sample = sample
        self._control[1] = sample

    def _withdraw(self, action: ScheduledAction) -> None:
        with self._actions_lock:
            if action in self._actions:
                self._actions.remove(action)
                self._set_next_action(self._actions[0].at_sample if self._actions else math.inf)
                action._done.set()

    def _run_actions(self, k: int) -> None:
        with self._actions_lock:
            due = [a for a in self._actions if a.at_sample <= k]
            self._actions = [a for a in self._actions if a.at_sample > k]
            self._set_next_action(self._actions[0].at_sample if self._actions else math.inf)
        try:
            for a in due:
                a.call()  # an exception ends the loop (EXCEPTION) ...
                a.sample = k
        finally:
            for a in due:  # ... and every waiter of this boundary is released
                a._done.set()

    def _cancel_actions(self) -> None:
        with self._actions_lock:
            self.finished.set()
            pending, self._actions = self._actions, []
            self._set_next_action(math.inf)
        for a in pending:
            a._done.set()

    def run(self, duration_s: float | None = None) -> LoopResult:
        """Enable the drives, run until ``duration_s`` or a stop, safe-stop.

        Never raises for what the loop handles (safety conditions, driver
        errors, Ctrl-C, exceptions in the step): the result says why it
        stopped. The safe stop runs in a ``finally``.
        """
        n_samples = math.inf if duration_s is None else round(duration_s / self.settings.sample_time_s)
        # The stats' arrays are numpy views of array.array buffers: the cycle
        # writes the buffers (no numpy dispatch), readers see the arrays.
        buffers = _StatsBuffers(max(1, int(min(n_samples, LATENCY_WINDOW))))
        latencies = buffers.latencies_array
        self.stats = LoopStats(
            sum_sq_error_rad_s=buffers.sum_sq_array, last_rate_rad_s=buffers.last_rate_array, latencies_s=latencies
        )
        self._trip = None
        self._in_stall = False
        self.cycle, self.cycle_note, self.cycle_handbacks = "python", "", {}
        self.status_policy = GyroStatusPolicy(self.settings.status_stop, self.settings.used_channels)
        self.finished.clear()
        reason, detail = StopReason.COMPLETED, ""
        t_start = time.monotonic()
        gc_was_enabled = gc.isenabled()
        try:
            # A full collection holds the GIL for tens to hundreds of ms: done
            # before the drives are enabled, it cannot delay the master
            # heartbeat or the first cycles. Objects the bring-up creates stay
            # young, and nothing collects them during the run.
            gc.collect()
            gc.disable()
            try:
                self.amplifiers.enable()
            except AmplifierInFaultError as exc:  # never reset here: the operator looks first
                raise _SafetyTripError(StopReason.ENABLE_FAILED, f"{exc}: {RESET_HINT}") from exc
            except (AmplifierError, BusError) as exc:
                raise _SafetyTripError(StopReason.ENABLE_FAILED, str(exc)) from exc
            gc.freeze()  # constant time: the generations are moved, not traversed
            if self._discard_stale is not None:
                self._discard_stale()
            self._cycle_all(n_samples, buffers)
            if self._trip is not None:
                reason, detail = self._trip
            elif self._stop.is_set():
                reason = StopReason.REQUESTED
        except _SafetyTripError as exc:
            reason, detail = exc.reason, str(exc)
        except GyroTimeoutError as exc:
            reason, detail = StopReason.GYRO_TIMEOUT, str(exc)
        except GyroError as exc:
            reason, detail = StopReason.GYRO_ERROR, str(exc)
        except AmplifierEmergencyError as exc:
            reason, detail = StopReason.EMERGENCY, str(exc)
        except AmplifierFaultError as exc:
            reason, detail = StopReason.DRIVE_FAULT, str(exc)
        except BusError as exc:
            reason, detail = StopReason.BUS_ERROR, str(exc)
        except AmplifierError as exc:
            reason, detail = StopReason.DRIVE_FAULT, str(exc)
        except KeyboardInterrupt:
            reason, detail = StopReason.INTERRUPTED, "interrupted (Ctrl-C or signal)"
        except Exception as exc:
            reason = StopReason.EXCEPTION
            detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        finally:
            if gc_was_enabled:
                gc.enable()
            gc.unfreeze()
            safe_ok, safe_stop = self._safe_stop()
            self._cancel_actions()
            if self._in_stall:  # the run ended inside a stall
                self._back_in_step(self.stats.samples)
        if self._trip is not None and reason is StopReason.REQUESTED:
            reason, detail = self._trip  # tripped while a stop was under way
        s = self.stats
        n = s.samples
        T = self.settings.sample_time_s
        rms = s.rms_error_rad_s()
        return LoopResult(
            reason,
            detail,
            n,
            s.lost_samples,
            s.saturated_samples * T,
            (float(rms[0]), float(rms[1])),
            latency_statistics(latencies[: min(n, latencies.size)]),  # the last LATENCY_WINDOW samples
            safe_ok,
            time.monotonic() - t_start,
            s.stale_samples,
            s.stall_count,
            s.longest_stall_s,
            tuple(s.stalls),
            dict(self.status_policy.summary()),
            safe_stop,
            s.drive_limited_samples * T,
            {"az": s.drive_limited_samples_az * T, "el": s.drive_limited_samples_el * T},
            self.cycle,
            self.cycle_note,
            dict(self.cycle_handbacks),
        )

    def _safe_stop(self) -> tuple[bool, dict[str, object]]:
        """Zero current, drives disabled, heartbeat stopped; never raises.

        Confirmed only when every drive's statusword, read back after the
        disable, shows it (the amplifiers' :class:`~drivers.roles.StopReport`)
        and the heartbeat stopped; what failed is named.
        """
        detail: dict[str, object]
        try:
            report = self.amplifiers.disable()
            ok, detail = report.confirmed, report.summary()
        except Exception as exc:  # the amplifiers' disable never raises: a defect, still a stop
            ok, detail = False, {"confirmed": False, "drives": {}, "failed": f"disable raised {exc!r}"}
        try:
            self.amplifiers.stop_heartbeat()
        except Exception as exc:
            ok = False
            failed = str(detail.get("failed") or "")
            detail["failed"] = "; ".join(x for x in (failed, f"master heartbeat not stopped: {exc!r}") if x)
        return ok, detail

    def _cycle_all(self, n_samples: float, buffers: _StatsBuffers) -> None:
        cfg = self.settings
        gyro, amps, ctrl, rec = self.gyro, self.amplifiers, self.controller, self.recorder
        az, el = self.az, self.el
        stats = self.stats
        error = np.zeros(2)
        # the controller's float interface, where it has one (RuntimeController)
        output_values = getattr(ctrl, "output_values", None)
        update_state = getattr(ctrl, "update_state", None) if output_values is not None else None
        sum_sq = buffers.sum_sq
        sq_az, sq_el = sum_sq.tolist()
        last_rate = buffers.last_rate
        latencies = buffers.latencies
        T = cfg.sample_time_s
        max_sat = max(1, round(cfg.max_saturation_s / T))  # gyro sample periods
        max_lost = cfg.max_lost_samples
        stale_after = cfg.stale_after_s
        status_policy = self.status_policy
        sat_since = -1  # the gyro sample number at which the current saturation began
        # a drive limiting its current itself (its own motor data's limit) is saturation too
        drive_az, drive_el = amps.az, amps.el
        stop = self._stop
        monotonic = time.monotonic
        n_lat = len(latencies)
        # Prime: the first SYNC (with zero current). A lockstep emulator
        # answers it with the first datagram; a free-running gyro ignores it.
        amps.send_currents(0.0, 0.0)
        amps.receive()
        timeout = cfg.first_sample_timeout_s
        wait = self._wait_for_input
        newer_waiting = self._input_waiting
        spin_s = cfg.spin_before_sample_s
        i_limit = cfg.current_limit_A
        due = 0.0  # when the next sample is expected (set after the first)
        t_prev = math.inf  # the previous sample's arrival (none yet: no bound from it)
        behind = False  # in a stall: the previous sample was stale
        n_gyro = 0  # the gyro's sample clock: samples since the first, lost ones included
        u_az = u_el = 0.0  # what the drives were last sent
        k = 0
        fast = self._compiled_cycle(buffers, max_sat, spin_s, wait is not None)
        if fast is not None:
            S = fast.loop_state
            codes = fast.codes
        while k < n_samples and not stop.is_set():
            if fast is not None and k and not behind and not (az.active or el.active):
                # Whole steady-state cycles compiled; at what they hand back the
                # Python cycle below takes over (rig.loop.fastcycle).
                S[0:15] = array("d", (k, n_gyro, sat_since, u_az, u_el, t_prev, due, timeout, sq_az, sq_el,
                                      stats.saturated_samples, stats.drive_limited_samples, stats.last_latency_s,
                                      stats.drive_limited_samples_az, stats.drive_limited_samples_el))  # fmt: skip
                try:
                    code, data = fast.run(n_samples)
                finally:
                    # what the compiled cycles counted, also when they end in an
                    # exception (Ctrl-C, a bus error): the result's figures rest on it
                    k, n_gyro, sat_since = int(S[0]), int(S[1]), int(S[2])
                    u_az, u_el, t_prev, due, timeout, sq_az, sq_el = S[3:10].tolist()
                    stats.saturated_samples, stats.drive_limited_samples = int(S[10]), int(S[11])
                    stats.last_latency_s = S[12]
                    stats.drive_limited_samples_az, stats.drive_limited_samples_el = int(S[13]), int(S[14])
                    stats.samples = k
                if code is not None:
                    if code == codes.AGAIN:
                        continue
                    if code == codes.RECEIVE:
                        amps.receive()
                        continue
                    if code == codes.WATCH:
                        fast.watch(S[15])
                        continue
                    if code == codes.SATURATED:
                        raise _SafetyTripError(
                            StopReason.SATURATION,
                            f"current saturated for {(n_gyro - sat_since + 1) * T:.3f} s "
                            f"(limit {cfg.max_saturation_s} s)" + _drive_limiting(drive_az, drive_el),
                        )
                    if code == codes.TIMEOUT:
                        raise fast.timeout_error(timeout)
                    if code == codes.SEND:
                        amps.send_currents(u_az, u_el)  # raises for the NaN current
                        raise AssertionError(f"currents {u_az!r}, {u_el!r} sent; the compiled cycle refused them")
                    if code == codes.GYRO and data is not None:
                        fast.take_bytes(data)  # then this sample in the Python cycle
                    if not (k < n_samples and not stop.is_set()):
                        break
            if wait is not None and k:
                wait(due - spin_s, due + spin_s)
            sample = gyro.read(timeout)
            t_read = sample.time_s
            lost = sample.lost_before
            # When it arrived: when it was read if the reader waited for it
            # (or it waited alone, out of a stall). In a backlog, a period
            # before the read per sample read behind it, and no later than a
            # period after the previous one per counter step.
            arrival = sample.arrival
            if arrival == _WAITED or (arrival == _WAITING and not behind):
                t_sample = t_read
            else:
                t_sample = t_read - sample.behind * T
                t_next = t_prev + (lost + 1) * T
                if t_next < t_sample:
                    t_sample = t_next
            t_prev = t_sample
            due = t_sample + T
            timeout = cfg.gyro_timeout_s
            n_gyro += lost + 1
            if lost:
                stats.lost_samples += lost
                if lost > max_lost:
                    raise _SafetyTripError(
                        StopReason.LOST_SAMPLES,
                        f"{lost} consecutive gyro samples lost before counter {sample.counter} "
                        f"({lost * T * 1e3:.3g} ms, limit {cfg.max_lost_s * 1e3:g} ms)",
                    )
            status = sample.status
            if status:
                why = status_policy.take(status)
                if why is not None:
                    raise _SafetyTripError(
                        StopReason.GYRO_STATUS,
                        f"{why} at counter {sample.counter}; [gyro.status] says stop on it",
                    )
            age = t_read - t_sample
            stale = age > stale_after
            if k >= self._next_action_sample:  # a scheduler's change, at this boundary
                self._run_actions(k)
                if newer_waiting is not None and newer_waiting(0.0, 0.0):
                    # the calls took long enough for newer samples to arrive:
                    # this one is outdated (never so in lockstep: the next
                    # sample waits for this one's SYNC)
                    stale, age = True, monotonic() - t_sample
            if az.active or el.active:
                d_az = az.disturbance.next_value()
                d_el = el.disturbance.next_value()
                r_az = az.reference.next_value()
                r_el = el.reference.next_value()
            else:  # no procedure's signal in place: zeros, without six calls
                d_az = d_el = r_az = r_el = 0.0
            rate_az = sample.rate_az_rad_s
            rate_el = sample.rate_el_rad_s
            e_az = r_az - (rate_az + d_az)
            e_el = r_el - (rate_el + d_el)
            if stale:
                # Too old to act on: recorded, nothing sent, the next one is waited for.
                latencies[k % n_lat] = _NAN
                k += 1
                stats.samples = k  # counted before the recorder's code runs (see below)
                if rec is not None:
                    rec.record(
                        (t_sample, sample.counter, rate_az, rate_el, d_az, d_el, r_az, r_el, e_az, e_el,
                         u_az, u_el, u_az, u_el, 0.0, 0.0, _NAN, lost, status, age, 1.0)
                    )  # fmt: skip
                self._stale(k - 1, sample.counter, age, behind)  # a stall too long stops here
                behind = True
                amps.receive()  # what the drives sent meanwhile (EMCY, TPDO)
                continue
            if behind:
                behind = False
                self._back_in_step(k)
            # Python floats from here on: numpy scalars cost more in the
            # drivers' scaling and in the log row than a tolist().
            if output_values is not None:
                u_az, u_el = output_values([e_az, e_el])
            else:
                error[0] = e_az
                error[1] = e_el
                u_az, u_el = ctrl.step(error).tolist()
            if az.active or el.active:
                i_az = az.current.next_value()
                i_el = el.current.next_value()
            else:
                i_az = i_el = 0.0
            if i_az or i_el:  # an injected current (identification), clamped with the controller's
                u_az, clamp_az = _clamped(u_az + i_az, i_limit)
                u_el, clamp_el = _clamped(u_el + i_el, i_limit)
            else:
                clamp_az = clamp_el = False
            amps.send_currents(u_az, u_el)
            latency = monotonic() - t_sample
            if update_state is not None:
                update_state()  # the controller's next state, once the command is out
            if wait is None:
                # after the command has left; in real time the poll before
                # each sample releases the GIL (wait_for_input)
                hand_over_gil()
            sat_az, sat_el = ctrl.saturated_values if output_values is not None else ctrl.saturated.tolist()  # type: ignore[attr-defined]
            sat_az = sat_az or clamp_az or drive_az.internal_limit
            sat_el = sat_el or clamp_el or drive_el.internal_limit
            if sat_az or sat_el:
                stats.saturated_samples += 1
                limited_az, limited_el = drive_az.internal_limit, drive_el.internal_limit
                if limited_az or limited_el:
                    stats.drive_limited_samples += 1
                    stats.drive_limited_samples_az += limited_az
                    stats.drive_limited_samples_el += limited_el
                if sat_since < 0:
                    sat_since = n_gyro
                elif n_gyro - sat_since >= max_sat:
                    raise _SafetyTripError(
                        StopReason.SATURATION,
                        f"current saturated for {(n_gyro - sat_since + 1) * T:.3f} s "
                        f"(limit {cfg.max_saturation_s} s)" + _drive_limiting(drive_az, drive_el),
                    )
            else:
                sat_since = -1
            # running sums as floats, published into the stats' arrays (the
            # status line reads them from another thread)
            sq_az += e_az * e_az
            sq_el += e_el * e_el
            sum_sq[0] = sq_az
            sum_sq[1] = sq_el
            last_rate[0] = rate_az
            last_rate[1] = rate_el
            stats.last_latency_s = latency
            latencies[k % n_lat] = latency
            # Counted before the recorder's code runs: its block hand-over may
            # raise (Ctrl-C lands in any Python code) after the row is in, and
            # the log and the count must agree.
            k += 1
            stats.samples = k
            if rec is not None:
                cmd_az, cmd_el = ctrl.computed_values if output_values is not None else ctrl.u.tolist()  # type: ignore[attr-defined]
                rec.record(
                    (
                        t_sample,
                        sample.counter,
                        rate_az,
                        rate_el,
                        d_az,
                        d_el,
                        r_az,
                        r_el,
                        e_az,
                        e_el,
                        cmd_az,
                        cmd_el,
                        u_az,
                        u_el,
                        sat_az,
                        sat_el,
                        latency,
                        lost,
                        status,
                        age,
                        0.0,
                    )
                )
            # What the drives sent, after this sample's row is logged: the
            # command that preceded a fault or an EMCY is in the record.
            amps.receive()

    def _compiled_cycle(
        self, buffers: _StatsBuffers, max_sat: int, spin_s: float, use_wait: bool
    ) -> fastcycle.FastCycle | None:
        """The run's compiled cycle where the configuration allows it (see :mod:`rig.loop.fastcycle`)."""
        self._control[0] = float(self._stop.is_set())
        self._control[1] = self._next_action_sample
        if not self.settings.compiled_cycle:
            self.cycle, self.cycle_note = "python", "the compiled cycle is switched off"
            return None
        fast, why = fastcycle.prepare(
            self.gyro, self.amplifiers, self.controller, self.recorder,
            stats=self.stats, control=self._control, injections=(self.az, self.el),
            buffers=(buffers.sum_sq, buffers.last_rate, buffers.latencies),
            sample_time_s=self.settings.sample_time_s, gyro_timeout_s=self.settings.gyro_timeout_s,
            stale_after_s=self.settings.stale_after_s, spin_s=spin_s, use_wait=use_wait, max_saturation_samples=max_sat,
        )  # fmt: skip
        self.cycle, self.cycle_note = ("compiled", "") if fast is not None else ("python", why)
        self.cycle_handbacks = {} if fast is None else fast.handbacks
        if fast is None:
            _log.info("cycle: python (%s)", why)
        return fast

    def _stale(self, k: int, counter: int, age_s: float, behind: bool) -> None:
        """A stale sample: counted; the start of a stall unless one is under way
        (whose length is then the oldest sample's age); beyond the limit, a safe stop."""
        stats = self.stats
        stats.stale_samples += 1
        if not behind:
            stats.stall_count += 1
            self._stall_start = (k, counter, age_s)
            self._in_stall = True
        elif age_s > self._stall_start[2]:
            self._stall_start = (self._stall_start[0], self._stall_start[1], age_s)
        if age_s > self.settings.max_stall_s:  # the stall goes into the stats on the way out
            raise _SafetyTripError(
                StopReason.STALLED,
                f"loop stalled {age_s * 1e3:.0f} ms (limit {self.settings.max_stall_s * 1e3:g} ms): "
                f"the gyro sample at counter {counter} was that old when the loop took it",
            )

    def _back_in_step(self, k: int) -> None:
        """The first fresh sample after a stall: the stall goes into the stats."""
        self._in_stall = False
        start, counter, age_s = self._stall_start
        stats = self.stats
        stats.longest_stall_s = max(stats.longest_stall_s, age_s)
        if len(stats.stalls) < MAX_STALLS_KEPT:
            stats.stalls.append(Stall(start, counter, age_s, k - start))


_NAN = math.nan
_WAITED = int(Arrival.WAITED)
_WAITING = int(Arrival.WAITING)

def _drive_limiting(az: DriveLimitFlag, el: DriveLimitFlag) -> str:
    """What the saturation message adds when a drive limits its current itself."""
    axes = [name for name, d in (("az", az), ("el", el)) if d.internal_limit]
    if not axes:
        return ""
    return (
        f"; the drive of {' and '.join(axes)} limits its current itself (statusword bit 11, "
        "internal limit active): check its own current limit against [rig.limits] current_limit_A"
    )


def _clamped(value_A: float, limit_A: float) -> tuple[float, bool]:
    """``value_A`` within +-``limit_A``, and whether it was limited."""
    if value_A > limit_A:
        return limit_A, True
    if value_A < -limit_A:
        return -limit_A, True
    return value_A, False
