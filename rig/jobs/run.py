"""`gimbal-rig run`: the stabilization loop on the rig or the emulator.

The job: load (or design) the controller, check that it fits the rig, and
run it for a duration in one session (:class:`rig.session.session.Session`:
run directory, real-time policy, status line, safe stop, summary).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.artifact import ControllerArtifact, check_fits
from controller.runtime import AntiWindup, RuntimeController
from rig.config.artifact_file import load_artifact
from rig.config.rigfile import RigConfig
from rig.errors import ConfigError
from rig.session.session import RunOutcome, Session

__all__ = ["controller_for", "open_loop_controller", "run_controller", "runtime_controller"]


def controller_for(cfg: RigConfig, path: Path | None, out_dir: Path) -> Path:
    """The artifact to run: ``path``, or a fresh design of the rig file into ``out_dir``."""
    if path is not None:
        return path
    from rig.jobs.design import design_to_directory

    return design_to_directory(cfg, out_dir, plots=False).controller_path


def runtime_controller(cfg: RigConfig, artifact: ControllerArtifact, anti_windup: AntiWindup) -> RuntimeController:
    """The artifact's discrete controller with the rig file's current and slew limits."""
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


def run_controller(
    session: Session,
    controller_path: Path | None = None,
    duration_s: float | None = 10.0,
    anti_windup: AntiWindup = AntiWindup.OBSERVER,
    label: str = "run",
) -> RunOutcome:
    """Run the controller artifact (None: design one now) for ``duration_s``.

    Raises
    ------
    ArtifactError, ConfigError, BusError, GyroPortError
        Before the loop starts (nothing was enabled).
    """
    cfg = session.cfg
    if duration_s is not None and not duration_s >= cfg.rig.sample_time_s:
        raise ConfigError(
            f"duration {duration_s!r} s is shorter than one sample period ({cfg.rig.sample_time_s:g} s)"
        )
    if controller_path is not None:  # a bad artifact is refused before a run directory is made
        check_fits(load_artifact(controller_path), cfg.rig.sample_time_s, loop=cfg.sampled_loop())
    run_dir = session.new_run_directory(label)
    path = controller_for(cfg, controller_path, run_dir)
    artifact = load_artifact(path)
    check_fits(artifact, cfg.rig.sample_time_s, loop=cfg.sampled_loop())
    return session.run(
        runtime_controller(cfg, artifact, anti_windup),
        duration_s=duration_s,
        artifact_path=path,
        run_dir=run_dir,
        summary={"anti_windup": anti_windup.value},
    )
