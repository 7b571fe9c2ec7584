"""The run-time controller as C99 source, for the gimbal's own processor.

:func:`export_c` turns a :class:`controller.runtime.RuntimeController` into
a header and a source file (and a small check program): the stacked
coefficients ``M = [[C, D], [A, B]]`` and the anti-windup gain H as
``static const`` tables in double and in float, and per precision a step
function with the clamp, the slew limit and the anti-windup of
:meth:`RuntimeController.step`, statement for statement:

- every row of ``[u; x+] = M [x; e]`` summed left to right, each product and
  each sum rounded once (the order the Python step uses);
- the clamp window from the last applied output: the tighter of +-limit and
  last +- limit·T, with the same NaN rules;
- ``x+ += H (u_applied - u)`` only when an output was limited.

One addition the Python step has no need of: a NaN or infinite error (a
failed sensor read on the target) is refused, the state untouched and zero
current written out, with a nonzero return. In the rig a NaN current never
reaches a drive (its scaling refuses it and the loop stops); on the target a
NaN converted to the drive's integer is undefined behaviour, and the state
would stay NaN for good.

The state lives in a caller-owned struct; nothing is allocated and there
are no globals but the constant tables. The double step is bit-for-bit the
Python step when the compiler does not contract ``a * b + c`` into a fused
multiply-add: ISO modes of GCC and Clang (``-std=c99``) do not, otherwise
pass ``-ffp-contract=off`` (the check program says whether it matches).
The float step has its tables rounded to float and computes in float.

Coefficients are written as C99 hexadecimal floating constants, which are
exact: the double tables hold the very doubles of the Python controller,
the float tables their round-to-nearest float values.

Pure text generation: no file is written here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.errors import ExportError
from controller.runtime import RuntimeController

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,30}")


@dataclass(frozen=True)
class CExport:
    """The generated files: name and text of each."""

    header_name: str
    header: str
    source_name: str
    source: str
    check_name: str
    check: str

    def files(self) -> dict[str, str]:
        """File name -> text, for the caller to write."""
        return {self.header_name: self.header, self.source_name: self.source, self.check_name: self.check}


def _hex_double(v: float) -> str:
    if math.isinf(v) and v > 0:
        return "((double)INFINITY)"
    if not math.isfinite(v):
        raise ExportError(f"cannot export the non-finite coefficient {v!r}")
    return float(v).hex()


def _hex_float(v: float) -> str:
    if math.isinf(v) and v > 0:
        return "INFINITY"
    f = float(np.float32(v))
    if not math.isfinite(v) or not math.isfinite(f):
        raise ExportError(f"cannot export the coefficient {v!r} as a float (not finite, or beyond float's range)")
    return f.hex() + "f"


def _table(name: str, ctype: str, m: np.ndarray, fmt: str) -> str:
    fmt_one = _hex_double if fmt == "d" else _hex_float
    rows = ",\n".join("    {" + ", ".join(fmt_one(float(v)) for v in row) + "}" for row in m)
    return f"static const {ctype} {name}[{m.shape[0]}][{m.shape[1]}] = {{\n{rows}\n}};\n"


def _vector(name: str, ctype: str, v: np.ndarray, fmt: str) -> str:
    fmt_one = _hex_double if fmt == "d" else _hex_float
    return f"static const {ctype} {name}[{v.size}] = {{" + ", ".join(fmt_one(float(x)) for x in v) + "};\n"


def _step_function(pfx: str, P: str, suffix: str, ctype: str) -> str:
    """The step of one precision; the statements mirror RuntimeController.step."""
    return f"""
void {pfx}_init_{suffix}({pfx}_state_{suffix} *s)
{{
    int i;
    for (i = 0; i < {P}_N_STATES; ++i) {{
        s->x[i] = 0;
    }}
    for (i = 0; i < {P}_N_OUTPUTS; ++i) {{
        s->u[i] = 0;
        s->u_applied[i] = 0;
        s->saturated[i] = 0;
    }}
    {pfx}_window_{suffix}(s);
}}

static void {pfx}_window_{suffix}({pfx}_state_{suffix} *s)
{{
    int i;
    for (i = 0; i < {P}_N_OUTPUTS; ++i) {{
        const {ctype} lim = {pfx}_limit_{suffix}[i];
        const {ctype} lo = s->u_applied[i] - {pfx}_max_step_{suffix}[i];
        const {ctype} hi = s->u_applied[i] + {pfx}_max_step_{suffix}[i];
        s->lo[i] = (lo < -lim || lim != lim) ? -lim : lo;
        s->hi[i] = (hi > lim || lim != lim) ? lim : hi;
    }}
}}

int {pfx}_step_{suffix}({pfx}_state_{suffix} *s, const {ctype} e[{P}_N_INPUTS], {ctype} u_applied[{P}_N_OUTPUTS])
{{
    {ctype} z[{P}_N_STATES + {P}_N_INPUTS];
    {ctype} ux[{P}_N_OUTPUTS + {P}_N_STATES];
    int i, j;
    int limited = 0;
    /* a non-finite error (a failed sensor read) would make the state NaN for
       good, and a NaN converted to a drive's integer is undefined behaviour:
       refused, the state untouched, zero current out */
    for (j = 0; j < {P}_N_INPUTS; ++j) {{
        if (!isfinite(e[j])) {{
            for (i = 0; i < {P}_N_OUTPUTS; ++i) {{
                u_applied[i] = 0;
            }}
            return {P}_BAD_INPUT;
        }}
    }}
    for (j = 0; j < {P}_N_STATES; ++j) {{
        z[j] = s->x[j];
    }}
    for (j = 0; j < {P}_N_INPUTS; ++j) {{
        z[{P}_N_STATES + j] = e[j];
    }}
    /* [u; x+] = [[C, D], [A, B]] [x; e], each row summed left to right */
    for (i = 0; i < {P}_N_OUTPUTS + {P}_N_STATES; ++i) {{
        {ctype} acc = {pfx}_M_{suffix}[i][0] * z[0];
        for (j = 1; j < {P}_N_STATES + {P}_N_INPUTS; ++j) {{
            acc = acc + {pfx}_M_{suffix}[i][j] * z[j];
        }}
        ux[i] = acc;
    }}
    for (j = 0; j < {P}_N_STATES; ++j) {{
        s->x[j] = ux[{P}_N_OUTPUTS + j];
    }}
    /* clamp to the window of the last applied output; a NaN propagates */
    for (i = 0; i < {P}_N_OUTPUTS; ++i) {{
        const {ctype} v = ux[i];
        {ctype} a = (v >= s->lo[i] || v != v) ? v : s->lo[i];
        if (a > s->hi[i] || s->hi[i] != s->hi[i]) {{
            a = s->hi[i];
        }}
        s->u[i] = v;
        s->u_applied[i] = a;
        s->saturated[i] = (a != v);
        limited = limited || (a != v);
    }}
    /* anti-windup: x+ += H (u_applied - u), only when an output was limited */
    if (limited) {{
        {ctype} du[{P}_N_OUTPUTS];
        for (i = 0; i < {P}_N_OUTPUTS; ++i) {{
            du[i] = s->u_applied[i] - s->u[i];
        }}
        for (j = 0; j < {P}_N_STATES; ++j) {{
            {ctype} acc = {pfx}_H_{suffix}[j][0] * du[0];
            for (i = 1; i < {P}_N_OUTPUTS; ++i) {{
                acc = acc + {pfx}_H_{suffix}[j][i] * du[i];
            }}
            s->x[j] = s->x[j] + acc;
        }}
    }}
    {pfx}_window_{suffix}(s);
    for (i = 0; i < {P}_N_OUTPUTS; ++i) {{
        u_applied[i] = s->u_applied[i];
    }}
    return 0;
}}
"""


def _state_struct(pfx: str, P: str, suffix: str, ctype: str) -> str:
    return f"""typedef struct {{
    {ctype} x[{P}_N_STATES];          /* controller state */
    {ctype} u[{P}_N_OUTPUTS];         /* computed output of the last step, before the limits [A] */
    {ctype} u_applied[{P}_N_OUTPUTS]; /* applied output of the last step [A] */
    {ctype} lo[{P}_N_OUTPUTS];        /* clamp window of the next step [A] */
    {ctype} hi[{P}_N_OUTPUTS];
    int saturated[{P}_N_OUTPUTS];     /* 1 where the last step clamped or slew-limited */
}} {pfx}_state_{suffix};
"""


def export_c(
    controller: RuntimeController,
    prefix: str = "gimbal_ctrl",
    description: Sequence[str] = (),
) -> CExport:
    """C99 header, source and check program of ``controller`` (module docstring).

    Parameters
    ----------
    controller : the run-time controller (matrices, limits, anti-windup gain)
    prefix : C identifier prefix of every name and of the file names
    description : comment lines for the header (provenance: artifact, method,
        delay, figures)

    Returns
    -------
    CExport with ``<prefix>.h``, ``<prefix>.c`` and ``<prefix>_check.c``.

    Raises
    ------
    ExportError
        If ``prefix`` is not a C identifier of at most 31 characters, or a
        coefficient is not finite (a limit may be +inf: no limit).
    """
    if not _IDENTIFIER.fullmatch(prefix):
        raise ExportError(
            f"prefix {prefix!r} must be a C identifier: a letter, then letters, digits or '_', at most 31 characters"
        )
    pfx, P = prefix, prefix.upper()
    n, m_in, p = controller.n_states, controller.B.shape[1], controller.C.shape[0]
    M = np.block([[controller.C, controller.D], [controller.A, controller.B]])
    H = np.asarray(controller.H, dtype=float)
    for name, arr in (("[[C, D], [A, B]]", M), ("H", H)):
        if not np.all(np.isfinite(arr)):
            raise ExportError(f"cannot export the controller: {name} has non-finite coefficients")
    limit, max_step = np.asarray(controller.limit_A), np.asarray(controller.max_step_A)
    for name, arr in (("current limit", limit), ("slew step", max_step)):
        if np.any(np.isnan(arr)) or np.any(arr <= 0.0):
            raise ExportError(f"cannot export the controller: its {name} {arr.tolist()} must be > 0 (inf for none)")
    comment = "\n".join(f" * {line}" for line in description)
    header = f"""/*
 * {pfx}.h: discrete controller e [rad/s] -> current reference [A], u = K e, e = r - y.
 * Generated by gimbal-rig; do not edit: regenerate with `gimbal-rig export --c DIR`.
{comment + chr(10) if comment else ""} *
 * One step per gyro sample (every {P}_SAMPLE_TIME_S seconds):
 *   u = C x + D e;  u_applied = clamp(u) (|u| <= limit, |u - u_last| <= limit_slew T);
 *   x = A x + B e + H (u_applied - u)   (anti-windup, only when an output was limited).
 * The double step reproduces the Python step bit for bit if the compiler does not
 * fuse multiply-adds (ISO C modes of GCC/Clang do not; else -ffp-contract=off).
 * The state lives in a caller-owned struct; nothing is allocated.
 */
#ifndef {P}_H
#define {P}_H

#ifdef __cplusplus
extern "C" {{
#endif

#define {P}_N_STATES {n}
#define {P}_N_INPUTS {m_in}   /* rate errors of az, el [rad/s] */
#define {P}_N_OUTPUTS {p}  /* current references of az, el [A] */
#define {P}_SAMPLE_TIME_S {_hex_double(controller.sample_time_s)} /* {controller.sample_time_s:g} s */
#define {P}_BAD_INPUT 1  /* a step's return: an error was NaN or infinite */

{_state_struct(pfx, P, "d", "double")}
{_state_struct(pfx, P, "f", "float")}
/* Zero state and output history. */
void {pfx}_init_d({pfx}_state_d *s);
void {pfx}_init_f({pfx}_state_f *s);

/* One sample: e (rate errors) -> u_applied (limited current references); returns 0.
   An error that is NaN or infinite (a failed sensor read) is refused: the step
   returns {P}_BAD_INPUT, leaves the state as it was and writes 0 A into
   u_applied; stop the drive then, as a sensor fault. */
int {pfx}_step_d({pfx}_state_d *s, const double e[{P}_N_INPUTS], double u_applied[{P}_N_OUTPUTS]);
int {pfx}_step_f({pfx}_state_f *s, const float e[{P}_N_INPUTS], float u_applied[{P}_N_OUTPUTS]);

#ifdef __cplusplus
}}
#endif

#endif /* {P}_H */
"""
    tables = "".join(
        [
            "/* [[C, D], [A, B]]: rows u (outputs) then x+ (states); columns x then e */\n",
            _table(f"{pfx}_M_d", "double", M, "d"),
            _table(f"{pfx}_M_f", "float", M, "f"),
            "/* anti-windup gain H, states x outputs */\n",
            _table(f"{pfx}_H_d", "double", H, "d"),
            _table(f"{pfx}_H_f", "float", H, "f"),
            "/* per-output current limit [A] and slew step limit_slew T [A] */\n",
            _vector(f"{pfx}_limit_d", "double", limit, "d"),
            _vector(f"{pfx}_limit_f", "float", limit, "f"),
            _vector(f"{pfx}_max_step_d", "double", max_step, "d"),
            _vector(f"{pfx}_max_step_f", "float", max_step, "f"),
        ]
    )
    source = f"""/* {pfx}.c: generated by gimbal-rig with {pfx}.h; do not edit. */
#include <math.h>
#include "{pfx}.h"

{tables}
static void {pfx}_window_d({pfx}_state_d *s);
static void {pfx}_window_f({pfx}_state_f *s);
{_step_function(pfx, P, "d", "double")}{_step_function(pfx, P, "f", "float")}"""
    return CExport(f"{pfx}.h", header, f"{pfx}.c", source, f"{pfx}_check.c", _check_program(pfx, P))


def _check_program(pfx: str, P: str) -> str:
    """A host program that runs either step on a binary error sequence.

    ``<prog> d|f [REPEAT] < errors.bin > outputs.bin``: reads records of
    N_INPUTS doubles (the rate errors), writes per step u, u_applied, x and
    the saturated flags as doubles (a float result widened, exactly).
    With REPEAT > 1 it runs the sequence that many times and prints the CPU
    time per step to stderr instead of writing outputs.
    """
    return f"""/* {pfx}_check.c: runs {pfx}_step_d or _f on an error sequence (see below); generated by gimbal-rig. */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{pfx}.h"

#define MAX_STEPS 200000L
#define RECORD ({P}_N_OUTPUTS * 3 + {P}_N_STATES)

static double errors[MAX_STEPS][{P}_N_INPUTS];

static void put(double *out, long *k, double v)
{{
    out[(*k)++] = v;
}}

int main(int argc, char **argv)
{{
    /* usage: {pfx}_check d|f [REPEAT] < errors.bin > outputs.bin (REPEAT > 1: time only) */
    const int single = argc > 1 && argv[1][0] == 'f';
    const long repeat = argc > 2 ? atol(argv[2]) : 1;
    long n = 0, r, k, i;
    double out[RECORD];
    clock_t start;
    while (n < MAX_STEPS && fread(errors[n], sizeof(double), {P}_N_INPUTS, stdin) == {P}_N_INPUTS) {{
        ++n;
    }}
    start = clock();
    for (r = 0; r < (repeat > 1 ? repeat : 1); ++r) {{
        {pfx}_state_d sd;
        {pfx}_state_f sf;
        {pfx}_init_d(&sd);
        {pfx}_init_f(&sf);
        for (k = 0; k < n; ++k) {{
            long w = 0;
            if (single) {{
                float e[{P}_N_INPUTS], u[{P}_N_OUTPUTS];
                for (i = 0; i < {P}_N_INPUTS; ++i) e[i] = (float)errors[k][i];
                {pfx}_step_f(&sf, e, u);
                if (repeat > 1) continue;
                for (i = 0; i < {P}_N_OUTPUTS; ++i) put(out, &w, sf.u[i]);
                for (i = 0; i < {P}_N_OUTPUTS; ++i) put(out, &w, u[i]);
                for (i = 0; i < {P}_N_STATES; ++i) put(out, &w, sf.x[i]);
                for (i = 0; i < {P}_N_OUTPUTS; ++i) put(out, &w, sf.saturated[i]);
            }} else {{
                double u[{P}_N_OUTPUTS];
                {pfx}_step_d(&sd, errors[k], u);
                if (repeat > 1) continue;
                for (i = 0; i < {P}_N_OUTPUTS; ++i) put(out, &w, sd.u[i]);
                for (i = 0; i < {P}_N_OUTPUTS; ++i) put(out, &w, u[i]);
                for (i = 0; i < {P}_N_STATES; ++i) put(out, &w, sd.x[i]);
                for (i = 0; i < {P}_N_OUTPUTS; ++i) put(out, &w, sd.saturated[i]);
            }}
            if (fwrite(out, sizeof(double), RECORD, stdout) != RECORD) return 1;
        }}
    }}
    if (repeat > 1) {{
        fprintf(stderr, "%.6g ns per step\\n",
                1e9 * (double)(clock() - start) / CLOCKS_PER_SEC / ((double)n * (double)repeat));
    }}
    return 0;
}}
"""


#: Unit roundoff of IEEE binary32, the float step's arithmetic.
FLOAT_UNIT_ROUNDOFF = 2.0**-24


@dataclass(frozen=True)
class FloatErrorBound:
    """First-order bound of |u_applied(float step) - u_applied(double step)| on one sequence.

    Attributes
    ----------
    bound_A : the bound, A
    l1_gain : the largest l1 gain from a perturbation of all states to an
        output over the loop's modes (unlimited: (A, C); axes S held at a
        limit: (A - H S C, C)); a figure of how much the slow modes
        accumulate rounding
    local_state_A, local_output_A : the largest local rounding error of a
        state and of an output over the sequence
    """

    bound_A: float
    l1_gain: float
    local_state_A: float
    local_output_A: float


def _l1_gains(F: np.ndarray, C: np.ndarray, tol: float = 1e-13, max_terms: int = 2_000_000) -> np.ndarray:
    """G_ri = sum_t |(C F^t)_ri|: the gain from a bounded perturbation of state
    i to output r (F stable; ``inf`` otherwise)."""
    if np.max(np.abs(np.linalg.eigvals(F))) >= 1.0:
        return np.full(C.shape, math.inf)
    total = np.zeros(C.shape)
    G = C.copy()
    scale = np.abs(C).sum()
    for _ in range(max_terms):
        term = np.abs(G)
        total += term
        if term.sum() < tol * max(scale, 1e-300):
            break
        G = G @ F
    return total


def float_error_bound(controller: RuntimeController, errors_rad_s: np.ndarray) -> FloatErrorBound:
    """How far the float step may drift from the double step on ``errors_rad_s``.

    First-order rounding analysis. Per step, every row of ``[u; x+]`` is a
    sum of N = n + m products of float coefficients (each within u_f = 2^-24
    of the double one) and float operands; with the anti-windup term and the
    input's rounding, its local error is at most
    c · (sum_j |M_ij| |z_j| + [limited] (sum_l |H_il| |du_l| + |x+_i|)),
    c = gamma_{N+p+4} = (N+p+4) u_f / (1 - (N+p+4) u_f), evaluated on the
    double trajectory (Higham, *Accuracy and Stability of Numerical
    Algorithms*, §3.1). The state errors propagate through the loop's
    dynamics: A while nothing is limited, A - H S C while the axes S are held
    at a limit; their effect on the output is at most the l1 gain of that
    mode times the largest local state error, plus the local output error,
    plus the rounding of the clamp window (c · (|u_applied| + limit·T)).
    The clamp is non-expansive (|clip(a) - clip(b)| <= |a - b| for one
    window), so the bound holds for the applied output. Taking the largest
    gain over the modes is rigorous within one mode and an estimate across
    switches; the tests check it on sequences that switch. It is a worst
    case, every rounding aligned: the slow modes (poles near z = 1) sum them
    for hundreds of samples, so it lies two to three orders above what a
    float step really drifts (rounding errors of either sign cancel).

    Parameters
    ----------
    controller : the controller (its state is reset, and left after the sequence)
    errors_rad_s : (steps, inputs) rate errors
    """
    A, C, H = controller.A, controller.C, np.asarray(controller.H)
    n, p = controller.n_states, C.shape[0]
    m_in = controller.B.shape[1]
    M = np.abs(np.block([[C, controller.D], [A, controller.B]]))
    absH = np.abs(H)
    k = n + m_in + p + 4
    c = k * FLOAT_UNIT_ROUNDOFF / (1.0 - k * FLOAT_UNIT_ROUNDOFF)
    controller.reset()
    local_x = np.zeros(n)
    local_u = window = 0.0
    for e in np.asarray(errors_rad_s, dtype=float):
        z = np.r_[controller.x, e]
        scaled = M @ np.abs(z)
        ua = controller.step(e)
        lx = scaled[p:]
        if controller.saturated.any():
            lx = lx + absH @ np.abs(ua - controller.u) + np.abs(controller.x)
        np.maximum(local_x, lx, out=local_x)
        local_u = max(local_u, float(scaled[:p].max()))
        window = max(window, float(np.max(np.abs(ua) + np.minimum(controller.max_step_A, controller.limit_A))))
    gains = np.zeros((p, n))
    for mask in range(2**p):
        S = np.diag([float((mask >> i) & 1) for i in range(p)])
        np.maximum(gains, _l1_gains(A - H @ S @ C, C), out=gains)
    bound = c * float(np.max(gains @ local_x)) + c * local_u + c * window
    return FloatErrorBound(bound, float(gains.sum(axis=1).max()), c * float(local_x.max()), c * local_u)
