"""The plant-parameters file: J and B_v per axis from identification, read by design.

Schema ``gimbal-rig/plant-parameters`` version 2 (JSON)::

    {
      "schema": "gimbal-rig/plant-parameters", "schema_version": 2,
      "axes": {
        "az": {"inertia_kgm2": 0.1736, "inertia_std_kgm2": 1e-4,
               "viscous_friction_Nms_per_rad": 1.15, "viscous_friction_std_Nms_per_rad": 1e-3,
               "data": {...how it was measured...}, "versions": {...}},
        "el": {...}
      }
    }

The keys are the rig file's ``[axes.*]`` spelling (version 1 wrote ``J_kgm2``
and ``B_v_Nms_per_rad``). ``*_std_*`` are the filter's σ (measurement noise,
the model taken as true). An identification adds, per parameter, the
model-error estimate separately (``inertia_model_error_kgm2``, ...), the
total stated uncertainty, the adequacy verdict, and under
``data.identification`` the evidence (every number labelled with what it is).
The file is read with the rig file's schema machinery (:mod:`rig.config.schema`):
the same one-line errors, ranges (J and B_v as a rig file may state them) and
unknown-key handling.

Either axis may be missing (a session may excite one axis); the design step
overrides only the axes present.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

from controller.plant import AZIMUTH
from identification.consistency import Adequacy
from rig.config.files import parse_json, read_text_file, write_json
from rig.config.rigfile import RigConfig, inertia_setting, viscous_friction_setting
from rig.config.schema import build, check_document, optional_section, setting
from rig.errors import ConfigError

__all__ = [
    "AXES",
    "IDENTIFIED_THROUGH",
    "AxisEstimate",
    "load_plant_parameters",
    "with_plant_parameters",
    "write_plant_parameters",
]

SCHEMA = "gimbal-rig/plant-parameters"
SCHEMA_VERSION = 2
AXES = ("az", "el")

#: The rig file's ``[plant]`` keys an identification's J and B_v rest on
#: (the torque per ampere K_a K_t, and the gyro's model the filter used); an
#: identification records them under ``data.plant``.
IDENTIFIED_THROUGH = (
    "amplifier_gain_A_per_A",
    "torque_constant_Nm_per_A",
    "gyro_natural_frequency_rad_s",
    "gyro_damping",
    "gyro_delay_s",
)

_VERSION_1 = (
    "version 1 spelled J_kgm2 and B_v_Nms_per_rad: identify again, or rename them inertia_kgm2 and "
    "viscous_friction_Nms_per_rad, their _std_ keys the same, and set schema_version 2"
)


def _uncertainty(doc: str) -> Any:
    return setting(None, doc, ge=0.0)


@dataclass(frozen=True)
class AxisEstimate:
    """One axis' identified parameters and how they were obtained (``axes.az``, ``axes.el``)."""

    #: version 1's keys: refused, naming the key to write
    RENAMED: ClassVar[dict[str, str]] = {
        f"{old}{suffix}": f"{new}{suffix}"
        for old, new, unit in (
            ("J", "inertia", "_kgm2"),
            ("B_v", "viscous_friction", "_Nms_per_rad"),
            ("F_c", "coulomb_friction", "_Nm"),
        )
        for suffix in (unit, f"_std{unit}", f"_model_error{unit}", f"_total_uncertainty{unit}")
    }

    inertia_kgm2: float = inertia_setting(AZIMUTH.inertia_kgm2, "identified inertia J, kg m^2", required=True)
    inertia_std_kgm2: float = setting(0.0, "the filter's sigma of J, kg m^2", ge=0.0, required=True)
    viscous_friction_Nms_per_rad: float = viscous_friction_setting(
        AZIMUTH.viscous_friction_Nms_per_rad, "identified viscous friction B_v, Nm/(rad/s)", required=True
    )
    viscous_friction_std_Nms_per_rad: float = setting(
        0.0, "the filter's sigma of B_v, Nm/(rad/s)", ge=0.0, required=True
    )
    coulomb_friction_Nm: float | None = setting(None, "identified Coulomb friction F_c, Nm (null: not estimated)")
    coulomb_friction_std_Nm: float | None = _uncertainty("the filter's sigma of F_c, Nm")
    inertia_model_error_kgm2: float | None = _uncertainty("|J - J of the reference model on the same data|, kg m^2")
    inertia_total_uncertainty_kgm2: float | None = _uncertainty("the half-width J is stated with, kg m^2")
    viscous_friction_model_error_Nms_per_rad: float | None = _uncertainty("the same for B_v, Nm/(rad/s)")
    viscous_friction_total_uncertainty_Nms_per_rad: float | None = _uncertainty("the same for B_v, Nm/(rad/s)")
    coulomb_friction_model_error_Nm: float | None = _uncertainty("the same for F_c, Nm")
    coulomb_friction_total_uncertainty_Nm: float | None = _uncertainty("the same for F_c, Nm")
    std_is: str = setting("", "what the *_std_* values are")
    model_error_is: str = setting("", "what the *_model_error_* values are")
    total_uncertainty_is: str = setting("", "what the *_total_uncertainty_* values are")
    adequacy: Adequacy | None = setting(None, "the model-adequacy verdict of the identification")
    data: dict[str, Any] = setting({}, "how it was measured")
    versions: dict[str, Any] = setting({}, "the versions of the packages that identified it")

    def document(self) -> dict[str, Any]:
        """The axis' JSON table (the keys above; those not stated left out)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None or value == "":
                continue
            out[f.name] = value.value if isinstance(value, Adequacy) else value
        return out


@dataclass(frozen=True)
class EstimatedAxes:
    """``axes``: the identified axes, one or both."""

    az: AxisEstimate | None = optional_section("the azimuth axis' estimate")
    el: AxisEstimate | None = optional_section("the elevation axis' estimate")

    def validate(self) -> None:
        if self.az is None and self.el is None:
            raise ValueError("must have 'az' and/or 'el'")


@dataclass(frozen=True)
class PlantParametersFile:
    """The keys of a ``gimbal-rig/plant-parameters`` document."""

    axes: EstimatedAxes = setting(None, "the identified axes", required=True)


def load_plant_parameters(path: Path) -> dict[str, AxisEstimate]:
    """Read and validate a plant-parameters file.

    Raises
    ------
    ConfigError
        One line naming the file, the key, the value and what is allowed:
        unreadable, not JSON, another schema or version, no axes, an unknown
        axis or key (a version-1 key names its new spelling), a missing key,
        a value of the wrong type or out of range (J and B_v as a rig file's,
        the standard deviations >= 0).
    """
    where = f"plant file {path}"
    doc = parse_json(read_text_file(Path(path), where), where)
    body = check_document(doc, where, SCHEMA, SCHEMA_VERSION, older={1: _VERSION_1})
    axes = build(PlantParametersFile, body, where, kind="a plant file").axes
    return {a: getattr(axes, a) for a in AXES if getattr(axes, a) is not None}


def _no_result(e: AxisEstimate) -> str:
    """Why an axis' estimate is not a plant to design for, from its own evidence ('' if it is)."""
    if e.adequacy is Adequacy.INADEQUATE:
        return "adequacy = 'inadequate': the identification found its model does not fit the data"
    evidence = e.data.get("identification")
    if not isinstance(evidence, dict):  # written by hand: nothing to judge by
        return ""
    if "parameters_released_at_s" in evidence and evidence["parameters_released_at_s"] is None:
        return "data.identification.parameters_released_at_s = null: the filter never updated J and B_v, they are its initial guesses"
    if "converged_at_s" in evidence and evidence["converged_at_s"] is None:
        return "data.identification.converged_at_s = null: the estimates had not converged"
    return ""


def _other_plant(e: AxisEstimate, cfg: RigConfig) -> str:
    """The ``[plant]`` values the estimate was identified through that the rig file states otherwise ('' if none)."""
    identified = e.data.get("plant")
    if not isinstance(identified, dict):  # an older file, or written by hand
        return ""
    differences = []
    for name in IDENTIFIED_THROUGH:
        then, now = identified.get(name), getattr(cfg.plant, name)
        if isinstance(then, int | float) and not isinstance(then, bool) and not math.isclose(then, now, rel_tol=1e-9):
            differences.append(f"{name} = {then:g} (the rig file: {now:g})")
    return ", ".join(differences)


def write_plant_parameters(path: Path, estimates: dict[str, AxisEstimate], merge: bool = True) -> None:
    """Write ``estimates``; with ``merge`` an existing valid file's other axes are kept.

    Raises
    ------
    ConfigError
        If ``merge`` and the existing file is malformed (it is not overwritten).
    """
    axes: dict[str, AxisEstimate] = {}
    if merge and Path(path).exists():
        axes.update(load_plant_parameters(path))
    axes.update(estimates)
    doc = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "axes": {a: axes[a].document() for a in AXES if a in axes},
    }
    write_json(Path(path), doc)


def with_plant_parameters(cfg: RigConfig, path: Path) -> RigConfig:
    """``cfg`` with the J and B_v of the axes in the plant file (the design's inputs).

    Raises
    ------
    ConfigError
        If the file is malformed (see :func:`load_plant_parameters`), or an
        axis' own evidence says it is no result: the model found inadequate,
        the parameters never updated by the filter (the initial guesses) or
        not converged. ``identify`` writes none of those; an older or edited
        file may hold one. Also if an axis was identified through other
        ``[plant]`` values (``data.plant``: K_a, K_t, the gyro's model) than
        ``cfg`` states: its J and B_v are in those values' terms.
    """
    estimates = load_plant_parameters(path)
    for axis, e in estimates.items():
        why = _no_result(e)
        if why:
            raise ConfigError(f"plant file {path}: [axes.{axis}] {why}: identify this axis again")
        other = _other_plant(e, cfg)
        if other:
            raise ConfigError(
                f"plant file {path}: [axes.{axis}] was identified through another [plant] than the rig file's "
                f"{cfg.source}: {other}; J and B_v were estimated through those values (torque = K_a K_t i, the "
                "gyro's model): identify again with this rig file, or design with the rig file it was identified with"
            )
    axes = cfg.axes
    for axis, e in estimates.items():
        section = replace(
            getattr(axes, axis), inertia_kgm2=e.inertia_kgm2, viscous_friction_Nms_per_rad=e.viscous_friction_Nms_per_rad
        )
        axes = replace(axes, **{axis: section})
    names = "+".join(a for a in AXES if a in estimates)
    return replace(cfg, axes=axes, source=f"{cfg.source} + plant parameters ({names}) from {path}")
