"""The controller artifact: the JSON file that ``run`` loads.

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
import json
import math
import os
import stat
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from controller.delay_aware import DesignMethod
from controller.errors import ArtifactError

SCHEMA = "gimbal-rig/controller"
SCHEMA_VERSION = 1
SIGN_CONVENTION = "u = K e, e = r - y"
INPUTS = ({"name": "e_az", "unit": "rad/s"}, {"name": "e_el", "unit": "rad/s"})
OUTPUTS = ({"name": "i_ref_az", "unit": "A"}, {"name": "i_ref_el", "unit": "A"})
_PACKAGES = ("gimbal-rig", "control", "numpy", "scipy", "slycot")
DESIGN_METHODS = tuple(m.value for m in DesignMethod)


@dataclass(frozen=True)
class ControllerArtifact:
    """A loaded, validated controller artifact."""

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


def save_artifact(path: Path, document: dict[str, Any]) -> None:
    """Write atomically (a crash leaves the old file or the new one)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(document, indent=1, allow_nan=False) + "\n")
    tmp.replace(path)


def _matrix(doc: dict[str, Any], section: str, key: str, where: str) -> np.ndarray:
    try:
        raw = doc[section][key]
    except (KeyError, TypeError):
        raise ArtifactError(f"{where}: missing {section}.{key}") from None
    try:
        m = np.array(raw, dtype=float)
    except (TypeError, ValueError):
        raise ArtifactError(f"{where}: {section}.{key} is not a matrix of numbers") from None
    if m.ndim != 2:
        raise ArtifactError(f"{where}: {section}.{key} must be a list of rows, got {m.ndim} dimension(s)")
    if not np.all(np.isfinite(m)):
        raise ArtifactError(f"{where}: {section}.{key} has non-finite values")
    return m


def _state_space(doc: dict[str, Any], section: str, where: str, dt: float | None) -> ct.StateSpace:
    A, B, C, D = (_matrix(doc, section, k, where) for k in ("A", "B", "C", "D"))
    n = A.shape[0]
    if A.shape != (n, n) or B.shape != (n, 2) or C.shape != (2, n) or D.shape != (2, 2):
        raise ArtifactError(
            f"{where}: {section} must be A n×n, B n×2, C 2×n, D 2×2 (2 rate errors in, "
            f"2 currents out); got A {A.shape}, B {B.shape}, C {C.shape}, D {D.shape}"
        )
    poles = np.linalg.eigvals(A)
    if dt is None and np.any(poles.real >= 0.0):
        raise ArtifactError(f"{where}: {section} controller is unstable (pole at {poles[np.argmax(poles.real)]:.4g})")
    if dt is not None and np.any(np.abs(poles) >= 1.0):
        raise ArtifactError(f"{where}: {section} controller is unstable (|pole| = {np.abs(poles).max():.6g})")
    return ct.ss(A, B, C, D, 0 if dt is None else dt)


def parse_artifact(doc: Any, where: str = "controller artifact") -> ControllerArtifact:
    """Validate a parsed JSON document.

    Raises
    ------
    ArtifactError
        Naming what is wrong: schema, version, a missing key, a matrix of the
        wrong shape or with non-finite values, an unstable controller.
    """
    if not isinstance(doc, dict):
        raise ArtifactError(f"{where}: expected a JSON object, got {type(doc).__name__}")
    if doc.get("schema") != SCHEMA:
        raise ArtifactError(f"{where}: schema is {doc.get('schema')!r}, expected {SCHEMA!r}")
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise ArtifactError(
            f"{where}: schema_version {doc.get('schema_version')!r} is not supported (this is {SCHEMA_VERSION})"
        )
    dt = doc.get("sample_time_s")
    if not isinstance(dt, int | float) or isinstance(dt, bool) or not (0.0 < dt < 1.0):
        raise ArtifactError(f"{where}: sample_time_s must be a number in (0, 1) s, got {dt!r}")
    if doc.get("sign_convention") != SIGN_CONVENTION:
        raise ArtifactError(
            f"{where}: sign_convention {doc.get('sign_convention')!r}, expected {SIGN_CONVENTION!r}"
        )
    if doc.get("inputs") != list(INPUTS) or doc.get("outputs") != list(OUTPUTS):
        raise ArtifactError(f"{where}: inputs/outputs must be {list(INPUTS)} -> {list(OUTPUTS)}")
    delay = doc.get("computation_delay_samples")
    if not isinstance(delay, int) or isinstance(delay, bool) or delay < 0:
        raise ArtifactError(f"{where}: computation_delay_samples must be an integer >= 0, got {delay!r}")
    method = doc.get("design_method", "paper")
    if method not in DESIGN_METHODS:
        raise ArtifactError(f"{where}: design_method {method!r} must be one of {list(DESIGN_METHODS)}")
    fraction = doc.get("computation_delay_fraction", 0.0)
    if not isinstance(fraction, int | float) or isinstance(fraction, bool) or not 0.0 <= fraction < 1.0:
        raise ArtifactError(f"{where}: computation_delay_fraction must be a number in [0, 1), got {fraction!r}")
    discrete = _state_space(doc, "discrete", where, float(dt))
    continuous = _state_space(doc, "continuous", where, None)
    if continuous.nstates != discrete.nstates:
        raise ArtifactError(
            f"{where}: continuous ({continuous.nstates} states) and discrete ({discrete.nstates}) differ in order"
        )
    return ControllerArtifact(
        float(dt),
        discrete,
        continuous,
        delay,
        dict(doc.get("design_inputs") or {}),
        dict(doc.get("robustness") or {}),
        dict(doc.get("versions") or {}),
        design_method=method,
        computation_delay_fraction=float(fraction),
    )


def load_artifact(path: Path) -> ControllerArtifact:
    """Read and validate ``path``.

    Raises
    ------
    ArtifactError
        If the file cannot be read, is not JSON, or fails validation.
    """
    where = f"controller artifact {path}"
    text = _read_text(Path(path), where)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"{where}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise ArtifactError(f"{where}: not valid JSON here (nested too deeply)") from None
    return dataclasses.replace(parse_artifact(doc, where), path=Path(path))


#: No artifact is this large (a 14-state controller is some 100 kB).
MAX_ARTIFACT_BYTES = 16 << 20


def _read_text(path: Path, where: str) -> str:
    """A regular file of UTF-8 text, read without blocking (a FIFO is refused, not waited on)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ArtifactError(f"{where}: cannot be read ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ArtifactError(f"{where}: cannot be read (Is a directory)")
        if not stat.S_ISREG(st.st_mode):
            raise ArtifactError(f"{where}: is not a regular file")
        if st.st_size > MAX_ARTIFACT_BYTES:
            raise ArtifactError(f"{where}: is {st.st_size} bytes; an artifact is at most {MAX_ARTIFACT_BYTES >> 20} MiB")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(MAX_ARTIFACT_BYTES + 1)
    except OSError as exc:
        raise ArtifactError(f"{where}: cannot be read ({exc.strerror})") from None
    finally:
        os.close(fd)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ArtifactError(f"{where}: is not UTF-8 text (byte 0x{data[exc.start]:02X} at offset {exc.start})") from None


def check_fits(artifact: ControllerArtifact, sample_time_s: float, where: str = "rig") -> None:
    """Refuse an artifact designed for another sample time.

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
