"""`gimbal-rig demo`: the whole chain on the built-in emulator, no hardware.

Design and verify the controller, then run the loop in lockstep against a
base-motion disturbance, once closed and once open (drives enabled, zero
current), and print the attenuation achieved at each tone next to the
analytic |S_o| of the sampled-data loop.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from controller.artifact import load_artifact
from controller.runtime import AntiWindup, RuntimeController
from rig.analysis.sampled_loop import emulated_sensitivity, tone_amplitudes
from rig.config.emulator import emulator_config
from rig.config.rigfile import RigConfig
from rig.jobs.run import loop_settings, open_loop_controller, runtime_controller
from rig.loop.cycle import ControlLoop, LoopResult, StopReason
from rig.session.hardware import open_rig
from rig.session.runlog import SampleRecorder, read_samples, write_json

DEMO_TONES_HZ = (1.0, 5.0, 20.0)
DEMO_AMPLITUDES_RAD_S = (0.1, 0.05, 0.02)
DEMO_SECONDS = 6.0
SETTLE_S = 2.0


@dataclass(frozen=True)
class ToneAttenuation:
    axis: str
    frequency_hz: float
    open_loop_rad_s: float
    closed_loop_rad_s: float
    analytic_db: float

    @property
    def measured_db(self) -> float:
        return 20.0 * float(np.log10(self.closed_loop_rad_s / self.open_loop_rad_s))


def with_demo_base_motion(cfg: RigConfig) -> RigConfig:
    """The rig file's emulator, with the demo's tones where it has none."""
    e = cfg.emulator
    axes = {}
    for name in ("az", "el"):
        a = getattr(e, name)
        if not a.base_motion_frequencies_hz:
            a = dataclasses.replace(
                a, base_motion_frequencies_hz=DEMO_TONES_HZ, base_motion_amplitudes_rad_s=DEMO_AMPLITUDES_RAD_S
            )
        axes[name] = a
    return dataclasses.replace(cfg, emulator=dataclasses.replace(e, time_mode="lockstep", **axes))


def _run(cfg: RigConfig, controller: RuntimeController, run_dir: Path) -> tuple[LoopResult, np.ndarray]:
    with open_rig(cfg) as hw:
        recorder = SampleRecorder(run_dir)
        loop = ControlLoop(
            hw.gyro, hw.amplifiers, controller, loop_settings(cfg), recorder, discard_stale=hw.gyro.discard_input
        )
        try:
            result = loop.run(DEMO_SECONDS)
        finally:
            recorder.close()
    write_json(run_dir / "summary.json", result.summary())
    return result, read_samples(run_dir)


def demo_attenuation(
    cfg: RigConfig, controller_path: Path, out_dir: Path, progress: Callable[[str], None] = lambda _: None
) -> list[ToneAttenuation]:
    """Closed- and open-loop runs with base motion; the attenuation per tone.

    Raises
    ------
    RigError
        If either run stops for another reason than its end.
    """
    from rig.errors import SafetyStopError

    cfg = with_demo_base_motion(cfg)
    artifact = load_artifact(controller_path)
    T = cfg.rig.sample_time_s
    progress(f"closed loop on the emulator, {DEMO_SECONDS:g} s of base motion")
    closed, y_cl = _run(cfg, runtime_controller(cfg, artifact, AntiWindup.OBSERVER), out_dir / "closed-loop")
    progress("open loop (drives enabled, zero current), same base motion")
    opened, y_ol = _run(cfg, open_loop_controller(cfg.rig.sample_time_s), out_dir / "open-loop")
    for name, r in (("closed loop", closed), ("open loop", opened)):
        if r.reason is not StopReason.COMPLETED:
            raise SafetyStopError(f"demo {name} stopped: {r.reason.value} {r.detail}")
    truth = emulator_config(cfg).truth
    out: list[ToneAttenuation] = []
    settle = int(SETTLE_S / T)
    for i, axis in enumerate(("az", "el")):
        tones = getattr(cfg.emulator, axis).base_motion_frequencies_hz
        S = emulated_sensitivity(truth.az, truth.el, artifact.discrete, np.asarray(tones))
        cl = tone_amplitudes(y_cl[f"rate_{axis}_rad_s"][settle:], tones, T)
        ol = tone_amplitudes(y_ol[f"rate_{axis}_rad_s"][settle:], tones, T)
        for j, f in enumerate(tones):
            out.append(ToneAttenuation(axis, f, abs(ol[j]), abs(cl[j]), 20 * float(np.log10(abs(S[j, i, i])))))
    _plot(y_cl, y_ol, T, out_dir / "demo-base-motion.png")
    return out


def _plot(y_cl: np.ndarray, y_ol: np.ndarray, T: float, path: Path) -> None:
    fig = Figure(figsize=(11, 6))
    axes = fig.subplots(2, 1, sharex=True)
    t = np.arange(len(y_cl)) * T
    for ax, axis in zip(axes, ("az", "el"), strict=True):
        ax.plot(t, 1e3 * y_ol[f"rate_{axis}_rad_s"], lw=0.8, label="open loop")
        ax.plot(t, 1e3 * y_cl[f"rate_{axis}_rad_s"], lw=0.8, label="closed loop")
        ax.set_ylabel(f"{axis} LOS rate, mrad/s")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time, s")
    fig.suptitle("base motion at 1, 5 and 20 Hz: measured line-of-sight rate on the emulator", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def attenuation_lines(rows: list[ToneAttenuation]) -> list[str]:
    lines = [f"{'axis':<5}{'tone Hz':>8}{'open loop':>14}{'closed loop':>14}{'measured':>11}{'|S_o|':>9}",
             f"{'':<5}{'':>8}{'mrad/s':>14}{'mrad/s':>14}{'dB':>11}{'dB':>9}"]
    for r in rows:
        lines.append(
            f"{r.axis:<5}{r.frequency_hz:>8g}{1e3 * r.open_loop_rad_s:>14.4f}{1e3 * r.closed_loop_rad_s:>14.4f}"
            f"{r.measured_db:>11.2f}{r.analytic_db:>9.2f}"
        )
    return lines
