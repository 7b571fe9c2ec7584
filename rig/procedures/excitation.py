"""Open-loop current excitation for identification, in the controller's place.

:class:`rig.loop.cycle.ControlLoop` calls ``controller.step(error) -> array(2)`` once
per gyro sample and reads ``controller.saturated`` and ``controller.u``;
:class:`SineExcitation` has that interface, so an identification session runs
on the same loop and keeps its safety machinery (safe stop, heartbeat, the
saturation and lost-sample bounds, the sample log). The rate error is ignored:
the loop is open.
"""

from __future__ import annotations

import math

import numpy as np

from rig.errors import ConfigError

AXIS_INDEX = {"az": 0, "el": 1}


class SineExcitation:
    """u_k = A sin(2 pi f k T) on one axis, zero on the other, clamped.

    Parameters
    ----------
    axis : "az" or "el", the excited axis
    amplitude_A : A, the current reference amplitude
    frequency_hz : f (the paper excites at 4 Hz, §3)
    sample_time_s : T, the loop's sample period
    current_limit_A : clamp of the command (the rig's current limit)

    Raises
    ------
    ConfigError
        If the axis is unknown, A is not in (0, current_limit_A], or f is not
        in (0, Nyquist).
    """

    def __init__(
        self,
        axis: str,
        amplitude_A: float,
        frequency_hz: float,
        sample_time_s: float,
        current_limit_A: float,
    ) -> None:
        if axis not in AXIS_INDEX:
            raise ConfigError(f"axis {axis!r} must be 'az' or 'el'")
        if not (math.isfinite(amplitude_A) and 0.0 < amplitude_A <= current_limit_A):
            raise ConfigError(
                f"excitation amplitude {amplitude_A!r} A must be > 0 and at most the rig's current limit "
                f"{current_limit_A:g} A"
            )
        nyquist_hz = 0.5 / sample_time_s
        if not (math.isfinite(frequency_hz) and 0.0 < frequency_hz < nyquist_hz):
            raise ConfigError(
                f"excitation frequency {frequency_hz!r} Hz must be > 0 and below the Nyquist frequency {nyquist_hz:g} Hz"
            )
        self.axis = axis
        self.amplitude_A = float(amplitude_A)
        self.frequency_hz = float(frequency_hz)
        self.sample_time_s = float(sample_time_s)
        self.current_limit_A = float(current_limit_A)
        self._index = AXIS_INDEX[axis]
        self._phase_step_rad = 2.0 * math.pi * frequency_hz * sample_time_s
        self.k = 0
        self.u = np.zeros(2)  # the computed command
        self._applied = np.zeros(2)
        self.saturated = np.zeros(2, dtype=bool)

    def reset(self) -> None:
        """Back to sample 0, zero command."""
        self.k = 0
        self.u[:] = 0.0
        self._applied[:] = 0.0
        self.saturated[:] = False

    def step(self, error_rad_s: np.ndarray) -> np.ndarray:
        """The current references (az, el) [A] for this sample; ``error_rad_s`` is ignored."""
        i = self._index
        value = self.amplitude_A * math.sin(self._phase_step_rad * self.k)
        self.k += 1
        self.u[i] = value
        limit = self.current_limit_A
        applied = min(max(value, -limit), limit)
        self._applied[i] = applied
        self.saturated[i] = applied != value
        return self._applied
