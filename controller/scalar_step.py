"""The run-time step's products as straight-line Python float arithmetic.

For a small controller (the paper's: 12 states, 2 inputs, 2 outputs, 196
coefficients) the fastest step CPython has is no array at all: functions,
generated once from the coefficients, that form each row of

.. math::

    [x_{k+1};\\ u_k] = \\begin{bmatrix} A & B \\\\ C & D \\end{bmatrix} [x_k;\\ e_k]

as ``((M_i0 * z0 + M_i1 * z1) + M_i2 * z2) + ...`` with the coefficients as
constants of its code. Python floats are IEEE doubles and CPython rounds
every product and every sum once (it never fuses a multiply-add), so this is
the order :mod:`controller.runtime` promises and the C export reproduces,
bit for bit. It costs about as much as the two ufunc calls of the array form
in a tight loop, and a fraction of them in a real-time cycle, where numpy's
dispatch runs cold (measured by ``benchmarks/bench_cycle.py``).

The output rows are split where their order allows it: ``u_i`` sums the x
terms first, so ``C x`` is formed as soon as the state is known (after the
previous command left) and the sample's error only adds ``D e``. The cycle
then sends the command after 2 x 2 products and forms the next state after
the SYNC is out, with the same numbers as the row taken at once.

The coefficients are written with ``repr``, which round-trips every finite
double exactly; a controller with a non-finite coefficient has no scalar
form (:func:`scalar_form` returns None).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

__all__ = ["MAX_COEFFICIENTS", "ScalarBinary", "ScalarForm", "ScalarUnary", "scalar_form"]

#: Beyond this many coefficients of ``[[A, B], [C, D]]`` the generated code
#: stops paying for itself (a 20-state 2x2 controller has 528) and the array
#: form is used.
MAX_COEFFICIENTS = 600

#: ``f(a, b) -> list``: ``next_state(x, e)``, ``output_finish(s, e)``, ``anti_windup(x, du)``
ScalarBinary = Callable[[Sequence[float], Sequence[float]], list[float]]
#: ``output_of_state(x) -> C x``
ScalarUnary = Callable[[Sequence[float]], list[float]]


class ScalarForm(NamedTuple):
    """The generated functions of one controller's step (see :func:`scalar_form`)."""

    #: ``(x, e) -> A x + B e``
    next_state: ScalarBinary
    #: ``x -> C x``: the output's state part, formed before the error is known
    output_of_state: ScalarUnary
    #: ``(C x, e) -> C x + D e``: bit for bit the row ``[C D] [x; e]`` left to right
    output_finish: ScalarBinary
    #: ``(x, du) -> x + H du``
    anti_windup: ScalarBinary


def _row(coefficients: np.ndarray, names: Sequence[str]) -> str:
    return " + ".join(f"{float(c)!r} * {v}" for c, v in zip(coefficients, names, strict=True))


def scalar_form(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, H: np.ndarray) -> ScalarForm | None:
    """The generated functions of the step, or None (too large, or a coefficient not finite).

    Parameters
    ----------
    A, B, C, D : the discrete controller (n states, m inputs, p outputs)
    H : the anti-windup gain (n x p)

    Returns
    -------
    ScalarForm :
        ``next_state(x, e)`` and ``output_finish(output_of_state(x), e)``:
        each entry the sum of its row's products left to right;
        ``anti_windup(x, du)``: ``[x_j + (H_j0 du_0 + H_j1 du_1 + ...)]``,
        the order of the C export
    """
    n, m = B.shape
    p = C.shape[0]
    M = np.block([[A, B], [C, D]])
    if M.size > MAX_COEFFICIENTS or not all(math.isfinite(v) for v in M.ravel().tolist() + H.ravel().tolist()):
        return None
    if n == 0 or m == 0 or p == 0:
        return None
    x_names = [f"x{j}" for j in range(n)]
    e_names = [f"e{j}" for j in range(m)]
    z = x_names + e_names
    d_names = [f"d{i}" for i in range(p)]
    # u_i = ((C_i0 x0 + ...) + C_i,n-1 x_n-1) + D_i0 e0 + ...: the x terms come
    # first in the row's order, so their sum can be formed before e is known
    # and the output finished with the e terms alone, in the same order
    partial_rows = [" + ".join(f"{float(c)!r} * {v}" for c, v in zip(M[n + i, :n], x_names, strict=True)) for i in range(p)]
    finish_rows = [
        " + ".join([f"s{i}", *(f"{float(c)!r} * {v}" for c, v in zip(M[n + i, n:], e_names, strict=True))])
        for i in range(p)
    ]
    lines = [
        "def next_state(x, e):",
        f"    {', '.join(x_names)}, = x",
        f"    {', '.join(e_names)}, = e",
        "    return [" + ", ".join(_row(M[i], z) for i in range(n)) + "]",
        "",
        "def output_of_state(x):",
        f"    {', '.join(x_names)}, = x",
        "    return [" + ", ".join(partial_rows) + "]",
        "",
        "def output_finish(s, e):",
        f"    {', '.join(f's{i}' for i in range(p))}, = s",
        f"    {', '.join(e_names)}, = e",
        "    return [" + ", ".join(finish_rows) + "]",
        "",
        "def anti_windup(x, du):",
        f"    {', '.join(x_names)}, = x",
        f"    {', '.join(d_names)}, = du",
        "    return [" + ", ".join(f"x{j} + ({_row(H[j], d_names)})" for j in range(n)) + "]",
    ]
    namespace: dict[str, object] = {}
    # The source is built here from float reprs and fixed names only.
    exec(compile("\n".join(lines), "<controller.scalar_step>", "exec"), namespace)
    return ScalarForm(
        namespace["next_state"],  # type: ignore[arg-type]
        namespace["output_of_state"],  # type: ignore[arg-type]
        namespace["output_finish"],  # type: ignore[arg-type]
        namespace["anti_windup"],  # type: ignore[arg-type]
    )
