"""The test station's records of an acceptance run: which unit, who, where, with what.

The software's version comes from the installed package's metadata; the
commit from the source tree the package runs from, when that is a git
checkout (an editable install on a station), with ``+dirty`` when it has
changes; the rig file's digest is the SHA-256 of the file as read (of the
resolved built-in rig when none was given), so that a report names exactly
the configuration it ran with.
"""

from __future__ import annotations

import datetime
import hashlib
import subprocess
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

from rig.config.rigfile import RigConfig
from rig.config.schema import to_toml

GIT_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class StationRecord:
    """Who tested which unit where, with what software and rig file, and when."""

    unit_serial: str
    operator: str
    station: str
    software_version: str
    git_commit: str
    rig_file: str
    rig_file_sha256: str
    started: str  # ISO 8601 with the UTC offset
    duration_s: float

    def to_json(self) -> dict[str, object]:
        return asdict(self)

    def lines(self) -> list[str]:
        """The records for a report, one per line."""
        return [
            f"unit serial number: {self.unit_serial or '(not given)'}",
            f"operator: {self.operator or '(not given)'}; station: {self.station or '(not given)'}",
            f"software: gimbal-rig {self.software_version}, commit {self.git_commit}",
            f"rig file: {self.rig_file}, SHA-256 {self.rig_file_sha256}",
            f"started {self.started}, took {self.duration_s:.1f} s",
        ]


def software_version() -> str:
    try:
        return metadata.version("gimbal-rig")
    except metadata.PackageNotFoundError:
        return "unknown"


def git_commit(where: Path | None = None) -> str:
    """The commit of the source tree at ``where`` (default: this package's), or 'unknown'."""
    cwd = where if where is not None else Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=GIT_TIMEOUT_S, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd, capture_output=True, text=True,
            timeout=GIT_TIMEOUT_S, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "") if head else "unknown"


def rig_file_digest(cfg: RigConfig) -> tuple[str, str]:
    """(what, SHA-256): the rig file as read, or the resolved built-in rig."""
    path = Path(cfg.source)
    if cfg.source != "built-in default" and path.is_file():
        return str(path), hashlib.sha256(path.read_bytes()).hexdigest()
    return "built-in default", hashlib.sha256(to_toml(cfg).encode()).hexdigest()


def collect_record(
    cfg: RigConfig, unit_serial: str, operator: str, station: str, started_unix_s: float, duration_s: float
) -> StationRecord:
    """The records of a run; operator and station default to the rig file's ``[acceptance]``."""
    what, digest = rig_file_digest(cfg)
    started = datetime.datetime.fromtimestamp(started_unix_s).astimezone().isoformat(timespec="seconds")
    return StationRecord(
        unit_serial, operator or cfg.acceptance.operator, station or cfg.acceptance.station,
        software_version(), git_commit(), what, digest, started, duration_s,
    )  # fmt: skip


__all__ = ["StationRecord", "collect_record", "git_commit", "rig_file_digest", "software_version"]
