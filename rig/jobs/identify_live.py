"""The identification EKF live beside the loop: a consumer process of the sample stream.

The loop writes each row into a :class:`rig.session.stream.SampleStream`
(shared memory) and goes on; a process of its own feeds the rows, in blocks,
to one :class:`identification.online.OnlineIdentifier` per excited axis.
It is a process, not a thread, because a thread would share the loop's
interpreter lock: whenever the loop's sample arrived while the filter
computed, the cycle would wait for the lock (up to the interpreter's switch
interval, 5 ms, ten samples at 2 kHz). As a process it costs the loop one
row copy per sample and never delays the cycle; with real time the loop's
SCHED_FIFO thread takes its CPU before it.

Live it runs each axis' filter alone; the second filter that gives the
model error (another representation of the delay,
:func:`identification.online.reference_structure_for`) runs once the live
ones are done, over the same rows (the stream keeps them), so the consumer
has half the work to keep up with.

The consumer feeds whole 10 ms chunks (the convergence check's period) and
stops feeding at the first chunk after which every axis has converged, so
what it estimates depends on the data only, not on how far behind the loop
it ran: in lockstep a session's estimates are reproducible. If it falls
behind (the rows waiting for it exceed :data:`BEHIND_S`), it catches up by
feeding everything waiting, and counts and reports it.

It publishes, after each chunk, into a small shared array that the session
reads without locks (the status line, the procedure's stop condition):
samples fed, the largest backlog, and per axis J, B_v (F_c) with their
filter σ and the convergence flag. At the end it sends each axis's
:class:`~identification.online.IdentificationResult` (or why there is none)
through a pipe.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import time
import traceback
from dataclasses import dataclass, field, replace
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from identification.consistency import ConsistencySettings
from identification.ekf import EkfTuning
from identification.errors import FilterDivergedError, IdentificationError
from identification.model import AxisModel, ModelStructure
from identification.online import (
    ConvergenceCriterion,
    IdentificationResult,
    OnlineIdentifier,
    ParameterEstimate,
    reference_structure_for,
)
from rig.errors import IdentificationFailedError
from rig.session.runlog import COLUMN
from rig.session.stream import SampleStream, StreamReader

__all__ = [
    "BEHIND_S",
    "AxisPlan",
    "AxisSnapshot",
    "LiveIdentification",
    "LiveOutcome",
    "LivePlan",
    "State",
    "status_text",
]

#: The consumer counts itself behind when more rows than this wait for it.
BEHIND_S = 0.05
#: Rows fed between convergence checks and publications: 10 ms at 2 kHz.
CHUNK_S = 0.01
_IDLE_S = 0.001

_GLOBAL = 8  # fed, seen, max backlog, behind episodes, state, lost samples, ready, -
_PER_AXIS = (
    10  # J, J sigma, B_v, B_v sigma, F_c, F_c sigma, converged, converged at (s), released, -
)


class State:
    """The consumer's state, as published (a float in shared memory)."""

    RUNNING = 0.0
    CONVERGED = 1.0  # every axis converged: nothing more is fed
    DATA_ENDED = 2.0  # the loop ended (or the duration's rows were fed) first
    FAILED = 3.0  # a filter diverged, or the consumer failed


@dataclass(frozen=True)
class AxisPlan:
    """One axis' filter: what the consumer builds an :class:`OnlineIdentifier` from."""

    axis: str
    model: AxisModel
    initial_guess: tuple[float, float, float]  # J, B_v, F_c
    structure: ModelStructure
    tuning: EkfTuning
    criterion: ConvergenceCriterion
    consistency: ConsistencySettings = field(default_factory=ConsistencySettings)

    def identifier(
        self, sample_period_s: float, capacity_s: float, structure: ModelStructure | None = None
    ) -> OnlineIdentifier:
        """The axis' filter (``structure``: another model on the same data, for the model error)."""
        J, B, F = self.initial_guess
        return OnlineIdentifier(
            self.model, sample_period_s, J, B, structure=structure or self.structure, tuning=self.tuning,
            criterion=self.criterion, consistency=self.consistency, initial_coulomb_Nm=F, capacity_s=capacity_s,
            estimate_model_error=False,
        )  # fmt: skip


@dataclass(frozen=True)
class LivePlan:
    """What the consumer does: the axes' filters, the sample period, how many rows at most,
    and how it runs beside a real-time loop (idle CPU only, not on the loop's CPU)."""

    axes: tuple[AxisPlan, ...]
    sample_period_s: float
    max_rows: int
    idle_only: bool = False
    avoid_cpu: int | None = None


@dataclass(frozen=True)
class LiveOutcome:
    """What the consumer sent back at its end.

    Attributes
    ----------
    results : per axis, the identification (absent for an axis that failed)
    error : why there is no result ('' if every axis has one): a diverged
        filter (named), or the consumer's own failure
    diverged : the error is a filter's divergence
    fed : rows fed to the filters
    stopped_on_convergence : it stopped feeding because every axis had converged
    max_backlog_rows : the most rows that waited for it at once
    behind_episodes : how often the backlog exceeded :data:`BEHIND_S` (and it caught up)
    lost_samples : gyro samples lost within the fed rows (the filters predict over them with the current held)
    cpu_s : the consumer's CPU time
    feed_cpu_s : of which feeding the live filters (what has to keep up with the loop)
    """

    results: dict[str, IdentificationResult]
    error: str
    diverged: bool
    fed: int
    stopped_on_convergence: bool
    max_backlog_rows: int
    behind_episodes: int
    lost_samples: int
    cpu_s: float
    feed_cpu_s: float = 0.0

    def document(self, sample_period_s: float) -> dict[str, Any]:
        """For ``summary.json``."""
        return {
            "fed_samples": self.fed,
            "stopped_on_convergence": self.stopped_on_convergence,
            "max_backlog_s": self.max_backlog_rows * sample_period_s,
            "fell_behind": self.behind_episodes,
            "lost_samples_in_data": self.lost_samples,
            "cpu_s": self.cpu_s,
            "feed_cpu_s": self.feed_cpu_s,
            "error": self.error or None,
        }


def _yield_to_everything(plan: LivePlan) -> None:
    """The consumer yields the CPU to whatever else wants it.

    Not only the loop (SCHED_FIFO wins anyway): the kernel's workers that move
    the gyro's bytes and the CAN frames through a serial port or
    pseudo-terminal run at normal priority, and a busy consumer beside them
    delayed datagrams by milliseconds (tens of ms on a loaded machine, and the
    drives' heartbeat consumers tripped). With a real-time loop it takes idle
    CPU only (SCHED_IDLE), off the loop's CPU; otherwise SCHED_BATCH (no
    wakeup preemption) at nice 10.
    """
    if plan.avoid_cpu is not None:
        with contextlib.suppress(OSError, AttributeError):
            others = os.sched_getaffinity(0) - {plan.avoid_cpu}
            if others:
                os.sched_setaffinity(0, others)
    policy = os.SCHED_IDLE if plan.idle_only else os.SCHED_BATCH
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, policy, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.nice(10)
    # Ctrl-C at the terminal reaches this process too: the session stops the
    # loop through its safe stop, and this one finishes the data it has.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _consume(plan: LivePlan, stream_name: str, capacity: int, status_name: str, conn: Any) -> None:
    """The consumer process's body (module level: the forkserver pickles it by name)."""
    _yield_to_everything(plan)
    reader = StreamReader(stream_name, capacity)
    status_shm = shared_memory.SharedMemory(name=status_name)
    status = np.ndarray((_GLOBAL + _PER_AXIS * len(plan.axes),), np.float64, status_shm.buf)
    T = plan.sample_period_s
    chunk = max(1, round(CHUNK_S / T))
    behind_rows = max(chunk, round(BEHIND_S / T))
    fed = max_backlog = behind_episodes = lost = 0
    behind = False
    converged = False
    error, diverged = "", False
    results: dict[str, IdentificationResult] = {}
    columns = [(COLUMN[f"applied_{a.axis}_A"], COLUMN[f"rate_{a.axis}_rad_s"]) for a in plan.axes]
    lost_column = COLUMN["lost_samples"]
    cpu0 = time.process_time()
    feed_cpu = 0.0
    try:
        idents = [a.identifier(T, plan.max_rows * T) for a in plan.axes]
        parent = os.getppid()
        status[6] = 1.0  # ready: the session may start the loop
        while True:
            seen = min(reader.count, plan.max_rows)
            ended = reader.ended or seen >= plan.max_rows
            backlog = seen - fed
            max_backlog = max(max_backlog, backlog)
            if backlog > behind_rows and not behind:
                behind_episodes += 1
            behind = backlog > behind_rows
            # whole chunks only, the last part once the data have ended
            stop = fed + (backlog // chunk) * chunk if not ended else seen
            if stop <= fed:
                if ended:
                    break
                if os.getppid() != parent:  # the session is gone
                    return
                time.sleep(_IDLE_S)
                continue
            rows = reader.rows(fed, stop)
            for start in range(0, rows.shape[0], chunk):
                block = rows[start : start + chunk]
                lost += int(block[:, lost_column].sum())  # of the rows fed, not of those read
                for i, (ident, (cu, cy)) in enumerate(zip(idents, columns, strict=True)):
                    try:
                        ident.feed_block(block[:, cu], block[:, cy], block[:, lost_column])
                    except FilterDivergedError as exc:
                        raise _AxisDivergedError(plan.axes[i].axis, exc) from exc
                fed += block.shape[0]
                _publish(status, idents, fed, seen, max_backlog, behind_episodes, lost)
                reader.consumed(fed)
                if all(ident.converged_at_s is not None for ident in idents):
                    converged = True
                    break
            if converged:
                break
        reader.done()
        status[4] = State.CONVERGED if converged else State.DATA_ENDED
        feed_cpu = time.process_time() - cpu0
        # The model error's filter runs now, over the same rows, not beside the
        # live one: it halves what the consumer must keep up with, and the
        # same rows give the same numbers.
        rows = reader.rows(0, fed)
        for a, ident, (cu, cy) in zip(plan.axes, idents, columns, strict=True):
            try:
                live = ident.result()
                ref = a.identifier(T, fed * T, reference_structure_for(a.structure))
                ref.feed_block(rows[:, cu], rows[:, cy], rows[:, lost_column])
                results[a.axis] = _with_model_error(live, ref.result())
            except FilterDivergedError as exc:
                raise _AxisDivergedError(a.axis, exc) from exc
    except _AxisDivergedError as exc:
        error, diverged = f"{exc.axis}: {exc.cause}", True
        status[4] = State.FAILED
    except (IdentificationError, ValueError, ArithmeticError) as exc:
        error = f"the live identification failed: {exc}"
        status[4] = State.FAILED
    except Exception as exc:  # the consumer's own failure, reported, never a result
        error = (
            "the live identification failed: "
            + "".join(traceback.format_exception_only(type(exc), exc)).strip()
        )
        status[4] = State.FAILED
    reader.done()
    status[0], status[2], status[3], status[5] = fed, max_backlog, behind_episodes, lost
    outcome = LiveOutcome(
        results if not error else {}, error, diverged, fed, converged, max_backlog, behind_episodes, lost,
        time.process_time() - cpu0, feed_cpu,
    )  # fmt: skip
    with contextlib.suppress(BrokenPipeError, OSError):
        conn.send(outcome)
    del status
    reader.close()
    with contextlib.suppress(BufferError):
        status_shm.close()


def _with_model_error(result: IdentificationResult, reference: IdentificationResult) -> IdentificationResult:
    """``result`` with each estimate's model error: its difference to the reference model's on the same data."""
    assert reference.structure is not None
    ref = {p.name: p.value for p in reference.parameters}
    label = reference.structure.label

    def err(p: ParameterEstimate | None) -> ParameterEstimate | None:
        return None if p is None else replace(p, model_error=abs(p.value - ref[p.name]), model_error_source=label)

    return replace(
        result, inertia=err(result.inertia), viscous_friction=err(result.viscous_friction),
        coulomb_friction=err(result.coulomb_friction), reference_structure=reference.structure,
    )  # fmt: skip


class _AxisDivergedError(Exception):
    def __init__(self, axis: str, cause: FilterDivergedError) -> None:
        super().__init__(f"{axis}: {cause}")
        self.axis, self.cause = axis, cause


def _publish(
    status: np.ndarray,
    idents: list[OnlineIdentifier],
    fed: int,
    seen: int,
    backlog: int,
    behind: int,
    lost: int,
) -> None:
    for i, ident in enumerate(idents):
        base = _GLOBAL + _PER_AXIS * i
        est = ident.estimate()
        F = est.coulomb_friction
        status[base : base + _PER_AXIS] = (
            est.inertia.value, est.inertia.filter_std,
            est.viscous_friction.value, est.viscous_friction.filter_std,
            math.nan if F is None else F.value, math.nan if F is None else F.filter_std,
            1.0 if est.converged_at_s is not None else 0.0,
            math.nan if est.converged_at_s is None else est.converged_at_s,
            1.0 if est.parameters_released_at_s is not None else 0.0,
            0.0,
        )  # fmt: skip
    status[1], status[2], status[3], status[5] = seen, backlog, behind, lost
    status[0] = fed  # last: a reader that sees it sees the rest


@dataclass(frozen=True)
class AxisSnapshot:
    """One axis as last published."""

    axis: str
    J_kgm2: float
    J_std_kgm2: float
    B_v_Nms_per_rad: float
    B_v_std_Nms_per_rad: float
    F_c_Nm: float
    F_c_std_Nm: float
    converged: bool
    converged_at_s: float
    released: bool


class LiveIdentification:
    """The session's side of the consumer: its stream, its process, its published state.

    Use as a context manager around the session run: ``stream`` goes to
    :meth:`rig.session.session.Session.run`, :meth:`done` is the procedure's
    stop condition, :meth:`status_text` the status line's figures, and
    :meth:`finish` (after the run) the results.

    Parameters
    ----------
    plan : the filters and the data's length
    capacity_rows : rows the stream keeps (the loop's longest run)
    lockstep : the rig runs in lockstep: the loop is held back while the
        consumer is more than :data:`BEHIND_S` behind (see
        :class:`~rig.session.stream.SampleStream`); never in real time
    """

    def __init__(self, plan: LivePlan, capacity_rows: int, lockstep: bool = False) -> None:
        self.plan = plan
        hold = max(1, round(BEHIND_S / plan.sample_period_s)) if lockstep else None
        self.stream = SampleStream(capacity_rows, hold)
        n = _GLOBAL + _PER_AXIS * len(plan.axes)
        self._status_shm = shared_memory.SharedMemory(create=True, size=8 * n)
        self._status = np.ndarray((n,), np.float64, self._status_shm.buf)
        self._status[:] = 0.0
        ctx = multiprocessing.get_context("forkserver")
        # the server (started once per process) imports the filter's modules once
        ctx.set_forkserver_preload(["rig.jobs.identify_live"])
        self._conn, child = ctx.Pipe(duplex=False)
        self._process = ctx.Process(
            target=_consume, args=(plan, self.stream.name, self.stream.capacity, self._status_shm.name, child),
            name="identification-ekf", daemon=True,
        )  # fmt: skip
        self._child = child
        self._outcome: LiveOutcome | None = None

    def __enter__(self) -> LiveIdentification:
        self._process.start()
        self._child.close()
        try:
            self._wait_ready()
        except BaseException:
            self.close()
            raise
        return self

    def _wait_ready(self, timeout_s: float = 120.0) -> None:
        """Until the consumer has built its filters (the first start imports them: seconds)."""
        deadline = time.monotonic() + timeout_s
        while not self._status[6]:
            if self.state == State.FAILED or not self._process.is_alive():
                message = self.finish(1.0).error if self._process.exitcode is None or self._conn.poll() else ""
                raise IdentificationFailedError(
                    message or f"the live identification process ended (exit code {self._process.exitcode}) before it was ready"
                )
            if time.monotonic() > deadline:
                raise IdentificationFailedError(f"the live identification process was not ready within {timeout_s:g} s")
            time.sleep(0.01)

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- read while the loop runs (any thread, never blocks) -----------------------

    @property
    def fed(self) -> int:
        """Rows the filters have consumed."""
        return int(self._status[0])

    @property
    def state(self) -> float:
        return float(self._status[4])

    def done(self) -> bool:
        """Every axis converged, or the consumer failed or died: the excitation may end."""
        if self.state in (State.CONVERGED, State.FAILED):
            return True
        if not self._process.is_alive():
            self.stream.release()  # a lockstep loop must not wait for a consumer that is gone
            return True
        return False

    def snapshot(self) -> list[AxisSnapshot]:
        """Each axis as last published (fields can be one chunk apart: a status line's read)."""
        out = []
        for i, a in enumerate(self.plan.axes):
            v = self._status[_GLOBAL + _PER_AXIS * i : _GLOBAL + _PER_AXIS * (i + 1)].tolist()
            out.append(
                AxisSnapshot(
                    a.axis, v[0], v[1], v[2], v[3], v[4], v[5], bool(v[6]), v[7], bool(v[8])
                )
            )
        return out

    def status_text(self) -> str:
        """J and B_v (F_c) ± filter σ per axis, a * once converged (fits the status line)."""
        lag_s = (self.stream.count - self.fed) * self.plan.sample_period_s
        return status_text(self.snapshot(), self.plan.axes[0].structure.coulomb, lag_s)

    # -- after the run -------------------------------------------------------------

    def finish(self, timeout_s: float = 60.0) -> LiveOutcome:
        """Wait for the consumer's results (it finishes what it has after the loop ended).

        A consumer that sends nothing within ``timeout_s`` (beyond what its
        backlog needs) or ended without a result gives a failed outcome (its
        ``error`` says which): the session then writes its evidence and
        reports it in one line, as for any failed identification.
        """
        if self._outcome is not None:
            return self._outcome
        deadline = time.monotonic() + timeout_s
        while not self._conn.poll(0.05):
            if not self._process.is_alive() and not self._conn.poll(0.05):
                self._outcome = _failed(
                    f"the live identification process ended (exit code {self._process.exitcode}) without a result"
                )
                return self._outcome
            if time.monotonic() > deadline:
                self._outcome = _failed(f"the live identification sent no result within {timeout_s:g} s")
                return self._outcome
        try:
            self._outcome = self._conn.recv()
        except EOFError:
            self._outcome = _failed("the live identification process ended without a result")
        assert self._outcome is not None
        return self._outcome

    def close(self) -> None:
        """End the process (if it still runs) and release the shared memory."""
        if self._process.is_alive():
            self._process.terminate()
        with contextlib.suppress(Exception):
            self._process.join(timeout=5.0)
        self._conn.close()
        del self._status
        with contextlib.suppress(BufferError):
            self._status_shm.close()
        with contextlib.suppress(FileNotFoundError):
            self._status_shm.unlink()
        self.stream.close()


def _failed(error: str) -> LiveOutcome:
    return LiveOutcome({}, error, False, 0, False, 0, 0, 0, 0.0)


#: What the status line has after its time and the drives' states
#: ("t 12.5s OE/OE ": 15 characters up to 99.9 s).
STATUS_WIDTH = 79 - 15


def status_text(snapshots: list[AxisSnapshot], coulomb: bool, lag_s: float = 0.0, width: int = STATUS_WIDTH) -> str:
    """``az J .17361±.02% B 1.1502±.05%* el ...``: each value and its filter σ in % of it.

    As many digits as fit in ``width`` (5, 4, then 3; then F_c without σ);
    the consumer's lag behind the loop follows when it exceeds
    :data:`BEHIND_S` and there is room.
    """
    text = ""
    for digits, f_sigma in ((5, True), (4, True), (3, True), (3, False)):
        text = " ".join(_axis_text(s, coulomb, digits, f_sigma) for s in snapshots)
        if len(text) <= width:
            break
    if lag_s > BEHIND_S:
        lag = f" lag {lag_s * 1e3:.0f}ms" if lag_s < 10 else f" lag {lag_s:.0f}s"
        if len(text) + len(lag) <= width:
            text += lag
    return text[:width]


def _axis_text(s: AxisSnapshot, coulomb: bool, digits: int, f_sigma: bool) -> str:
    if not s.released:
        return f"{s.axis} waiting for motion"
    items = [("J", s.J_kgm2, s.J_std_kgm2, True), ("B", s.B_v_Nms_per_rad, s.B_v_std_Nms_per_rad, True)]
    if coulomb:
        items.append(("F", s.F_c_Nm, s.F_c_std_Nm, f_sigma))
    fields = " ".join(f"{name} {_num(v, digits)}" + (f"±{_pct(sd, v)}" if sigma else "") for name, v, sd, sigma in items)
    return f"{s.axis} {fields}{'*' if s.converged else ''}"
def _num(value: float, digits: int) -> str:
    text = f"{value:.{digits}g}"
    return text[1:] if text.startswith("0.") else text.replace("-0.", "-.")


def _pct(std: float, value: float) -> str:
    if not (math.isfinite(std) and math.isfinite(value)) or value == 0.0:
        return "?"
    p = 100.0 * std / abs(value)
    text = f"{p:.1g}%" if p < 10 else f"{p:.0f}%"
    return text[1:] if text.startswith("0.") else text
