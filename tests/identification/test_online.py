"""The stream a live session feeds and polls (OnlineIdentifier), and identify_axis on a log.

A live consumer gets the same numbers as the batch (identify_axis is the
stream over the log), whether it feeds one sample at a time or catches up
in blocks; the model error is the difference to an independently run filter
of the reference model.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from identification.consistency import Adequacy
from identification.ekf import AxisModel, ParameterEKF
from identification.errors import FilterDivergedError, IdentificationError
from identification.model import DelayModel, ModelStructure
from identification.online import (
    ConvergenceCriterion,
    OnlineIdentifier,
    identify_axis,
    reference_structure_for,
)
from tests.identification.truth import T_S, measured_rates, sine

J, B = 0.1736, 1.15


@pytest.fixture(scope="module")
def log() -> tuple[np.ndarray, np.ndarray]:
    u = sine(1.5)
    return u, measured_rates(u, seed=21)


@pytest.mark.slow
def test_feeding_sample_by_sample_or_in_blocks_is_the_batch(log: tuple[np.ndarray, np.ndarray]) -> None:
    u, y = log
    batch = identify_axis(AxisModel(), T_S, u, y, 0.5 * J, 2 * B)
    one = OnlineIdentifier(AxisModel(), T_S, 0.5 * J, 2 * B)
    for uk, yk in zip(u, y, strict=True):
        one.feed(uk, yk)
    blocks = OnlineIdentifier(AxisModel(), T_S, 0.5 * J, 2 * B, capacity_s=0.01)  # grows its history
    for start in range(0, u.size, 333):  # a consumer catching up 333 samples at a time
        blocks.feed_block(u[start : start + 333], y[start : start + 333])
    for ident in (one, blocks):
        r = ident.result()
        np.testing.assert_array_equal(r.inertia_kgm2, batch.inertia_kgm2)
        np.testing.assert_array_equal(r.viscous_friction_std_Nms_per_rad, batch.viscous_friction_std_Nms_per_rad)
        np.testing.assert_array_equal(r.innovation_rad_s, batch.innovation_rad_s)
        assert r.converged_at_s == batch.converged_at_s
        assert r.inertia == batch.inertia


@pytest.mark.slow
def test_the_model_error_is_the_reference_filters_difference(log: tuple[np.ndarray, np.ndarray]) -> None:
    u, y = log
    ident = OnlineIdentifier(AxisModel(), T_S, J, B)
    ident.feed_block(u, y)
    est = ident.estimate()
    ref = ParameterEKF(AxisModel(), T_S, J, B, initial_rate_rad_s=float(y[0]), structure=ModelStructure(DelayModel.SAMPLES))
    for uk, yk in zip(u, y, strict=True):
        ref.step(uk, yk)
    assert est.inertia.model_error == pytest.approx(abs(est.inertia.value - ref.inertia_kgm2), rel=1e-12)
    assert est.viscous_friction.model_error == pytest.approx(
        abs(est.viscous_friction.value - ref.viscous_friction_Nms_per_rad), rel=1e-12
    )
    assert est.inertia.model_error_source == "samples"
    assert est.inertia.total_uncertainty == 3 * est.inertia.filter_std + est.inertia.model_error
    assert reference_structure_for(ModelStructure(DelayModel.SAMPLES)).delay is DelayModel.PADE2
    coulomb = reference_structure_for(ModelStructure(coulomb=True))
    assert coulomb.delay is DelayModel.SAMPLES and coulomb.coulomb_smoothing_rad_s == 4 * ModelStructure().coulomb_smoothing_rad_s


@pytest.mark.slow
def test_polling_while_it_converges(log: tuple[np.ndarray, np.ndarray]) -> None:
    u, y = log
    ident = OnlineIdentifier(AxisModel(), T_S, 2 * J, 0.5 * B, structure=ModelStructure(DelayModel.SAMPLES))
    with pytest.raises(IdentificationError, match="no sample has been fed yet"):
        ident.estimate()
    polls = []
    for k, (uk, yk) in enumerate(zip(u, y, strict=True)):
        ident.feed(uk, yk)
        if (k + 1) % 100 == 0:  # a status line at 20 Hz
            polls.append(ident.estimate())
    first = polls[0]
    assert first.samples == 100 and first.time_s == pytest.approx(0.05)
    assert first.parameters_released_at_s is not None and first.parameters_released_at_s < 0.05
    assert not first.converged and first.converged_at_s is None
    done = [p for p in polls if p.converged]
    assert done, "not converged in 1.5 s"
    # converged_at_s is the first check that held, and stays (a session stops on it); the
    # flag itself is the criterion now, which can drop for a check at its edge
    after = polls[polls.index(done[0]) :]
    at = done[0].converged_at_s
    assert at is not None and done[0].time_s - 0.05 < at <= done[0].time_s
    assert all(p.converged_at_s == at for p in after)
    assert sum(p.converged for p in after) >= 0.9 * len(after)
    # at convergence: sigma and drift below 4e-4 of the value, and the value right
    c = ConvergenceCriterion()
    for p, true in ((done[0].inertia, J), (done[0].viscous_friction, B)):
        assert p.filter_std <= c.relative_std * p.value
        assert abs(p.value / true - 1) < 1e-3
    assert done[0].window_nis == pytest.approx(1.0, abs=0.3)
    assert done[0].coulomb_friction is None and len(done[0].parameters) == 2


def test_without_the_model_error_it_says_so(log: tuple[np.ndarray, np.ndarray]) -> None:
    u, y = log
    r = identify_axis(AxisModel(), T_S, u, y, J, B, estimate_model_error=False)
    assert r.inertia is not None and math.isnan(r.inertia.model_error)
    assert r.inertia.total_uncertainty == 3 * r.inertia.filter_std
    assert r.inertia.document()["model_error_is"] == "not estimated"
    assert r.reference_structure is None


@pytest.mark.slow
def test_the_result_document_is_json(log: tuple[np.ndarray, np.ndarray]) -> None:
    u, y = log
    r = identify_axis(AxisModel(), T_S, u, y, J, B, structure=ModelStructure(coulomb=True))
    doc = json.loads(json.dumps(r.document()))
    assert doc["model"] == {
        "delay": "lag",
        "coulomb": True,
        "parameterization": "inverse",
        "discretization": "exact",
        "measurement_std_rad_s": 2e-3,
    }
    assert sorted(doc["estimates"]) == ["B_v_Nms_per_rad", "F_c_Nm", "J_kgm2"]
    assert doc["model_error_reference"] == "samples+coulomb"
    assert doc["consistency"]["verdict"] in ("adequate", "inadequate", "inconclusive")
    assert doc["initial_guess"] == {"J_kgm2": J, "B_v_Nms_per_rad": B, "F_c_Nm": 0.0}


@pytest.mark.slow
def test_after_a_divergence_every_call_raises(log: tuple[np.ndarray, np.ndarray]) -> None:
    u, y = log
    ident = OnlineIdentifier(AxisModel(), T_S, J, B)
    with pytest.raises(FilterDivergedError) as first:
        ident.feed_block(u, -y)  # the gyro's sign reversed
    for call in (lambda: ident.feed(0.0, 0.0), ident.estimate, ident.result):
        with pytest.raises(FilterDivergedError) as again:
            call()
        assert again.value is first.value


def _with_lost_samples(every: int, seconds: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A log of which every ``every``-th gyro sample was lost: nothing was sent
    for it, so the drive held the previous current over two periods. Returns
    the kept (u, y, lost_before) and the whole (u, y) the gyro would have given."""
    u = sine(seconds)
    lost = np.zeros(u.size, dtype=bool)
    lost[5::every] = True
    for k in np.flatnonzero(lost):
        u[k] = u[k - 1]
    y = measured_rates(u, seed=3)
    kept = ~lost
    return u[kept], y[kept], np.roll(lost, 1)[kept].astype(int), u, y


@pytest.mark.slow
@pytest.mark.parametrize("structure", [ModelStructure(), ModelStructure(delay=DelayModel.SAMPLES)], ids=["lag", "samples"])
def test_lost_samples_are_predicted_over_with_the_current_held(structure: ModelStructure) -> None:
    """One sample in 20 lost: fed with the log's lost counts, the estimates are
    those of the whole data to within 0.05 % and the model is adequate; fed as
    one period apart, the gap reads as a jump no model makes (J 5 % low, the
    model blamed)."""
    u, y, lost_before, u_all, y_all = _with_lost_samples(20)
    assert lost_before.sum() == 200
    whole = identify_axis(AxisModel(), T_S, u_all, y_all, 0.5 * J, 2 * B, structure=structure)
    fed = identify_axis(AxisModel(), T_S, u, y, 0.5 * J, 2 * B, structure=structure, lost_before=lost_before)
    ignored = identify_axis(AxisModel(), T_S, u, y, 0.5 * J, 2 * B, structure=structure)
    assert fed.inertia is not None and fed.viscous_friction is not None and fed.consistency is not None
    assert fed.inertia.value == pytest.approx(whole.inertia.value, rel=5e-4)  # type: ignore[union-attr]
    assert fed.viscous_friction.value == pytest.approx(whole.viscous_friction.value, rel=5e-4)  # type: ignore[union-attr]
    assert abs(fed.inertia.value / J - 1.0) < 0.01
    assert fed.consistency.verdict is Adequacy.ADEQUATE
    # on the gyro's clock: the last sample at the whole log's end, the gaps in the time axis
    assert fed.time_s[-1] == pytest.approx(whole.time_s[-1]) and fed.time_s.size == u.size
    assert fed.converged_at_s is not None and fed.converged_at_s == pytest.approx(whole.converged_at_s, abs=0.03)  # type: ignore[arg-type]
    assert ignored.inertia is not None and ignored.consistency is not None
    assert ignored.inertia.value / J - 1.0 < -0.04
    assert ignored.consistency.verdict is Adequacy.INADEQUATE


def test_lost_counts_must_be_whole_and_one_per_sample() -> None:
    ident = OnlineIdentifier(AxisModel(), T_S, J, B)
    with pytest.raises(IdentificationError, match=r"lost_before must have one count per sample \(3\), got shape \(2,\)"):
        ident.feed_block(np.zeros(3), np.zeros(3), np.zeros(2))
    with pytest.raises(IdentificationError, match="lost_before must be whole numbers >= 0"):
        ident.feed_block(np.zeros(2), np.zeros(2), np.array([0.0, -1.0]))
    with pytest.raises(IdentificationError, match="lost_before must be whole numbers >= 0"):
        ident.feed_block(np.zeros(2), np.zeros(2), np.array([0.5, 0.0]))
    with pytest.raises(IdentificationError, match="lost_before must be >= 0, got -2"):
        ident.feed(0.0, 0.0, -2)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(IdentificationError, match="relative_std must be finite and > 0"):
        ConvergenceCriterion(relative_std=0.0)
    with pytest.raises(IdentificationError, match="initial_viscous_friction_Nms_per_rad must be finite and > 0"):
        OnlineIdentifier(AxisModel(), T_S, J, -1.0)
    ident = OnlineIdentifier(AxisModel(), T_S, J, B)
    with pytest.raises(IdentificationError, match="same length"):
        ident.feed_block(np.zeros(3), np.zeros(2))


def test_the_example_of_docs_identification_runs() -> None:
    doc = (Path(__file__).parents[2] / "docs" / "identification.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", doc, flags=re.S)
    u = sine(3.0)
    y = measured_rates(u, seed=22)
    namespace: dict[str, object] = {"samples": list(zip(u.tolist(), y.tolist(), strict=True)), "J_guess": 2 * J, "B_guess": 0.5 * B}
    exec(compile(code, "docs/identification.md", "exec"), namespace)
    result = namespace["result"]
    assert result.converged_at_s is not None and result.converged_at_s <= 1.0  # type: ignore[attr-defined]
    assert result.consistency.verdict.value == "adequate"  # type: ignore[attr-defined]
    assert str(namespace["status"]).startswith("J 0.17")
