"""The run-time step's products as straight-line Python float arithmetic.

For a small controller (the paper's: 12 states, 2 inputs, 2 outputs, 196
coefficients) the fastest step CPython has is no array at all: one function,
generated once from the coefficients, that forms each row of

.. math::

    [x_{k+1};\\ u_k] = \\begin{bmatrix} A & B \\\\ C & D \\end{bmatrix} [x_k;\\ e_k]

as ``((M_i0 * z0 + M_i1 * z1) + M_i2 * z2) + ...`` with the coefficients as
constants of its code. Python floats are IEEE doubles and CPython rounds
every product and every sum once (it never fuses a multiply-add), so this is
the order :mod:`controller.runtime` promises and the C export reproduces,
bit for bit. It costs about as much as the two ufunc calls of the array form
in a tight loop, and a fraction of them in a real-time cycle, where numpy's
dispatch runs cold (measured by ``benchmarks/bench_cycle.py``).

The coefficients are written with ``repr``, which round-trips every finite
double exactly; a controller with a non-finite coefficient has no scalar
form (:func:`scalar_form` returns None).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["MAX_COEFFICIENTS", "ScalarAntiWindup", "ScalarForm", "ScalarProducts", "scalar_form"]

#: Beyond this many coefficients of ``[[A, B], [C, D]]`` the generated code
#: stops paying for itself (a 20-state 2x2 controller has 528) and the array
#: form is used.
MAX_COEFFICIENTS = 600

#: ``products(x, e) -> (x_next, u)``
ScalarProducts = Callable[[Sequence[float], Sequence[float]], tuple[list[float], list[float]]]
#: ``anti_windup(x, du) -> x + H du``
ScalarAntiWindup = Callable[[Sequence[float], Sequence[float]], list[float]]
ScalarForm = tuple[ScalarProducts, ScalarAntiWindup]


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
    (products, anti_windup) :
        ``products(x, e)`` returns ``(x_next, u)``: each entry the sum of its
        row's products left to right; ``anti_windup(x, du)`` returns
        ``[x_j + (H_j0 du_0 + H_j1 du_1 + ...)]``, the order of the C export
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
    lines = [
        "def products(x, e):",
        f"    {', '.join(x_names)}, = x",
        f"    {', '.join(e_names)}, = e",
        "    return (",
        "        [" + ", ".join(_row(M[i], z) for i in range(n)) + "],",
        "        [" + ", ".join(_row(M[n + i], z) for i in range(p)) + "],",
        "    )",
        "",
        "def anti_windup(x, du):",
        f"    {', '.join(x_names)}, = x",
        f"    {', '.join(f'd{i}' for i in range(p))}, = du",
        "    return [" + ", ".join(f"x{j} + ({_row(H[j], [f'd{i}' for i in range(p)])})" for j in range(n)) + "]",
    ]
    namespace: dict[str, object] = {}
    # The source is built here from float reprs and fixed names only.
    exec(compile("\n".join(lines), "<controller.scalar_step>", "exec"), namespace)
    products = namespace["products"]
    anti_windup = namespace["anti_windup"]
    return products, anti_windup  # type: ignore[return-value]
