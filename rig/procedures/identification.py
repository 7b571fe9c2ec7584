"""The identification excitation (paper §3) as a procedure: current sines injected, held until converged.

In open loop (the controller commands zero), each excited axis gets a
current sine added to its command (:class:`SetCurrent`), at its own
frequency, so that both axes are identified in one session, each by its own
filter; the procedure then holds (:class:`WaitUntil`) until the live
estimates have converged or the duration limit is reached, and the
scheduler's final safe step takes the currents back to zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from rig.errors import ConfigError
from rig.loop.injection import Sine
from rig.procedures.scheduler import Axis, Procedure, SetCurrent, WaitUntil

__all__ = ["AXES", "AxisExcitation", "check_excitations", "identification_procedure"]

AXES: tuple[Axis, ...] = ("az", "el")

#: Two axes' frequencies closer than this to a whole multiple of each other
#: are refused: a coupling from one axis would sit on the other's own
#: frequency (or a harmonic of it) and pass for its response.
HARMONIC_TOLERANCE_HZ = 0.1


@dataclass(frozen=True)
class AxisExcitation:
    """A current sine on one axis: ``amplitude_A`` sin(2 pi ``frequency_hz`` k T)."""

    axis: Axis
    amplitude_A: float
    frequency_hz: float


def check_excitations(
    excitations: Sequence[AxisExcitation], sample_time_s: float, current_limit_A: float
) -> None:
    """Refuse an excitation the rig cannot run as asked, before anything is enabled.

    Raises
    ------
    ConfigError
        One line naming the value and what is allowed: an unknown or repeated
        axis, an amplitude that is not > 0 or would exceed the current limit
        (the loop is open: the command is the sine alone), a frequency not
        below Nyquist, two frequencies equal or harmonics of each other.
    """
    if not excitations:
        raise ConfigError("no axis to excite: give 'az', 'el' or both")
    nyquist_hz = 0.5 / sample_time_s
    seen: set[str] = set()
    for e in excitations:
        if e.axis not in AXES:
            raise ConfigError(f"axis {e.axis!r} is unknown: must be 'az' or 'el'")
        if e.axis in seen:
            raise ConfigError(f"axis {e.axis!r} is excited twice")
        seen.add(e.axis)
        if not (math.isfinite(e.amplitude_A) and e.amplitude_A > 0.0):
            raise ConfigError(f"excitation amplitude {e.amplitude_A!r} A on {e.axis} must be > 0")
        if e.amplitude_A > current_limit_A:
            raise ConfigError(
                f"excitation amplitude {e.amplitude_A:g} A on {e.axis} would exceed the rig's current limit "
                f"{current_limit_A:g} A ([rig.limits] current_limit_A)"
            )
        if not (math.isfinite(e.frequency_hz) and 0.0 < e.frequency_hz < nyquist_hz):
            raise ConfigError(
                f"excitation frequency {e.frequency_hz!r} Hz on {e.axis} must be > 0 and below the Nyquist "
                f"frequency {nyquist_hz:g} Hz"
            )
    if len(excitations) == 2:
        lo, hi = sorted(e.frequency_hz for e in excitations)
        n = round(hi / lo)
        if abs(hi - n * lo) < HARMONIC_TOLERANCE_HZ:
            what = "equal" if n == 1 else f"harmonics of each other ({hi:g} = {n} x {lo:g})"
            raise ConfigError(
                f"excitation frequencies {lo:g} and {hi:g} Hz are {what}: two axes need distinct, "
                f"non-harmonic frequencies (at least {HARMONIC_TOLERANCE_HZ:g} Hz from any multiple)"
            )


def identification_procedure(
    excitations: Sequence[AxisExcitation],
    sample_time_s: float,
    converged: Callable[[], bool],
    max_samples: int,
) -> Procedure:
    """The sines on, then hold until ``converged()`` or ``max_samples`` samples.

    ``converged`` is asked from the procedure's thread every few ms (a live
    consumer's flag: it must be cheap and never block). The final safe step
    (zero current) is the scheduler's.
    """
    for e in excitations:
        yield SetCurrent(e.axis, Sine(e.amplitude_A, e.frequency_hz, sample_time_s))
    label = " + ".join(
        f"{e.axis} {e.amplitude_A:g} A at {e.frequency_hz:g} Hz" for e in excitations
    )
    yield WaitUntil(converged, max_samples, label=f"excitation: {label}")
