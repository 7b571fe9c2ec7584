"""rig.procedures.scheduler: procedures of typed steps on the sample clock, abort and the final safe step.

Runs on the built-in emulator in lockstep with the zero-current controller:
what is checked is where each injection lands in the sample log.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from rig.config.rigfile import DEFAULT
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import ControlLoop, StopReason
from rig.loop.injection import Constant, Sine
from rig.procedures.scheduler import (
    Collect,
    Dwell,
    Procedure,
    ProcedureOutcome,
    Retune,
    SampleWindow,
    Scheduler,
    SetCurrent,
    SetDisturbance,
    SetReference,
    WaitUntil,
)
from rig.procedures.tap import SampleTap
from rig.session.hardware import open_rig
from rig.session.runlog import DTYPE, SampleRecorder, read_samples
from rig.session.session import loop_settings

T_S = DEFAULT.rig.sample_time_s


def scheduled(
    procedure: Procedure,
    run_dir: Path,
    duration_s: float | None = 30.0,
    before: Callable[[Scheduler], None] | None = None,
    tap_rows: int = 0,
) -> tuple[ProcedureOutcome, np.ndarray]:
    with open_rig(DEFAULT) as hw:
        rec = SampleRecorder(run_dir)
        tap = SampleTap(DTYPE, tap_rows, rec) if tap_rows else None
        loop = ControlLoop(
            hw.gyro, hw.amplifiers, open_loop_controller(T_S), loop_settings(DEFAULT), rec if tap is None else tap
        )
        scheduler = Scheduler(loop, tap=tap)
        if before is not None:
            before(scheduler)
        try:
            outcome = scheduler.run(procedure, duration_s)
        finally:
            rec.close()
    return outcome, read_samples(run_dir)


def test_steps_land_on_their_samples_and_dwells_last_exactly(tmp_path: Path) -> None:
    def procedure() -> Iterator:
        yield SetDisturbance("az", Constant(1.0))
        yield Dwell(300, "one")
        yield SetDisturbance("el", Constant(2.0))
        yield SetReference("az", Constant(-3.0))
        yield Dwell(7, "short")
        yield SetDisturbance("az", Constant(4.0))
        yield Dwell(500, "four")

    outcome, data = scheduled(procedure(), tmp_path)
    assert outcome.completed and outcome.error == "" and outcome.late_steps == 0
    assert outcome.windows == [SampleWindow("one", 0, 300), SampleWindow("short", 300, 307),
                               SampleWindow("four", 307, 807)]  # fmt: skip
    d_az, d_el, r_az = data["disturbance_az_rad_s"], data["disturbance_el_rad_s"], data["reference_az_rad_s"]
    assert np.all(d_az[:300] == 1.0) and np.all(d_az[300:307] == 1.0) and np.all(d_az[307:807] == 4.0)
    assert np.all(d_el[:300] == 0.0) and np.all(d_el[300:807] == 2.0)
    assert np.all(r_az[:300] == 0.0) and np.all(r_az[300:807] == -3.0)
    # the final safe step: every injection back to zero right after the last dwell
    assert np.all(d_az[807:] == 0.0) and np.all(d_el[807:] == 0.0) and np.all(r_az[807:] == 0.0)
    assert outcome.loop.reason is StopReason.REQUESTED and outcome.loop.safe_stop_ok
    # the loop stops right after the sample of the final safe step: one zero row
    assert len(data) == outcome.loop.samples == 808


def test_a_retuned_sine_keeps_its_phase_across_the_frequency_step(tmp_path: Path) -> None:
    sine = Sine(1.0, 10.0, T_S)

    def procedure() -> Iterator:
        yield SetDisturbance("az", sine)
        yield Dwell(150)  # 0.75 periods of 10 Hz: the step comes at phase 3/2 pi
        yield Retune(sine, 40.0, 0.5)
        yield Dwell(100)

    outcome, data = scheduled(procedure(), tmp_path)
    assert outcome.completed
    d = data["disturbance_az_rad_s"]
    k = np.arange(250)
    phase = np.where(k < 150, 2 * np.pi * 10 * k * T_S, 2 * np.pi * (10 * 150 + 40 * (k - 150)) * T_S)
    expected = np.where(k < 150, 1.0, 0.5) * np.sin(phase)
    np.testing.assert_allclose(d[:250], expected, atol=1e-12)


def test_an_injected_current_adds_to_the_command_and_is_clamped_at_the_limit(tmp_path: Path) -> None:
    limit = DEFAULT.rig.limits.current_limit_A

    def procedure() -> Iterator:
        yield SetCurrent("el", Constant(1.5))
        yield Dwell(200, "inside")
        yield SetCurrent("el", Constant(limit + 1.0))
        yield SetCurrent("az", Constant(-limit - 2.0))
        yield Dwell(100, "beyond")

    outcome, data = scheduled(procedure(), tmp_path)
    assert outcome.completed and outcome.loop.reason is StopReason.REQUESTED
    applied_az, applied_el = data["applied_az_A"], data["applied_el_A"]
    assert np.all(data["command_el_A"][:300] == 0.0)  # the controller's own output: zero, open loop
    assert np.all(applied_el[:200] == 1.5) and np.all(applied_az[:200] == 0.0)
    assert not data["saturated_el"][:200].any()
    # beyond the limit: the sum is clamped, and counted as saturated
    assert np.all(applied_el[200:300] == limit) and np.all(applied_az[200:300] == -limit)
    assert data["saturated_el"][200:300].all() and data["saturated_az"][200:300].all()
    # the final safe step takes the injected current away too
    assert np.all(applied_az[300:] == 0.0) and np.all(applied_el[300:] == 0.0)


@pytest.mark.slow
def test_wait_until_holds_until_the_condition_then_the_final_step(tmp_path: Path) -> None:
    seen: list[int] = []
    loop_samples: list[int] = []

    def procedure() -> Iterator:
        yield SetCurrent("az", Constant(0.5))
        window = yield WaitUntil(lambda: len(loop_samples) > 0 and loop_samples[0] >= 600, 4000, "until")
        seen.append(window.stop)

    def watch(scheduler: Scheduler) -> None:
        in_thread_when(scheduler, 600, lambda: loop_samples.append(scheduler.loop.stats.samples))

    outcome, data = scheduled(procedure(), tmp_path, before=watch)
    assert outcome.completed, outcome.error
    (window,) = outcome.windows
    assert window.label == "until" and window.start == 0 and 600 <= window.stop == seen[0] < 4000
    applied = data["applied_az_A"]
    # on until the hold's end, then the final safe step (at the next boundary the scheduler gets): zero for good
    on = int(np.argmax(applied == 0.0)) if np.any(applied == 0.0) else applied.size
    assert on >= window.stop and np.all(applied[:on] == 0.5) and np.all(applied[on:] == 0.0)
    assert on < window.stop + 2000 and outcome.loop.samples < 4000

    # and with a condition that never holds: the window is max_samples long
    def never() -> Iterator:
        yield SetCurrent("az", Constant(0.5))
        yield WaitUntil(lambda: False, 300, "max")

    (tmp_path / "b").mkdir()
    outcome, data = scheduled(never(), tmp_path / "b")
    assert outcome.completed and outcome.windows == [SampleWindow("max", 0, 300)]
    assert np.all(data["applied_az_A"][:300] == 0.5) and np.all(data["applied_az_A"][300:] == 0.0)


def in_thread_when(scheduler: Scheduler, sample: int, action: Callable[[], None]) -> None:
    """``action()`` from another thread once the loop has passed ``sample``."""

    def watch() -> None:
        while scheduler.loop.stats.samples <= sample and not scheduler.loop.finished.is_set():
            threading.Event().wait(0.002)
        action()

    threading.Thread(target=watch, daemon=True).start()


def test_abort_ends_the_procedure_with_the_final_safe_step(tmp_path: Path) -> None:
    def procedure() -> Iterator:
        yield SetDisturbance("az", Constant(1.0))
        yield Dwell(1000, "first")
        yield Dwell(1_000_000, "endless")  # 500 s: only an abort ends it

    outcome, data = scheduled(
        procedure(), tmp_path, duration_s=None, before=lambda s: in_thread_when(s, 1500, s.abort)
    )
    assert not outcome.completed and outcome.error == "aborted (in endless)"
    assert outcome.windows == [SampleWindow("first", 0, 1000)]  # the cut dwell is no measurement
    assert outcome.loop.reason is StopReason.REQUESTED and outcome.loop.safe_stop_ok
    assert 1500 < outcome.loop.samples < 20_000
    d = data["disturbance_az_rad_s"]
    assert d[1500] == 1.0 and d[-1] == 0.0  # injected until the abort, nothing after


def test_an_exception_in_the_procedure_stops_the_loop_safely(tmp_path: Path) -> None:
    def procedure() -> Iterator:
        yield SetDisturbance("el", Constant(1.0))
        yield Dwell(200)
        raise RuntimeError("bad step table")

    outcome, data = scheduled(procedure(), tmp_path, duration_s=None)
    assert not outcome.completed and outcome.error == "RuntimeError: bad step table"
    assert outcome.loop.reason is StopReason.REQUESTED and outcome.loop.safe_stop_ok
    assert data["disturbance_el_rad_s"][-1] == 0.0


def test_a_loop_that_stops_first_ends_the_procedure(tmp_path: Path) -> None:
    def procedure() -> Iterator:
        yield Dwell(100_000, "longer than the run")

    outcome, _ = scheduled(procedure(), tmp_path, duration_s=0.5)
    assert outcome.loop.reason is StopReason.COMPLETED and outcome.loop.samples == 1000
    assert not outcome.completed and "loop stopped before sample" in outcome.error
    assert outcome.windows == []


def test_a_paused_procedure_waits_and_goes_on_from_where_the_loop_is(tmp_path: Path) -> None:
    def procedure() -> Iterator:
        yield SetDisturbance("az", Constant(1.0))
        yield Dwell(200, "first")

    def paused(s: Scheduler) -> None:
        s.pause()
        in_thread_when(s, 600, s.resume)

    outcome, data = scheduled(procedure(), tmp_path, before=paused)
    assert outcome.completed and outcome.late_steps == 0
    (w,) = outcome.windows
    assert w.start > 600 and w.stop == w.start + 200
    d = data["disturbance_az_rad_s"]
    assert np.all(d[: w.start] == 0.0) and np.all(d[w.start : w.stop] == 1.0)


@pytest.mark.parametrize("bad", [SetDisturbance("az", Constant(1.0)), "not a step"])
def test_only_steps_are_accepted(tmp_path: Path, bad: object) -> None:
    def procedure() -> Iterator:
        yield Dwell(10)
        yield bad

    outcome, _ = scheduled(procedure(), tmp_path, duration_s=None)
    if isinstance(bad, str):
        assert not outcome.completed and "not a procedure step" in outcome.error
    else:
        assert outcome.completed
    assert outcome.loop.safe_stop_ok


@pytest.mark.slow
def test_the_procedure_runs_at_normal_priority_beside_a_real_time_loop(tmp_path: Path) -> None:
    policies: list[int] = []

    def procedure() -> Iterator:
        policies.append(os.sched_getscheduler(0))  # in the procedure's thread
        yield Dwell(10)

    def real_time_loop() -> tuple[int, ProcedureOutcome]:
        # where not permitted the loop runs at normal priority; the check still holds
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        try:
            return os.sched_getscheduler(0), scheduled(procedure(), tmp_path, duration_s=5.0)[0]
        finally:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

    box: list[tuple[int, ProcedureOutcome]] = []
    t = threading.Thread(target=lambda: box.append(real_time_loop()))
    t.start()
    t.join()
    loop_policy, outcome = box[0]
    assert outcome.completed
    assert policies == [os.SCHED_OTHER]
    assert loop_policy in (os.SCHED_FIFO, os.SCHED_OTHER)


def test_a_retune_above_nyquist_is_refused_by_the_procedure_not_the_loop(tmp_path: Path) -> None:
    sine = Sine(1.0, 10.0, T_S)

    def procedure() -> Iterator:
        yield SetDisturbance("az", sine)
        yield Dwell(100)
        yield Retune(sine, 5000.0)
        yield Dwell(100)

    started = time.monotonic()
    outcome, data = scheduled(procedure(), tmp_path, duration_s=None)
    assert time.monotonic() - started < 10.0  # nothing waits for a call that never comes
    assert not outcome.completed and "5000.0 Hz must be in [0, 1000) Hz (Nyquist)" in outcome.error
    assert outcome.loop.reason is StopReason.REQUESTED and outcome.loop.safe_stop_ok
    assert data["disturbance_az_rad_s"][-1] == 0.0


def test_a_call_that_raises_ends_the_loop_and_releases_every_waiter_of_its_boundary(tmp_path: Path) -> None:
    def bad() -> None:
        raise RuntimeError("bad call")

    with open_rig(DEFAULT) as hw:
        loop = ControlLoop(hw.gyro, hw.amplifiers, open_loop_controller(T_S), loop_settings(DEFAULT))
        first, second = loop.at_sample(50, bad), loop.at_sample(50, lambda: None)
        later = loop.at_sample(60, lambda: None)
        result = loop.run(5.0)
    assert result.reason is StopReason.EXCEPTION and "bad call" in result.detail and result.safe_stop_ok
    assert result.samples == 50
    assert first.done and second.done and later.done  # none left waiting
    assert (first.sample, second.sample, later.sample) == (None, None, None)


def test_a_loop_serves_one_procedure(tmp_path: Path) -> None:
    def procedure() -> Iterator:
        yield Dwell(10)

    with open_rig(DEFAULT) as hw:
        loop = ControlLoop(hw.gyro, hw.amplifiers, open_loop_controller(T_S), loop_settings(DEFAULT))
        assert Scheduler(loop).run(procedure(), 5.0).completed
        with pytest.raises(RuntimeError, match="a scheduler needs a fresh ControlLoop"):
            Scheduler(loop).run(procedure(), 5.0)


def test_a_bare_yield_is_no_step(tmp_path: Path) -> None:
    def procedure() -> Iterator:
        yield Dwell(10)
        yield None
        yield Dwell(10)

    outcome, _ = scheduled(procedure(), tmp_path, duration_s=None)
    assert not outcome.completed and outcome.error == "TypeError: not a procedure step: None"


def test_a_procedure_reads_back_what_it_measured_and_adapts(tmp_path: Path) -> None:
    seen: list[np.ndarray] = []

    def procedure() -> Iterator:
        yield SetDisturbance("az", Constant(1.0))
        first = yield Dwell(300, "first")
        assert first == SampleWindow("first", 0, 300)
        yield SetDisturbance("az", Constant(2.0))
        yield Dwell(2500, "meanwhile")  # longer than the lookahead: the rows of "first" are in by then
        rows = yield Collect(first.start, first.stop)
        seen.append(rows)
        # what it read decides the next step
        yield SetDisturbance("az", Constant(float(np.sum(rows["disturbance_az_rad_s"]))))
        yield Dwell(100, "adapted")

    outcome, data = scheduled(procedure(), tmp_path, tap_rows=20_000)
    assert outcome.completed and outcome.late_steps == 0, outcome.error
    (rows,) = seen
    assert rows.dtype == DTYPE and len(rows) == 300 and np.all(rows["disturbance_az_rad_s"] == 1.0)
    np.testing.assert_array_equal(rows, data[:300])  # the same rows as the sample log
    d = data["disturbance_az_rad_s"]
    assert np.all(d[300:2800] == 2.0) and np.all(d[2800:2900] == 300.0)  # on its sample: nothing late


def test_collect_needs_a_tap_and_says_so(tmp_path: Path) -> None:
    def procedure() -> Iterator:
        w = yield Dwell(10)
        yield Collect(w.start, w.stop)

    outcome, _ = scheduled(procedure(), tmp_path, duration_s=None)
    assert not outcome.completed and "Collect needs a scheduler with a sample tap" in outcome.error
    assert outcome.loop.safe_stop_ok


def test_progress_comes_when_the_loop_reaches_a_dwell_not_when_it_is_planned(tmp_path: Path) -> None:
    lines: list[tuple[str, int]] = []

    def procedure() -> Iterator:
        yield SetDisturbance("az", Constant(1.0))
        for k in range(5):
            yield Dwell(400, f"dwell {k}")
        yield Dwell(1_000_000, "never reached")

    with open_rig(DEFAULT) as hw:
        loop = ControlLoop(hw.gyro, hw.amplifiers, open_loop_controller(T_S), loop_settings(DEFAULT))
        scheduler = Scheduler(loop, progress=lambda line: lines.append((line, loop.stats.samples)))
        in_thread_when(scheduler, 2100, scheduler.abort)
        scheduler.run(procedure(), None)
    assert [text for text, _ in lines] == [f"dwell {k} (from {0.2 * k:.2f} s)" for k in range(5)] + [
        "never reached (from 1.00 s)"
    ]
    # each line once the loop was at its dwell (the procedure planned up to a second ahead)
    assert all(at >= 400 * k for k, (_, at) in enumerate(lines))
