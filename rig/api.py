"""The Python API for scripting a bench session or a notebook.

Everything a script needs, from one place::

    from pathlib import Path
    from rig.api import Session, load_config, open_run, run_controller, run_acceptance

    cfg = load_config(Path("rig.toml"))             # or load_config(None): the built-in rig
    session = Session(cfg, Path("runs"))
    out = run_controller(session, Path("controller.json"), duration_s=5.0)
    df = open_run(out.run_dir).frame()              # pandas, time in s as the index
    df["rate_az_rad_s"].std(), df.attrs["units"]["applied_az_A"]

A procedure of your own is a generator of steps (``rig.procedures.scheduler``)
run beside the loop: ``session.run(controller, procedure=my_steps(), ...)``.
See docs/scripting.md for a worked example. An acceptance run:
``run_acceptance(session, options=AcceptanceOptions(method=Method.STEPPED))``;
its ``S_o.npz`` reads back as python-control's FRD with ``load_frd``.
"""

from __future__ import annotations

from rig.config.acceptance import Method, VerdictPolicy
from rig.config.artifact_file import load_artifact
from rig.config.plant_file import load_plant_parameters
from rig.config.rigfile import DEFAULT, RigConfig, load_config
from rig.jobs.accept import AcceptanceOptions, run_acceptance
from rig.jobs.accept_plan import FrequencyOption
from rig.jobs.design import design_to_directory
from rig.jobs.identify import identify_session
from rig.jobs.report import report_run
from rig.jobs.run import open_loop_controller, run_controller, runtime_controller
from rig.loop.injection import Constant, Multisine, Sine
from rig.procedures.scheduler import (
    Collect,
    Dwell,
    Procedure,
    Retune,
    SetCurrent,
    SetDisturbance,
    SetReference,
    WaitUntil,
)
from rig.reports.frd_file import load_frd
from rig.session.runs import Run, open_run
from rig.session.session import RealtimePolicy, RunOutcome, Session

__all__ = [
    "DEFAULT",
    "AcceptanceOptions",
    "Collect",
    "Constant",
    "Dwell",
    "FrequencyOption",
    "Method",
    "Multisine",
    "Procedure",
    "RealtimePolicy",
    "Retune",
    "RigConfig",
    "Run",
    "RunOutcome",
    "Session",
    "SetCurrent",
    "SetDisturbance",
    "SetReference",
    "Sine",
    "VerdictPolicy",
    "WaitUntil",
    "design_to_directory",
    "identify_session",
    "load_artifact",
    "load_config",
    "load_frd",
    "load_plant_parameters",
    "open_loop_controller",
    "open_run",
    "report_run",
    "run_acceptance",
    "run_controller",
    "runtime_controller",
]
