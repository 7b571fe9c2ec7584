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

The step's arithmetic has one fixed order, so that a C implementation
(:mod:`controller.export_c`) reproduces it bit for bit: each row of the
stacked system ``[x+; u] = [[A, B], [C, D]] [x; e]`` is the sum of its
products taken left to right, ``((M_i0 z_0 + M_i1 z_1) + M_i2 z_2) + ...``
with every product and every sum rounded once (no fused multiply-add). A
BLAS matrix-vector product does not promise that order (it splits the sum
over vector lanes and fuses). Two forms keep it (:class:`StepForm`):

- the scalar form (:mod:`controller.scalar_step`), the default for a small
  controller such as the paper's 12 states: the products as generated
  straight-line float arithmetic, the state a list of floats. No numpy on
  the cycle at all: in a real-time cycle numpy's dispatch runs cold and the
  array form cost 17-19 µs there against 7 µs (in a tight loop both take
  about 3.5 µs; ``benchmarks/bench_cycle.py`` prints both);
- the array form, for larger controllers: all products with one
  elementwise multiply into a preallocated array and the rows summed with
  ``np.add.reduce`` over the leading axis (row after row into the output:
  sequential by definition), from one of two ``[x; e]`` buffers into the
  other, whose first n entries are then the next state (no copy).

The anti-windup term, ``x+ += H (u_applied - u)``, is formed the same way,
and only when an output was limited (otherwise it is exactly zero). The
clamp and the next step's clamp window are one pass over the outputs in
floats.

The step never releases the GIL: handing it to the loop's other threads is
the loop's business (``rig.loop.cycle.hand_over_gil``).
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import numpy as np
import scipy.linalg as la

from controller.errors import DesignError
from controller.scalar_step import ScalarForm, scalar_form


class AntiWindup(enum.Enum):
    NONE = "none"
    OBSERVER = "observer"


class StepForm(enum.Enum):
    """How the step computes (the same numbers either way, bit for bit)."""

    AUTO = "auto"  # scalar where the controller has one, else arrays
    SCALAR = "scalar"
    ARRAYS = "arrays"


def anti_windup_gain(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """H with A - H C stable, from the dual discrete Riccati equation."""
    n, p = A.shape[0], C.shape[0]
    Q = B @ B.T + 1e-6 * np.eye(n)
    R = np.eye(p)
    P = la.solve_discrete_are(A.T, C.T, Q, R)
    return np.asarray(A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R))


class ScalarStepParameters(NamedTuple):
    """A 2-input, 2-output controller's step for a compiled cycle
    (:meth:`RuntimeController.cyclic_parameters`).

    ``M`` is ``[[A, B], [C, D]]`` row by row ((n + 2) x (n + 2)), ``H`` the
    anti-windup gain row by row (n x 2); each row's products are summed left
    to right, as :func:`controller.scalar_step.scalar_form` generates them.
    """

    n_states: int
    M: tuple[float, ...]
    H: tuple[float, ...]
    limit_A: tuple[float, ...]
    max_step_A: tuple[float, ...]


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
    form : the step's form (see the module docstring); the result is the same

    Attributes
    ----------
    x, u, u_applied, saturated : the state, the computed and the applied
        output of the last step and which outputs were limited (arrays,
        valid until the next step)
    form : the form in use (``StepForm.SCALAR`` or ``StepForm.ARRAYS``)

    Raises
    ------
    DesignError
        If the matrices do not fit together, a limit is not positive, or
        the scalar form is asked for a controller that has none.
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
        form: StepForm = StepForm.AUTO,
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
        self._n, self._m, self._p = n, m_in, p
        scalar = None if form is StepForm.ARRAYS else scalar_form(self.A, self.B, self.C, self.D, self.H)
        if form is StepForm.SCALAR and scalar is None:
            raise DesignError(
                f"no scalar form for this controller ({n} states, {m_in} inputs, {p} outputs, "
                "or a coefficient not finite); use StepForm.ARRAYS or AUTO"
            )
        self.form = StepForm.SCALAR if scalar is not None else StepForm.ARRAYS
        self._scalar: ScalarForm | None = scalar
        # the state and the outputs as floats (the scalar form's own; the
        # array form keeps them in arrays)
        self._xl: list[float] = [0.0] * n
        self._ul: list[float] = [0.0] * p
        self._ua: list[float] = [0.0] * p
        self._sat: list[bool] = [False] * p
        # the scalar form's step in two halves: C x of the state (formed when
        # the state is), the error of the step in progress and whether its
        # output was limited, until update_state() forms the next state
        self._cx: list[float] = [0.0] * p
        self._e: list[float] = [0.0] * m_in
        self._limited = False
        self._pending = False
        # the clamp window of the next step, from the last applied output,
        # and the limits, as lists of floats (a handful of two-element ufunc
        # calls cost more than their arithmetic)
        self._lo: list[float] = [0.0] * p
        self._hi: list[float] = [0.0] * p
        self._step_l: list[float] = self.max_step_A.tolist()
        self._lim_l: list[float] = self.limit_A.tolist()
        if scalar is not None:
            self._cx = scalar.output_of_state(self._xl)  # C x of the zero state, signed zeros as the row makes them
        else:
            self._init_arrays()
        self._u_applied = np.zeros(p)
        self._saturated = np.zeros(p, dtype=bool)
        self._set_window()

    def _init_arrays(self) -> None:
        n, m_in, p = self._n, self._m, self._p
        n_z = n + m_in  # [x; e], the stacked product's input
        n_ux = n + p  # [x+; u], its output
        # The stacked system transposed: row j holds column j of [[A, B], [C, D]],
        # so that the sum over j (np.add.reduce over axis 0) runs down contiguous rows.
        self._Mt = np.ascontiguousarray(np.block([[self.A, self.B], [self.C, self.D]]).T)
        self._prod = np.zeros_like(self._Mt)
        self._Ht = np.ascontiguousarray(self.H.T)
        self._h_prod = np.zeros_like(self._Ht)
        self._h_sum = np.zeros(n)
        self._du = np.zeros(p)
        self._du_col = self._du[:, None]
        # Two buffers of [x; e] / [x+; u] in turn: a step reads one and writes
        # the other, whose first n entries are then the next step's state, so
        # the state is never copied. The next step's error overwrites the u
        # part (u and x are views, valid until the next step).
        width = n + max(m_in, p)
        self._buf = (np.zeros(width), np.zeros(width))
        self._views = tuple(
            (
                self._buf[k][:n_z, None],  # this step's input column
                self._buf[k][n:n_z],  # where its error goes
                self._buf[1 - k][:n_ux],  # this step's output
                self._buf[1 - k][:n],  # the next state
                self._buf[1 - k][n:n_ux],  # the computed output
            )
            for k in (0, 1)
        )
        self._turn = 0
        self._x_view = self._buf[0][:n]
        self._u_view = self._buf[0][n:n_ux]

    # --- the state and the outputs, as arrays ----------------------------------
    @property
    def x(self) -> np.ndarray:
        """The controller state after the last step (a step begun with
        :meth:`output_values` is completed first: read it from the thread
        that steps the controller)."""
        if self._scalar is None:
            return self._x_view
        self.update_state()
        return np.array(self._xl)

    @property
    def u(self) -> np.ndarray:
        """The computed (unlimited) output of the last step [A]."""
        return np.array(self._ul) if self._scalar is not None else self._u_view

    @property
    def u_applied(self) -> np.ndarray:
        """What left: the last output clamped and slew-limited [A]."""
        return self._u_applied

    @property
    def saturated(self) -> np.ndarray:
        """Which outputs the last step limited."""
        return self._saturated

    @property
    def computed_values(self) -> list[float]:
        """The computed output of the last step as floats (the loop's record; do not modify)."""
        return self._ul if self._scalar is not None else self._u_view.tolist()

    @property
    def saturated_values(self) -> list[bool]:
        """Which outputs the last step limited, as bools (do not modify)."""
        return self._sat

    @property
    def n_states(self) -> int:
        return int(self.A.shape[0])

    # --- a compiled cycle's hand-over (the loop's steady-state cycle) ----------
    #: the fields of :meth:`cyclic_state` after the n states, in order
    CYCLIC_STATE = (
        "cx0", "cx1", "ul0", "ul1", "ua0", "ua1", "lo0", "lo1", "hi0", "hi1", "sat0", "sat1", "limited",
        "e0", "e1", "pending",
    )  # fmt: skip

    def cyclic_parameters(self) -> ScalarStepParameters | None:
        """The step's coefficients for a compiled cycle that steps this controller
        itself, in the scalar form's order (see :mod:`controller.scalar_step`), or
        None: the array form, or other than 2 inputs and 2 outputs."""
        if self._scalar is None or self._m != 2 or self._p != 2:
            return None
        M = np.block([[self.A, self.B], [self.C, self.D]])
        return ScalarStepParameters(
            self._n, tuple(M.ravel().tolist()), tuple(self.H.ravel().tolist()),
            tuple(self._lim_l), tuple(self._step_l),
        )  # fmt: skip

    def cyclic_state(self) -> list[float]:
        """The state a compiled cycle carries on: x, then :attr:`CYCLIC_STATE`
        (a step begun with :meth:`output_values` is completed first)."""
        self.update_state()
        return [
            *self._xl, *self._cx, *self._ul, *self._ua, *self._lo, *self._hi,
            float(self._sat[0]), float(self._sat[1]), float(self._limited), 0.0, 0.0, 0.0,
        ]  # fmt: skip

    def restore_cyclic_state(self, state: list[float]) -> None:
        """Carry on after a compiled cycle stepped the controller (a step it left
        pending, its output formed and not its next state, completes as
        :meth:`output_values`' does)."""
        n = self._n
        self._xl = state[:n]
        self._cx = state[n : n + 2]
        self._ul = state[n + 2 : n + 4]
        self._ua = state[n + 4 : n + 6]
        self._lo = state[n + 6 : n + 8]
        self._hi = state[n + 8 : n + 10]
        self._sat = [state[n + 10] != 0.0, state[n + 11] != 0.0]
        self._limited = state[n + 12] != 0.0
        self._e = state[n + 13 : n + 15]
        self._pending = state[n + 15] != 0.0

    def reset(self) -> None:
        """Zero the state and the output history."""
        n, p = self._n, self._p
        self._xl, self._ul, self._ua, self._sat = [0.0] * n, [0.0] * p, [0.0] * p, [False] * p
        self._limited, self._pending = False, False
        if self._scalar is not None:
            self._cx = self._scalar.output_of_state(self._xl)
        else:
            for buf in self._buf:
                buf[:] = 0.0
        self._u_applied[:] = 0.0
        self._saturated[:] = False
        self._set_window()

    def _set_window(self) -> None:
        """The clamp window around the last applied output: the tighter of the
        magnitude limit and the slew window."""
        for i, (ua, step, lim) in enumerate(zip(self._ua, self._step_l, self._lim_l, strict=True)):
            lo = ua - step
            hi = ua + step
            # max(lo, -lim) and min(hi, lim), a NaN kept as np.maximum/minimum keep it
            self._lo[i] = -lim if lo < -lim or lim != lim else lo
            self._hi[i] = lim if hi > lim or lim != lim else hi

    def step(self, error_rad_s: np.ndarray) -> np.ndarray:
        """One sample: rate error of both axes -> applied current reference [A].

        Returns the internal array ``u_applied`` (valid until the next call).
        ``saturated`` tells which axes were clamped or slew-limited.
        """
        ua = self.step_values(error_rad_s.tolist())
        self._u_applied[:] = ua
        self._saturated[:] = self._sat
        return self._u_applied

    def step_values(self, error_rad_s: list[float]) -> list[float]:
        """:meth:`step` in floats: the errors in, the applied currents [A] out.

        No array is read or written (the arrays ``u_applied`` and
        ``saturated`` are not updated; read :attr:`saturated_values` and
        :attr:`computed_values`). The list returned is the controller's own,
        valid until the next call. The same as :meth:`output_values` followed
        by :meth:`update_state`.
        """
        ua_l = self.output_values(error_rad_s)
        self.update_state()
        return ua_l

    def output_values(self, error_rad_s: list[float]) -> list[float]:
        """The first half of :meth:`step_values`: the applied currents [A] of this sample.

        ``u = C x + D e`` (``C x`` was formed with the state), clamped; the
        next state is left to :meth:`update_state`, which the cycle calls
        once the command has left. In the array form the whole step is done
        here. ``error_rad_s`` is kept until then (do not modify it).
        """
        if self._pending:  # the previous step was never completed
            self.update_state()
        scalar = self._scalar
        if scalar is not None:
            u_l = scalar.output_finish(self._cx, error_rad_s)
            self._ul = u_l
            self._e = error_rad_s
            self._pending = True
        else:
            z_col, e_slot, out, x_view, u_view = self._views[self._turn]
            self._turn ^= 1
            e_slot[:] = error_rad_s
            # [x+; u] = [[A, B], [C, D]] [x; e] in the fixed order (module docstring)
            np.multiply(self._Mt, z_col, out=self._prod)
            np.add.reduce(self._prod, axis=0, out=out)
            self._x_view, self._u_view = x_view, u_view
            u_l = u_view.tolist()
        # Clamp to the window set by the previous step, in floats:
        # np.minimum(np.maximum(u, lo), hi), NaN propagated; then the next window.
        lo_l, hi_l, ua_l, sat_l = self._lo, self._hi, self._ua, self._sat
        lim_l, max_step_l = self._lim_l, self._step_l
        limited = False
        for i, v in enumerate(u_l):
            lo = lo_l[i]
            hi = hi_l[i]
            a = v if v >= lo or v != v else lo  # np.maximum(v, lo): a NaN of either wins
            if a > hi or hi != hi:
                a = hi  # np.minimum(a, hi): a NaN of either wins
            ua_l[i] = a
            clamped = a != v
            sat_l[i] = clamped
            limited = limited or clamped
            # the window of the next step around a
            lim = lim_l[i]
            max_step = max_step_l[i]
            lo = a - max_step
            hi = a + max_step
            lo_l[i] = -lim if lo < -lim or lim != lim else lo
            hi_l[i] = lim if hi > lim or lim != lim else hi
        self._limited = limited
        if scalar is None and limited:
            # x+ = A x + B e + H (u_applied - u), formed as the rows are
            x = self._x_view
            np.subtract(ua_l, u_l, out=self._du)
            np.multiply(self._Ht, self._du_col, out=self._h_prod)
            np.add.reduce(self._h_prod, axis=0, out=self._h_sum)
            np.add(x, self._h_sum, out=x)
        return ua_l

    def update_state(self) -> None:
        """The second half of :meth:`step_values`: ``x+ = A x + B e + H (u_applied - u)``.

        Also forms ``C x+`` for the next sample's output. Does nothing when no
        step is in progress (and always in the array form, whose
        :meth:`output_values` does the whole step).
        """
        if not self._pending:
            return
        self._pending = False
        scalar = self._scalar
        assert scalar is not None  # only the scalar form leaves a step pending
        x_next = scalar.next_state(self._xl, self._e)
        if self._limited:  # the term is zero unless limited
            x_next = scalar.anti_windup(x_next, [a - v for a, v in zip(self._ua, self._ul, strict=True)])
        self._xl = x_next
        self._cx = scalar.output_of_state(x_next)
