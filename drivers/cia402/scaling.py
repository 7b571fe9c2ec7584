"""The scaling of 0x6071 on one drive, from the rig file's basis and what the drive reports.

Pure functions: the bring-up reads the objects, this module turns them into a
:class:`~drivers.cia402.codec.TorqueScaling` or refuses with both numbers.

The amplifier reference i_ref [A] (eq 11) asks for motor current K_a·i_ref and
torque K_t·K_a·i_ref. One unit of target torque 0x6071 is, by basis:

========================  ==============================  =========================
basis                     one unit of 0x6071               units per ampere of i_ref
========================  ==============================  =========================
``rated_torque`` (CiA)    T_rated / 1000 (0x6076, mNm)     1e6·K_a·K_t / T_rated_mNm
``rated_current``         I_rated / 1000 (0x6075, mA)      1e6·K_a / I_rated_mA
``vendor``                a stated number of amperes a     K_a / a
========================  ==============================  =========================

On the rated-torque basis the drive turns torque into current with its own
motor constant; where it reports both 0x6075 and 0x6076, T_rated must equal
K_t·I_rated (the rig file's K_t) within the tolerance, or the motor would get
T_rated / (K_t·I_rated) times the current commanded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.cia402.codec import INT16_MAX, TorqueBasis, TorqueScaling
from drivers.cia402.config import DriveAxisConfig
from drivers.errors import AmplifierConfigError

__all__ = ["RatedValues", "build_scaling", "check_current_limit", "unverified_current"]


@dataclass(frozen=True, slots=True)
class RatedValues:
    """What a drive reported of its motor data (None: the object does not exist).

    Attributes
    ----------
    rated_current_mA : 0x6075; rated_torque_mNm : 0x6076
    max_current_permille : 0x6073 (‰ of 0x6075); max_torque_permille : 0x6072 (‰ of 0x6076)
    """

    rated_current_mA: int | None = None
    rated_torque_mNm: int | None = None
    max_current_permille: int | None = None
    max_torque_permille: int | None = None


def build_scaling(
    axis: DriveAxisConfig, rated: RatedValues, tolerance: float
) -> TorqueScaling:
    """The scaling of this axis' 0x6071, checked against what the drive reported.

    Parameters
    ----------
    axis : node id, nominal K_a and K_t, the basis (and vendor factor)
    rated : the drive's motor data
    tolerance : relative tolerance of the 0x6076 / K_t·0x6075 cross-check

    Returns
    -------
    TorqueScaling
        With the expected current and torque actual per unit where the drive's
        objects allow them to be known.

    Raises
    ------
    AmplifierConfigError
        The basis needs an object the drive lacks (or reports as 0), the
        cross-check fails (both numbers and the ratio in the message), or the
        limits leave no torque at all.
    """
    nid = axis.node_id
    K_a, K_t = axis.K_a, axis.K_t
    if not (K_a > 0 and K_t > 0 and math.isfinite(K_a * K_t)):
        raise AmplifierConfigError(f"node {nid}: K_a and K_t must be positive, got {K_a}, {K_t}")
    i_rated = _positive(nid, rated.rated_current_mA, "rated current 0x6075", "mA")
    t_rated = _positive(nid, rated.rated_torque_mNm, "rated torque 0x6076", "mNm")
    basis = axis.torque_basis
    if basis is TorqueBasis.RATED_TORQUE:
        if t_rated is None:
            raise AmplifierConfigError(
                f"node {nid}: torque_basis 'rated_torque' needs the motor rated torque 0x6076, "
                "which the drive does not have: set the axis' torque_basis to 'rated_current' "
                "or 'vendor' (with vendor_A_per_unit)"
            )
        if i_rated is not None:
            _cross_check(nid, K_t, i_rated, t_rated, tolerance)
        gain = 1e6 * K_a * K_t / t_rated
        current_per_unit = None if i_rated is None else t_rated / (K_t * i_rated)
        torque_per_unit: float | None = 1.0
    elif basis is TorqueBasis.RATED_CURRENT:
        if i_rated is None:
            raise AmplifierConfigError(
                f"node {nid}: torque_basis 'rated_current' needs the motor rated current 0x6075, "
                "which the drive does not have"
            )
        gain = 1e6 * K_a / i_rated
        current_per_unit = 1.0
        torque_per_unit = None if t_rated is None else K_t * i_rated / t_rated
    else:
        a = axis.vendor_A_per_unit
        gain = K_a / a
        current_per_unit = None if i_rated is None else 1e6 * a / i_rated
        torque_per_unit = None if t_rated is None else 1e6 * K_t * a / t_rated
    limit = float(INT16_MAX)
    if rated.max_torque_permille is not None and torque_per_unit is not None:
        limit = min(limit, rated.max_torque_permille / torque_per_unit)
    if rated.max_current_permille is not None and current_per_unit is not None:
        limit = min(limit, rated.max_current_permille / current_per_unit)
    limit_units = math.floor(limit + 1e-9)
    if limit_units <= 0:
        raise AmplifierConfigError(
            f"node {nid}: max torque 0x6072 = {rated.max_torque_permille} and max current "
            f"0x6073 = {rated.max_current_permille} leave no torque to command"
        )
    return TorqueScaling(
        gain_permille_per_A=gain,
        limit_permille=int(limit_units),
        basis=basis,
        current_permille_per_unit=current_per_unit,
        torque_permille_per_unit=torque_per_unit,
    )


def check_current_limit(
    axis: DriveAxisConfig, rated: RatedValues, scaling: TorqueScaling, current_limit_A: float
) -> None:
    """Refuse a drive whose own limit is below the rig's current reference limit.

    The master clamps 0x6071 at the drive's limit (0x6072, 0x6073, the int16
    range); with that below ``current_limit_A`` the controller would ask for
    currents the drive silently does not make, and the loop's saturation
    supervision (which knows only ``current_limit_A``) would not see it.

    Parameters
    ----------
    axis : node id, K_a
    rated : the drive's motor data (which limit applies is named from it)
    scaling : from :func:`build_scaling`
    current_limit_A : the rig's clamp of i_ref [A] (inf: no check)

    Raises
    ------
    AmplifierConfigError
        Naming the node, the object, its value, the motor current it allows
        and the rig's limit.
    """
    gain = scaling.gain_permille_per_A
    needed_units = gain * current_limit_A
    if needed_units <= scaling.limit_permille + 1e-6 * needed_units:
        return
    K_a = axis.K_a
    limits: list[tuple[float, str, float | None]] = [(float(INT16_MAX), "", None)]
    if rated.max_torque_permille is not None and scaling.torque_permille_per_unit is not None:
        limits.append((
            rated.max_torque_permille / scaling.torque_permille_per_unit,
            f"max torque 0x6072 = {rated.max_torque_permille} ‰", scaling.torque_permille_per_unit,
        ))  # fmt: skip
    if rated.max_current_permille is not None and scaling.current_permille_per_unit is not None:
        limits.append((
            rated.max_current_permille / scaling.current_permille_per_unit,
            f"max current 0x6073 = {rated.max_current_permille} ‰", scaling.current_permille_per_unit,
        ))  # fmt: skip
    units, what, per_unit = min(limits, key=lambda x: x[0])
    i_ref_A = units / gain
    motor = f"{K_a * i_ref_A:.3g} A of motor current (i_ref {i_ref_A:.3g} A)"
    asked = (
        f"the rig's current_limit_A = {current_limit_A:g} A asks for {K_a * current_limit_A:.3g} A "
        f"(K_a = {K_a:g}); the drive would clip silently between the two"
    )
    if per_unit is None:
        raise AmplifierConfigError(
            f"node {axis.node_id}: the target torque 0x6071 (at most {INT16_MAX} units on the "
            f"{scaling.basis.value!r} basis) allows {motor}, but {asked}: lower current_limit_A "
            f"to {math.floor(i_ref_A * 1000) / 1000:g} A"
        )
    object_name = what.split(" = ")[0].split()[-1]
    raise AmplifierConfigError(
        f"node {axis.node_id}: {what} allows {motor}, but {asked}: raise {object_name} to at "
        f"least {math.ceil(needed_units * per_unit - 1e-9)} ‰ or lower current_limit_A to "
        f"{math.floor(i_ref_A * 1000) / 1000:g} A"
    )


def unverified_current(axis: DriveAxisConfig, rated: RatedValues) -> str:
    """A warning where the motor current cannot be checked against the command, else "".

    On the rated-torque basis without the rated current 0x6075 the drive
    turns 0x6071 into current with its own torque constant, and computes its
    torque actual 0x6077 with the same constant: 0x6077 agrees with the
    command whatever that constant is, and CiA 402 has no standard object
    for it (0x6076 / 0x6075 would be one). A torque constant in the drive
    unlike the rig file's K_t makes K_t / K_t,drive times the current commanded.
    """
    if axis.torque_basis is not TorqueBasis.RATED_TORQUE or rated.rated_current_mA is not None:
        return ""
    return (
        "WARNING: current unverified: on the rated-torque basis without the motor rated current "
        "0x6075 the drive turns torque into current with its own torque constant and computes "
        "its torque actual 0x6077 with the same constant, so nothing it reports can show a wrong "
        f"one: check the drive's motor data (torque constant) against the rig file's K_t = "
        f"{axis.K_t:g} Nm/A with the drive's tool, or measure the motor current"
    )


def _positive(nid: int, value: int | None, name: str, unit: str) -> int | None:
    if value is None:
        return None
    if value <= 0:
        raise AmplifierConfigError(f"node {nid}: {name} = {value} {unit}, must be > 0")
    return value


def _cross_check(nid: int, K_t: float, i_rated_mA: int, t_rated_mNm: int, tolerance: float) -> None:
    expected_mNm = K_t * i_rated_mA  # Nm/A · mA = mNm
    ratio = expected_mNm / t_rated_mNm
    if abs(ratio - 1.0) > tolerance:
        raise AmplifierConfigError(
            f"node {nid}: rated torque 0x6076 = {t_rated_mNm} mNm but K_t·0x6075 = "
            f"{K_t:g} Nm/A x {i_rated_mA} mA = {expected_mNm:.0f} mNm ({100 * (ratio - 1):+.1f} %, "
            f"tolerance {100 * tolerance:g} %): on the rated-torque basis the motor would get "
            f"{ratio:.3f} times the current commanded. Check the drive's motor data and the "
            "axis' torque_basis ('rated_current' if 0x6071 is per-thousand of 0x6075 on this drive)"
        )
