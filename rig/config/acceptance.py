"""The acceptance test's settings (the rig file's ``[acceptance]``), its checks and the verdict policy.

Every report has the five checks, in this order:

1. closed loop stable (evidence a frequency grid cannot step over);
2. measurement valid (complete, no saturation, no lost sample, noise and
   distortion within the accuracy asked for, per point);
3. the paper's tests, eq 23–25, on the measured S_o;
4. nominal performance of this unit, max sigma(W_e S_o) < 1;
5. this unit within the uncertainty set the design covers (its plant backed
   out of S_o and the known controller, against |w_1| of eq 20–21).

The policy says which decide: ``paper`` 1, 2, 3 (the paper's experiment as
a pass criterion); ``production`` 1, 2, 4, 5 (a unit that performs and is one
of the plants the design's own robust-performance certificate covers is a
good unit, even where the RP sum on its own S_o exceeds 1). The others are
reported all the same.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from rig.config.schema import setting


class Method(enum.Enum):
    MULTISINE = "multisine"
    STEPPED = "stepped"


class CheckId(enum.Enum):
    STABLE = 1
    VALID = 2
    PAPER = 3
    NOMINAL_PERFORMANCE = 4
    IN_SET = 5


class VerdictPolicy(enum.Enum):
    PAPER = "paper"
    PRODUCTION = "production"

    @property
    def deciding(self) -> frozenset[CheckId]:
        if self is VerdictPolicy.PAPER:
            return frozenset({CheckId.STABLE, CheckId.VALID, CheckId.PAPER})
        return frozenset({CheckId.STABLE, CheckId.VALID, CheckId.NOMINAL_PERFORMANCE, CheckId.IN_SET})


class Verdict(enum.Enum):
    PASSED = "pass"
    FAILED = "FAIL"
    MARGINAL = "marginal"  # the limit lies inside the figure's uncertainty: not shown to pass
    SKIPPED = "skip"  # not evaluated: an earlier check makes it meaningless
    ERROR = "ERROR"  # the evaluation itself failed


@dataclass(frozen=True)
class Check:
    """One criterion's outcome, as a JUnit test case.

    Attributes
    ----------
    decides : the policy counts it
    time_s : wall time its evaluation took
    """

    id: CheckId
    name: str
    verdict: Verdict
    detail: str
    decides: bool = True
    time_s: float = 0.0

    @property
    def passed(self) -> bool:
        return self.verdict is Verdict.PASSED


def policy_passes(checks: list[Check], policy: VerdictPolicy) -> bool:
    """Every check the policy counts passed (skipped, marginal, errored: no pass)."""
    by_id = {c.id: c for c in checks}
    return all(i in by_id and by_id[i].passed for i in policy.deciding)


@dataclass(frozen=True)
class AcceptanceSection:
    """``[acceptance]``: how units are accepted."""

    policy: VerdictPolicy = setting(
        VerdictPolicy.PRODUCTION,
        "which checks decide: 'production' (stable, valid, nominal performance, inside the uncertainty set) "
        "or 'paper' (stable, valid, eq 23-25 on the measured S_o)",
    )
    method: Method = setting(Method.MULTISINE, "'multisine' (both axes at once, seconds) or 'stepped' (the paper's stepped sine)")
    # the paper's tests are < 1 (eq 23, 24); RP up to 1.05, the paper's "approximately satisfied":
    # a looser limit would accept units the paper's tests reject
    np_limit: float = setting(1.0, "nominal performance limit, max sigma(W_e S_o) <", gt=0.0, le=1.0)
    rs_limit: float = setting(1.0, "robust stability limit, max sigma(W_1 T_o) < (eq 24)", gt=0.0, le=1.0)
    rp_limit: float = setting(
        1.05, "robust performance limit, max sigma(W_e S_o) + sigma(W_1 T_o) <= (eq 25)", gt=0.0, le=1.05
    )
    current_fraction: float = setting(
        0.5, "the excitation's predicted peak current, as a fraction of [rig.limits] current_limit_A", gt=0.0, le=1.0
    )
    # at most 1 dB and 6 degrees (about 11 %): beyond, the noise a valid point may
    # carry is as large as the margins the tests decide on (NP 0.83 against 1)
    accuracy_db: float = setting(0.3, "accuracy asked of |S_o|, dB", gt=0.0, le=1.0)
    accuracy_deg: float = setting(2.0, "accuracy asked of the phase of S_o, degrees", gt=0.0, le=6.0)
    accuracy_floor_db: float = setting(-30.0, "below this |S_o| the accuracy is absolute (that at the floor), dB", lt=0.0)
    multisine_f_min_hz: float = setting(0.8, "multisine: lowest frequency = the resolution (period 1/f, at most 10 s), Hz", ge=0.1)
    multisine_f_max_fraction: float = setting(0.2, "multisine: highest frequency, a fraction of the sample rate", gt=0.0, lt=0.5)
    multisine_periods: int = setting(5, "multisine: measured periods per experiment", ge=2, le=100)
    stepped_f_min_hz: float = setting(0.8, "stepped sine: lowest frequency, Hz", gt=0.0)
    stepped_f_max_fraction: float = setting(0.2, "stepped sine: highest frequency, a fraction of the sample rate", gt=0.0, lt=0.5)
    stepped_points: int = setting(20, "stepped sine: log-spaced frequencies (the design's peaks are added)", ge=1, le=1000)
    stepped_amplitude_rad_s: float = setting(
        0.2, "stepped sine: largest amplitude of the sine on d, rad/s (lower where the current would exceed current_fraction)", gt=0.0
    )
    current_step_A: float = setting(
        0.0,
        "the drives' current resolution, A, where the drives do not report it (one unit of their target torque); "
        "at most 1 % of [rig.limits] current_limit_A",
        ge=0.0,
    )
    station: str = setting("", "test station name, for the records (overridden by --station)")
    operator: str = setting("", "operator, for the records (overridden by --operator)")


__all__ = [
    "AcceptanceSection",
    "Check",
    "CheckId",
    "Method",
    "Verdict",
    "VerdictPolicy",
    "policy_passes",
]
