"""Frequency-shaped LQG/LTR synthesis in discrete time (eq 4–10 on the sampled plant).

The same problem as :mod:`controller.lqg_ltr`, posed on the plant the
controller really drives: the zero-order-hold plant with its computation
delay (:func:`controller.sampled_data.held_plant`), augmented with the
Tustin-discretized shaping filter W_e (eq 6 in discrete time):

.. math::

    x_{k+1} = A_a x_k + B_a u_k + \\Gamma \\tilde d_k, \\qquad
    y_k = C_a x_k + D_d \\tilde d_k + \\theta_k

with d~ and theta unit-variance and v-variance white sequences. Their
spectral densities relate as the continuous intensities do (1 : V), so the
filter trades the shaped disturbance against measurement noise as in §2.

Kalman filter with correlated noise (W = Gamma Gamma^T, V_y = v I + D_d D_d^T,
N = Gamma D_d^T): P solves the filter DARE

.. math::

    P = A_a P A_a^T + W - (A_a P C_a^T + N)(C_a P C_a^T + V_y)^{-1}(A_a P C_a^T + N)^T,

the predictor gain is L = (A_a P C_a^T + N) R_e^{-1} and the filter gain
M = P C_a^T R_e^{-1}, R_e = C_a P C_a^T + V_y.

Regulator: R = rho I, Q = C_a^T C_a (or I), X from the control DARE and
K = (R + B_a^T X B_a)^{-1} B_a^T X A_a.

Controller. The current estimator x^_{k|k} = x^_k + M (y_k - C_a x^_k) and
u_k = -K x^_{k|k}: the command uses the sample it is computed from, and the
computation delay is in the plant model, so this is causal. With e = -y and
xi = -x^ (the sign convention u = K(z) e of the continuous design):

.. math::

    \\xi_{k+1} = (A_a - L C_a - B_a K (I - M C_a)) \\xi_k + (L - B_a K M) e_k,
    \\qquad u_k = K (I - M C_a) \\xi_k + K M e_k.

The order is that of the augmented plant: 10 + 4 + 2 (m + [f > 0]).
"""

from __future__ import annotations

import control as ct
import numpy as np
import scipy.linalg as la

from controller.errors import DesignError
from controller.lqg_ltr import AugmentedPlant, LqgLtrDesign, StateWeight, augment


def discrete_kalman_gains(aug: AugmentedPlant, measurement_intensity: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Predictor gain L and filter gain M of the discrete Kalman filter (module docstring).

    Raises
    ------
    DesignError
        If the filter DARE has no stabilizing solution.
    """
    p = aug.C.shape[0]
    V_y = measurement_intensity * np.eye(p) + aug.D_d @ aug.D_d.T
    W = aug.Gamma @ aug.Gamma.T
    N = aug.Gamma @ aug.D_d.T
    try:
        P = la.solve_discrete_are(aug.A.T, aug.C.T, W, V_y, s=N)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"discrete Kalman filter Riccati equation has no solution: {exc}") from exc
    R_e = aug.C @ P @ aug.C.T + V_y
    L = np.linalg.solve(R_e.T, (aug.A @ P @ aug.C.T + N).T).T
    M = np.linalg.solve(R_e.T, (P @ aug.C.T).T).T
    return np.asarray(L), np.asarray(M)


def discrete_regulator_gain(
    aug: AugmentedPlant, rho: float, state_weight: StateWeight = StateWeight.OUTPUT
) -> np.ndarray:
    """LQ state feedback K of the discrete problem, R = rho I.

    Raises
    ------
    DesignError
        If rho <= 0 or the control DARE has no solution.
    """
    if not rho > 0.0:
        raise DesignError(f"rho must be > 0, got {rho!r}")
    m = aug.B.shape[1]
    Q = aug.C.T @ aug.C if state_weight is StateWeight.OUTPUT else np.eye(aug.n_states)
    R = rho * np.eye(m)
    try:
        X = la.solve_discrete_are(aug.A, aug.B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"discrete regulator Riccati equation (rho={rho:g}) has no solution: {exc}") from exc
    return np.asarray(np.linalg.solve(R + aug.B.T @ X @ aug.B, aug.B.T @ X @ aug.A))


def synthesize_discrete(
    plant_d: ct.StateSpace,
    shaping_d: ct.StateSpace,
    rho: float,
    measurement_intensity: float = 1.0,
    state_weight: StateWeight = StateWeight.OUTPUT,
) -> LqgLtrDesign:
    """Discrete frequency-shaped LQG/LTR controller for ``plant_d``.

    Parameters
    ----------
    plant_d : the held, delayed plant (discrete), current [A] -> rate [rad/s]
    shaping_d : the discretized shaping filter W_e (same sample time)
    rho : regulator weight, R = rho I
    measurement_intensity : v, the variance of theta
    state_weight : Q = C_a^T C_a or Q = I

    Returns
    -------
    LqgLtrDesign whose ``controller`` is discrete (e [rad/s] -> u [A]) and
    whose ``kalman_loop`` is the predictor loop C_a (zI - A_a)^{-1} L.

    Raises
    ------
    DesignError
        If the two systems are not discrete with the same sample time, or a
        Riccati equation fails.
    """
    if not (plant_d.isdtime() and shaping_d.isdtime()) or not np.isclose(plant_d.dt, shaping_d.dt):
        raise DesignError("discrete synthesis needs a discrete plant and shaping filter of one sample time")
    dt = float(plant_d.dt)
    aug = augment(plant_d, shaping_d)
    L, M = discrete_kalman_gains(aug, measurement_intensity)
    K = discrete_regulator_gain(aug, rho, state_weight)
    A, B, C = aug.A, aug.B, aug.C
    p = C.shape[0]
    I_MC = np.eye(aug.n_states) - M @ C
    c = ct.ss(A - L @ C - B @ K @ I_MC, L - B @ K @ M, K @ I_MC, K @ M, dt)
    c.input_labels = ["e_az_rad_s", "e_el_rad_s"]
    c.output_labels = ["i_az_A", "i_el_A"]
    kalman_loop = ct.ss(A, L, C, np.zeros((p, p)), dt)
    return LqgLtrDesign(c, kalman_loop, L, K, float(rho), aug)
