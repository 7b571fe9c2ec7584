"""``gimbal-rig check-polarity``: each axis' motor against its gyro channel, in open loop.

One session (:meth:`rig.session.session.Session.run`) with the zero-gain
controller and the polarity procedure (:mod:`rig.procedures.polarity`)
beside it: a small current doublet per axis, the response of both gyro
channels, one verdict per axis. The verdicts go into ``polarity.json`` in
the run directory. ``run`` and ``accept`` take ``--check-polarity`` to run
it first and refuse to close the loop when an axis fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from rig.config.files import write_json
from rig.config.rigfile import AxisSection, RigConfig
from rig.errors import ConfigError
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import LoopResult
from rig.procedures.polarity import (
    AxisPolarity,
    AxisWiring,
    PolarityPlan,
    polarity_procedure,
    polarity_verdicts,
)
from rig.procedures.scheduler import Axis
from rig.session.runlog import read_samples
from rig.session.session import Session

__all__ = [
    "DEFAULT_CURRENT_FRACTION",
    "DEFAULT_PULSE_S",
    "PolarityOutcome",
    "check_polarity",
    "polarity_plan",
]

#: The doublet's default amplitude: this fraction of [rig.limits] current_limit_A
#: (0.2 A of the built-in rig's 4 A: 0.1 rad/s on its azimuth after 20 ms, 1 mrad of travel).
DEFAULT_CURRENT_FRACTION = 0.05
#: Each half of the doublet, s.
DEFAULT_PULSE_S = 0.02
#: Quiet before each doublet, and the settle after it (the gyro's delay and dynamics are a few ms), s.
BASELINE_S = 0.02
SETTLE_S = 0.03
#: A pulse longer than this is not a short check.
MAX_PULSE_S = 0.2


@dataclass(frozen=True)
class PolarityOutcome:
    """What the check found.

    Attributes
    ----------
    run_dir : the run directory (samples, summary, ``polarity.json``)
    verdicts : one per axis, in order
    result : the loop's result (a loop that stopped early leaves axes unchecked)
    """

    run_dir: Path
    verdicts: list[AxisPolarity]
    result: LoopResult

    @property
    def ok(self) -> bool:
        """Every axis checked and ok, and the loop ended on the procedure's end."""
        return bool(self.verdicts) and all(v.ok for v in self.verdicts) and not self.result.fault

    def lines(self) -> list[str]:
        """One line per axis, and the loop's stop if it was a fault."""
        out = [v.detail for v in self.verdicts]
        if self.result.fault:
            out.append(f"the loop stopped: {self.result.reason.value}: {self.result.detail}")
        return out


def polarity_plan(cfg: RigConfig, current_A: float | None = None, pulse_s: float = DEFAULT_PULSE_S) -> PolarityPlan:
    """The doublets for this rig (default: 5 % of its current limit for 20 ms).

    Raises
    ------
    ConfigError
        a current not > 0 or above the rig's limit, a pulse shorter than two
        samples or longer than :data:`MAX_PULSE_S`
    """
    limit = cfg.rig.limits.current_limit_A
    T = cfg.rig.sample_time_s
    i = DEFAULT_CURRENT_FRACTION * limit if current_A is None else current_A
    if not (math.isfinite(i) and 0.0 < i <= limit):
        raise ConfigError(
            f"polarity check current {i!r} A must be > 0 and <= the rig's [rig.limits] current_limit_A = {limit:g} A"
        )
    if not (math.isfinite(pulse_s) and 2 * T <= pulse_s <= MAX_PULSE_S):
        raise ConfigError(
            f"polarity check pulse {pulse_s!r} s must be {2 * T:g} s (two samples) to {MAX_PULSE_S:g} s"
        )
    return PolarityPlan(i, round(pulse_s / T), round(BASELINE_S / T), round(SETTLE_S / T))


def _wiring(cfg: RigConfig, plan: PolarityPlan) -> dict[Axis, AxisWiring]:
    p = cfg.plant
    pulse_s = plan.pulse_samples * cfg.rig.sample_time_s
    out: dict[Axis, AxisWiring] = {}
    axes: tuple[tuple[Axis, AxisSection, str], ...] = (
        ("az", cfg.axes.az, cfg.gyro.azimuth_channel),
        ("el", cfg.axes.el, cfg.gyro.elevation_channel),
    )
    for axis, section, channel in axes:
        expected = p.amplifier_gain_A_per_A * p.torque_constant_Nm_per_A * plan.current_A * pulse_s / section.inertia_kgm2
        out[axis] = AxisWiring(axis, section.node_id, channel, expected)
    return out


def check_polarity(session: Session, current_A: float | None = None, pulse_s: float = DEFAULT_PULSE_S) -> PolarityOutcome:
    """Run the doublets on the session's rig and judge each axis.

    Raises
    ------
    ConfigError
        an unusable current or pulse (before anything runs), or a gyro at
        another rate than the rig's (before anything is enabled)
    BusError, GyroPortError
        the rig cannot be opened
    """
    cfg = session.cfg
    plan = polarity_plan(cfg, current_A, pulse_s)
    T = cfg.rig.sample_time_s
    # the loop runs on past the procedure only if the procedure is held up: its end stops the loop
    duration_s = (plan.samples + round(1.0 / T)) * T
    out = session.run(
        open_loop_controller(T), label="polarity", duration_s=duration_s, procedure=polarity_procedure(plan)
    )
    windows = out.procedure.windows if out.procedure is not None else []
    verdicts = polarity_verdicts(read_samples(out.run_dir), windows, plan, _wiring(cfg, plan), T)
    outcome = PolarityOutcome(out.run_dir, verdicts, out.result)
    write_json(
        out.run_dir / "polarity.json",
        {"ok": outcome.ok, "axes": [v.document() for v in verdicts], "stop_reason": out.result.reason.value},
    )
    return outcome
