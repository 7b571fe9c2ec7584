"""Plant model (eq 11, 13–16) and weights (eq 17–22): numbers from the paper."""

import math

import numpy as np
import pytest

from controller.plant import (
    AZIMUTH,
    ELEVATION,
    PAPER_AXES,
    AxisParameters,
    axis_plant,
    axis_plant_simplified,
    first_order_delay_tf,
    pade2_tf,
    two_axis_plant,
)
from controller.weights import (
    AZIMUTH_UNCERTAINTY,
    ELEVATION_UNCERTAINTY,
    SensitivityWeight,
    Weights,
)

AZ, EL = AZIMUTH, ELEVATION


def test_the_papers_axes_are_tables_1_and_2() -> None:
    """The one declaration of the paper's gimbal, against the tables' numbers."""
    assert AxisParameters(2.0, 2.18, 0.1736, 1.15, 1646.0, 0.8, 4.5e-3) == AZIMUTH
    assert AxisParameters(2.0, 2.18, 0.063, 0.61, 1646.0, 0.8, 4.5e-3) == ELEVATION
    assert dict(PAPER_AXES) == {"az": AZIMUTH, "el": ELEVATION}


def response(sys, f_hz):
    return complex(np.squeeze(sys(2j * math.pi * f_hz)))


def test_axis_plant_is_fifth_order_with_dc_gain_ka_kt_over_bv():
    g = axis_plant(AZ)
    assert g.nstates == 5
    assert abs(response(g, 1e-6)) == pytest.approx(2.0 * 2.18 / 1.15, rel=1e-9)


def test_axis_plant_matches_eq11_factor_by_factor():
    f = 37.0
    s = 2j * math.pi * f
    d = 4.5e-3
    expected = (
        (2.0 * 2.18 / (0.1736 * s + 1.15))
        * (1646.0**2 / (s**2 + 2 * 0.8 * 1646.0 * s + 1646.0**2))
        * (((d**2 / 12) * s**2 - (d / 2) * s + 1) / ((d**2 / 12) * s**2 + (d / 2) * s + 1))
    )
    assert response(axis_plant(AZ), f) == pytest.approx(expected, rel=1e-9)


def test_pade_factor_is_all_pass_and_tracks_the_delay_at_low_frequency():
    p = pade2_tf(4.5e-3)
    for f in (1.0, 10.0, 100.0, 1000.0):
        assert abs(response(p, f)) == pytest.approx(1.0, rel=1e-12)
    # phase of e^{-s d} at 4 Hz is -6.48 deg; the Padé matches it to 1e-4 deg
    assert math.degrees(np.angle(response(p, 4.0))) == pytest.approx(-360 * 4.0 * 4.5e-3, abs=1e-4)


def test_simplified_model_is_eq14():
    g = axis_plant_simplified(AZ)
    wg, xi, d = 1646.0, 0.8, 4.5e-3
    expected_A = np.array(
        [
            [0, 1, 0, 0],
            [-(wg**2), -2 * xi * wg, wg**2, 0],
            [0, 0, -1.15 / 0.1736, 2 * 2.18 / 0.1736],
            [0, 0, 0, -1 / d],
        ]
    )
    np.testing.assert_allclose(g.A, expected_A, rtol=1e-12)
    np.testing.assert_allclose(g.B.ravel(), [0, 0, 0, 1 / d])
    # same dc gain as eq 11; at 4 Hz within 0.1 dB and 0.1 deg of it (Fig. 3)
    assert abs(response(g, 1e-6)) == pytest.approx(abs(response(axis_plant(AZ), 1e-6)), rel=1e-9)
    ratio = response(g, 4.0) / response(axis_plant(AZ), 4.0)
    assert abs(20 * math.log10(abs(ratio))) < 0.1
    assert abs(math.degrees(np.angle(ratio))) < 0.1


def test_two_axis_plant_is_diagonal_of_order_10_and_couples_when_asked():
    g = two_axis_plant(AZ, EL)
    assert g.nstates == 10 and (g.ninputs, g.noutputs) == (2, 2)
    r = np.asarray(g(2j * math.pi * 5.0))
    assert abs(r[0, 1]) == 0.0 and abs(r[1, 0]) == 0.0
    assert r[1, 1] == pytest.approx(response(axis_plant(EL), 5.0), rel=1e-9)
    c = two_axis_plant(AZ, EL, cross_coupling=0.05)
    rc = np.asarray(c(2j * math.pi * 5.0))
    assert c.nstates == 10
    assert rc[0, 1] == pytest.approx(0.05 * r[0, 0], rel=1e-9)
    assert rc[1, 0] == pytest.approx(0.05 * r[1, 1], rel=1e-9)


def test_sensitivity_weight_gains_eq18():
    w = SensitivityWeight()
    t = w.tf()
    assert abs(response(t, 1e-7)) == pytest.approx(1 / 0.01, rel=1e-6)  # dc gain 1/epsilon
    assert abs(response(t, 1e7)) == pytest.approx(1 / 3.162, rel=1e-6)  # hf gain 1/M_s
    # eq 17 (M_s = 1) as a sensitivity: S = 1/w_e crosses 0 dB near w_b
    s17 = SensitivityWeight(peak_M_s=1.0).tf()
    assert 1 / abs(response(s17, 1e-7)) == pytest.approx(0.01, rel=1e-6)


def test_design2_weight_has_15_hz_bandwidth_and_2_5_times_the_dc_gain():
    w = Weights()
    w2 = w.shaping(2)
    assert w2.bandwidth_hz == 15.0
    assert abs(response(w2.tf(), 1e-7)) == pytest.approx(2.5 * abs(response(w.performance.tf(), 1e-7)), rel=1e-6)
    assert abs(response(w2.tf(), 1e7)) == pytest.approx(1 / 3.162, rel=1e-6)
    assert w.shaping(1) == w.performance
    with pytest.raises(ValueError, match="design must be 1 or 2"):
        w.shaping(3)


@pytest.mark.parametrize(
    ("weight", "low", "crossing_hz"),
    [(AZIMUTH_UNCERTAINTY, 0.158, 100.0), (ELEVATION_UNCERTAINTY, 0.122, 200.0)],
)
def test_uncertainty_weights_eq20_21(weight, low, crossing_hz):
    t = weight.tf()
    assert weight.is_stable()
    # "at low frequencies the uncertainties are around 0.15 and 0.12"
    assert abs(response(t, 1e-4)) == pytest.approx(low, abs=5e-3)
    # "the uncertainties exceed 1 around 100 Hz and 200 Hz"
    f = np.logspace(0, 3, 3000)
    mag = np.abs(np.squeeze(t(2j * np.pi * f)))
    first_above_one = f[np.argmax(mag > 1.0)]
    assert 0.6 * crossing_hz < first_above_one < 1.4 * crossing_hz


def test_first_order_lag_of_eq12_is_close_to_the_pade_at_4_hz_only():
    # Figure 3: at the 4 Hz excitation 1/(d s + 1) has a small magnitude error
    # and keeps the phase; at 50 Hz the two differ clearly.
    lag, pade = first_order_delay_tf(4.5e-3), pade2_tf(4.5e-3)
    r4 = response(lag, 4.0) / response(pade, 4.0)
    assert abs(20 * math.log10(abs(r4))) < 0.1
    assert abs(math.degrees(np.angle(r4))) < 0.2
    r50 = response(lag, 50.0) / response(pade, 50.0)
    assert abs(20 * math.log10(abs(r50))) > 1.0
