"""Procedures as generators of typed steps, and the one scheduler that runs them.

A procedure (an acceptance test's stepped sine or multisine, an excitation) is a
generator that yields steps::

    def procedure():
        sine = Sine(0.002, 1.0, T)
        yield SetDisturbance("az", sine)
        yield Dwell(4000, label=("az", 1.0))
        yield Retune(sine, 2.0)
        ...

An identification injects a current (``SetCurrent``) and holds until a
live estimate has converged (``WaitUntil``).

The :class:`Scheduler` runs the loop in the calling thread and the procedure
in a thread of its own. Every change is made by the loop at a sample
boundary (:meth:`ControlLoop.at_sample`), and the steps are placed on the
sample clock, not the wall clock: a ``Dwell(n)`` lasts exactly ``n`` samples,
so a run in lockstep is reproducible sample for sample whatever the machine
does. The scheduler owns abort, pause and the final safe step (all
injections back to zero, then the loop's own safe stop), in a ``finally``.

A step's answer is sent back into the generator: a dwell is answered with
its :class:`SampleWindow`, a :class:`Collect` with the recorded rows it asks
for (once the loop has passed them), anything else with None. A procedure
can so adapt to what it measured::

    window = yield Dwell(4000, label="first pass")
    rows = yield Collect(window.start, window.stop)
"""

from __future__ import annotations

import collections
import contextlib
import os
import threading
import traceback
from collections.abc import Callable, Generator, Hashable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from rig.loop.cycle import ControlLoop, LoopResult, ScheduledAction
from rig.loop.injection import Signal, Sine, Zero
from rig.procedures.tap import SampleTap

Axis = Literal["az", "el"]

#: Steps are queued at most this far ahead of the loop (1 s at 2 kHz).
LOOKAHEAD_SAMPLES = 2000
#: A WaitUntil stops asking its condition this many samples before its end
#: (the lookahead of a dwell), and the step after it is planned on that end.
WAIT_MARGIN_SAMPLES = LOOKAHEAD_SAMPLES
#: After a pause, the next step comes this many samples after the loop's present one.
RESUME_MARGIN_SAMPLES = 500
#: How long the final safe step waits for the loop's next boundary before
#: clearing the injections directly.
FINAL_STEP_TIMEOUT_S = 1.0
_POLL_S = 0.02


@dataclass(frozen=True)
class SetDisturbance:
    """From the next boundary on, the output disturbance d of ``axis`` is ``signal``."""

    axis: Axis
    signal: Signal


@dataclass(frozen=True)
class SetReference:
    """From the next boundary on, the rate reference r of ``axis`` is ``signal``."""

    axis: Axis
    signal: Signal


@dataclass(frozen=True)
class SetCurrent:
    """From the next boundary on, ``signal`` [A] is added to the current command of ``axis``
    (clamped to the rig's current limit with the controller's output)."""

    axis: Axis
    signal: Signal


@dataclass(frozen=True)
class Retune:
    """A new frequency (and amplitude) of a running sine, phase kept (a stepped sine's step)."""

    sine: Sine
    frequency_hz: float
    amplitude: float | None = None


@dataclass(frozen=True)
class Dwell:
    """Hold everything for ``samples`` samples (a :class:`SampleWindow` of the outcome)."""

    samples: int
    label: Hashable = None


@dataclass(frozen=True)
class WaitUntil:
    """Hold everything until ``condition()`` is true, at most ``max_samples`` samples.

    The condition is asked from the procedure's thread every few ms while
    the loop runs (never in the loop), so the hold ends within that poll
    after it became true; the step is answered with the :class:`SampleWindow`
    of the samples it held, which ends at the sample the loop was at then
    (or exactly at ``max_samples``: the condition is not asked in the last
    ``WAIT_MARGIN_SAMPLES``, a dwell's lookahead, so that the next step is
    planned on the end; a shorter hold is a dwell). A live consumer's verdict (an identification
    that converged) ends a procedure this way.
    """

    condition: Callable[[], bool]
    max_samples: int
    label: Hashable = None


@dataclass(frozen=True)
class Collect:
    """The recorded rows of samples ``start`` to ``stop`` (exclusive), sent
    back into the procedure once the loop has passed them (the scheduler
    needs a :class:`SampleTap`). Steps after it are planned where the
    procedure was: the loop goes on meanwhile with what is injected, and a
    step that misses its sample because the procedure thought too long is
    counted late."""

    start: int
    stop: int


Step = SetDisturbance | SetReference | SetCurrent | Retune | Dwell | WaitUntil | Collect
Procedure = Generator[Step, "SampleWindow | np.ndarray | None", None]


@dataclass(frozen=True)
class SampleWindow:
    """Samples ``start`` (inclusive) to ``stop`` (exclusive) of the run: a dwell's span.

    The run's sample log has one row per sample, so these index it directly.
    """

    label: Hashable
    start: int
    stop: int


class _AbortedError(Exception):
    """The procedure was aborted (:meth:`Scheduler.abort`) or the loop stopped under it."""


@dataclass
class ProcedureOutcome:
    """What a scheduled run did.

    Attributes
    ----------
    loop : the loop's result (why it stopped, statistics, safe stop)
    windows : every completed dwell, in order, where it was planned on the
        sample clock (exact unless ``late_steps``)
    completed : the procedure ran to its end
    error : why not (an abort, the loop stopping first, an exception in the procedure)
    late_steps : dwells that began later than planned (their windows say where)
    """

    loop: LoopResult
    windows: list[SampleWindow] = field(default_factory=list)
    completed: bool = False
    error: str = ""
    late_steps: int = 0


@dataclass
class _Progress:
    """The procedure thread's record, made into the outcome once the loop is done."""

    windows: list[SampleWindow] = field(default_factory=list)
    completed: bool = False
    error: str = ""
    late_steps: int = 0


class Scheduler:
    """Runs one procedure on one loop.

    Parameters
    ----------
    loop : the stabilization loop (not yet running)
    progress : called with one line per dwell (its label and where it
        begins in loop time) when the loop reaches it, from a thread of its
        own (the procedure plans ahead of the loop)
    tap : the loop's recorded rows, for :class:`Collect` (the loop must
        record into it)
    """

    def __init__(
        self, loop: ControlLoop, progress: Callable[[str], None] | None = None, tap: SampleTap | None = None
    ) -> None:
        self.loop = loop
        self._progress = progress
        self._tap = tap
        self._abort = threading.Event()
        self._running = threading.Event()
        self._running.set()  # cleared while paused
        self._announcements: collections.deque[tuple[int, str]] = collections.deque()

    def abort(self) -> None:
        """End the procedure at its next step; the final safe step follows (thread-safe)."""
        self._abort.set()
        self._running.set()

    def pause(self) -> None:
        """Hold before the next step: the present injections go on, the loop keeps running."""
        self._running.clear()

    def resume(self) -> None:
        self._running.set()

    def run(self, procedure: Procedure, duration_s: float | None = None) -> ProcedureOutcome:
        """Run the loop here and ``procedure`` beside it; return when both are done.

        The loop stops when the procedure ends (right after the sample of the
        final safe step, which zeroes every injection),
        when it is aborted, or on any of the loop's own stop conditions;
        ``duration_s`` bounds the whole run. Never raises for what the loop
        handles; the outcome says what happened.

        Raises
        ------
        RuntimeError
            The loop has run before (a loop and its sample clock serve one procedure).
        """
        if self.loop.finished.is_set() or self.loop.stats.samples:
            raise RuntimeError("this loop has run already: a scheduler needs a fresh ControlLoop")
        progress = _Progress()
        worker = threading.Thread(
            target=self._drive, args=(procedure, progress), name="procedure", daemon=True
        )
        worker.start()
        announcer = None
        if self._progress is not None:
            announcer = threading.Thread(target=self._announce, name="procedure-progress", daemon=True)
            announcer.start()
        try:
            result = self.loop.run(duration_s)
        finally:
            # The loop's end releases every wait of the procedure's thread
            # (pending actions end undone, a pause sees it).
            worker.join(timeout=5.0)
            if announcer is not None:
                announcer.join(timeout=1.0)
        p = progress
        return ProcedureOutcome(result, p.windows, p.completed, p.error, p.late_steps)

    # --- the procedure's thread ---------------------------------------------
    def _drive(self, procedure: Procedure, outcome: _Progress) -> None:
        """Place each step on the sample clock, ahead of the loop.

        ``at`` is the sample where the next steps take effect: steps are
        queued at ``at`` and a dwell moves it on by its length. Before it
        plans past a dwell, this thread waits until the loop is within
        ``LOOKAHEAD_SAMPLES`` of the dwell's start (so that a dwell of a few
        samples is exact too, and an abort has little to withdraw). A step the
        loop made later than planned (this thread stalled for longer than the
        lookahead) is counted in ``late_steps``: the windows are then not
        where they say.
        """
        _normal_priority()
        loop = self.loop
        windows = outcome.windows
        queued: list[ScheduledAction] = []
        at = 0
        last_label: Hashable = None
        try:
            reply: SampleWindow | np.ndarray | None = None
            while True:
                try:
                    step = procedure.send(reply)
                except StopIteration:
                    break
                reply = None
                if not self._running.is_set():
                    self._wait_while_paused()
                    at = max(at, loop.stats.samples + RESUME_MARGIN_SAMPLES)
                if self._abort.is_set():
                    raise _AbortedError("aborted")
                if isinstance(step, Collect):
                    reply = self._collect(step)
                    continue
                if isinstance(step, WaitUntil):
                    reply = window = self._wait_until(step, at)
                    windows.append(window)
                    last_label = step.label
                    at = window.stop
                    continue
                if not isinstance(step, Dwell):
                    if isinstance(step, Retune):  # refused here, not as an exception in the loop
                        step.sine.check_frequency(step.frequency_hz)
                    queued.append(loop.at_sample(at, _action(loop, step)))
                    continue
                self._wait_for_sample(at - LOOKAHEAD_SAMPLES)
                window = SampleWindow(step.label, at, at + int(step.samples))
                windows.append(window)
                last_label = step.label
                if self._progress is not None:
                    self._announcements.append((at, f"{step.label} (from {at * loop.settings.sample_time_s:.2f} s)"))
                at += int(step.samples)
                reply = window
            # The last dwell ends with the final safe step, on its sample, and
            # the loop stops right after that sample: a run's length is set by
            # its procedure, not by when this thread is next scheduled.
            self._wait_for(loop.at_sample(at, self._zero_all_and_stop))
            outcome.completed = True
        except _AbortedError as exc:
            outcome.error = f"{exc} (in {last_label})" if last_label is not None else str(exc)
        except Exception as exc:
            outcome.error = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        finally:
            procedure.close()
            for action in queued:
                action.cancel()  # nothing planned beyond an abort happens
            outcome.late_steps = sum(a.sample is not None and a.sample != a.at_sample for a in queued)
            reached = loop.stats.samples
            while windows and not outcome.completed and windows[-1].stop > reached:
                windows.pop()  # a dwell cut short (or not begun) is no measurement
            # Not completed: the final safe step at the next boundary, or at
            # once if the loop is over or stuck (nothing is left injected).
            final = None if outcome.completed else loop.at_sample(0, self._zero_all)
            if final is not None and final.wait(FINAL_STEP_TIMEOUT_S) is None:
                self._zero_all()
            loop.stop()

    def _announce(self) -> None:
        """One progress line per dwell once the loop has reached it (until the loop ends)."""
        _normal_priority()
        loop, pending = self.loop, self._announcements
        assert self._progress is not None
        while True:
            finished = loop.finished.is_set()
            while pending and pending[0][0] <= loop.stats.samples:
                self._progress(pending.popleft()[1])
            if finished:
                return
            loop.finished.wait(_POLL_S)

    def _zero_all_and_stop(self) -> None:
        self._zero_all()
        self.loop.stop()

    def _zero_all(self) -> None:
        for axis in (self.loop.az, self.loop.el):
            axis.set_disturbance(Zero())
            axis.set_reference(Zero())
            axis.set_current(Zero())

    def _collect(self, step: Collect) -> np.ndarray:
        """The rows of ``step``, once the loop has recorded them."""
        tap = self._tap
        if tap is None:
            raise RuntimeError("Collect needs a scheduler with a sample tap")
        self._wait_for_sample(step.stop)
        while tap.count < step.stop:  # the row of sample k is recorded within cycle k
            if self._abort.is_set():
                raise _AbortedError("aborted")
            if self.loop.finished.is_set() and tap.count < step.stop:
                raise _AbortedError(f"the loop stopped before sample {step.stop}")
            self.loop.finished.wait(_POLL_S / 10)
        return tap.rows(step.start, step.stop)

    def _wait_until(self, step: WaitUntil, at: int) -> SampleWindow:
        """Hold from sample ``at`` until the condition holds or ``step.max_samples`` have passed."""
        self._wait_for_sample(at)
        end = at + int(step.max_samples)
        if self._progress is not None:
            self._announcements.append((at, f"{step.label} (from {at * self.loop.settings.sample_time_s:.2f} s)"))
        while True:
            reached = self.loop.stats.samples
            if step.condition():
                return SampleWindow(step.label, at, max(reached, at))
            if reached >= end - WAIT_MARGIN_SAMPLES:  # the end is planned, so that the final step lands on it
                return SampleWindow(step.label, at, end)
            if self._abort.is_set():
                raise _AbortedError("aborted")
            if self.loop.finished.is_set():
                raise _AbortedError(f"the loop stopped before sample {end}")
            self.loop.finished.wait(_POLL_S / 4)

    def _wait_while_paused(self) -> None:
        while not self._running.wait(_POLL_S):
            if self.loop.finished.is_set():
                raise _AbortedError("the loop stopped while the procedure was paused")

    def _wait_for_sample(self, sample: int) -> None:
        """Return once the loop is at ``sample`` (at once if it is past it)."""
        if sample > self.loop.stats.samples:
            self._wait_for(self.loop.at_sample(sample, lambda: None))

    def _wait_for(self, action: ScheduledAction) -> None:
        """Return once the loop has made ``action``.

        Raises
        ------
        _AbortedError
            On an abort (the action is withdrawn), or if the loop ended first.
        """
        while not action.done:
            action.wait(_POLL_S)
            if self._abort.is_set():
                action.cancel()
                raise _AbortedError("aborted")
            if self.loop.finished.is_set():
                break
        if action.sample is None:
            raise _AbortedError(f"the loop stopped before sample {action.at_sample}")


def _normal_priority() -> None:
    """A thread inherits its creator's policy: started by a real-time loop
    thread, this one would compete with it at the same SCHED_FIFO priority."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _action(loop: ControlLoop, step: Step) -> Callable[[], None]:
    if isinstance(step, SetDisturbance):
        injection = loop.az if step.axis == "az" else loop.el
        return lambda: injection.set_disturbance(step.signal)
    if isinstance(step, SetReference):
        injection = loop.az if step.axis == "az" else loop.el
        return lambda: injection.set_reference(step.signal)
    if isinstance(step, SetCurrent):
        injection = loop.az if step.axis == "az" else loop.el
        return lambda: injection.set_current(step.signal)
    if isinstance(step, Retune):
        return lambda: step.sine.retune(step.frequency_hz, step.amplitude)
    raise TypeError(f"not a procedure step: {step!r}")


__all__ = [
    "Collect",
    "Dwell",
    "Procedure",
    "ProcedureOutcome",
    "Retune",
    "SampleWindow",
    "Scheduler",
    "SetCurrent",
    "SetDisturbance",
    "SetReference",
    "Step",
    "WaitUntil",
]
