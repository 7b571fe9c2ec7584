"""rig.analysis.loop_model: the predicted sampled loop and the length of its transients.

Checked against independent computations: the frequency-point formula of the
modified z-transform (rig.analysis.sampled_loop.sampled_truth_response),
python-control's own closed loop (feedback), and a time-domain simulation of
the transient whose bound the settle is.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from controller.design import run_design
from controller.robustness import response
from rig.analysis.loop_model import LoopModel, nominal_sampled_plant, sampled_plant
from rig.analysis.sampled_loop import nominal_axis, sampled_axis_system, sampled_truth_response
from rig.config.rigfile import DEFAULT
from rig.emulator.plant import AxisTruth

T_S = DEFAULT.rig.sample_time_s
SPEC = DEFAULT.design_spec()


@pytest.fixture(scope="module")
def controller() -> ct.StateSpace:
    return run_design(SPEC).discrete


@pytest.mark.parametrize("delay_s", [4.5e-3, 4.5e-3 + 0.3e-3, 0.2e-3, 0.0])
def test_the_sampled_axis_state_space_is_the_modified_z_transform(delay_s: float) -> None:
    a = AxisTruth(delay_s=delay_s)
    f = np.array([0.5, 7.0, 50.0, 333.0, 999.0])
    sys = sampled_axis_system(a, T_S)
    got = response(sys, 2 * np.pi * f)[0, 0]
    np.testing.assert_allclose(got, sampled_truth_response(a, T_S, f), rtol=1e-9)
    # a computation delay of k samples is z^-k
    delayed = response(sampled_axis_system(a, T_S, extra_delay_samples=2), 2 * np.pi * f)[0, 0]
    np.testing.assert_allclose(delayed, got * np.exp(-2j * np.pi * f * 2 * T_S), rtol=1e-9)


def test_the_nominal_axis_keeps_the_parameters_and_the_exact_delay() -> None:
    a = nominal_axis(SPEC.elevation)
    assert (a.inertia_kgm2, a.viscous_friction_Nms_per_rad, a.delay_s) == (0.063, 0.61, 4.5e-3)
    assert a.gyro_quantization_deg_s is None


@pytest.mark.slow
def test_the_loop_model_is_python_controls_closed_loop(controller: ct.StateSpace) -> None:
    plant = nominal_sampled_plant((SPEC.azimuth, SPEC.elevation), T_S, 1)
    model = LoopModel.of(plant, controller)
    assert model.stable()
    f = np.array([400.0, 1.0, 7.75, 50.0])  # any order
    S_ref = ct.feedback(ct.ss([], [], [], np.eye(2), T_S), plant * controller)
    np.testing.assert_allclose(model.sensitivity(f), np.moveaxis(response(S_ref, 2 * np.pi * f), -1, 0), atol=1e-9)
    KS = np.moveaxis(response(controller * S_ref, 2 * np.pi * f), -1, 0)
    np.testing.assert_allclose(model.current_gain(f), KS, atol=1e-9)


def test_the_settle_bounds_the_simulated_transient_of_a_frequency_step(controller: ct.StateSpace) -> None:
    model = LoopModel.of(nominal_sampled_plant((SPEC.azimuth, SPEC.elevation), T_S, 1), controller)
    A, B, C, D = (np.asarray(m) for m in (model.system.A, model.system.B, model.system.C, model.system.D))
    f0, f1, amp = 10.0, 12.0, 0.05
    X0, X1 = model.state_response(f0, 0) * amp, model.state_response(f1, 0) * amp
    tol = np.array([1e-4, 1e-4, np.inf, np.inf])
    n_settle = model.settle_samples(X0 - X1, np.zeros(A.shape[0]), tol)
    assert 0 < n_settle < 2000
    for phase in np.linspace(0.0, 2 * np.pi, 7, endpoint=False):
        # steady state at f0 up to the switch, then a phase-continuous sine at f1
        x = np.imag(X0 * np.exp(1j * phase))
        worst_after = 0.0
        for n in range(n_settle + 400):
            phi = phase + 2 * np.pi * f1 * n * T_S
            d = np.array([amp * math.sin(phi), 0.0])
            y = C @ x + D @ d
            y_ss = np.imag((C @ X1 + D[:, 0] * amp) * np.exp(1j * phi))
            if n >= n_settle:
                worst_after = max(worst_after, float(np.max(np.abs(y - y_ss)[:2])))
            x = A @ x + B @ d
        assert worst_after <= 1e-4


def test_a_long_window_needs_a_shorter_settle(controller: ct.StateSpace) -> None:
    model = LoopModel.of(nominal_sampled_plant((SPEC.azimuth, SPEC.elevation), T_S, 1), controller)
    X = model.state_response(1.0, 1) * 0.05
    tol = np.array([[1e-5], [1e-5], [np.inf], [np.inf]])
    dx = np.zeros(X.shape[0])
    pointwise = model.settle_samples(-X, dx, tol[:, 0])
    short = model.settle_samples(-X, dx, tol, (np.array([1.0]), 20))
    long = model.settle_samples(-X, dx, tol, (np.array([1.0]), 4000))
    assert long < short and long < pointwise


def test_an_unstable_predicted_loop_has_no_settle(controller: ct.StateSpace) -> None:
    slow = (AxisTruth(delay_s=13.5e-3), AxisTruth(inertia_kgm2=0.063, viscous_friction_Nms_per_rad=0.61, delay_s=13.5e-3))
    model = LoopModel.of(sampled_plant(slow, T_S, 0), controller)
    assert not model.stable()
    X = model.state_response(20.0, 0)
    with pytest.raises(ValueError, match="does not decay within"):
        model.settle_samples(X, np.zeros(X.shape[0]), np.full(4, 1e-6))
