r"""Exact discretization of the linearized axis model over one sample.

The EKF's time update needs, for the model linearized at the start of the
sample and the input held over it, the transition matrix and the response to
the held inputs (for the mean) and the process-noise covariance (for P).

The structure (:mod:`identification.model`): with the parameters held, the
dynamic states form a cascade

.. math::

    \underbrace{\dot\xi = U \xi}_{\text{delay block, inputs}}
    \;\longrightarrow\;
    \underbrace{\dot\omega = a\,\omega + \tfrac{1}{J}\, r_0^T \xi}_{\text{motor}}
    \;\longrightarrow\;
    \underbrace{\dot g = A_g g + b_g \omega}_{\text{gyro}}

where :math:`\xi` holds the delay states and the held inputs (current
reference u, or the delayed current, and a torque input :math:`\tau`, both
with zero dynamics), :math:`r_0` the constant torque row (K_a K_t for the
current, 1 for the torque) and only the two scalars :math:`a` and
:math:`1/J` depend on the estimate. :math:`U`, :math:`A_g`, :math:`b_g`,
:math:`r_0` are parameter-free: they are diagonalized once,
:math:`U = V_u \Lambda_u V_u^{-1}`, :math:`A_g = V_g \Lambda_g V_g^{-1}`
(eigenvalues :math:`\lambda_p`, :math:`\mu_q`). In those coordinates the
exponential of the block upper-triangular generator
:math:`M = [[A_g, b_g, 0], [0, a, r_0^T/J], [0, 0, U]]` is a sum over paths of
products of couplings and divided differences of :math:`z \mapsto e^{z h}`
at the eigenvalues along the path (Opitz' formula):

.. math::

    e^{M h}: \quad
    (\omega \leftarrow p) = \tfrac{1}{J} \rho_p\, e[a, \lambda_p], \quad
    (q \leftarrow \omega) = \beta_q\, e[\mu_q, a], \quad
    (q \leftarrow p) = \tfrac{1}{J} \beta_q \rho_p\, e[\mu_q, a, \lambda_p],

with :math:`e[x, y] = e^{y h}\,\mathrm{expm1}((x - y) h)/(x - y)` (stable
when a approaches an eigenvalue of the delay block, e.g. the lag's
:math:`-1/d`, or 0) and :math:`e[\mu, a, \lambda] = (e[\mu, a] - e[a,
\lambda])/(\mu - \lambda)`, whose denominator is a fixed, well-separated pair
of eigenvalues of the gyro and of the delay block. A sample then costs a
handful of scalar exponentials and three small products instead of a matrix
exponential (:class:`CascadeExponential`; the tests compare it with
``scipy.linalg.expm``).

The process noise :math:`Q_d = \int_0^h e^{F s} Q_c e^{F^T s} ds` is
computed by Van Loan's method (filterpy's ``van_loan_discretization``) and
depends on the estimate only through :math:`a` and :math:`1/J` (the parameter
columns factor out, see :meth:`ProcessNoise.covariance`); it is recomputed
when those have moved by more than a tolerance since the last time
(:class:`ProcessNoise`), which after convergence is never.

Pure math: no I/O, no threads, no clocks.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import scipy.linalg
from filterpy.common import van_loan_discretization

from identification.errors import IdentificationError
from identification.model import AxisModel, DelayModel, ModelStructure, StateLayout

__all__ = ["CascadeBlocks", "CascadeExponential", "ProcessNoise", "cascade_blocks"]


class CascadeBlocks:
    """The parameter-free blocks of the cascade for one model.

    Attributes
    ----------
    U : the delay block with its held inputs, shape (nu, nu); the last two
        entries of xi are the current input (u or the delayed current) and
        the torque input tau, both with zero dynamics
    r0 : the torque row, shape (nu,): J d(omega)/dt = a J omega + r0 . xi
    Ag, bg : the gyro block, d/dt [x1, x2] = Ag [x1, x2] + bg omega
    """

    def __init__(self, U: np.ndarray, r0: np.ndarray, Ag: np.ndarray, bg: np.ndarray) -> None:
        self.U = U
        self.r0 = r0
        self.Ag = Ag
        self.bg = bg

    @property
    def size(self) -> int:
        """Order of the augmented generator: 3 + nu (gyro, motor, delay block and inputs)."""
        return 3 + self.U.shape[0]


def cascade_blocks(model: AxisModel, structure: ModelStructure) -> CascadeBlocks:
    """The blocks of :class:`CascadeBlocks` for a model (see :mod:`identification.model`)."""
    wg, xi = model.gyro_natural_frequency_rad_s, model.gyro_damping
    K, d = model.gain_Nm_per_A, model.gyro_delay_s
    Ag = np.array([[0.0, 1.0], [-wg * wg, -2.0 * xi * wg]])
    bg = np.array([0.0, wg * wg])
    if structure.delay is DelayModel.LAG:  # xi = [x4, u, tau]
        U = np.array([[-1.0 / d, 1.0 / d, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        r0 = np.array([K, 0.0, 1.0])
    elif structure.delay is DelayModel.PADE2:  # xi = [z1, z2, u, tau]
        U = np.zeros((4, 4))
        U[0, 1] = 1.0 / d
        U[1, :3] = [-12.0 / d, -6.0 / d, 12.0 / d]
        r0 = np.array([0.0, -K, K, 1.0])
    else:  # xi = [i, tau]: the delayed current is the input
        U = np.zeros((2, 2))
        r0 = np.array([K, 1.0])
    return CascadeBlocks(U, r0, Ag, bg)


def _assemble(blocks: CascadeBlocks, a: float, inv_J: float) -> np.ndarray:
    """The generator M of the module docstring (for tests and the reference)."""
    n = blocks.size
    M = np.zeros((n, n))
    M[:2, :2] = blocks.Ag
    M[:2, 2] = blocks.bg
    M[2, 2] = a
    M[2, 3:] = inv_J * blocks.r0
    M[3:, 3:] = blocks.U
    return M


def _cexpm1(w: complex) -> complex:
    """e^w - 1 without cancellation for small |w| (real part: expm1 and sin^2)."""
    ex = math.exp(w.real)
    s = math.sin(0.5 * w.imag)
    return complex(math.expm1(w.real) - 2.0 * ex * s * s, ex * math.sin(w.imag))


def _phi(z: complex, h: float) -> complex:
    """(e^{z h} - 1) / z, with its limit h at z = 0."""
    w = z * h
    if abs(w) < 1e-8:
        return h * (1.0 + 0.5 * w)
    return _cexpm1(w) / z


_Key = tuple[float, float]
_Path = tuple[str, tuple[_Key, ...]]  # kind and the eigenvalues along the path


def _key(z: complex) -> _Key:
    # eigenvalues that agree to 1e-12 of their scale are one divided difference
    scale = max(abs(z), 1.0)
    return (round(z.real / scale, 12) * scale, round(z.imag / scale, 12) * scale)


class CascadeExponential:
    r"""e^{M h} of the cascade generator, in closed form (module docstring).

    The a-dependent entries are :math:`\mathrm{Re} \sum_k d_k C_k` over the
    paths k (gyro <- hub; hub <- delay mode; gyro <- hub <- delay mode),
    :math:`d_k` the path's divided difference and :math:`C_k` a constant
    matrix. Paths through equal eigenvalues are merged, and a path through
    complex eigenvalues with its conjugate (their terms are
    :math:`d C + \bar d C'`, i.e. :math:`\mathrm{Re}\, d (C + \bar C')`), so a
    sample evaluates a few scalar divided differences and one real product.

    Parameters
    ----------
    blocks : the parameter-free blocks
    durations_s : the step lengths h it will be asked for (their constant
        blocks are computed once; others on first use)

    Raises
    ------
    IdentificationError
        If the delay block is not diagonalizable or shares (nearly) an
        eigenvalue with the gyro block (the closed form needs them apart).
    """

    def __init__(self, blocks: CascadeBlocks, durations_s: tuple[float, ...]) -> None:
        self.blocks = blocks
        n = self._n = blocks.size
        lam, Vu = np.linalg.eig(blocks.U)
        if np.linalg.cond(Vu) > 1e8:
            raise IdentificationError("the delay block of the model is not diagonalizable")
        Vu_inv = np.linalg.inv(Vu)
        mu, Vg = np.linalg.eig(blocks.Ag)
        beta = np.linalg.solve(Vg, blocks.bg.astype(complex))
        rho = blocks.r0 @ Vu
        # paths: "gh" gyro <- hub, "hu" hub <- delay mode (times 1/J),
        # "ghu" gyro <- hub <- delay mode (times 1/J); equal eigenvalues merge
        paths: dict[_Path, np.ndarray] = {}

        def add(path: _Path, C: np.ndarray) -> None:
            paths[path] = paths[path] + C if path in paths else C

        for q in range(mu.size):
            C = np.zeros((n, n), complex)
            C[:2, 2] = Vg[:, q] * beta[q]
            add(("gh", (_key(mu[q]),)), C)
            for p in range(lam.size):
                C = np.zeros((n, n), complex)
                C[:2, 3:] = np.outer(Vg[:, q] * beta[q] * rho[p], Vu_inv[p])
                add(("ghu", (_key(mu[q]), _key(lam[p]))), C)
        for p in range(lam.size):
            C = np.zeros((n, n), complex)
            C[2, 3:] = rho[p] * Vu_inv[p]
            add(("hu", (_key(lam[p]),)), C)
        # fold each path with its conjugate: d C + conj(d) C' = Re d (C + conj C')
        folded: list[tuple[_Path, np.ndarray]] = []
        done: set[_Path] = set()
        for path, C in paths.items():
            if path in done:
                continue
            conj: _Path = (path[0], tuple((k[0], -k[1]) for k in path[1]))
            done.add(path)
            if conj != path and conj in paths:
                C = C + np.conj(paths[conj])
                done.add(conj)
            if np.max(np.abs(C)) > 0.0:
                folded.append((path, C))
        value = {_key(v): complex(v) for v in (*mu, *lam)}
        mus = sorted({path[1][0] for path, _ in folded if path[0] != "hu"})
        lams = sorted({path[1][-1] for path, _ in folded if path[0] != "gh"})
        self._mu = [value[k] for k in mus]
        self._lam = [value[k] for k in lams]
        # per path: (kind 0 gh / 1 hu / 2 ghu, index into _mu, index into _lam, 1/(mu - lambda))
        self._paths: list[tuple[int, int, int, complex]] = []
        rows_real: list[np.ndarray] = []
        rows_imag: list[np.ndarray] = []
        for path, C in folded:
            kind = ("gh", "hu", "ghu").index(path[0])
            iq = mus.index(path[1][0]) if kind != 1 else -1
            ip = lams.index(path[1][-1]) if kind != 0 else -1
            inv_gap = 0j
            if kind == 2:
                gap = self._mu[iq] - self._lam[ip]
                if abs(gap) * max(durations_s) < 1e-3:
                    raise IdentificationError(
                        "the gyro and delay blocks share an eigenvalue; the closed form does not apply"
                    )
                inv_gap = 1.0 / gap
            self._paths.append((kind, iq, ip, inv_gap))
            rows_real.append(C.real.ravel())
            rows_imag.append(-C.imag.ravel())
        # [Re d_k ..., Im d_k ...] @ basis = the a-dependent entries (hub diagonal aside)
        self._basis = np.ascontiguousarray(np.vstack(rows_real + rows_imag))
        self._coef = np.zeros(2 * len(self._paths))
        self._const: dict[float, tuple[np.ndarray, list[complex]]] = {}
        for h in durations_s:
            self._constants(h)

    def _constants(self, h: float) -> tuple[np.ndarray, list[complex]]:
        c = self._const.get(h)
        if c is None:
            n = self._n
            E0 = np.zeros((n, n))
            E0[:2, :2] = scipy.linalg.expm(self.blocks.Ag * h)
            E0[3:, 3:] = scipy.linalg.expm(self.blocks.U * h)
            c = (E0, [complex(np.exp(lam * h)) for lam in self._lam])
            self._const[h] = c
        return c

    def __call__(self, a: float, inv_J: float, h: float, out: np.ndarray | None = None) -> np.ndarray:
        """e^{M h} for the motor's a and 1/J, shape (3 + nu, 3 + nu).

        Parameters
        ----------
        a : d(omega')/d(omega), real (any value; < 0 for a damped motor)
        inv_J : 1/J
        h : the step (the constant blocks of a new h are computed on first use)
        out : a C-contiguous array of that shape to write into
        """
        E0, exp_lam = self._constants(h)
        ea = math.exp(a * h)
        # e[mu, a]: a is real and the gyro's mu complex, |(mu - a) h| >= |Im mu| h (0.49 for
        # the paper's gyro): e^w - 1 without expm1 loses no digit worth having
        e_mu = [ea * (cmath.exp((mu - a) * h) - 1.0) / (mu - a) for mu in self._mu]
        # e[a, lambda]: a real lambda (the lag's -1/d, 0) is where a can come close
        e_lam: list[complex] = []
        for lam, el in zip(self._lam, exp_lam, strict=True):
            if lam.imag == 0.0:
                z = a - lam.real
                w = z * h
                e_lam.append(el * (math.expm1(w) / z if abs(w) > 1e-8 else h * (1.0 + 0.5 * w)))
            else:
                e_lam.append(el * _phi(a - lam, h))
        coef = self._coef
        k = len(self._paths)
        for i, (kind, iq, ip, inv_gap) in enumerate(self._paths):
            if kind == 0:
                d = e_mu[iq]
            elif kind == 1:
                d = inv_J * e_lam[ip]
            else:  # e[mu, a, lambda] = (e[mu, a] - e[a, lambda]) / (mu - lambda)
                d = inv_J * (e_mu[iq] - e_lam[ip]) * inv_gap
            coef[i] = d.real
            coef[k + i] = d.imag
        n = self._n
        if out is None:
            out = np.empty((n, n))
        np.dot(coef, self._basis, out=out.reshape(n * n))
        out += E0
        out[2, 2] = ea
        return out


class ProcessNoise:
    r"""Q_d of the linearized model over one sample, by Van Loan's method, refreshed on demand.

    With the parameters' columns of the linearized model
    :math:`F_{s\theta} = e_\omega\, g^T / J` (they enter only through the
    motor's row, as a torque :math:`g^T \delta\theta`), the transition is
    :math:`\Phi = [[E, \gamma g^T], [0, I]]`, :math:`\gamma` the response of
    the dynamic states to a unit torque held over the sample, and

    .. math::

        Q_d = \begin{bmatrix}
            Q_{ss} + (g^T Q_\theta g)\,\Gamma_2 & \Gamma_1 (Q_\theta g)^T \\
            (Q_\theta g) \Gamma_1^T & Q_\theta h
        \end{bmatrix}, \quad
        Q_{ss} = \int_0^h E Q_s E^T, \;
        \Gamma_1 = \int_0^h \gamma, \;
        \Gamma_2 = \int_0^h \gamma \gamma^T,

    where :math:`Q_s`, :math:`Q_\theta` are the intensities of the dynamic
    states and of the parameters. :math:`Q_{ss}`, :math:`\Gamma_1`,
    :math:`\Gamma_2` depend on a and 1/J only, through the motor's row of the
    generator; they are recomputed when that row has moved, since the last
    computation, by more than ``tolerance`` in
    :math:`h\,(|\Delta a| + |\Delta(1/J)|\, \|r_0\|_\infty)`, a first-order
    bound of the relative change of the exponential (so Q_d is exact to about
    that). The gyro's derivative state is scaled by :math:`1/w_g` inside the
    computation: unscaled, :math:`w_g^2 h` would make the matrix exponential
    square many times over.

    Parameters
    ----------
    blocks : the cascade
    layout : the state layout
    intensity : Q_c, diagonal n x n
    h : the sample period
    tolerance : see above
    """

    def __init__(
        self, blocks: CascadeBlocks, layout: StateLayout, intensity: np.ndarray, h: float, tolerance: float
    ) -> None:
        self._blocks = blocks
        self._w_g = math.sqrt(-float(blocks.Ag[1, 0]))
        self._r0 = float(np.max(np.abs(blocks.r0)))
        self._m = layout.n_dynamic
        self._n = layout.n_states
        self._h = h
        self._tol = tolerance
        q = np.diag(intensity)
        self._Qs = np.diag(q[: self._m])
        self._q_theta = q[self._m :]
        self._parameter_noise = bool(np.any(self._q_theta > 0.0))
        self._a = math.nan
        self._inv_J = math.nan
        self._Qss = np.zeros((self._m, self._m))
        self._G1 = np.zeros(self._m)
        self._G2 = np.zeros((self._m, self._m))
        self.refreshes = 0
        self._out = np.zeros((self._n, self._n))
        self._out[self._m :, self._m :] = np.diag(self._q_theta * h)

    def _dynamic_generator(self, a: float, inv_J: float) -> np.ndarray:
        # the dynamic states plus the torque input tau (the last column of M)
        M = _assemble(self._blocks, a, inv_J)
        m = self._m
        keep = [*range(m), M.shape[0] - 1]
        return M[np.ix_(keep, keep)]

    def _refresh(self, a: float, inv_J: float) -> None:
        m, h = self._m, self._h
        A = self._dynamic_generator(a, inv_J)
        # x2 = w_g x2': the scaled generator has entries of the order of w_g, not w_g^2
        scale = np.ones(m + 1)
        scale[1] = self._w_g
        A = A * scale[None, :] / scale[:, None]
        G = np.zeros((m + 1, m))
        G[:m, :m] = np.diag(np.sqrt(np.diag(self._Qs)) / scale[:m])
        _, Q = van_loan_discretization(A, G, h)
        Q = Q[:m, :m] * np.outer(scale[:m], scale[:m])
        self._Qss = 0.5 * (Q + Q.T)
        if self._parameter_noise:
            g = np.zeros((m + 1, 1))
            g[m, 0] = 1.0
            # e^{A s} e_tau = [gamma(s); 1]: the integral is [[Gamma_2, Gamma_1], [Gamma_1^T, h]]
            _, Qg = van_loan_discretization(A, g, h)
            Qg = Qg * np.outer(scale, scale)
            self._G2 = 0.5 * (Qg[:m, :m] + Qg[:m, :m].T)
            self._G1 = Qg[:m, m]
        self._a, self._inv_J = a, inv_J
        self.refreshes += 1

    def covariance(self, a: float, inv_J: float, g: np.ndarray) -> np.ndarray:
        """Q_d for the linearization (a, 1/J) and the parameters' torque sensitivities g.

        The returned array is reused by the next call.
        """
        if not (abs(a - self._a) + abs(inv_J - self._inv_J) * self._r0) * self._h <= self._tol:
            self._refresh(a, inv_J)
        out = self._out
        m = self._m
        if self._parameter_noise:
            qg = self._q_theta * g
            out[:m, :m] = self._Qss + float(g @ qg) * self._G2
            cross = np.outer(self._G1, qg)
            out[:m, m:] = cross
            out[m:, :m] = cross.T
        else:
            out[:m, :m] = self._Qss
        return out
