"""Where the emulator's default truth lies relative to the uncertainty set.

The truth has the exact gyro delay e^{-sd}; the nominal model has its Padé
approximation (eq 11). Their output multiplicative error
Delta = e^{-sd}/Pade(s) - 1 has |Delta| = 2 |sin(phase error / 2)|, which the
bounds of eq 20–21 cover up to about 199 Hz (elevation) and 510 Hz
(azimuth); above, |Delta| approaches 2 while |w_1e| falls to 1.12. The loop
still tolerates the actual perturbation: ||Delta T_o|| stays far below 1
(small-gain theorem), so the default truth is a fair stand-in for a gimbal
inside the set, and the tests of eq 23–25 remain the acceptance criterion.
"""

import numpy as np
import pytest

from controller.design import DesignSpec, run_design
from controller.plant import pade2_tf
from controller.robustness import sampled_loop_sensitivities
from controller.weights import AZIMUTH_UNCERTAINTY, ELEVATION_UNCERTAINTY

DELAY_S = 4.5e-3


def multiplicative_error(f_hz: np.ndarray) -> np.ndarray:
    s = 2j * np.pi * f_hz
    return np.abs(np.exp(-s * DELAY_S) / np.squeeze(pade2_tf(DELAY_S)(s)) - 1.0)


def weight(w, f_hz):
    s = 2j * np.pi * f_hz
    return np.abs(np.polyval(w.numerator, s) / np.polyval(w.denominator, s))


def test_the_exact_delay_is_inside_eq20_21_up_to_199_hz_elevation_and_510_hz_azimuth():
    f = np.logspace(-1, np.log10(1000.0), 5000)
    err = multiplicative_error(f)
    inside_az = err < weight(AZIMUTH_UNCERTAINTY, f)
    inside_el = err < weight(ELEVATION_UNCERTAINTY, f)
    assert inside_az[f < 505].all() and inside_el[f < 195].all()
    # and the bound is exceeded above: this is a finding, not a wish
    assert not inside_el[(f > 205) & (f < 1000)].all()
    assert not inside_az[(f > 515) & (f < 1000)].all()


@pytest.mark.slow
def test_the_loop_tolerates_the_actual_perturbation_with_a_wide_margin():
    result = run_design(DesignSpec())
    _, T = sampled_loop_sensitivities(DesignSpec().plant(), result.discrete, 0)
    f = np.linspace(0.5, 999.0, 20000)
    t = np.asarray(T.frequency_response(2 * np.pi * f).complex).reshape(2, 2, -1)
    err = multiplicative_error(f)
    for axis in (0, 1):
        assert (err * np.abs(t[axis, axis])).max() < 0.25  # measured 0.14 (az), 0.18 (el)
