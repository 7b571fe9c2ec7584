"""Frequency-shaped LQG/LTR synthesis (paper §2, eq 1–10).

The output disturbance d is white noise shaped by the weight W_e
(eq 4, D^{1/2} = W_e with V = I, so that the LTR cost of eq 10 trades
sigma(W_e S_o) against sigma(T_o)). Augmenting the plant (A, B, C) with the
shaping filter (A_d, B_d, C_d, D_d) gives eq 6 (no measurement-noise filter,
A_v empty):

.. math::

    \\dot x_a = A_a x_a + B_a u + \\Gamma \\tilde d, \\qquad
    y = C_a x_a + D_d \\tilde d + \\Theta

with A_a = diag(A, A_d), B_a = [B; 0], C_a = [C, C_d], Gamma = [0; B_d].

Kalman filter. Because W_e is biproper (D_d = I/M_s), the same white noise
d~ drives the states and the measurement: process and measurement noise are
correlated with intensities W = Gamma Gamma^T, V_y = V + D_d D_d^T and cross
intensity N = Gamma D_d^T. The filter Riccati equation with cross term is

.. math::

    A_a P + P A_a^T - (P C_a^T + N) V_y^{-1} (P C_a^T + N)^T + W = 0,
    \\qquad L = (P C_a^T + N) V_y^{-1}.

(python-control's ``lqe`` has no cross term; ignoring it gives another
filter loop.) The target loop is the Kalman filter loop C_a Phi_a L.

Regulator. R = rho I and either Q = C_a^T C_a (``StateWeight.OUTPUT``, the
default: the cost is on the regulated output z of eq 6, which is what the LTR
limit of eq 10 assumes; it reproduces the paper's Figures 5, 6 and 8) or
Q = I (``StateWeight.IDENTITY``, as the paper's step 2 writes). Q = I weighs
the coordinates of whatever realization the plant has: with this one (the
factors of eq 11 in series) the states are large next to the output, so at
the paper's rho = 1e-3..1e-6 it gives almost no feedback (S_o ~ I, the NP
peak ~ 1/epsilon = 115) and recovers the loop only for far smaller rho.
K = R^{-1} B_a^T X.

Controller. The observer-based compensator from the rate error e = r - y to
the current reference u (sign convention u = K(s) e):

.. math::

    \\dot{\\hat x} = (A_a - B_a K - L C_a) \\hat x + L e, \\qquad u = K \\hat x

of order 10 + 4 = 14.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg as la

from controller.errors import DesignError


class StateWeight(enum.Enum):
    """Choice of Q in the LQ regulator cost."""

    OUTPUT = "output"  # Q = C_a^T C_a
    IDENTITY = "identity"  # Q = I


@dataclass(frozen=True)
class AugmentedPlant:
    """The augmented plant of eq 6 and its noise model."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Gamma: np.ndarray
    D_d: np.ndarray
    n_plant: int

    @property
    def n_states(self) -> int:
        return int(self.A.shape[0])


@dataclass(frozen=True)
class LqgLtrDesign:
    """Result of one synthesis.

    Attributes
    ----------
    controller : K(s), e [rad/s] -> u [A], 14 states
    kalman_loop : C_a Phi_a L, the target (Kalman filter) open loop
    kalman_gain : L
    regulator_gain : K
    rho : the regulator weight used
    """

    controller: ct.StateSpace
    kalman_loop: ct.StateSpace
    kalman_gain: np.ndarray
    regulator_gain: np.ndarray
    rho: float
    augmented: AugmentedPlant


def augment(plant: ct.StateSpace, shaping: ct.StateSpace) -> AugmentedPlant:
    """Plant augmented with the disturbance shaping filter, eq 6."""
    n, nd = plant.nstates, shaping.nstates
    m = plant.ninputs
    A = la.block_diag(plant.A, shaping.A)
    B = np.vstack([plant.B, np.zeros((nd, m))])
    C = np.hstack([plant.C, shaping.C])
    Gamma = np.vstack([np.zeros((n, shaping.ninputs)), shaping.B])
    return AugmentedPlant(A, B, C, Gamma, np.asarray(shaping.D), n)


def kalman_gain(aug: AugmentedPlant, measurement_intensity: float = 1.0) -> np.ndarray:
    """Kalman gain L with correlated process and measurement noise.

    Parameters
    ----------
    aug : the augmented plant of eq 6
    measurement_intensity : V, the intensity of Theta (V = v I); the paper
        takes V = I. Smaller V raises the filter-loop crossover.

    Raises
    ------
    DesignError
        If the filter Riccati equation has no stabilizing solution.
    """
    p = aug.C.shape[0]
    V_y = measurement_intensity * np.eye(p) + aug.D_d @ aug.D_d.T
    W = aug.Gamma @ aug.Gamma.T
    N = aug.Gamma @ aug.D_d.T
    try:
        P = la.solve_continuous_are(aug.A.T, aug.C.T, W, V_y, s=N)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"Kalman filter Riccati equation has no solution: {exc}") from exc
    return np.asarray((P @ aug.C.T + N) @ np.linalg.inv(V_y))


def regulator_gain(
    aug: AugmentedPlant, rho: float, state_weight: StateWeight = StateWeight.OUTPUT
) -> np.ndarray:
    """LQ state feedback K for R = rho I (step 2 of §2).

    Raises
    ------
    DesignError
        If rho <= 0 or the control Riccati equation has no solution.
    """
    if not rho > 0.0:
        raise DesignError(f"rho must be > 0, got {rho!r}")
    m = aug.B.shape[1]
    Q = aug.C.T @ aug.C if state_weight is StateWeight.OUTPUT else np.eye(aug.n_states)
    try:
        X = la.solve_continuous_are(aug.A, aug.B, Q, rho * np.eye(m))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"regulator Riccati equation (rho={rho:g}) has no solution: {exc}") from exc
    return np.asarray(aug.B.T @ X / rho)


def synthesize(
    plant: ct.StateSpace,
    shaping: ct.StateSpace,
    rho: float,
    measurement_intensity: float = 1.0,
    state_weight: StateWeight = StateWeight.OUTPUT,
) -> LqgLtrDesign:
    """Frequency-shaped LQG/LTR controller for ``plant`` (eq 4–10).

    Parameters
    ----------
    plant : nominal plant, current [A] -> rate [rad/s] (eq 16)
    shaping : the disturbance shaping filter W_e (eq 19, design 1 or 2)
    rho : regulator weight, R = rho I
    measurement_intensity : V (paper: 1)
    state_weight : Q = C_a^T C_a or Q = I

    Returns
    -------
    LqgLtrDesign
    """
    return sweep_rho(plant, shaping, [rho], measurement_intensity, state_weight)[0]


def sweep_rho(
    plant: ct.StateSpace,
    shaping: ct.StateSpace,
    rhos: Sequence[float],
    measurement_intensity: float = 1.0,
    state_weight: StateWeight = StateWeight.OUTPUT,
) -> list[LqgLtrDesign]:
    """One design per rho (the recovery sweep of Figures 5 and 6).

    The Kalman filter does not depend on rho and is computed once.
    """
    aug = augment(plant, shaping)
    L = kalman_gain(aug, measurement_intensity)
    p, m = aug.C.shape[0], aug.B.shape[1]
    kalman_loop = ct.ss(aug.A, L, aug.C, np.zeros((p, p)))
    designs = []
    for rho in rhos:
        K = regulator_gain(aug, rho, state_weight)
        c = ct.ss(aug.A - aug.B @ K - L @ aug.C, L, K, np.zeros((m, p)))
        c.input_labels = ["e_az_rad_s", "e_el_rad_s"]
        c.output_labels = ["i_az_A", "i_el_A"]
        designs.append(LqgLtrDesign(c, kalman_loop, L, K, float(rho), aug))
    return designs
