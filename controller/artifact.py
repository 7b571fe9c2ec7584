"""The controller artifact: the designed controller and the JSON document that ``run`` loads.

This module is the data model: the document's keys and how a design is
serialized into them. Reading and validating a document from disk is
:mod:`rig.config.artifact_file`'s, with the other files' schema machinery.

Schema ``gimbal-rig/controller`` version 1::

    {
      "schema": "gimbal-rig/controller", "schema_version": 1,
      "sample_time_s": 0.0005,
      "sign_convention": "u = K e, e = r - y",
      "inputs":  [{"name": "e_az", "unit": "rad/s"}, {"name": "e_el", "unit": "rad/s"}],
      "outputs": [{"name": "i_ref_az", "unit": "A"}, {"name": "i_ref_el", "unit": "A"}],
      "discrete":        {"A": [[..]], "B": [[..]], "C": [[..]], "D": [[..]],
                          "method": "tustin", "prewarp_hz": null},
      "continuous":      {"A": .., "B": .., "C": .., "D": ..},   # the reduced one
      "continuous_full": {"A": .., "B": .., "C": .., "D": ..},   # before truncation
      "design_method": "paper",        # or "delay-aware", "pade-hold-delay"
      "computation_delay_samples": 1,  # the delay the sampled-data loop was verified
      "computation_delay_fraction": 0.0,  # (and a delay-aware design made) for
      "tuning": null,                  # or what the delay-aware tuning found
      "design_inputs": {...},          # DesignSpec as JSON
      "robustness": {"continuous_full": {...}, "continuous_reduced": {...},
                     "discrete": {...}},
      "versions": {"gimbal-rig": .., "python-control": .., "numpy": .., ...}
    }

Matrices are lists of rows. ``discrete`` is what runs; the controller maps
the rate error e = r - y [rad/s] of (az, el) to the current reference [A] of
(az, el). Its ``method`` says how it came from ``continuous``: "tustin"
(the paper's method), or "discrete-synthesis" (designed in discrete time;
``continuous`` is its inverse Tustin, which Tustin maps back onto it).
An artifact without ``design_method`` or ``computation_delay_fraction``
(written before they existed) is the paper's method with no fraction.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from controller.delay_aware import DesignMethod
from controller.errors import ArtifactError
from controller.plant import AxisParameters
from controller.robustness import is_stable, sampled_loop_sensitivities
from controller.sampled_data import LoopDelay
from controller.weights import Weights

SCHEMA = "gimbal-rig/controller"
SCHEMA_VERSION = 1
SIGN_CONVENTION = "u = K e, e = r - y"
INPUTS = ({"name": "e_az", "unit": "rad/s"}, {"name": "e_el", "unit": "rad/s"})
OUTPUTS = ({"name": "i_ref_az", "unit": "A"}, {"name": "i_ref_el", "unit": "A"})
_PACKAGES = ("gimbal-rig", "control", "numpy", "scipy", "slycot")
DESIGN_METHODS = tuple(m.value for m in DesignMethod)


@dataclass(frozen=True)
class ControllerArtifact:
    """A controller artifact, validated (see :func:`rig.config.artifact_file.load_artifact`)."""

    sample_time_s: float
    discrete: ct.StateSpace
    continuous: ct.StateSpace
    computation_delay_samples: int
    design_inputs: dict[str, Any]
    robustness: dict[str, Any]
    versions: dict[str, str]
    path: Path | None = None
    design_method: str = "paper"
    computation_delay_fraction: float = 0.0

    @property
    def n_states(self) -> int:
        return int(self.discrete.nstates)


def _to_jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, dict):
        return {str(k): _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _matrices(sys: ct.StateSpace) -> dict[str, list[list[float]]]:
    return {k: np.asarray(getattr(sys, k), dtype=float).tolist() for k in ("A", "B", "C", "D")}


def package_versions() -> dict[str, str]:
    out = {}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def artifact_document(
    discrete: ct.StateSpace,
    continuous: ct.StateSpace,
    continuous_full: ct.StateSpace,
    computation_delay_samples: int,
    design_inputs: Any,
    robustness: dict[str, Any],
    prewarp_hz: float | None = None,
    design_method: str = "paper",
    computation_delay_fraction: float = 0.0,
    tuning: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON document of an artifact (see the module docstring)."""
    if design_method not in DESIGN_METHODS:
        raise ArtifactError(f"design_method {design_method!r} must be one of {list(DESIGN_METHODS)}")
    discretization = "discrete-synthesis" if design_method == DesignMethod.DELAY_AWARE.value else "tustin"
    return {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "sample_time_s": float(discrete.dt),
        "sign_convention": SIGN_CONVENTION,
        "inputs": list(INPUTS),
        "outputs": list(OUTPUTS),
        "discrete": {**_matrices(discrete), "method": discretization, "prewarp_hz": prewarp_hz},
        "continuous": _matrices(continuous),
        "continuous_full": _matrices(continuous_full),
        "design_method": design_method,
        "computation_delay_samples": int(computation_delay_samples),
        "computation_delay_fraction": float(computation_delay_fraction),
        "tuning": _to_jsonable(tuning),
        "design_inputs": _to_jsonable(design_inputs),
        "robustness": _to_jsonable(robustness),
        "versions": package_versions(),
    }


def check_fits(
    artifact: ControllerArtifact,
    sample_time_s: float,
    where: str = "rig",
    plant: tuple[AxisParameters, AxisParameters] | None = None,
    loop: tuple[ct.StateSpace, LoopDelay] | None = None,
    weights: Weights | None = None,
) -> None:
    """Refuse an artifact designed for another sample time, one whose design
    found its own sampled-data loop unstable, or (``plant``: the (azimuth,
    elevation) parameters the caller's figures rest on) one designed for another plant.

    The design writes its artifact whatever its verdict, for the record; its
    sampled-data figures (``robustness.discrete``: the plant it was designed
    for, the hold and the computation delay at its rate) say whether the loop
    it closes is stable. An unstable one would drive the gimbal until the
    saturation watchdog stops it.

    ``loop`` (the caller's plant, continuous, and its computation delay):
    the loop the artifact's discrete controller closes with it, through the
    hold and the delay, must be stable. That is computed here, not read from
    the file: a sign, an output order or a matrix changed after the design
    shows, whatever the file says of itself.

    An acceptance judges the measured S_o against the nominal plant: on a
    controller designed for other parameters (an identified plant file) its
    nominal loop, grid and certificate would all be another design's. An
    artifact without design inputs (written by hand) cannot be compared.

    ``weights`` (the caller's W_e and W_1, eq 18, 20-21): an acceptance judges
    the measured S_o with them, so the artifact must have been designed with
    them: looser weights in the rig file (a smaller epsilon, a larger peak
    M_s) would pass a unit the design's own weights reject.

    Raises
    ------
    ArtifactError
    """
    if not math.isclose(artifact.sample_time_s, sample_time_s, rel_tol=1e-9):
        raise ArtifactError(
            f"controller artifact {artifact.path or ''} was discretized at {artifact.sample_time_s * 1e3:g} ms "
            f"({1 / artifact.sample_time_s:g} Hz) but the {where} samples at {sample_time_s * 1e3:g} ms "
            f"({1 / sample_time_s:g} Hz); run `gimbal-rig design` for this rig"
        )
    sampled = artifact.robustness.get("discrete")
    if isinstance(sampled, dict) and sampled.get("closed_loop_stable") is False:
        raise ArtifactError(
            f"controller artifact {artifact.path or ''}: its design found the sampled-data loop it closes unstable "
            f"(at {1 / artifact.sample_time_s:g} Hz with {artifact.computation_delay_samples} sample(s) of "
            "computation delay; robustness.discrete.closed_loop_stable = false): design again for another rate, "
            "delay or method"
        )
    if loop is not None:
        loop_plant, delay = loop
        sensitivity, _ = sampled_loop_sensitivities(loop_plant, artifact.discrete, delay.samples, delay.fraction)
        if not is_stable(sensitivity):
            raise ArtifactError(
                f"controller artifact {artifact.path or ''}: its discrete controller closes an unstable loop with the "
                f"{where}'s plant ({1 / artifact.sample_time_s:g} Hz, {delay} of computation delay): its matrices are "
                "not a stabilizing controller of this gimbal (a sign, the axis order or a value changed after the "
                "design?); design again for this rig"
            )
    if weights is not None:
        _check_weights(artifact, weights, where)
    if plant is None:
        return
    differences = []
    for name, params in zip(("azimuth", "elevation"), plant, strict=True):
        designed = artifact.design_inputs.get(name)
        if not isinstance(designed, dict):
            continue
        for field, value in dataclasses.asdict(params).items():
            d = designed.get(field)
            if isinstance(d, int | float) and not math.isclose(d, value, rel_tol=1e-9):
                differences.append(f"{name} {field} {d:g} (the {where}: {value:g})")
    if differences:
        raise ArtifactError(
            f"controller artifact {artifact.path or ''} was designed for another plant: {', '.join(differences)}; "
            "give the plant-parameter file its design used (--plant) or design for this rig"
        )


#: The weights an acceptance judges with (the design-2 shaping weight is the design's own business).
_JUDGED_WEIGHTS = ("performance", "uncertainty_az", "uncertainty_el")


def _flat(prefix: str, value: Any) -> dict[str, Any]:
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in _flat(f"{prefix}.{key}", item).items()}
    if isinstance(value, list):
        return {k: v for i, item in enumerate(value) for k, v in _flat(f"{prefix}[{i}]", item).items()}
    return {prefix: value}


def _check_weights(artifact: ControllerArtifact, weights: Weights, where: str) -> None:
    designed = artifact.design_inputs.get("weights")
    if not isinstance(designed, dict):  # written by hand: nothing to compare
        return
    ours = _to_jsonable(weights)
    differences = []
    for name in _JUDGED_WEIGHTS:
        if name not in designed:
            continue
        then, now = _flat(name, designed[name]), _flat(name, ours[name])
        for key in sorted(set(then) | set(now)):
            a, b = then.get(key), now.get(key)
            same = (
                isinstance(a, int | float) and isinstance(b, int | float) and math.isclose(a, b, rel_tol=1e-9)
            ) or a == b
            if not same:
                differences.append(f"{key} {a} (the {where}: {b})")
    if differences:
        raise ArtifactError(
            f"controller artifact {artifact.path or ''} was designed with other weights than the {where}'s: "
            f"{', '.join(differences)}; the acceptance judges S_o with the {where}'s weights and the design's "
            "certificate covers its own: design again with these weights, or restore the ones it was designed with"
        )
