"""Shared pieces of the loop tests: a rig with base motion, sample-exact
triggers, and direct loop runs on the built-in emulator."""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from controller.runtime import AntiWindup, RuntimeController
from rig.config.rigfile import DEFAULT, RigConfig
from rig.loop.cycle import ControlLoop, LoopResult
from rig.realtime import threads_below
from rig.session.hardware import RigHardware, open_rig
from rig.session.runlog import SampleRecorder, read_samples
from rig.session.session import loop_settings

T_S = 1 / 2000


def with_base_motion(cfg: RigConfig, freqs_hz: tuple[float, ...], amps_rad_s: tuple[float, ...]) -> RigConfig:
    e = cfg.emulator
    az = dataclasses.replace(e.az, base_motion_frequencies_hz=freqs_hz, base_motion_amplitudes_rad_s=amps_rad_s)
    el = dataclasses.replace(e.el, base_motion_frequencies_hz=freqs_hz, base_motion_amplitudes_rad_s=amps_rad_s)
    return dataclasses.replace(cfg, emulator=dataclasses.replace(e, az=az, el=el))


def with_limits(cfg: RigConfig, **changes: float) -> RigConfig:
    limits = dataclasses.replace(cfg.rig.limits, **changes)
    return dataclasses.replace(cfg, rig=dataclasses.replace(cfg.rig, limits=limits))


class Trigger:
    """A zero signal that calls ``action`` when sample ``at`` is produced."""

    def __init__(self, at: int, action: Callable[[], None]) -> None:
        self.at, self.action, self.k = at, action, 0

    def next_value(self) -> float:
        if self.k == self.at:
            self.action()
        self.k += 1
        return 0.0


def controller_from(discrete, cfg: RigConfig = DEFAULT, anti_windup: AntiWindup = AntiWindup.OBSERVER) -> RuntimeController:
    lim = cfg.rig.limits
    return RuntimeController(
        discrete.A, discrete.B, discrete.C, discrete.D, T_S, lim.current_limit_A, lim.slew_limit_A_per_s, anti_windup
    )


#: the SCHED_FIFO priority of a real-time loop run here (below the benchmarks' 50).
#: At normal priority a loaded machine held a real-time run off the CPU for
#: 115 ms, and it ended, rightly, on "loop stalled" instead of the fault under test.
TEST_RT_PRIORITY = 10


def run_loop(
    cfg: RigConfig,
    controller: RuntimeController,
    seconds: float,
    run_dir: Path,
    prepare: Callable[[ControlLoop, RigHardware], None] | None = None,
) -> tuple[LoopResult, np.ndarray, dict[str, tuple[str, float]]]:
    """Run the loop on the built-in emulator; return the result, the samples
    and each emulated drive's (state, current reference) after the stop.
    A real-time emulator runs with the loop (and the emulator's clock thread,
    started meanwhile) at SCHED_FIFO :data:`TEST_RT_PRIORITY`, as a session in
    real time has them (normal priority where that is not allowed)."""
    realtime = cfg.emulator.time_mode == "realtime"
    with threads_below(TEST_RT_PRIORITY + 1) if realtime else contextlib.nullcontext(), open_rig(cfg) as hw:
        rec = SampleRecorder(run_dir)
        loop = ControlLoop(
            hw.gyro, hw.amplifiers, controller, loop_settings(cfg), rec, hw.gyro.discard_input, hw.gyro.wait_for_input
        )
        if prepare is not None:
            prepare(loop, hw)
        try:
            result = loop.run(seconds)
        finally:
            rec.close()
        assert hw.emulator is not None
        drives = {a: (d.state.name, d.current_ref_A) for a, d in (("az", hw.emulator.az), ("el", hw.emulator.el))}
    return result, read_samples(run_dir), drives

