"""Sample-exact injection signals for the procedures (eq 26–27).

Per axis the loop adds an output disturbance d to the measured rate
(y_fb = rate + d, the swept-sine input of eq 27), takes a rate reference
r, and adds an injected current to the controller's output (an
identification's excitation, §3; clamped to the rig's current limit). Each
is a ``Signal``: a generator evaluated once per sample, changed only
at sample boundaries (the loop swaps signals between two samples, never
inside one).

``Sine`` keeps its phase continuous when its frequency or amplitude changes
(a phase accumulator, phi_{k+1} = phi_k + 2 pi f T), so a stepped sweep has
no phase jumps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np


class Signal(Protocol):
    """One value per sample."""

    def next_value(self) -> float:
        """The value for the current sample; advances one sample."""
        ...


class Zero:
    def next_value(self) -> float:
        return 0.0


class Constant:
    def __init__(self, value: float) -> None:
        self.value = float(value)

    def next_value(self) -> float:
        return self.value


class Sine:
    """a sin(phi_k), phi_{k+1} = phi_k + 2 pi f T; ``retune`` keeps phi."""

    def __init__(self, amplitude: float, frequency_hz: float, sample_time_s: float, phase_rad: float = 0.0) -> None:
        self.amplitude = float(amplitude)
        self.sample_time_s = float(sample_time_s)
        self.phase_rad = float(phase_rad)
        self._dphi = 0.0
        self.retune(frequency_hz, amplitude)

    def check_frequency(self, frequency_hz: float) -> None:
        """Raise ValueError unless 0 <= ``frequency_hz`` < Nyquist."""
        if not 0.0 <= frequency_hz < 0.5 / self.sample_time_s:
            raise ValueError(
                f"sine frequency {frequency_hz!r} Hz must be in [0, {0.5 / self.sample_time_s:g}) Hz (Nyquist)"
            )

    def retune(self, frequency_hz: float, amplitude: float | None = None) -> None:
        """New frequency (and amplitude) from the next sample on, same phase."""
        self.check_frequency(frequency_hz)
        self.frequency_hz = float(frequency_hz)
        self._dphi = 2.0 * math.pi * frequency_hz * self.sample_time_s
        if amplitude is not None:
            self.amplitude = float(amplitude)

    def next_value(self) -> float:
        v = self.amplitude * math.sin(self.phase_rad)
        self.phase_rad = (self.phase_rad + self._dphi) % (2.0 * math.pi)
        return v


class Multisine:
    """sum_i a_i sin(2 pi f_i k T + phi_i)."""

    def __init__(
        self,
        amplitudes: Sequence[float],
        frequencies_hz: Sequence[float],
        sample_time_s: float,
        phases_rad: Sequence[float] | None = None,
    ) -> None:
        self.amplitudes = np.asarray(amplitudes, dtype=float)
        self.w_T = 2.0 * math.pi * np.asarray(frequencies_hz, dtype=float) * sample_time_s
        if self.amplitudes.shape != self.w_T.shape:
            raise ValueError("multisine needs one amplitude per frequency")
        if np.any(np.asarray(frequencies_hz) >= 0.5 / sample_time_s):
            raise ValueError("multisine frequencies must be below Nyquist")
        self.phases = np.zeros_like(self.w_T) if phases_rad is None else np.asarray(phases_rad, dtype=float)
        self.k = 0

    def next_value(self) -> float:
        v = float(np.dot(self.amplitudes, np.sin(self.w_T * self.k + self.phases)))
        self.k += 1
        return v


class Samples:
    """A prepared array, one value per sample, then ``after`` (default 0)."""

    def __init__(self, values: Sequence[float] | np.ndarray, after: float = 0.0) -> None:
        self.values = np.asarray(values, dtype=float).ravel()
        self.after = float(after)
        self.k = 0

    def next_value(self) -> float:
        k = self.k
        self.k += 1
        return float(self.values[k]) if k < len(self.values) else self.after


class AxisInjection:
    """The disturbance, reference and injected current of one axis, swapped at sample boundaries.

    ``set_disturbance``/``set_reference``/``set_current`` (or assigning the
    attributes) may be called from a scheduler at any time; the new signal is
    picked up at the next sample (a plain attribute swap, atomic under the
    GIL). :attr:`active` is False while all three are :class:`Zero`: the
    cycle then takes zeros without evaluating them (six calls a sample).
    """

    def __init__(self) -> None:
        self._disturbance: Signal = Zero()
        self._reference: Signal = Zero()
        self._current: Signal = Zero()
        self.active = False

    def _swap(self, name: str, signal: Signal) -> None:
        # active goes up before a signal arrives and down after the last one
        # left, so the cycle never skips a signal that is in place
        if not isinstance(signal, Zero):
            self.active = True
        setattr(self, name, signal)
        self.active = not all(isinstance(s, Zero) for s in (self._disturbance, self._reference, self._current))

    @property
    def disturbance(self) -> Signal:
        """d [rad/s], added to the measured rate (y_fb = rate + d)."""
        return self._disturbance

    @disturbance.setter
    def disturbance(self, signal: Signal) -> None:
        self._swap("_disturbance", signal)

    @property
    def reference(self) -> Signal:
        """r [rad/s], the rate reference."""
        return self._reference

    @reference.setter
    def reference(self, signal: Signal) -> None:
        self._swap("_reference", signal)

    @property
    def current(self) -> Signal:
        """A current [A] added to the controller's output."""
        return self._current

    @current.setter
    def current(self, signal: Signal) -> None:
        self._swap("_current", signal)

    def set_disturbance(self, signal: Signal) -> None:
        self.disturbance = signal

    def set_reference(self, signal: Signal) -> None:
        self.reference = signal

    def set_current(self, signal: Signal) -> None:
        """A current [A] added to the controller's output from the next sample on."""
        self.current = signal
