"""The plant-parameters file: J and B_v per axis from identification, read by design.

Schema ``gimbal-rig/plant-parameters`` version 1 (JSON)::

    {
      "schema": "gimbal-rig/plant-parameters", "schema_version": 1,
      "axes": {
        "az": {"J_kgm2": 0.1736, "J_std_kgm2": 1e-4,
               "B_v_Nms_per_rad": 1.15, "B_v_std_Nms_per_rad": 1e-3,
               "data": {...how it was measured...}, "versions": {...}},
        "el": {...}
      }
    }

``J_std_kgm2`` and ``B_v_std_Nms_per_rad`` are the filter's σ (measurement
noise, the model taken as true). An identification adds, per parameter, the
model-error estimate separately (``J_model_error_kgm2``, ...), the total
stated uncertainty, the adequacy verdict, and under ``data.identification``
the evidence (every number labelled with what it is).

Either axis may be missing (a session may excite one axis); the design step
overrides only the axes present.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rig.config.files import parse_json, read_text_file, write_json
from rig.config.rigfile import AxisSection, RigConfig
from rig.errors import ConfigError

SCHEMA = "gimbal-rig/plant-parameters"
SCHEMA_VERSION = 1
AXES = ("az", "el")
_NUMBERS = ("J_kgm2", "J_std_kgm2", "B_v_Nms_per_rad", "B_v_std_Nms_per_rad")


def _limits(name: str) -> tuple[float, float]:
    meta = {f.name: f.metadata for f in dataclasses.fields(AxisSection)}[name]
    return float(meta["ge"]), float(meta["le"])


#: the identified values may be what a rig file may state, no more
_LIMITS = {"J_kgm2": _limits("inertia_kgm2"), "B_v_Nms_per_rad": _limits("viscous_friction_Nms_per_rad")}


@dataclass(frozen=True)
class AxisEstimate:
    """One axis' identified parameters and how they were obtained."""

    J_kgm2: float
    J_std_kgm2: float
    B_v_Nms_per_rad: float
    B_v_std_Nms_per_rad: float
    data: dict[str, Any]
    versions: dict[str, str]
    extra: dict[str, Any] = field(default_factory=dict)  # more top-level keys (model error, verdict, F_c)

    def document(self) -> dict[str, Any]:
        return {
            "J_kgm2": self.J_kgm2,
            "J_std_kgm2": self.J_std_kgm2,
            "B_v_Nms_per_rad": self.B_v_Nms_per_rad,
            "B_v_std_Nms_per_rad": self.B_v_std_Nms_per_rad,
            **self.extra,
            "data": self.data,
            "versions": self.versions,
        }


def load_plant_parameters(path: Path) -> dict[str, AxisEstimate]:
    """Read and validate a plant-parameters file.

    Raises
    ------
    ConfigError
        One message naming the file and what is wrong: unreadable, not JSON,
        another schema or version, no axes, an unknown axis, a missing key or
        a value that is not a finite number (> 0 for J and B_v, >= 0 for the
        standard deviations).
    """
    where = f"plant file {path}"
    doc = parse_json(read_text_file(Path(path), where), where)
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        found = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise ConfigError(f"{where}: schema is {found!r}, expected {SCHEMA!r}")
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise ConfigError(f"{where}: schema_version is {doc.get('schema_version')!r}, expected {SCHEMA_VERSION}")
    axes = doc.get("axes")
    if not isinstance(axes, dict) or not axes:
        raise ConfigError(f"{where}: 'axes' must be a table with 'az' and/or 'el'")
    out: dict[str, AxisEstimate] = {}
    for axis, entry in axes.items():
        if axis not in AXES:
            raise ConfigError(f"{where}: unknown axis {axis!r} in 'axes' (allowed: 'az', 'el')")
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: axes.{axis} must be a table")
        values: dict[str, float] = {}
        for key in _NUMBERS:
            if key not in entry:
                raise ConfigError(f"{where}: axes.{axis}.{key} is missing")
            v = entry[key]
            std = key.endswith("_std_kgm2") or key.endswith("_std_Nms_per_rad")
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and (v >= 0 if std else v > 0)
            if not ok:
                raise ConfigError(
                    f"{where}: axes.{axis}.{key} = {v!r} must be a finite number {'>= 0' if std else '> 0'}"
                )
            limits = _LIMITS.get(key)
            if limits is not None and not limits[0] <= v <= limits[1]:
                raise ConfigError(
                    f"{where}: axes.{axis}.{key} = {v!r} is out of range: must be {limits[0]:g}..{limits[1]:g} "
                    "(as the rig file's)"
                )
            values[key] = float(v)
        data = entry.get("data", {})
        versions = entry.get("versions", {})
        extra = {k: v for k, v in entry.items() if k not in (*_NUMBERS, "data", "versions")}
        out[axis] = AxisEstimate(
            values["J_kgm2"],
            values["J_std_kgm2"],
            values["B_v_Nms_per_rad"],
            values["B_v_std_Nms_per_rad"],
            data if isinstance(data, dict) else {},
            versions if isinstance(versions, dict) else {},
            extra,
        )
    return out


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
        If the file is malformed (see :func:`load_plant_parameters`).
    """
    estimates = load_plant_parameters(path)
    axes = cfg.axes
    for axis, e in estimates.items():
        section = replace(getattr(axes, axis), inertia_kgm2=e.J_kgm2, viscous_friction_Nms_per_rad=e.B_v_Nms_per_rad)
        axes = replace(axes, **{axis: section})
    names = "+".join(a for a in AXES if a in estimates)
    return replace(cfg, axes=axes, source=f"{cfg.source} + plant parameters ({names}) from {path}")
