"""Reading a finished run directory: its rig file, summary and samples.

For scripts and notebooks::

    from rig.session.runs import open_run
    run = open_run("runs/20261216-101500-run")
    df = run.frame()            # pandas DataFrame, the rig's sample clock (s) as the index
    df.attrs["units"]["rate_az_rad_s"]   # 'rad/s'
    run.summary["stop_reason"], run.config.rig.sample_rate_hz
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.config.rigfile import RigConfig, load_config
from rig.errors import ConfigError
from rig.session.runlog import COLUMNS, read_samples, sample_clock_s

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["UNITS", "Run", "open_run"]

#: The unit of each sample-log column ("1": a count, a flag or a bit field).
UNITS: dict[str, str] = {
    name: "s" if name.endswith("_s") and not name.endswith("_rad_s")
    else "rad/s" if name.endswith("_rad_s")
    else "A" if name.endswith("_A")
    else "1"
    for name in COLUMNS
}  # fmt: skip


@dataclass(frozen=True)
class Run:
    """A run directory, read lazily."""

    path: Path

    @cached_property
    def summary(self) -> dict[str, Any]:
        """``summary.json`` (empty if the run was killed before writing it)."""
        try:
            doc = json.loads((self.path / "summary.json").read_text())
        except FileNotFoundError:
            return {}
        except (OSError, ValueError) as exc:
            raise ConfigError(f"run {self.path}: summary.json cannot be read ({exc})") from None
        if not isinstance(doc, dict):
            raise ConfigError(f"run {self.path}: summary.json is not a JSON object")
        return doc

    @cached_property
    def config(self) -> RigConfig:
        """The resolved rig file the run ran with."""
        return load_config(self.path / "rig.toml")

    @cached_property
    def samples(self) -> np.ndarray:
        """Every recorded sample, as the structured array of the sample log."""
        return read_samples(self.path)

    def frame(self) -> pd.DataFrame:
        """The samples as a pandas DataFrame indexed by the rig's sample
        clock (``t_s``, s from the first sample, lost samples counted; see
        :func:`~rig.session.runlog.sample_clock_s`); ``attrs["units"]`` names
        each column's unit and ``attrs["run"]`` holds the summary and the run
        directory."""
        import pandas as pd

        data = self.samples
        df = pd.DataFrame({name: data[name] for name in COLUMNS})
        df.index = pd.Index(sample_clock_s(data, self.config.rig.sample_time_s), name="t_s")
        df.attrs["units"] = dict(UNITS)
        df.attrs["run"] = {"path": str(self.path), **self.summary}
        return df


def open_run(path: str | Path) -> Run:
    """The run directory at ``path``.

    Raises
    ------
    ConfigError
        ``path`` is not a run directory (no samples folder and no summary).
    """
    p = Path(path)
    if not p.is_dir() or not ((p / "samples").is_dir() or (p / "summary.json").is_file()):
        raise ConfigError(f"{p} is not a run directory (no samples/ and no summary.json in it)")
    return Run(p)
