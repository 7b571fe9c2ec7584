"""The design's prediction of the loop an acceptance test measures, and how
long its transients last.

The loop of the rig, sampled: the plant P(z) (each axis held over T, its
exact delay plus the design's computation delay, see
:func:`rig.analysis.sampled_loop.sampled_axis_system`), the discrete
controller K(z), the output disturbance d added to the feedback::

    y_fb = P u + d,   u = K e,   e = r - y_fb = -y_fb   (r = 0)

so that y_fb = S_o d and u = -K S_o d. :class:`LoopModel` is that closed
loop as one state-space, input d (2), outputs [y_fb (2); u (2)].

Transients. When the injected signal changes (a stepped sine's next
frequency, a multisine's start, the end of the injection) the state jumps
away from the new steady state by dx; the transient is then
y_n = C A^n dx = sum_i (C v_i) c_i lambda_i^n with c = V^{-1} dx (the
modes of A). :meth:`LoopModel.settle_samples` is the first n at which the
bound sum_i |C_r v_i c_i| |lambda_i|^n is below a tolerance on every output
r: each mode, slowest included, has decayed to the accuracy asked for,
weighted by how much of it the change excites.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np

from controller.plant import AxisParameters
from controller.robustness import response
from rig.analysis.sampled_loop import nominal_axis, sampled_axis_system
from rig.emulator.plant import AxisTruth

#: Outputs of :class:`LoopModel`: y_fb (az, el), then u (az, el).
Y_FB = slice(0, 2)
U = slice(2, 4)

#: The longest settle :meth:`LoopModel.settle_samples` looks for (a loop
#: whose modes take longer is reported as such, never waited for silently).
MAX_SETTLE_S = 10.0


def sampled_plant(axes: tuple[AxisTruth, AxisTruth], sample_time_s: float, extra_delay_samples: float) -> ct.StateSpace:
    """diag(G_az(z), G_el(z)) with the exact delays and the computation delay (in sample periods)."""
    return ct.append(*(sampled_axis_system(a, sample_time_s, extra_delay_samples) for a in axes))


def nominal_sampled_plant(
    axes: tuple[AxisParameters, AxisParameters], sample_time_s: float, computation_delay_samples: float
) -> ct.StateSpace:
    """The nominal model (eq 16, no coupling) sampled as the rig runs it:
    held input, exact gyro delay, the design's computation delay (whole
    samples plus a fraction, in sample periods)."""
    return sampled_plant((nominal_axis(axes[0]), nominal_axis(axes[1])), sample_time_s, computation_delay_samples)


def closed_loop(plant: ct.StateSpace, controller: ct.StateSpace) -> ct.StateSpace:
    """From d to [y_fb; u] with u = K(-y_fb), y_fb = P u + d (P strictly proper)."""
    Ap, Bp, Cp = np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C)
    if np.any(np.asarray(plant.D)):
        raise ValueError("the sampled plant must be strictly proper (it has at least one sample of delay)")
    Ak, Bk, Ck, Dk = (np.asarray(m) for m in (controller.A, controller.B, controller.C, controller.D))
    npl, nk = Ap.shape[0], Ak.shape[0]
    A = np.block([[Ap - Bp @ Dk @ Cp, Bp @ Ck], [-Bk @ Cp, Ak]])
    B = np.vstack([-Bp @ Dk, -Bk])
    C = np.block([[Cp, np.zeros((2, nk))], [-Dk @ Cp, Ck]])
    D = np.vstack([np.eye(2), -Dk])
    assert A.shape == (npl + nk, npl + nk)
    return ct.ss(A, B, C, D, float(controller.dt))


@dataclass(frozen=True)
class LoopModel:
    """The predicted closed loop, d -> [y_fb; u] (module docstring).

    Attributes
    ----------
    system : the discrete state-space
    """

    system: ct.StateSpace

    @classmethod
    def of(cls, plant: ct.StateSpace, controller: ct.StateSpace) -> LoopModel:
        return cls(closed_loop(plant, controller))

    @property
    def sample_time_s(self) -> float:
        return float(self.system.dt)

    def stable(self) -> bool:
        return bool(np.all(np.abs(np.linalg.eigvals(np.asarray(self.system.A))) < 1.0))

    def response(self, f_hz: np.ndarray) -> np.ndarray:
        """(nf, 4, 2): rows y_fb (S_o) then u (-K S_o), in the order of ``f_hz``."""
        return np.moveaxis(response(self.system, 2 * np.pi * np.asarray(f_hz, dtype=float)), -1, 0)

    def sensitivity(self, f_hz: np.ndarray) -> np.ndarray:
        """S_o(e^{j 2 pi f T}), (nf, 2, 2)."""
        return self.response(f_hz)[:, Y_FB, :]

    def current_gain(self, f_hz: np.ndarray) -> np.ndarray:
        """K S_o(e^{j 2 pi f T}) (from d to the current, sign dropped), (nf, 2, 2)."""
        return -self.response(f_hz)[:, U, :]

    def state_response(self, f_hz: float, axis: int) -> np.ndarray:
        """X with x_ss = Im(X e^{j phi}) for d_axis = sin(phi), phi = 2 pi f n T (unit amplitude)."""
        A, B = np.asarray(self.system.A), np.asarray(self.system.B)
        z = np.exp(2j * math.pi * f_hz * self.sample_time_s)
        return np.asarray(np.linalg.solve(z * np.eye(A.shape[0]) - A, B[:, axis]))

    def settle_samples(
        self,
        dx_phasor: np.ndarray,
        dx_real: np.ndarray,
        tolerance: np.ndarray,
        window: tuple[np.ndarray | None, int] | None = None,
    ) -> int:
        """Samples until the transient of a jump dx is within ``tolerance``.

        The jump is ``dx_real + Im(dx_phasor e^{j phi})`` for an unknown
        phase phi: the bound holds for the worst phase. ``dx_phasor`` may be
        (k, n): k sines of independent phases, each a jump of that form.

        Without ``window``: the transient itself, sample by sample, on every
        output r: ``tolerance`` has shape (4,). With ``window = (f_hz, N)``:
        what the transient adds to the DFT estimate ``(2/N) sum_n y_n
        e^{-j 2 pi f n T}`` of an N-sample window starting at the settle,
        at each frequency f: ``tolerance`` has shape (4, len(f_hz)). A mode
        of pole lambda adds at most
        ``(2/N) |lambda|^n |1 - (lambda e^{-jwT})^N| / |1 - lambda e^{-jwT}|``
        times its size, so a long window needs a shorter settle. With
        ``f_hz`` None, at any frequency (``tolerance`` (4, 1)): a mode adds at
        most ``(2/N) |lambda|^n (1 - |lambda|^N) / (1 - |lambda|)``. ``inf``
        marks a tolerance that does not matter.

        Raises
        ------
        ValueError
            The transient does not decay within ``MAX_SETTLE_S`` (an unstable
            or nearly unstable predicted loop).
        """
        A, C = np.asarray(self.system.A), np.asarray(self.system.C)
        lam, V = np.linalg.eig(A)
        W = np.linalg.inv(V)
        # c_i = w_i dx; Im(z e^{j phi}) = (z e^{j phi} - conj(z) e^{-j phi}) / 2j
        phasors = np.atleast_2d(np.asarray(dx_phasor))
        c = np.abs(W @ dx_real) + 0.5 * sum(np.abs(W @ p) + np.abs(W @ np.conj(p)) for p in phasors)
        weight = np.abs(C @ V) * c[None, :]  # (outputs, modes)
        tol = np.asarray(tolerance, dtype=float)
        if window is None:
            gain = np.ones((1, lam.size))
            tol = tol.reshape(-1, 1)
        else:
            f_hz, N = window
            if f_hz is None:
                r = np.abs(lam)[None, :]
                gain = (2.0 / N) * (1.0 - r**N) / np.maximum(1.0 - r, 1e-300)
            else:
                q = lam[None, :] * np.exp(-2j * math.pi * np.asarray(f_hz, dtype=float)[:, None] * self.sample_time_s)
                gain = (2.0 / N) * np.abs(1.0 - q**N) / np.maximum(np.abs(1.0 - q), 1e-300)  # (bins, modes)
        mag = np.abs(lam)
        limit = round(MAX_SETTLE_S / self.sample_time_s)

        def settled(n: int) -> bool:
            with np.errstate(under="ignore"):
                bound = weight @ (gain * mag**n).T  # (outputs, bins)
            return bool(np.all(bound <= tol))

        n, step = 0, 1
        # the bound decreases with n: double up to a settled n, then bisect
        while not settled(n):
            n, step = n + step, step * 2
            if n > limit:
                raise ValueError(f"the predicted loop's transient does not decay within {MAX_SETTLE_S:g} s")
        lo = max(0, n - step // 2)
        while lo < n:
            mid = (lo + n) // 2
            if settled(mid):
                n = mid
            else:
                lo = mid + 1
        return n


__all__ = ["Y_FB", "LoopModel", "U", "closed_loop", "nominal_sampled_plant", "sampled_plant"]
