"""Identification against the emulator's truth: accuracy, honest uncertainty, adequacy.

The data: the emulator's truth model (exact 4.5 ms delay, gyro dynamics,
Coulomb friction with sticking), a STIM300-class gyro (0.15 deg/sqrt(h) and
the datagram's 2^-14 deg/s quantization), a 4 Hz current sine of 1 A, 3 s at
2 kHz. Two truths: the paper's azimuth (J 0.1736, B_v 1.15) and a heavier
gimbal (J 0.25, B_v 1.5); guesses 0.5x, 2x and mixed.

Figures measured (this file's data):

- the lag of eq 12 (the default): J -0.62 %, B_v -0.80 % (paper) / -0.81 %
  (heavier), the same from every guess; its model error (the spread to the
  delay model) is 0.62 % and 0.80 % and covers it;
- the delay as samples: within 0.005 % of truth at the end, within 0.02 % at
  the convergence stop (0.5 s paper, 1.5 s heavier); the Padé factor of
  eq 11 the same;
- the lag's B_v bias grows with omega J / B_v at 4 Hz (0.63 % for the gain
  deficit of the lag plus about 0.05 % per unit of omega J / B_v for its
  phase): 1 % holds for gimbals up to omega J / B_v of about 6 (the paper's
  3.8, the heavier 4.2);
- Coulomb friction of 0.2 Nm: the default model's innovations are 3 times
  their predicted sigma (mean NIS about 8, every lag correlated): inadequate.
  With the Coulomb term: J -0.6 %, B_v -0.8 %, F_c -0.5 % (lag) and within
  0.1 %, 0.1 %, 0.3 % (samples), adequate;
- a structural resonance at 60 Hz (peak gain 3) is inadequate as well.
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest

from identification.consistency import Adequacy
from identification.model import AxisModel, DelayModel, ModelStructure
from identification.online import ConvergenceCriterion, IdentificationResult, identify_axis
from rig.emulator.plant import Resonance
from tests.identification.truth import T_S, measured_rates, sine

TRUTHS = {"paper": (0.1736, 1.15), "heavier": (0.25, 1.5)}
SEEDS = {"paper": 1, "heavier": 2}  # one noise realization per truth, shared by its guesses and models
GUESSES = [(0.5, 0.5), (2.0, 2.0), (0.5, 2.0), (2.0, 0.5)]
SECONDS = 3.0


@cache
def data(truth: str, coulomb_Nm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    J, B = TRUTHS[truth]
    u = sine(SECONDS)
    return u, measured_rates(u, J, B, coulomb_Nm=coulomb_Nm, seed=SEEDS[truth])


def identify(truth: str, guess: tuple[float, float], structure: ModelStructure, coulomb_Nm: float = 0.0, **kwargs: object) -> IdentificationResult:
    J, B = TRUTHS[truth]
    u, y = data(truth, coulomb_Nm)
    return identify_axis(AxisModel(), T_S, u, y, guess[0] * J, guess[1] * B, structure=structure, **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("truth", "guess", "delay", "tolerance"),
    [(t, g, d, tol) for t, g in itertools.product(TRUTHS, GUESSES) for d, tol in ((DelayModel.LAG, 0.01), (DelayModel.SAMPLES, 0.001))],
)
@pytest.mark.slow
def test_converges_within_3_s_to_the_truth_inside_its_stated_uncertainty(
    truth: str, guess: tuple[float, float], delay: DelayModel, tolerance: float
) -> None:
    r = identify(truth, guess, ModelStructure(delay))
    J, B = TRUTHS[truth]
    assert r.inertia is not None and r.viscous_friction is not None and r.consistency is not None
    # converged, within 3 s of data, and already within the tolerance where it did
    assert r.converged_at_s is not None and r.converged_at_s <= 3.0, r.converged_at_s
    k = round(r.converged_at_s / T_S) - 1
    for series, true in ((r.inertia_kgm2, J), (r.viscous_friction_Nms_per_rad, B)):
        assert abs(series[k] / true - 1) < tolerance, (series[k] / true - 1, r.converged_at_s)
    for p, true in ((r.inertia, J), (r.viscous_friction, B)):
        assert abs(p.value / true - 1) < tolerance, (p.name, p.value / true - 1)
        # the truth inside the stated total uncertainty (3 filter sigma + the model error)
        assert abs(p.value - true) <= p.total_uncertainty, (p.name, p.value - true, p.filter_std, p.model_error)
    # a clean run is not flagged
    assert r.consistency.verdict is Adequacy.ADEQUATE, r.consistency.reasons


@pytest.mark.slow
def test_the_lags_bias_is_what_its_model_error_reports() -> None:
    # the filter sigma covers noise only: the lag's bias is tens of sigma, the model error covers it
    for truth, (J, B) in TRUTHS.items():
        r = identify(truth, (1.0, 1.0), ModelStructure())
        assert r.inertia is not None and r.viscous_friction is not None
        for p, true in ((r.inertia, J), (r.viscous_friction, B)):
            bias = p.value - true
            assert -0.011 < bias / true < -0.005
            assert abs(bias) > 10 * p.filter_std
            assert p.model_error == pytest.approx(abs(bias), rel=0.1)
            assert p.model_error_source == "samples"
        doc = r.document()["estimates"]["J_kgm2"]
        assert doc["model_error"] == r.inertia.model_error
        assert "standard deviation from the EKF covariance" in doc["filter_std_is"]
        assert "bias bound" in doc["model_error_is"]


@pytest.mark.slow
@pytest.mark.parametrize("guess", [(0.5, 0.5), (2.0, 2.0)])
def test_the_pade_factor_of_eq_11_is_delay_consistent_too(guess: tuple[float, float]) -> None:
    r = identify("paper", guess, ModelStructure(DelayModel.PADE2))
    assert r.inertia is not None and r.viscous_friction is not None
    assert abs(r.inertia.value / 0.1736 - 1) < 0.001 and abs(r.viscous_friction.value / 1.15 - 1) < 0.001
    assert r.inertia.model_error_source == "samples"


@pytest.mark.slow
def test_coulomb_friction_is_flagged_by_the_default_model() -> None:
    r = identify("paper", (1.0, 1.0), ModelStructure(), coulomb_Nm=0.2)
    c = r.consistency
    assert c is not None and c.verdict is Adequacy.INADEQUATE
    assert c.nis_mean > 4 * c.nis_bounds[1] and c.lags_outside == c.autocorrelation.size
    assert c.reasons[0].startswith("innovations larger than the model predicts")
    # what the flag protects against: B_v has silently absorbed the Coulomb torque
    assert r.viscous_friction is not None and r.viscous_friction.value / 1.15 - 1 > 0.1


@pytest.mark.parametrize(
    ("guess", "delay"), list(itertools.product(GUESSES, (DelayModel.LAG, DelayModel.SAMPLES)))
)
@pytest.mark.slow
def test_with_the_coulomb_term_J_B_and_F_c_within_5_percent(guess: tuple[float, float], delay: DelayModel) -> None:
    # B_v and F_c are nearly collinear at one frequency: their sigma is 5 times J's and B_v's
    # without the term (F_c's 0.45 %), so the criterion is one for 5 %: 0.5 % (3 sigma 1.5 %)
    criterion = ConvergenceCriterion(relative_std=5e-3, relative_drift=5e-3)
    r = identify("paper", guess, ModelStructure(delay, coulomb=True), coulomb_Nm=0.2, criterion=criterion)
    assert r.coulomb_friction is not None and r.inertia is not None and r.viscous_friction is not None
    for p, true in ((r.inertia, 0.1736), (r.viscous_friction, 1.15), (r.coulomb_friction, 0.2)):
        assert abs(p.value / true - 1) < 0.05, (p.name, p.value / true - 1)
    assert r.consistency is not None and r.consistency.verdict is Adequacy.ADEQUATE, r.consistency.reasons
    assert r.converged_at_s is not None and r.converged_at_s <= 3.0
    assert r.coulomb_friction_Nm is not None and r.coulomb_friction_Nm.shape == r.time_s.shape


@pytest.mark.slow
def test_a_structural_resonance_is_flagged() -> None:
    u = sine(SECONDS)
    y = measured_rates(u, resonance=Resonance(60.0, 0.05, 3.0), seed=8)
    r = identify_axis(AxisModel(), T_S, u, y, 0.1736, 1.15, structure=ModelStructure(DelayModel.SAMPLES))
    assert r.consistency is not None and r.consistency.verdict is Adequacy.INADEQUATE, r.consistency.reasons
