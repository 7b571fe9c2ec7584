"""`gimbal-rig demo`: the whole chain on the built-in emulator, no hardware.

Design and verify the controller, then run the loop in lockstep against a
base-motion disturbance, once closed and once open (drives enabled, zero
current), and print the attenuation achieved at each tone next to the
analytic |S_o| of the sampled-data loop.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from controller.runtime import AntiWindup
from rig.analysis.sampled_loop import emulated_sensitivity, tone_amplitudes
from rig.config.artifact_file import load_artifact
from rig.config.emulator import emulator_config
from rig.config.rigfile import RigConfig
from rig.emulator.config import TimeMode
from rig.errors import SafetyStopError
from rig.jobs.run import open_loop_controller, runtime_controller
from rig.loop.cycle import StopReason
from rig.session.runlog import read_samples
from rig.session.session import Session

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


def demo_attenuation(session: Session, controller_path: Path) -> list[ToneAttenuation]:
    """Closed- and open-loop runs with base motion, in lockstep; the attenuation per tone.

    Two run directories under the session's root (``demo-closed-loop``,
    ``demo-open-loop``); the plot goes into the closed loop's.

    Raises
    ------
    SafetyStopError
        If either run stops for another reason than its end.
    """
    cfg = with_demo_base_motion(session.cfg)
    demo = Session(cfg, session.runs_root, TimeMode.LOCKSTEP, progress=session.progress)
    progress = session.progress or (lambda _: None)
    artifact = load_artifact(controller_path)
    T = cfg.rig.sample_time_s
    progress(f"closed loop on the emulator, {DEMO_SECONDS:g} s of base motion")
    closed = demo.run(
        runtime_controller(cfg, artifact, AntiWindup.OBSERVER), label="demo-closed-loop",
        duration_s=DEMO_SECONDS, artifact_path=controller_path,
    )  # fmt: skip
    progress("open loop (drives enabled, zero current), same base motion")
    opened = demo.run(open_loop_controller(T), label="demo-open-loop", duration_s=DEMO_SECONDS)
    for name, r in (("closed loop", closed.result), ("open loop", opened.result)):
        if r.reason is not StopReason.COMPLETED:
            raise SafetyStopError(f"demo {name} stopped: {r.reason.value} {r.detail}")
    y_cl, y_ol = read_samples(closed.run_dir), read_samples(opened.run_dir)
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
    _plot(y_cl, y_ol, T, closed.run_dir / "demo-base-motion.png")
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
