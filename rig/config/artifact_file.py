"""The controller artifact on disk: read and validated with the rig file's
schema machinery, written whole or not at all.

The document itself (what each key means, how a design is serialized) is
:mod:`controller.artifact`'s; this module declares its keys as a schema, so
that a wrong artifact gets the rig file's one-line errors: the key, the
value and what is allowed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from controller.artifact import (
    INPUTS,
    OUTPUTS,
    SCHEMA,
    SCHEMA_VERSION,
    SIGN_CONVENTION,
    ControllerArtifact,
)
from controller.delay_aware import DesignMethod
from rig.config.files import parse_json, read_text_file, write_json
from rig.config.schema import build, check_document, section, setting

__all__ = ["load_artifact", "parse_artifact", "save_artifact"]

Matrix = tuple[tuple[float, ...], ...]


def _matrix(name: str) -> Any:
    return setting((), f"{name}, a list of rows", required=True)


def _array(rows: Matrix) -> np.ndarray:
    return np.array(rows, dtype=float).reshape(len(rows), len(rows[0]) if rows else 0)


@dataclass(frozen=True)
class StateSpaceSection:
    """A continuous controller, 2 rate errors [rad/s] in, 2 current references [A] out."""

    A: Matrix = _matrix("state matrix A, n x n")
    B: Matrix = _matrix("input matrix B, n x 2")
    C: Matrix = _matrix("output matrix C, 2 x n")
    D: Matrix = _matrix("feedthrough D, 2 x 2")

    def shape_checked(self) -> tuple[np.ndarray, ...]:
        """A, B, C, D as arrays, their shapes checked (ValueError naming them)."""
        for key in ("A", "B", "C", "D"):
            rows = getattr(self, key)
            if len({len(r) for r in rows}) > 1:
                raise ValueError(f"{key} has rows of {sorted({len(r) for r in rows})} numbers: a matrix has rows of one length")
        A, B, C, D = (_array(getattr(self, k)) for k in "ABCD")
        n = A.shape[0]
        if A.shape != (n, n) or B.shape != (n, 2) or C.shape != (2, n) or D.shape != (2, 2):
            raise ValueError(
                "must be A n×n, B n×2, C 2×n, D 2×2 (2 rate errors in, 2 currents out); "
                f"got A {A.shape}, B {B.shape}, C {C.shape}, D {D.shape}"
            )
        return A, B, C, D

    def validate(self) -> None:
        poles = np.linalg.eigvals(self.shape_checked()[0])
        if np.any(poles.real >= 0.0):
            raise ValueError(f"the controller is unstable (pole at {poles[np.argmax(poles.real)]:.4g})")

    def state_space(self, dt: float | None = None) -> ct.StateSpace:
        return ct.ss(*self.shape_checked(), 0 if dt is None else dt)


@dataclass(frozen=True)
class FullOrderSection(StateSpaceSection):
    """The continuous controller before truncation: kept for the record and
    checked for shape only (an LQG controller need not be stable itself; it
    never runs)."""

    def validate(self) -> None:
        self.shape_checked()


@dataclass(frozen=True)
class DiscreteSection(StateSpaceSection):
    """The controller that runs, at ``sample_time_s``."""

    method: str = setting(
        "tustin", "how it came from 'continuous': 'tustin' (the paper's) or 'discrete-synthesis' (designed discrete)"
    )
    prewarp_hz: float | None = setting(None, "Tustin prewarp frequency, Hz (null: none)", gt=0.0)

    def validate(self) -> None:
        if self.method not in ("tustin", "discrete-synthesis"):
            raise ValueError(f"method = {self.method!r} must be 'tustin' or 'discrete-synthesis'")
        poles = np.linalg.eigvals(self.shape_checked()[0])
        if np.any(np.abs(poles) >= 1.0):
            raise ValueError(f"the controller is unstable (|pole| = {np.abs(poles).max():.6g})")


@dataclass(frozen=True)
class ArtifactFile:
    """The keys of a ``gimbal-rig/controller`` document (see :mod:`controller.artifact`)."""

    sample_time_s: float = setting(0.0005, "the discrete controller's sample time, s", gt=0.0, lt=1.0, required=True)
    sign_convention: str = setting(SIGN_CONVENTION, "the controller's sign convention", required=True)
    inputs: tuple[dict[str, Any], ...] = setting(INPUTS, "the controller's inputs, name and unit", required=True)
    outputs: tuple[dict[str, Any], ...] = setting(OUTPUTS, "its outputs, name and unit", required=True)
    discrete: DiscreteSection = section(DiscreteSection, "the discrete controller, what runs")
    continuous: StateSpaceSection = section(StateSpaceSection, "the reduced continuous controller")
    continuous_full: FullOrderSection = section(FullOrderSection, "the continuous controller before truncation")
    design_method: DesignMethod = setting(DesignMethod.PAPER, "the design method (an older artifact: the paper's)")
    computation_delay_samples: int = setting(
        1, "the computation delay the sampled-data loop was verified for, samples", ge=0, required=True
    )
    computation_delay_fraction: float = setting(0.0, "and a fraction of a sample on top", ge=0.0, lt=1.0)
    tuning: dict[str, Any] | None = setting(None, "what a delay-aware design's tuning found (null: none)")
    design_inputs: dict[str, Any] = setting({}, "the design spec")
    robustness: dict[str, Any] = setting({}, "the robustness figures of each loop")
    versions: dict[str, Any] = setting({}, "the versions of the packages that made it")

    def validate(self) -> None:
        if self.sign_convention != SIGN_CONVENTION:
            raise ValueError(f"sign_convention = {self.sign_convention!r} must be {SIGN_CONVENTION!r}")
        for key, expected in (("inputs", INPUTS), ("outputs", OUTPUTS)):
            if getattr(self, key) != expected:
                raise ValueError(f"{key} = {list(getattr(self, key))} must be {list(expected)}")
        n, n_discrete = len(self.continuous.A), len(self.discrete.A)
        if n != n_discrete:
            raise ValueError(f"continuous ({n} states) and discrete ({n_discrete}) differ in order")


def parse_artifact(doc: Any, where: str = "controller artifact") -> ControllerArtifact:
    """A parsed JSON document as a validated controller artifact.

    Raises
    ------
    ConfigError
        One line naming ``where``, the key, the value and what is allowed:
        another schema or version, a missing or unknown key, a matrix of the
        wrong shape or with a value that is not a finite number, an unstable
        controller.
    """
    body = check_document(doc, where, SCHEMA, SCHEMA_VERSION)
    f = build(ArtifactFile, body, where, kind="a controller artifact")
    return ControllerArtifact(
        f.sample_time_s,
        f.discrete.state_space(f.sample_time_s),
        f.continuous.state_space(),
        f.computation_delay_samples,
        f.design_inputs,
        f.robustness,
        f.versions,
        design_method=f.design_method.value,
        computation_delay_fraction=f.computation_delay_fraction,
    )


def load_artifact(path: Path) -> ControllerArtifact:
    """Read and validate the artifact ``path``.

    Raises
    ------
    ConfigError
        It cannot be read (see :func:`rig.config.files.read_text_file`), is
        not JSON, or fails validation (see :func:`parse_artifact`).
    """
    where = f"controller artifact {path}"
    doc = parse_json(read_text_file(Path(path), where), where)
    return dataclasses.replace(parse_artifact(doc, where), path=Path(path))


def save_artifact(path: Path, document: dict[str, Any]) -> None:
    """Write ``document`` (from :func:`controller.artifact.artifact_document`) whole or not at all.

    Raises
    ------
    RecordError
        It cannot be written.
    """
    write_json(Path(path), document)
