"""The innovation consistency tests and the adequacy verdict, on synthetic innovations.

The verdict's evidence is checked against independent numbers: the chi-square
quantiles of a table (chi^2_200 at 2.5 % and 97.5 %: 162.73 and 241.06), the
autocorrelation against numpy.correlate, the band 1.96/sqrt(N).
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from identification.consistency import Adequacy, ConsistencySettings, innovation_consistency
from identification.errors import IdentificationError

T_S = 5e-4
N = 6000
SIGMA = 2e-3


def white(seed: int, n: int = N, scale: float = 1.0) -> np.ndarray:
    return scale * SIGMA * np.random.default_rng(seed).standard_normal(n)


def ar1(seed: int, phi: float, n: int = N, scale: float = 1.0) -> np.ndarray:
    # unit-variance AR(1): x_k = phi x_{k-1} + sqrt(1 - phi^2) e_k
    e = np.random.default_rng(seed).standard_normal(n)
    x = np.empty(n)
    x[0] = e[0]
    c = math.sqrt(1 - phi * phi)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + c * e[k]
    return scale * SIGMA * x


S = np.full(N, SIGMA**2)


def test_white_innovations_of_the_predicted_size_are_adequate() -> None:
    r = innovation_consistency(white(1), S, T_S)
    assert r.verdict is Adequacy.ADEQUATE, r.reasons
    assert r.start_index == 400 and r.samples == 5600  # the first 0.2 s left out
    assert r.nis_mean == pytest.approx(1.0, abs=0.05)
    assert r.window_samples == 200 and r.window_nis.shape == (28,)
    # the window bounds: chi^2_200 quantiles (table: 162.73, 241.06) / 200, widened by 1.5
    assert r.window_bounds[0] == pytest.approx(162.73 / 200 / 1.5, rel=1e-4)
    assert r.window_bounds[1] == pytest.approx(241.06 / 200 * 1.5, rel=1e-4)
    assert r.autocorrelation.shape == (20,)
    assert r.autocorrelation_band == pytest.approx(1.96 / math.sqrt(5600), rel=1e-3)
    assert r.lags_outside_limit == 5 and r.white  # P(Binomial(20, 0.05) > 5) = 3e-4
    assert r.ljung_box_limit == pytest.approx(45.315, rel=1e-4)  # chi^2_20 at 99.9 % (table)
    assert r.ljung_box < r.ljung_box_limit
    assert r.innovation_rms_rad_s == pytest.approx(SIGMA, rel=0.03)
    assert r.predicted_rms_rad_s == pytest.approx(SIGMA, rel=1e-12)


def test_the_autocorrelation_is_the_normalized_one() -> None:
    nu = ar1(2, 0.5)
    r = innovation_consistency(nu, S, T_S)
    e = nu[400:] / SIGMA
    full = np.correlate(e, e, mode="full")[e.size - 1 :]
    np.testing.assert_allclose(r.autocorrelation, full[1:21] / full[0], rtol=1e-12)
    assert r.autocorrelation[0] == pytest.approx(0.5, abs=0.03)


@pytest.mark.slow
def test_white_innovations_are_rarely_called_inadequate() -> None:
    # the verdict's false alarm on white innovations of the predicted size: each
    # whiteness test at 0.1 %, the NIS tests widened; 2000 runs of 6000 samples
    rng = np.random.default_rng(10)
    verdicts = [innovation_consistency(SIGMA * rng.standard_normal(N), S, T_S).verdict for _ in range(2000)]
    assert verdicts.count(Adequacy.INADEQUATE) <= 8  # 0.4 %; expected about 0.15 %


def test_innovations_larger_than_predicted_are_inadequate() -> None:
    r = innovation_consistency(white(3, scale=3.0), S, T_S)
    assert r.verdict is Adequacy.INADEQUATE
    assert r.nis_mean == pytest.approx(9.0, rel=0.05)
    assert r.windows_above == r.window_nis.size
    assert r.reasons[0].startswith("innovations larger than the model predicts: mean NIS 9")
    assert r.white and len(r.reasons) == 1


def test_correlated_innovations_of_the_predicted_size_are_inadequate() -> None:
    r = innovation_consistency(ar1(4, 0.3), S, T_S)
    assert r.verdict is Adequacy.INADEQUATE
    assert r.nis_mean == pytest.approx(1.0, abs=0.1)
    assert not r.white and r.lags_outside <= r.lags_outside_limit  # the count alone would miss it
    assert r.ljung_box > 10 * r.ljung_box_limit
    assert r.reasons[0].startswith("innovations correlated: ")
    assert re.search(r"largest \+0\.(29|3)\d* at lag 1\), Ljung-Box Q \d+ \(at most 45\.3\)", r.reasons[0]), r.reasons[0]


def test_a_misfit_below_the_stated_noise_is_inconclusive() -> None:
    # a noise-free emulator with the default R: the innovations are the model's misfit
    r = innovation_consistency(ar1(5, 0.9, scale=0.01), S, T_S)
    assert r.verdict is Adequacy.INCONCLUSIVE
    assert "below the stated noise" in r.reasons[0]


def test_white_innovations_below_the_stated_noise_are_adequate_with_a_note() -> None:
    r = innovation_consistency(white(6, scale=0.1), S, T_S)
    assert r.verdict is Adequacy.ADEQUATE
    assert "overstates the gyro's" in r.reasons[1]


def test_too_few_samples_are_inconclusive() -> None:
    r = innovation_consistency(white(7, n=700), S[:700], T_S)
    assert r.verdict is Adequacy.INCONCLUSIVE
    assert r.reasons == ("only 300 samples after the first 0.2 s (at least 400 are needed)",)
    assert math.isnan(r.nis_mean)


def test_the_tolerance_on_R() -> None:
    # R 30 % too small: inadequate at a tolerance of 10 %, within the default 50 %
    nu = white(8, scale=math.sqrt(1.3))
    assert innovation_consistency(nu, S, T_S).verdict is Adequacy.ADEQUATE
    strict = ConsistencySettings(noise_variance_tolerance=0.1)
    assert innovation_consistency(nu, S, T_S, strict).verdict is Adequacy.INADEQUATE


def test_the_report_is_json() -> None:
    doc = innovation_consistency(white(9), S, T_S).document()
    text = json.dumps(doc)
    assert json.loads(text)["verdict"] == "adequate"
    assert doc["windows"] == 28 and len(doc["autocorrelation"]) == 20


def test_bad_input_is_one_clear_error() -> None:
    with pytest.raises(IdentificationError, match="1-D of one length"):
        innovation_consistency(white(1), S[:-1], T_S)
    with pytest.raises(IdentificationError, match="variances finite and > 0"):
        innovation_consistency(white(1), np.zeros(N), T_S)
    with pytest.raises(IdentificationError, match="confidence must be in"):
        ConsistencySettings(confidence=1.0)
    with pytest.raises(IdentificationError, match="min_samples > max_lag"):
        ConsistencySettings(max_lag=500, min_samples=400)
