"""The identification session's settings (the rig file's ``[identification]``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from identification.model import DelayModel
from rig.config.schema import setting

__all__ = ["IdentificationSection"]


@dataclass(frozen=True)
class IdentificationSection:
    """``[identification]``: the excitation, the model, when to stop."""

    amplitude_A: float = setting(
        1.0, "current sine amplitude on each excited axis, A (open loop)", gt=0.0
    )
    frequency_az_hz: float = setting(
        4.0, "azimuth's excitation frequency, Hz (the paper's 4 Hz)", gt=0.0
    )
    frequency_el_hz: float = setting(
        3.3,
        "elevation's, Hz: distinct from and not a harmonic of azimuth's, so both are identified in one session "
        "(below 4 Hz the lag model's bias is smaller)",
        gt=0.0,
    )
    duration_s: float = setting(
        10.0, "the session's limit, s: it stops earlier when the estimates have converged", gt=0.0
    )
    max_rate_deg_s: float = setting(
        300.0,
        "refuse an excitation whose rate on the rig file's plant would exceed this, deg/s "
        "(a STIM300 measures up to 400)",
        gt=0.0,
        le=1e4,
    )
    max_travel_deg: float = setting(
        45.0,
        "refuse an excitation that would turn an axis further than this from where it starts, on the rig "
        "file's plant, deg (the gimbal's travel)",
        gt=0.0,
        le=360.0,
    )
    delay_model: DelayModel = setting(
        DelayModel.LAG,
        "the EKF's gyro delay: 'lag' (the paper's eq 12 and 15), 'samples' (the delay itself, whole samples "
        "plus a fraction) or 'pade2' (the Pade factor of eq 11)",
    )
    coulomb: bool = setting(False, "estimate a Coulomb friction F_c with J and B_v")
    initial_guess_az: tuple[float, ...] = setting(
        (),
        "[J, B_v] or [J, B_v, F_c] the azimuth filter starts from; empty: [axes.az] inertia and friction, F_c 0",
    )
    initial_guess_el: tuple[float, ...] = setting((), "the same for elevation; empty: [axes.el]")
    relative_std: float = setting(
        4e-4,
        "converged when every parameter's filter sigma is below this fraction of it",
        gt=0.0,
        lt=1.0,
    )
    relative_drift: float = setting(
        4e-4,
        "and the range of its estimates over drift_window_s is below this fraction of it",
        gt=0.0,
        lt=1.0,
    )
    drift_window_s: float = setting(0.25, "the drift's window, s", gt=0.0)
    min_time_s: float = setting(0.5, "never converged before this much excitation, s", ge=0.0)
    measurement_std_rad_s: float = setting(
        2e-3,
        "the gyro's white noise per sample, rad/s (the EKF's R; a STIM300 at 2 kHz: 1.95e-3)",
        gt=0.0,
    )

    def validate(self) -> None:
        for axis in ("az", "el"):
            guess = getattr(self, f"initial_guess_{axis}")
            if len(guess) not in (0, 2, 3):
                raise ValueError(
                    f"initial_guess_{axis} = {list(guess)} must be empty, [J, B_v] or [J, B_v, F_c]"
                )
            if not all(math.isfinite(g) and g > 0.0 for g in guess[:2]) or (
                len(guess) == 3 and not guess[2] >= 0.0
            ):
                raise ValueError(
                    f"initial_guess_{axis} = {list(guess)}: J and B_v must be > 0 and F_c >= 0"
                )
        if self.min_time_s >= self.duration_s:
            raise ValueError(
                f"min_time_s = {self.min_time_s} must be below duration_s = {self.duration_s}"
            )
