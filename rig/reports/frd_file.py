"""The measured S_o as a frequency-response file that python-control reads back.

``S_o.npz`` (numpy's zip of arrays), readable without this project::

    data = np.load("S_o.npz")
    data["frequency_hz"]   # (nf,) ascending
    data["S_o"]            # (nf, 2, 2) complex, S_o[k, i, j] from d_j to y_fb,i (NaN: not measured)
    data["S_o_std"]        # (nf, 2, 2) standard deviation of each complex entry
    data["complete"]       # True unless the measurement was cut short
    data["sample_time_s"]  # the loop's T: S_o is at z = exp(j 2 pi f T)
    control.frd(np.moveaxis(data["S_o"], 0, -1), 2 * np.pi * data["frequency_hz"])

:func:`load_frd` does the last line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import control as ct
import numpy as np

INPUTS = ("d_az", "d_el")
OUTPUTS = ("y_fb_az", "y_fb_el")


def save_frd(
    path: Path, frequency_hz: np.ndarray, S_o: np.ndarray, S_o_std: np.ndarray, complete: bool, sample_time_s: float
) -> None:
    """Write the file (frequencies sorted with their data)."""
    f = np.asarray(frequency_hz, dtype=float)
    order = np.argsort(f, kind="stable")
    np.savez(
        path, frequency_hz=f[order], S_o=np.asarray(S_o, complex)[order], S_o_std=np.asarray(S_o_std, float)[order],
        complete=np.bool_(complete), sample_time_s=np.float64(sample_time_s),
        inputs=np.array(INPUTS), outputs=np.array(OUTPUTS),
    )  # fmt: skip


@dataclass(frozen=True)
class FrdFile:
    frd: ct.FrequencyResponseData
    std: np.ndarray  # (2, 2, nf), the FRD's layout
    complete: bool
    sample_time_s: float


def read_frd(path: Path) -> FrdFile:
    """The file's S_o as python-control's FRD (rad/s), with its standard deviation.

    Raises
    ------
    OSError, ValueError, KeyError
        Not such a file.
    """
    with np.load(path) as data:
        f = np.asarray(data["frequency_hz"], dtype=float)
        S = np.asarray(data["S_o"], dtype=complex)
        std = np.asarray(data["S_o_std"], dtype=float)
        if S.shape != (f.size, 2, 2) or std.shape != S.shape:
            raise ValueError(f"{path}: S_o {S.shape} and S_o_std {std.shape} must be ({f.size}, 2, 2)")
        frd = ct.frd(np.moveaxis(S, 0, -1), 2 * np.pi * f, inputs=list(INPUTS), outputs=list(OUTPUTS))
        return FrdFile(frd, np.moveaxis(std, 0, -1), bool(data["complete"]), float(data["sample_time_s"]))


def load_frd(path: Path) -> ct.FrequencyResponseData:
    """The file's S_o as python-control's FRD (2 x 2, frequencies in rad/s)."""
    return read_frd(path).frd


__all__ = ["FrdFile", "load_frd", "read_frd", "save_frd"]
