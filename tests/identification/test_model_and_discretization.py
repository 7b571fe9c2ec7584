"""The models of the EKF and their exact discretization over a sample.

Independent checks: the Jacobians against finite differences, the delay
blocks against python-control's transfer functions of eq 11 and eq 12, the
closed-form exponential against ``scipy.linalg.expm``, Q_d against a
Gauss-Legendre quadrature of its integral (the filter's exact step against
RK4 is in test_ekf.py).
"""

from __future__ import annotations

import itertools

import control as ct
import numpy as np
import pytest
import scipy.linalg

from controller.plant import first_order_delay_tf, pade2_tf
from identification.discretization import (
    CascadeExponential,
    ProcessNoise,
    _assemble,
    cascade_blocks,
)
from identification.errors import IdentificationError
from identification.model import (
    AxisModel,
    DelayModel,
    ModelStructure,
    Parameterization,
    StateLayout,
    continuous_jacobian,
    continuous_state_derivative,
    physical_parameters,
    split_delay,
)

T_S = 5e-4
MODEL = AxisModel()
STRUCTURES = [ModelStructure(d, c) for d in DelayModel for c in (False, True)]


def dynamic_intensity(structure: ModelStructure) -> np.ndarray:
    """Q_c of [x1, x2, x3, <delay states>] (the filter's defaults)."""
    return np.array([1e-6, 1e-6, 1e-6] + [1e-8] * StateLayout.of(structure).n_delay)


def state_for(structure: ModelStructure, parameterization: Parameterization) -> np.ndarray:
    lay = StateLayout.of(structure)
    x = np.zeros(lay.n_states)
    x[: lay.n_dynamic] = np.linspace(0.3, -0.2, lay.n_dynamic)
    x[1] = -20.0
    x[2] = 1.5e-3  # inside the Coulomb smoothing, where its derivative is steep
    J, B, Fc = 0.2, 1.0, 0.15
    theta = [1 / J, B / J, Fc / J] if parameterization is Parameterization.INVERSE else [J, B, Fc]
    x[lay.parameters] = theta[: lay.n_states - lay.n_dynamic]
    return x


@pytest.mark.parametrize(("structure", "parameterization"), list(itertools.product(STRUCTURES, Parameterization)))
def test_the_jacobian_matches_finite_differences(structure: ModelStructure, parameterization: Parameterization) -> None:
    x = state_for(structure, parameterization)
    u = 0.37
    F = continuous_jacobian(x, u, MODEL, structure, parameterization)
    num = np.empty_like(F)
    for j in range(x.size):
        dx = np.zeros(x.size)
        dx[j] = 1e-7 * max(1e-3, abs(x[j]))
        fp = continuous_state_derivative(x + dx, u, MODEL, structure, parameterization)
        fm = continuous_state_derivative(x - dx, u, MODEL, structure, parameterization)
        num[:, j] = (fp - fm) / (2 * dx[j])
    np.testing.assert_allclose(F, num, rtol=1e-5, atol=1e-6 * np.abs(F).max())


def test_both_coordinates_give_the_same_motor() -> None:
    structure = ModelStructure(DelayModel.PADE2, coulomb=True)
    f_phys = continuous_state_derivative(state_for(structure, Parameterization.PHYSICAL), 0.2, MODEL, structure, Parameterization.PHYSICAL)
    f_inv = continuous_state_derivative(state_for(structure, Parameterization.INVERSE), 0.2, MODEL, structure, Parameterization.INVERSE)
    np.testing.assert_allclose(f_phys, f_inv, rtol=1e-13)
    # omega' = (K i - B w - F_c tanh(w / eps)) / J, i = u - z2
    x = state_for(structure, Parameterization.PHYSICAL)
    i = 0.2 - x[4]
    expected = (MODEL.gain_Nm_per_A * i - 1.0 * x[2] - 0.15 * np.tanh(x[2] / 2e-3)) / 0.2
    assert f_phys[2] == pytest.approx(expected, rel=1e-13)


def test_physical_parameters_and_their_jacobian() -> None:
    theta = np.array([1 / 0.2, 1.0 / 0.2, 0.15 / 0.2])
    values, G = physical_parameters(theta, Parameterization.INVERSE)
    np.testing.assert_allclose(values, [0.2, 1.0, 0.15], rtol=1e-14)
    num = np.empty((3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = 1e-7 * theta[j]
        num[:, j] = (physical_parameters(theta + d, Parameterization.INVERSE)[0] - physical_parameters(theta - d, Parameterization.INVERSE)[0]) / (2 * d[j])
    np.testing.assert_allclose(G, num, rtol=1e-7)
    # rows of samples at once
    many, Gs = physical_parameters(np.vstack([theta, 2 * theta]), Parameterization.INVERSE)
    np.testing.assert_allclose(many[1], [0.1, 1.0, 0.15], rtol=1e-14)
    assert Gs.shape == (2, 3, 3)
    same, eye = physical_parameters(theta, Parameterization.PHYSICAL)
    np.testing.assert_array_equal(same, theta)
    np.testing.assert_array_equal(eye, np.eye(3))


@pytest.mark.parametrize(("delay", "reference"), [(DelayModel.LAG, first_order_delay_tf), (DelayModel.PADE2, pade2_tf)])
def test_the_delay_blocks_are_eq_12_and_eq_11(delay: DelayModel, reference: object) -> None:
    # from u to the motor current i: the delay block's realization against python-control's tf
    b = cascade_blocks(MODEL, ModelStructure(delay))
    q = b.U.shape[0] - 2
    A = b.U[:q, :q]
    B = b.U[:q, q : q + 1]
    C = b.r0[None, :q] / MODEL.gain_Nm_per_A
    D = np.array([[b.r0[q] / MODEL.gain_Nm_per_A]])
    w = 2 * np.pi * np.array([0.5, 4.0, 40.0, 400.0])
    ours = ct.frequency_response(ct.ss(A, B, C, D), w).complex.ravel()
    theirs = ct.frequency_response(reference(MODEL.gyro_delay_s), w).complex.ravel()  # type: ignore[operator]
    np.testing.assert_allclose(ours, theirs, rtol=1e-12)


def test_split_delay() -> None:
    assert split_delay(4.5e-3, 5e-4) == (9, 0.0)  # 9.000000000000002 snaps
    m, f = split_delay(4.3e-3, 5e-4)
    assert m == 8 and f == pytest.approx(0.6)
    assert split_delay(1e-4, 5e-4) == (0, pytest.approx(0.2))


@pytest.mark.parametrize("delay", list(DelayModel))
def test_the_closed_form_exponential_is_scipys(delay: DelayModel) -> None:
    blocks = cascade_blocks(MODEL, ModelStructure(delay))
    exp = CascadeExponential(blocks, (T_S,))
    lag_pole = -1 / MODEL.gyro_delay_s
    # a: the paper's -B/J, at and next to the lag's pole, near 0, a Coulomb spike, unstable
    for a, inv_J, h in itertools.product(
        [-6.62, lag_pole, lag_pole + 1e-7, lag_pole + 1e-2, -1e-9, 0.0, -1180.0, -5000.0, 3.0],
        [1 / 0.1736, 10.0, 1 / 0.017],
        [T_S, 0.37 * T_S],
    ):
        ours = exp(a, inv_J, h)
        ref = scipy.linalg.expm(_assemble(blocks, a, inv_J) * h)
        scale = np.abs(ref).max()
        np.testing.assert_allclose(ours, ref, rtol=1e-11, atol=1e-13 * scale, err_msg=f"a={a}, 1/J={inv_J}, h={h}")


def test_a_delay_block_sharing_an_eigenvalue_with_the_gyro_is_refused() -> None:
    b = cascade_blocks(MODEL, ModelStructure(DelayModel.LAG))
    mu = np.linalg.eigvals(b.Ag)[0]
    b.U[0, 0] = mu.real  # a real pole cannot equal the gyro's complex one; put the gyro on the real axis
    b.Ag[:] = [[mu.real, 0.0], [0.0, -3000.0]]
    b.bg[:] = [1e3, 1e3]  # both gyro modes driven by omega (an uncoupled mode has no path)
    with pytest.raises(IdentificationError, match="share an eigenvalue"):
        CascadeExponential(b, (T_S,))


@pytest.mark.parametrize("structure", STRUCTURES)
def test_the_process_noise_is_the_integral(structure: ModelStructure) -> None:
    lay = StateLayout.of(structure)
    blocks = cascade_blocks(MODEL, structure)
    p = lay.n_states - lay.n_dynamic
    q = np.concatenate([dynamic_intensity(structure), [0.3, 0.02, 0.05][:p]])
    noise = ProcessNoise(blocks, lay, np.diag(q), T_S, 1e-9)
    a, inv_J = -6.6, 5.76
    g = np.array([0.4, -0.2, 0.1])[:p]
    Qd = noise.covariance(a, inv_J, g).copy()
    # Phi(s) of the linearized model: [[E, gamma g^T], [0, I]]; 40-point Gauss-Legendre
    M = _assemble(blocks, a, inv_J)
    m, n = lay.n_dynamic, lay.n_states

    def phi(s: float) -> np.ndarray:
        E = scipy.linalg.expm(M * s)
        out = np.eye(n)
        out[:m, :m] = E[:m, :m]
        out[:m, m:] = np.outer(E[:m, -1], g)
        return out

    nodes, weights = np.polynomial.legendre.leggauss(40)
    ref = sum(w * T_S / 2 * phi(T_S * (s + 1) / 2) @ np.diag(q) @ phi(T_S * (s + 1) / 2).T for s, w in zip(nodes, weights, strict=True))
    np.testing.assert_allclose(Qd, ref, rtol=1e-8, atol=1e-14 * np.abs(ref).max())


def test_the_process_noise_is_recomputed_only_when_the_linearization_moves() -> None:
    structure = ModelStructure()
    lay = StateLayout.of(structure)
    blocks = cascade_blocks(MODEL, structure)
    q = np.diag(np.concatenate([dynamic_intensity(structure), [0.0, 0.0]]))
    noise = ProcessNoise(blocks, lay, q, T_S, 1e-3)
    g = np.zeros(2)
    noise.covariance(-6.6, 5.76, g)
    noise.covariance(-6.6 * (1 + 1e-3), 5.76, g)  # h |da| = 3e-6
    assert noise.refreshes == 1
    noise.covariance(-6.6 - 2.5, 5.76, g)  # h |da| = 1.25e-3
    assert noise.refreshes == 2
