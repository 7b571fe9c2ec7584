"""`gimbal-rig identify`: excite one axis at 4 Hz in open loop, estimate J and B_v.

A session (paper §3): open the rig the file describes (the built-in emulator
by default), run the control loop with :class:`rig.procedures.excitation.SineExcitation`
in the controller's place (so the safe stop, heartbeat, bounds and sample log
are the loop's own), then — after the run, from the recorded log — feed the
applied current reference ``applied_<axis>_A`` and the gyro rate
``rate_<axis>_rad_s`` of each sample to the CD-EKF of eq 15
(:func:`identification.online.identify_axis`). Row k of the log holds the rate
measured before the command of row k acts, which is the EKF's convention.

Writes into its run directory ``<runs>/<stamp>-identify-<axis>/``, beside
the session's files (resolved rig file, samples, log, summary):
``plant-parameters.json`` and ``identification-<axis>.png`` (J and B_v vs
time with ±2 sigma, as Figure 4).
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from controller.artifact import package_versions
from identification.ekf import AxisModel, EkfTuning
from identification.errors import IdentificationError
from identification.online import IdentificationResult, identify_axis
from rig.config.files import check_writable
from rig.config.plant_file import AxisEstimate, load_plant_parameters, write_plant_parameters
from rig.errors import ConfigError, SafetyStopError
from rig.loop.cycle import LoopResult
from rig.procedures.excitation import SineExcitation
from rig.session.runlog import read_samples
from rig.session.session import Session

Progress = Callable[[str], None]

MIN_DATA_S = 1.0


@dataclass(frozen=True)
class IdentifyOutcome:
    """What a session produced."""

    axis: str
    estimate: AxisEstimate
    result: IdentificationResult
    loop: LoopResult
    run_dir: Path
    plant_path: Path
    plot_path: Path


def identify_session(
    session: Session,
    axis: str = "az",
    duration_s: float = 10.0,
    amplitude_A: float = 0.5,
    frequency_hz: float = 4.0,
    initial_guess: tuple[float, float] | None = None,
    tuning: EkfTuning | None = None,
    plant_path: Path | None = None,
) -> IdentifyOutcome:
    """Excite ``axis`` with a current sine, run the EKF on the log, write the results.

    Parameters
    ----------
    session : the rig, its real-time policy and where run directories go;
        ``plant-parameters.json`` and the plot go into the run directory
    axis : "az" or "el"
    duration_s : length of the excitation
    amplitude_A, frequency_hz : the sine of the current reference
    initial_guess : (J, B_v) the EKF starts from; default: the rig file's axis values
    plant_path : the plant-parameters file to write, or to merge this axis
        into if it exists (default: ``plant-parameters.json`` in the run directory)
    tuning : the EKF's noise model (default :class:`EkfTuning`)

    Raises
    ------
    ConfigError
        Bad arguments (axis, amplitude above the current limit, frequency
        above Nyquist, duration, initial guess), before anything is enabled.
    SafetyStopError
        The loop stopped for a safety reason with less than 1 s of data.
    BusError, GyroPortError
        The rig cannot be opened.
    """
    cfg = session.cfg
    progress = session.progress or (lambda _: None)
    T = cfg.rig.sample_time_s
    excitation = SineExcitation(axis, amplitude_A, frequency_hz, T, cfg.rig.limits.current_limit_A)
    if not (math.isfinite(duration_s) and duration_s >= MIN_DATA_S):
        raise ConfigError(f"duration {duration_s!r} s must be at least {MIN_DATA_S:g} s")
    section = getattr(cfg.axes, axis)
    guess = initial_guess or (section.inertia_kgm2, section.viscous_friction_Nms_per_rad)
    if not all(math.isfinite(g) and g > 0 for g in guess):
        raise ConfigError(f"initial guess (J, B_v) = {guess!r} must be finite and > 0")
    if plant_path is not None:  # it is written (or merged into) at the end: refused now, not then
        check_writable(plant_path, "plant file")
        if plant_path.exists():
            load_plant_parameters(plant_path)

    progress(f"exciting {axis} with {amplitude_A:g} A at {frequency_hz:g} Hz for {duration_s:g} s, open loop")
    # SineExcitation is a rig.loop.cycle.StepController: it stands in the controller's place.
    run = session.run(
        excitation, label=f"identify-{axis}", duration_s=duration_s,
        summary={"excited_axis": axis, "amplitude_A": amplitude_A, "frequency_hz": frequency_hz},
    )  # fmt: skip
    run_dir, loop_result = run.run_dir, run.result
    rig_description = str(run.summary["rig"])
    progress(f"run ended ({loop_result.reason.value}) after {loop_result.samples} samples; run directory {run_dir}")

    samples = read_samples(run_dir)
    if samples.size * T < MIN_DATA_S:
        raise SafetyStopError(
            f"identification run stopped after {samples.size * T:.3f} s ({loop_result.reason.value}"
            f"{': ' + loop_result.detail if loop_result.detail else ''}); at least {MIN_DATA_S:g} s of data are needed"
        )
    u = np.asarray(samples[f"applied_{axis}_A"], dtype=float)
    y = np.asarray(samples[f"rate_{axis}_rad_s"], dtype=float)
    model = AxisModel.from_axis_parameters(cfg.axis_parameters(axis))
    n = u.size

    def ekf_progress(k: int, total: int) -> None:
        progress(f"EKF {k * T:6.2f} / {total * T:.2f} s of data")

    progress(f"CD-EKF (eq 15) on {n} samples from J = {guess[0]:g} kg m^2, B_v = {guess[1]:g} Nm s/rad")
    try:
        result = identify_axis(model, T, u, y, guess[0], guess[1], tuning, ekf_progress, progress_every=round(2.0 / T))
    except IdentificationError as exc:
        raise ConfigError(f"identification of {axis}: {exc}") from exc

    estimate = AxisEstimate(
        J_kgm2=result.final_inertia_kgm2,
        J_std_kgm2=result.final_inertia_std_kgm2,
        B_v_Nms_per_rad=result.final_viscous_friction_Nms_per_rad,
        B_v_std_Nms_per_rad=result.final_viscous_friction_std_Nms_per_rad,
        data={
            "run_dir": str(run_dir),
            "rig": rig_description,
            "rig_file": cfg.source,
            "samples": int(n),
            "sample_rate_hz": cfg.rig.sample_rate_hz,
            "duration_s": n * T,
            "lost_samples": int(loop_result.lost_samples),
            "stop_reason": loop_result.reason.value,
            "excitation": {"kind": "sine", "amplitude_A": amplitude_A, "frequency_hz": frequency_hz},
            "columns": [f"applied_{axis}_A", f"rate_{axis}_rad_s"],
            "initial_guess": {"J_kgm2": guess[0], "B_v_Nms_per_rad": guess[1]},
            "known": {
                "K_a_A_per_A": model.amplifier_gain_A_per_A,
                "K_t_Nm_per_A": model.torque_constant_Nm_per_A,
                "w_g_rad_s": model.gyro_natural_frequency_rad_s,
                "xi_g": model.gyro_damping,
                "d_s": model.gyro_delay_s,
            },
            "innovation_rms_rad_s": float(np.sqrt(np.mean(result.innovation_rad_s[n // 2 :] ** 2))),
            "method": "CD-EKF on the model of eq 15 (first-order lag of eq 12, gain K_a K_t), after the run",
            "identification": result.document(),
            "identified_unix_s": time.time(),
        },
        versions=_versions(),
    )
    plant_path = plant_path if plant_path is not None else run_dir / "plant-parameters.json"
    write_plant_parameters(plant_path, {axis: estimate})
    plot_path = run_dir / f"identification-{axis}.png"
    write_identification_plot(result, axis, plot_path)
    return IdentifyOutcome(axis, estimate, result, loop_result, run_dir, plant_path, plot_path)


def _versions() -> dict[str, str]:
    out = {**package_versions(), "python": platform.python_version()}
    try:
        out["filterpy"] = metadata.version("filterpy")
    except metadata.PackageNotFoundError:
        out["filterpy"] = "not installed"
    return out


def write_identification_plot(result: IdentificationResult, axis: str, path: Path) -> Path:
    """J and B_v estimates vs time with ±2 sigma bands (as the paper's Figure 4)."""
    fig = Figure(figsize=(10, 4.2))
    t = result.time_s
    panels = (
        (result.inertia_kgm2, result.inertia_std_kgm2, "J, kg m²", "a  inertia estimation"),
        (
            result.viscous_friction_Nms_per_rad,
            result.viscous_friction_std_Nms_per_rad,
            "B_v, Nm/(rad/s)",
            "b  viscous friction constant estimation",
        ),
    )
    for i, (est, std, ylabel, title) in enumerate(panels):
        ax = fig.add_subplot(1, 2, i + 1)
        ax.fill_between(t, est - 2 * std, est + 2 * std, alpha=0.25, label="±2σ")
        ax.plot(t, est, lw=1.2, label="estimate")
        final = float(est[-1])
        ax.axhline(final, color="k", lw=0.6, ls="--", label=f"final {final:.4g}")
        # the start is far off: zoom on the converged part, keep the approach visible
        spread = max(float(np.max(np.abs(est[t >= min(1.0, t[-1] / 2)] - final))), 4 * float(std[-1]), 0.02 * final)
        ax.set_ylim(final - 8 * spread, final + 8 * spread)
        ax.set_xlabel("time, s")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{axis}: {title}", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def summary_lines(outcome: IdentifyOutcome) -> list[str]:
    """What the CLI prints at the end."""
    e = outcome.estimate
    return [
        f"{outcome.axis}: J = {e.J_kgm2:.5g} ± {e.J_std_kgm2:.2g} kg m^2, "
        f"B_v = {e.B_v_Nms_per_rad:.5g} ± {e.B_v_std_Nms_per_rad:.2g} Nm/(rad/s) (1 sigma)",
        f"loop: {outcome.loop.reason.value}, {outcome.loop.samples} samples, {outcome.loop.lost_samples} lost",
    ]


__all__ = ["IdentifyOutcome", "identify_session", "summary_lines", "write_identification_plot"]
