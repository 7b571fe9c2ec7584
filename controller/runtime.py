"""The run-time controller: one discrete state-space step per gyro sample.

.. math::

    u_k = C x_k + D e_k, \\qquad
    \\bar u_k = \\mathrm{sat}(u_k), \\qquad
    x_{k+1} = A x_k + B e_k + H (\\bar u_k - u_k)

with e = r - y the rate error [rad/s] of both axes and u the current
reference [A]. ``sat`` clamps each axis to +-limit and to a slew rate.

Anti-windup. A 12-state controller has no structure to clamp an integrator
in, so we use the observer form of Åström and Rundqwist (1989): while the
output is saturated, the controller state is driven by the difference
between the applied and the computed output through H, which turns the
controller into a stable observer of its own saturated output and keeps its
states from winding up. H is the steady-state gain of the dual discrete
Riccati problem for (A, C) with weights B B^T + eps I and I, so A - H C is
stable whatever the controller. When nothing saturates the term is zero and
the controller is exactly the designed one. ``AntiWindup.NONE`` drops the
term (for comparison).

The step allocates nothing: every product is written into preallocated
arrays.
"""

from __future__ import annotations

import enum

import numpy as np
import scipy.linalg as la

from controller.errors import DesignError


class AntiWindup(enum.Enum):
    NONE = "none"
    OBSERVER = "observer"


def anti_windup_gain(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """H with A - H C stable, from the dual discrete Riccati equation."""
    n, p = A.shape[0], C.shape[0]
    Q = B @ B.T + 1e-6 * np.eye(n)
    R = np.eye(p)
    P = la.solve_discrete_are(A.T, C.T, Q, R)
    return np.asarray(A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R))


class RuntimeController:
    """Discrete controller with output clamp, slew limit and anti-windup.

    Parameters
    ----------
    A, B, C, D : discrete state-space matrices, e [rad/s] -> u [A]
    sample_time_s : T
    current_limit_A : per-axis clamp |u| <= limit
    slew_limit_A_per_s : per-axis slew limit |u_k - u_{k-1}| <= limit T;
        ``inf`` for none
    anti_windup : the scheme (see the module docstring)

    Raises
    ------
    DesignError
        If the matrices do not fit together or a limit is not positive.
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        C: np.ndarray,
        D: np.ndarray,
        sample_time_s: float,
        current_limit_A: float | np.ndarray,
        slew_limit_A_per_s: float | np.ndarray = np.inf,
        anti_windup: AntiWindup = AntiWindup.OBSERVER,
    ) -> None:
        self.A, self.B, self.C, self.D = (np.ascontiguousarray(m, dtype=float) for m in (A, B, C, D))
        n, m_in = self.B.shape
        p = self.C.shape[0]
        if self.A.shape != (n, n) or self.C.shape != (p, n) or self.D.shape != (p, m_in):
            raise DesignError(
                f"controller matrices do not fit: A {self.A.shape}, B {self.B.shape}, "
                f"C {self.C.shape}, D {self.D.shape}"
            )
        self.sample_time_s = float(sample_time_s)
        self.limit_A = np.broadcast_to(np.asarray(current_limit_A, dtype=float), (p,)).copy()
        slew = np.broadcast_to(np.asarray(slew_limit_A_per_s, dtype=float), (p,))
        self.max_step_A = slew * self.sample_time_s
        if np.any(self.limit_A <= 0.0) or np.any(self.max_step_A <= 0.0):
            raise DesignError("current and slew limits must be > 0")
        self.anti_windup = anti_windup
        if anti_windup is AntiWindup.OBSERVER:
            self.H = anti_windup_gain(self.A, self.B, self.C)
        else:
            self.H = np.zeros((n, p))
        self.x = np.zeros(n)
        self._x_next = np.zeros(n)
        self._tmp_n = np.zeros(n)
        self.u = np.zeros(p)  # computed (unsaturated) output
        self.u_applied = np.zeros(p)  # what leaves: clamped and slew-limited
        self._u_prev = np.zeros(p)
        self._du = np.zeros(p)
        self._lo = np.zeros(p)
        self._hi = np.zeros(p)
        self.saturated = np.zeros(p, dtype=bool)

    @property
    def n_states(self) -> int:
        return int(self.A.shape[0])

    def reset(self) -> None:
        """Zero the state and the output history."""
        self.x[:] = 0.0
        self._u_prev[:] = 0.0
        self.u[:] = 0.0
        self.u_applied[:] = 0.0
        self.saturated[:] = False

    def step(self, error_rad_s: np.ndarray) -> np.ndarray:
        """One sample: rate error of both axes -> applied current reference [A].

        Returns the internal array ``u_applied`` (valid until the next call).
        ``saturated`` tells which axes were clamped or slew-limited.
        """
        np.dot(self.C, self.x, out=self.u)
        np.dot(self.D, error_rad_s, out=self._du)
        self.u += self._du
        # Clamp to the tighter of the magnitude and the slew window.
        np.subtract(self._u_prev, self.max_step_A, out=self._lo)
        np.maximum(self._lo, -self.limit_A, out=self._lo)
        np.add(self._u_prev, self.max_step_A, out=self._hi)
        np.minimum(self._hi, self.limit_A, out=self._hi)
        np.clip(self.u, self._lo, self._hi, out=self.u_applied)
        np.not_equal(self.u_applied, self.u, out=self.saturated)
        # x+ = A x + B e + H (u_applied - u)
        np.dot(self.A, self.x, out=self._x_next)
        np.dot(self.B, error_rad_s, out=self._tmp_n)
        self._x_next += self._tmp_n
        np.subtract(self.u_applied, self.u, out=self._du)
        np.dot(self.H, self._du, out=self._tmp_n)
        self._x_next += self._tmp_n
        self.x, self._x_next = self._x_next, self.x
        self._u_prev[:] = self.u_applied
        return self.u_applied
