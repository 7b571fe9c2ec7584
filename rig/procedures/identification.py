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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from controller.plant import AxisParameters
from rig.errors import ConfigError
from rig.loop.injection import Sine
from rig.procedures.scheduler import Axis, Procedure, SetCurrent, WaitUntil

__all__ = ["AXES", "AxisExcitation", "check_excitations", "check_motion", "identification_procedure"]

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

    def predicted_motion(self, plant: AxisParameters) -> tuple[float, float]:
        """(peak |rate|, farthest angle from the start) of the axis on ``plant``, rad/s and rad.

        Open loop from rest, eq 11 without the gyro: J dw/dt + B_v w = K i
        (K = K_a K_t), i = A sin(w_e t). The rate is the steady sine of
        amplitude R = K A / |B_v + j J w_e| and phase phi = -atan(w_e tau)
        (tau = J / B_v) less a transient R sin(phi) e^(-t/tau); the transient's
        mean walks the angle off by (R / w_e) sqrt(1 + (w_e tau)^2) around
        which it then swings by R / w_e (the paper's elevation at 1 A and
        3.3 Hz: to 28 deg, settling about 20 deg). Evaluated on the closed
        form over five tau and two periods.
        """
        w = 2.0 * math.pi * self.frequency_hz
        J, B = plant.inertia_kgm2, plant.viscous_friction_Nms_per_rad
        tau = J / B
        R = plant.amplifier_gain_A_per_A * plant.torque_constant_Nm_per_A * self.amplitude_A / abs(complex(B, J * w))
        phi = -math.atan(w * tau)
        t = np.linspace(0.0, 5.0 * tau + 2.0 / self.frequency_hz, 4000)
        decay = np.exp(-t / tau)
        rate = R * (np.sin(w * t + phi) - math.sin(phi) * decay)
        angle = (R / w) * (math.cos(phi) - np.cos(w * t + phi)) - R * math.sin(phi) * tau * (1.0 - decay)
        return float(np.max(np.abs(rate))), float(np.max(np.abs(angle)))


def check_excitations(
    excitations: Sequence[AxisExcitation],
    sample_time_s: float,
    current_limit_A: float,
    slew_limit_A_per_s: float = math.inf,
) -> None:
    """Refuse an excitation the rig cannot run as asked, before anything is enabled.

    Raises
    ------
    ConfigError
        One line naming the value and what is allowed: an unknown or repeated
        axis, an amplitude that is not > 0 or would exceed the current limit
        (the loop is open: the command is the sine alone), a frequency not
        below Nyquist, a sine that changes the current between two samples by
        more than the slew limit allows (the injected current is clamped,
        not slew-limited, so it would reach the drive as asked), two
        frequencies equal or harmonics of each other.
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
        # the largest change of A sin(2 pi f k T) from one sample to the next
        step_A = 2.0 * e.amplitude_A * abs(math.sin(math.pi * e.frequency_hz * sample_time_s))
        if step_A > slew_limit_A_per_s * sample_time_s * (1.0 + 1e-12):
            raise ConfigError(
                f"excitation on {e.axis}, {e.amplitude_A:g} A at {e.frequency_hz:g} Hz, changes the current by up to "
                f"{step_A / sample_time_s:.4g} A/s, beyond the rig's slew limit {slew_limit_A_per_s:g} A/s "
                "([rig.limits] slew_limit_A_per_s): lower the amplitude or the frequency"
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


def check_motion(
    excitations: Sequence[AxisExcitation],
    plants: Mapping[str, AxisParameters],
    max_rate_deg_s: float,
    max_travel_deg: float,
) -> None:
    """Refuse an excitation that would move an axis faster or further than the rig allows.

    The motion is predicted on ``plants`` (the rig file's plant of each
    axis: what the bench knows of the gimbal before it is identified). The
    current limit alone lets 4 A into the paper's elevation: up to 876 deg/s
    (beyond a STIM300's 400) and 113 deg from where it starts.

    Raises
    ------
    ConfigError
        One line naming the axis, the excitation, the predicted motion and the key it exceeds.
    """
    for e in excitations:
        rate_rad_s, angle_rad = e.predicted_motion(plants[e.axis])
        rate_deg_s, travel_deg = math.degrees(rate_rad_s), math.degrees(angle_rad)
        over = [
            f"{what} = {limit:g}"
            for what, value, limit in (
                ("max_rate_deg_s", rate_deg_s, max_rate_deg_s),
                ("max_travel_deg", travel_deg, max_travel_deg),
            )
            if value > limit
        ]
        if over:
            raise ConfigError(
                f"excitation {e.amplitude_A:g} A at {e.frequency_hz:g} Hz on {e.axis} would turn it at up to "
                f"{rate_deg_s:.0f} deg/s and {travel_deg:.1f} deg from where it starts on the rig file's plant, beyond "
                f"[identification] {' and '.join(over)}: lower the amplitude or raise the frequency"
            )


def identification_procedure(
    excitations: Sequence[AxisExcitation],
    sample_time_s: float,
    converged: Callable[[], bool],
    max_samples: int,
) -> Procedure:
    """The sines on, then hold until ``converged()`` or ``max_samples`` samples.

    Each starts at phase 0: a smooth start. A sine started where the steady
    rate passes through zero (no drift of the angle) begins with a current
    step, and one ramped in over a period or two spreads its spectrum: on
    the built-in emulator's exact gyro delay both made the default lag
    model inadequate (innovations correlated), so the drift is bounded
    instead (:func:`check_motion`).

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
