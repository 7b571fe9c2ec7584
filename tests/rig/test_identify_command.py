"""`gimbal-rig identify`: both axes in one session on the built-in emulator, the EKF live, the files.

The emulator is the truth (:mod:`rig.emulator.plant`: an exact transport
delay, the gyro's dynamics, optional Coulomb friction with sticking) with a
STIM300-class gyro: angle random walk 0.15 deg/sqrt(h) (1.95e-3 rad/s a
sample at 2 kHz) and the 0x90 datagram's 2^-14 deg/s quantization. In
lockstep the data are the same sample for sample whatever the machine does,
and the consumer's estimates depend on the data only (it stops feeding at
the first 10 ms chunk after which every axis converged), so these figures
are reproducible.

Figures (seed 0; 1 A at 4 Hz on az, 3.3 Hz on el): the lag model within
0.65 % (az J) of truth, the delay-consistent one within 0.02 %; both converge
at 0.5-1.5 s of data; the truth inside the stated total uncertainty.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from identification.consistency import Adequacy
from identification.model import DelayModel
from identification.online import ConvergenceCriterion
from rig.cli.main import main
from rig.config.artifact_file import load_artifact
from rig.config.plant_file import load_plant_parameters, with_plant_parameters
from rig.config.rigfile import DEFAULT, RigConfig
from rig.emulator.config import TimeMode
from rig.emulator.profiles import PROFILES
from rig.errors import ConfigError, IdentificationFailedError
from rig.jobs.identify import IdentifyOutcome, identify_session
from rig.jobs.identify_live import AxisSnapshot, LiveIdentification, status_text
from rig.loop.cycle import StopReason
from rig.procedures.identification import AxisExcitation, check_excitations
from rig.session.runlog import read_samples
from rig.session.session import Session
from rig.session.status import MAX_WIDTH

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
STIM300_ARW_DEG_SQRT_H = 0.15
PAPER = {"az": (0.1736, 1.15), "el": (0.063, 0.61)}
HEAVY = {"az": (0.25, 1.5), "el": (0.1, 0.8)}
#: A rig file must state the identified plant parameters of both axes.
AXES_TEXT = (
    "[axes.az]\ninertia_kgm2 = 0.1736\nviscous_friction_Nms_per_rad = 1.15\n"
    "[axes.el]\ninertia_kgm2 = 0.063\nviscous_friction_Nms_per_rad = 0.61\nnode_id = 2\n"
)
GUESSES = {"0.5x": (0.5, 0.5), "2x": (2.0, 2.0), "J 0.5x B 2x": (0.5, 2.0), "J 2x B 0.5x": (2.0, 0.5)}


def emulator(truth: dict[str, tuple[float, float]], coulomb_az_Nm: float = 0.0, cfg: RigConfig = DEFAULT) -> RigConfig:
    """The rig with the emulator's truth ``truth`` and a STIM300-class gyro on both axes."""
    e = cfg.emulator
    axes = {}
    for axis, (J, B) in truth.items():
        axes[axis] = dataclasses.replace(
            getattr(e, axis), inertia_kgm2=J, viscous_friction_Nms_per_rad=B, gyro_arw_deg_sqrt_h=STIM300_ARW_DEG_SQRT_H,
            coulomb_friction_Nm=coulomb_az_Nm if axis == "az" else 0.0,
        )  # fmt: skip
    return dataclasses.replace(cfg, emulator=dataclasses.replace(e, **axes))


def session(cfg: RigConfig, root: Path, **kw: object) -> Session:
    return Session(cfg, root, TimeMode.LOCKSTEP, **kw)  # type: ignore[arg-type]


def relative_error(value: float, truth: float) -> float:
    return abs(value / truth - 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("model", [DelayModel.LAG, DelayModel.SAMPLES], ids=["lag", "samples"])
@pytest.mark.parametrize("truth", [PAPER, HEAVY], ids=["paper", "heavy"])
@pytest.mark.parametrize("guess", list(GUESSES), ids=list(GUESSES))
def test_both_axes_in_one_session_converge_to_the_truth_and_stop(
    tmp_path: Path, model: DelayModel, truth: dict[str, tuple[float, float]], guess: str
) -> None:
    fJ, fB = GUESSES[guess]
    guesses = {a: (J * fJ, B * fB) for a, (J, B) in truth.items()}
    out = identify_session(session(emulator(truth), tmp_path), duration_s=5.0, initial_guesses=guesses, delay_model=model)
    bound = 0.01 if model is DelayModel.LAG else 0.001
    assert out.written and out.problem == "", out.problem
    assert sorted(out.axes) == ["az", "el"]
    for axis, o in out.axes.items():
        r = o.result
        J, B = truth[axis]
        assert r.inertia is not None and r.viscous_friction is not None
        assert relative_error(r.inertia.value, J) < bound, (axis, r.inertia)
        assert relative_error(r.viscous_friction.value, B) < bound, (axis, r.viscous_friction)
        # the truth inside the stated total uncertainty (k sigma + model error)
        assert abs(r.inertia.value - J) <= r.inertia.total_uncertainty, (axis, r.inertia)
        assert abs(r.viscous_friction.value - B) <= r.viscous_friction.total_uncertainty, (axis, r.viscous_friction)
        assert o.verdict is Adequacy.ADEQUATE, r.consistency
        assert r.converged_at_s is not None and r.converged_at_s <= 3.0
        assert r.initial_guess == {"J_kgm2": guesses[axis][0], "B_v_Nms_per_rad": guesses[axis][1]}
    # the session stopped on convergence: the procedure ended it, long before the limit
    assert out.live.stopped_on_convergence and out.live.error == ""
    assert out.loop.reason is StopReason.REQUESTED and out.loop.lost_samples == 0
    last = max(o.result.converged_at_s or 0 for o in out.axes.values())
    assert out.live.fed == round(last * 2000)
    # in lockstep the loop is held within 50 ms of the consumer: it stops soon after the last axis converged
    assert out.loop.samples * 5e-4 <= min(last + 0.3, 3.0)


@pytest.mark.slow
def test_the_session_writes_the_result_with_both_uncertainties_and_the_evidence(tmp_path: Path) -> None:
    status = _Terminal()
    cfg = emulator(HEAVY)
    out = identify_session(session(cfg, tmp_path, status=status), duration_s=5.0)
    assert out.written and out.plant_path == out.run_dir / "plant-parameters.json"
    doc = json.loads(out.plant_path.read_text())
    for axis in ("az", "el"):
        entry = doc["axes"][axis]
        r = out.axes[axis].result
        assert r.inertia is not None and r.viscous_friction is not None
        assert entry["inertia_kgm2"] == r.inertia.value and entry["inertia_std_kgm2"] == r.inertia.filter_std
        assert entry["inertia_model_error_kgm2"] == r.inertia.model_error > 5 * r.inertia.filter_std  # the lag's bias
        assert entry["viscous_friction_model_error_Nms_per_rad"] == r.viscous_friction.model_error
        assert entry["inertia_total_uncertainty_kgm2"] == pytest.approx(3 * r.inertia.filter_std + r.inertia.model_error)
        assert entry["adequacy"] == "adequate"
        ident = entry["data"]["identification"]
        assert ident["model"]["delay"] == "lag" and ident["consistency"]["verdict"] == "adequate"
        assert "measurement noise" in ident["estimates"]["J_kgm2"]["filter_std_is"]
        assert "bias bound" in ident["estimates"]["J_kgm2"]["model_error_is"]
        assert entry["data"]["excitation"]["frequency_hz"] == {"az": 4.0, "el": 3.3}[axis]
        assert entry["data"]["stopped_on_convergence"] is True
        assert entry["data"]["plant"] == {
            "amplifier_gain_A_per_A": 2.0, "torque_constant_Nm_per_A": 2.18, "gyro_natural_frequency_rad_s": 1646.0,
            "gyro_damping": 0.8, "gyro_delay_s": 0.0045,
        }  # fmt: skip
    # the file is what design reads, with the rig file it was identified through
    loaded = load_plant_parameters(out.plant_path)
    assert loaded["el"].inertia_kgm2 == out.axes["el"].result.inertia.value  # type: ignore[union-attr]
    assert with_plant_parameters(cfg, out.plant_path).axes.el.inertia_kgm2 == loaded["el"].inertia_kgm2
    # the excitation in the log: a sine on each axis at its own frequency, zero after the final step
    data = read_samples(out.run_dir)
    t = np.arange(data.size) / 2000
    n = out.axes["az"].result.time_s.size
    np.testing.assert_allclose(data["applied_az_A"][:n], np.sin(2 * np.pi * 4.0 * t[:n]), atol=1e-12)
    np.testing.assert_allclose(data["applied_el_A"][:n], np.sin(2 * np.pi * 3.3 * t[:n]), atol=1e-12)
    assert not data["command_az_A"].any()  # the controller's own output: open loop
    assert data["applied_az_A"][-1] == 0.0 and data["applied_el_A"][-1] == 0.0
    summary = json.loads((out.run_dir / "summary.json").read_text())
    assert summary["identification"]["stopped_on_convergence"] is True
    assert summary["procedure"]["completed"] is True
    evidence = json.loads((out.run_dir / "identification.json").read_text())
    assert sorted(evidence["axes"]) == ["az", "el"]
    assert (out.run_dir / "identification.png").read_bytes().startswith(PNG_SIGNATURE)
    # the status line (every 0.5 s on a terminal: a short session may end before the first)
    for line in status.getvalue().replace("\r", "\n").splitlines():
        if line.strip():
            assert len(line) <= MAX_WIDTH and re.match(r"t [\d.]+s OE/OE az (waiting|J )", line), line


def snapshot(axis: str, J: float, B: float, F: float = math.nan, converged: bool = False) -> AxisSnapshot:
    return AxisSnapshot(axis, J, J * 2e-4, B, B * 5e-4, F, 0.01, converged, math.nan, True)


def test_the_status_line_shows_each_axis_with_sigma_within_79_columns() -> None:
    text = status_text([snapshot("az", 0.17361, 1.1502, converged=True), snapshot("el", 0.063, 0.61)], False)
    assert text == "az J .17361±.02% B 1.1502±.05%* el J .063±.02% B .61±.05%"
    # behind the loop: it says so
    assert status_text([snapshot("az", 0.17361, 1.1502)], False, lag_s=0.25).endswith(" lag 250ms")
    # the longest (both axes with F_c, a lag): fewer digits, within the line
    wide = [snapshot("az", 0.1736123, 11.502345, -0.2012345), snapshot("el", 0.0630123, 0.6101234, 0.1512345)]
    for text in (status_text(wide, True), status_text(wide, True, lag_s=3.0)):
        line = f"t 99.9s OE/OE {text}"
        assert len(line) <= MAX_WIDTH, line
        assert re.search(r"az J [.\d]+±[.\d]+% B [.\d]+±[.\d]+% F -?[.\d]+", text), text
    held = AxisSnapshot("el", 0.063, 1.0, 0.61, 1.0, math.nan, math.nan, False, math.nan, False)
    assert status_text([held], False) == "el waiting for motion"


class _Terminal(io.StringIO):
    """A stream that says it is a terminal: the status line every 0.5 s."""

    def isatty(self) -> bool:
        return True


@pytest.mark.slow
def test_one_axis_at_a_time_and_merging_into_a_plant_file(tmp_path: Path) -> None:
    cfg, plant = emulator(PAPER), tmp_path / "plant-parameters.json"
    first = identify_session(session(cfg, tmp_path), ("el",), duration_s=3.0, plant_path=plant)
    second = identify_session(session(cfg, tmp_path), ("az",), duration_s=3.0, plant_path=plant)
    assert list(first.axes) == ["el"] and list(second.axes) == ["az"]
    assert first.plant_path == second.plant_path == plant and first.run_dir != second.run_dir
    data = read_samples(first.run_dir)
    assert not data["applied_az_A"].any() and data["applied_el_A"].any()
    both = load_plant_parameters(plant)
    assert sorted(both) == ["az", "el"]
    assert both["el"].inertia_kgm2 == first.axes["el"].estimate.inertia_kgm2


@pytest.mark.slow
def test_the_motion_the_excitation_check_predicts_is_the_motion_the_emulator_makes(tmp_path: Path) -> None:
    """The refusal of too fast or too far an excitation rests on a closed form
    (first order, no gyro); the emulator's truth has the gyro's dynamics, its
    delay and noise, integrated sample by sample. Started from rest, the
    elevation walks off to 28 deg at 1 A and 3.3 Hz."""
    cfg = emulator(PAPER)
    slow = ConvergenceCriterion(4e-4, 4e-4, 0.25, min_time_s=1.5)  # 1.5 s of motion: past the drift's transient
    out = identify_session(session(cfg, tmp_path), duration_s=3.0, criterion=slow)
    rows = read_samples(out.run_dir)
    assert rows.size >= 3000
    for axis, rate_deg_s, travel_deg in (("az", 81, 10.8), ("el", 219, 28.1)):
        e = out.axes[axis].excitation
        predicted_rate, predicted_angle = e.predicted_motion(cfg.axis_parameters(axis))
        assert (round(math.degrees(predicted_rate)), round(math.degrees(predicted_angle), 1)) == (rate_deg_s, travel_deg)
        rate = np.asarray(rows[f"rate_{axis}_rad_s"])
        angle = np.cumsum(rate) * 5e-4
        assert np.abs(angle).max() == pytest.approx(predicted_angle, rel=0.03), axis
        assert np.abs(rate).max() == pytest.approx(predicted_rate, rel=0.05), axis  # the gyro noise on the peak


@pytest.mark.slow
def test_an_excitation_lost_in_the_gyro_noise_leaves_the_guesses_and_is_not_written(tmp_path: Path) -> None:
    """0.01 A for 0.6 s: the filter never released azimuth's J and B_v (the
    lighter elevation moved enough), its estimates stayed the initial guesses
    (twice the truth), the white innovations of an unexcited model called it
    "adequate", and design --plant took it."""
    guesses = {a: (2.0 * J, 2.0 * B) for a, (J, B) in PAPER.items()}
    out = identify_session(session(emulator(PAPER), tmp_path), duration_s=0.6, amplitude_A=0.01, initial_guesses=guesses)
    assert not out.written and out.plant_path is None
    assert out.problem == (
        "the filter never updated J and B_v of az: the rate never rose out of the gyro noise, so the estimates "
        "are the initial guesses; raise the amplitude (--amplitude-A) or the duration (--duration)"
    )
    az = out.axes["az"].result
    assert az.parameters_released_at_s is None and az.inertia is not None
    assert az.inertia.value == guesses["az"][0]  # the guess, to the last digit
    assert not (out.run_dir / "plant-parameters.json").exists()
    assert (out.run_dir / "identification.json").is_file()  # the evidence is kept


@pytest.mark.slow
def test_lost_gyro_samples_are_bridged_with_the_current_the_drive_held(tmp_path: Path) -> None:
    """One datagram in 20 dropped (each gap one sample, within the loop's limit
    of lost samples in a row): the filters predict over each gap with the
    current the drive held, and the result is the truth's as without losses."""
    drops = tuple(f"gyro-drop@{k}" for k in range(105, 8000, 20))
    cfg = emulator(PAPER)
    cfg = dataclasses.replace(cfg, emulator=dataclasses.replace(cfg.emulator, faults=drops))
    out = identify_session(session(cfg, tmp_path), ("az",), duration_s=3.0)
    assert out.written, out.problem
    # the losses within the rows fed (the consumer stops at convergence, the loop a little later)
    fed_rows = read_samples(out.run_dir)[: out.live.fed]
    lost = int(fed_rows["lost_samples"].sum())
    assert lost > 20 and out.live.lost_samples == lost
    assert fed_rows["lost_samples"].max() == 1  # one datagram a gap
    assert out.axes["az"].result.time_s[-1] == pytest.approx((out.live.fed + lost - 1) / 2000)  # the gyro's clock
    evidence = json.loads((out.run_dir / "identification.json").read_text())
    assert evidence["live"]["lost_samples_in_data"] == lost
    az = out.axes["az"]
    assert az.verdict is Adequacy.ADEQUATE
    assert az.result.inertia is not None and az.result.viscous_friction is not None
    assert relative_error(az.result.inertia.value, PAPER["az"][0]) < 0.01
    assert relative_error(az.result.viscous_friction.value, PAPER["az"][1]) < 0.02


@pytest.mark.slow
def test_a_drive_limiting_its_current_itself_is_refused_as_no_result(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """EPOS4-like drives whose own output current limit (0x3001:2, which the
    master does not set) is 1.5 A of motor current, 0.75 A of i_ref: the 1 A
    excitation is cut at each peak (statusword bit 11), at 1 kHz. The filters were fed
    the 1 A the loop applied, so the estimates describe a weaker motor; the
    consistency test saw it only as "the model does not fit", which sent the
    operator to the wrong cause."""
    monkeypatch.setitem(PROFILES, "epos4", dataclasses.replace(PROFILES["epos4"], max_current_permille=300))
    cfg = emulator(PAPER)
    cfg = dataclasses.replace(
        cfg,
        rig=dataclasses.replace(cfg.rig, sample_rate_hz=1000.0),  # the EPOS4's shortest cycle
        emulator=dataclasses.replace(cfg.emulator, drive_profile="epos4"),
    )
    out = identify_session(session(cfg, tmp_path), ("az",), duration_s=2.0)
    assert not out.written and out.plant_path is None
    limited_s = out.loop.drive_limited_time_by_axis_s
    assert limited_s["az"] > 0.1 and limited_s["el"] == 0.0  # the idle axis' drive never limited
    assert out.problem == (
        f"the drive of az limited its current itself for {limited_s['az']:.3g} s (statusword bit 11, internal "
        "limit active): the motor did not get the current the filter was fed; lower the amplitude "
        "(--amplitude-A) or raise the drive's own current limit"
    )
    summary = json.loads((out.run_dir / "summary.json").read_text())
    assert summary["drive_limited_time_by_axis_s"] == limited_s
    assert not (out.run_dir / "plant-parameters.json").exists()


@pytest.mark.slow
def test_estimates_that_have_not_converged_are_not_written(tmp_path: Path) -> None:
    out = identify_session(session(emulator(PAPER), tmp_path), ("az",), duration_s=0.6, amplitude_A=0.3)
    assert out.axes["az"].result.parameters_released_at_s is not None
    assert out.axes["az"].result.converged_at_s is None
    assert not out.written and out.problem.startswith("az not converged within 0.6 s (the criterion's sigma and drift")


@pytest.mark.slow
def test_coulomb_friction_is_flagged_by_the_default_model_and_not_written(tmp_path: Path) -> None:
    cfg = emulator(PAPER, coulomb_az_Nm=0.2)
    out = identify_session(session(cfg, tmp_path), duration_s=3.0)
    assert not out.written and out.plant_path is None
    assert "does not fit the data of az" in out.problem
    assert out.axes["az"].verdict is Adequacy.INADEQUATE
    assert out.axes["el"].verdict is Adequacy.ADEQUATE  # the clean axis is not blamed
    assert not (out.run_dir / "plant-parameters.json").exists()
    evidence = json.loads((out.run_dir / "identification.json").read_text())
    consistency = evidence["axes"]["az"]["data"]["identification"]["consistency"]
    assert consistency["verdict"] == "inadequate" and consistency["reasons"]
    assert evidence["axes"]["az"]["adequacy"] == "inadequate"


@pytest.mark.slow
def test_with_the_coulomb_term_J_B_v_and_F_c_come_within_5_percent(tmp_path: Path) -> None:
    cfg = emulator(PAPER, coulomb_az_Nm=0.2)
    # B_v and F_c are nearly collinear at one frequency: a looser criterion for a 5 % requirement
    out = identify_session(
        session(cfg, tmp_path), ("az",), duration_s=5.0, coulomb=True,
        criterion=ConvergenceCriterion(relative_std=5e-3, relative_drift=5e-3),
    )  # fmt: skip
    assert out.written, out.problem
    r = out.axes["az"].result
    assert r.inertia is not None and r.viscous_friction is not None and r.coulomb_friction is not None
    assert relative_error(r.inertia.value, 0.1736) < 0.05
    assert relative_error(r.viscous_friction.value, 1.15) < 0.05
    assert relative_error(r.coulomb_friction.value, 0.2) < 0.05
    assert out.axes["az"].verdict is not Adequacy.INADEQUATE
    assert r.converged_at_s is not None and out.live.stopped_on_convergence
    doc = json.loads(out.plant_path.read_text())  # type: ignore[union-attr]
    assert doc["axes"]["az"]["coulomb_friction_Nm"] == r.coulomb_friction.value
    assert doc["axes"]["az"]["coulomb_friction_std_Nm"] == r.coulomb_friction.filter_std
    assert "coulomb_friction_model_error_Nm" in doc["axes"]["az"]


@pytest.mark.slow
def test_a_diverging_filter_is_one_error_and_no_result(tmp_path: Path) -> None:
    # a guess 20 times the truth: the truth lies below the filter's 0.1x bound, the estimate ends on it
    with pytest.raises(IdentificationFailedError, match=r"^az: the filter .* diverged") as info:
        identify_session(session(emulator(PAPER), tmp_path), ("az",), duration_s=2.0, initial_guesses={"az": (3.5, 1.15)})
    assert "\n" not in str(info.value)
    (run_dir,) = tmp_path.glob("*-identify-az")
    assert not (run_dir / "plant-parameters.json").exists()
    evidence = json.loads((run_dir / "identification.json").read_text())
    assert evidence["error"].startswith("az: the filter")
    assert json.loads((run_dir / "summary.json").read_text())["safe_stop_ok"] is True


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"amplitude_A": 5.0}, r"excitation amplitude 5 A on az would exceed the rig's current limit 4 A"),
        ({"axes": ("roll",)}, r"axis 'roll' is unknown: must be 'az' or 'el'"),
        ({"frequencies_hz": {"el": 8.0}}, r"frequencies 4 and 8 Hz are harmonics of each other \(8 = 2 x 4\)"),
        ({"frequencies_hz": {"el": 4.0}}, r"frequencies 4 and 4 Hz are equal"),
        ({"frequencies_hz": {"az": 1500.0}}, r"below the Nyquist frequency 1000 Hz"),
        ({"duration_s": 0.3}, r"duration 0.3 s must be longer than .* minimum time 0.5 s"),
        ({"initial_guesses": {"el": (0.06, -1.0)}}, r"initial guess of el .* must be > 0"),
        ({"initial_guesses": {"el": (0.06,)}}, r"initial guess of el \[0.06\] must be J B_v or J B_v F_c"),
    ],
)
def test_bad_input_is_refused_before_anything_runs(tmp_path: Path, kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        identify_session(Session(DEFAULT, tmp_path / "runs"), **kwargs)  # type: ignore[arg-type]
    assert "\n" not in str(info.value)
    assert not (tmp_path / "runs").exists()


def test_an_excitation_faster_than_the_slew_limit_is_refused(tmp_path: Path) -> None:
    """The injected current is clamped, not slew-limited: a sine whose change
    from one sample to the next exceeds the rig's slew limit would reach the
    drive as asked. 1 A at 400 Hz at 2 kHz steps by up to 2 sin(pi/5) A =
    1.176 A a sample (2351 A/s), against a limit of 2000 A/s; 300 Hz (1816 A/s) is allowed."""
    limits = dataclasses.replace(DEFAULT.rig.limits, slew_limit_A_per_s=2000.0)
    cfg = dataclasses.replace(DEFAULT, rig=dataclasses.replace(DEFAULT.rig, limits=limits))
    with pytest.raises(ConfigError) as info:
        identify_session(Session(cfg, tmp_path / "runs"), ("az",), frequencies_hz={"az": 400.0})
    assert str(info.value) == (
        "excitation on az, 1 A at 400 Hz, changes the current by up to 2351 A/s, beyond the rig's slew limit "
        "2000 A/s ([rig.limits] slew_limit_A_per_s): lower the amplitude or the frequency"
    )
    assert not (tmp_path / "runs").exists()
    check_excitations([AxisExcitation("az", 1.0, 300.0)], 5e-4, 4.0, 2000.0)  # within: no error


@pytest.mark.slow
def test_cli_identify_then_design_reads_the_plant_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs"
    assert main(["identify", "--axis", "el", "--duration", "3", "--lockstep", "--model", "samples",
                 "--guess-el", "0.1", "0.4", "--runs", str(out)]) == 0  # fmt: skip
    stdout = capsys.readouterr().out
    assert stdout.startswith("gimbal-rig identify el on the built-in default rig\nel: converged at ")
    assert "model samples" in stdout and "J_kgm2 = " in stdout and "model error" in stdout
    (run_dir,) = out.glob("*-identify-el")
    plant = run_dir / "plant-parameters.json"
    estimates = load_plant_parameters(plant)
    assert list(estimates) == ["el"]
    el = estimates["el"]
    # the built-in rig's emulator has no gyro noise: the truth within 0.1 % from a guess far off
    assert abs(el.inertia_kgm2 / 0.063 - 1) < 1e-3 and abs(el.viscous_friction_Nms_per_rad / 0.61 - 1) < 1e-3
    assert el.data["initial_guess"] == {"J_kgm2": 0.1, "B_v_Nms_per_rad": 0.4}
    assert (run_dir / "identification.png").read_bytes().startswith(PNG_SIGNATURE)

    doc = json.loads(plant.read_text())
    doc["axes"]["az"] = {**doc["axes"]["el"], "inertia_kgm2": 0.25, "viscous_friction_Nms_per_rad": 1.5}
    plant.write_text(json.dumps(doc))
    cfg = with_plant_parameters(DEFAULT, plant)
    spec = cfg.design_spec()
    assert (spec.azimuth.inertia_kgm2, spec.azimuth.viscous_friction_Nms_per_rad) == (0.25, 1.5)
    assert (spec.elevation.inertia_kgm2, spec.elevation.viscous_friction_Nms_per_rad) == (el.inertia_kgm2, el.viscous_friction_Nms_per_rad)
    design = tmp_path / "design"
    assert main(["design", "--plant", str(plant), "--out", str(design), "--no-plots"]) == 0
    inputs = load_artifact(design / "controller.json").design_inputs
    assert inputs["azimuth"]["inertia_kgm2"] == 0.25
    assert inputs["elevation"]["viscous_friction_Nms_per_rad"] == el.viscous_friction_Nms_per_rad


@pytest.mark.slow
def test_cli_an_inadequate_session_exits_1_with_the_evidence_kept(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(AXES_TEXT + "[emulator.az]\ncoulomb_friction_Nm = 0.2\ngyro_arw_deg_sqrt_h = 0.15\n")
    runs = tmp_path / "runs"
    assert main(["identify", "--config", str(rig), "--axis", "az", "--duration", "2", "--lockstep", "--runs", str(runs)]) == 1
    stdout = capsys.readouterr().out
    assert "az: converged" in stdout or "az: not converged" in stdout, stdout
    assert "NOT written as a result: the model (lag) does not fit the data of az" in stdout, stdout
    (run_dir,) = runs.glob("*-identify-az")
    assert not (run_dir / "plant-parameters.json").exists()
    assert (run_dir / "identification.json").exists() and (run_dir / "identification.png").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--amplitude-A", "5"], "would exceed the rig's current limit 4 A"),
        (["--axis", "roll"], "--axis 'roll': must be az, el or both"),
        (["--frequency-el-hz", "1500"], "below the Nyquist frequency 1000 Hz"),
        (["--guess-az", "0.2"], "initial guess of az [0.2] must be J B_v or J B_v F_c"),
        # within the current limit, but the paper's azimuth would turn at up to 323 deg/s (a STIM300 reads 400)
        (["--amplitude-A", "4"], "excitation 4 A at 4 Hz on az would turn it at up to 323 deg/s and 43.4 deg from "
         "where it starts on the rig file's plant, beyond [identification] max_rate_deg_s = 300: lower the amplitude "
         "or raise the frequency"),
        # and the elevation at 2 Hz would walk off 52.5 deg (the drift of the start from rest, then the swing)
        (["--axis", "el", "--frequency-el-hz", "2"], "excitation 1 A at 2 Hz on el would turn it at up to 280 deg/s "
         "and 52.5 deg from where it starts on the rig file's plant, beyond [identification] max_travel_deg = 45:"),
    ],
)  # fmt: skip
def test_cli_bad_input_is_one_line_and_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    out = tmp_path / "out"
    assert main(["identify", *argv, "--runs", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not out.exists()


def test_a_consumer_that_hangs_is_a_failed_outcome_not_a_traceback() -> None:
    """finish() raised TimeoutError, which no command catches: a traceback,
    and no identification.json. A failed outcome goes the way of any failed
    identification (the evidence written, one line)."""

    class Silent:
        def poll(self, timeout_s: float) -> bool:
            return False

    class Alive:
        exitcode = None

        def is_alive(self) -> bool:
            return True

    live = object.__new__(LiveIdentification)
    live._outcome, live._conn, live._process = None, Silent(), Alive()  # type: ignore[assignment]
    outcome = live.finish(timeout_s=0.1)
    assert outcome.error == "the live identification sent no result within 0.1 s" and outcome.results == {}


def test_the_identification_section_of_the_rig_file_is_validated(tmp_path: Path) -> None:
    from rig.config.rigfile import load_config

    for text, message in [
        ("[identification]\ninitial_guess_az = [0.2]\n", r"initial_guess_az = \[0.2\] must be empty, \[J, B_v\] or \[J, B_v, F_c\]"),
        ("[identification]\nrelative_std = 0\n", r"relative_std = 0.* out of range: must be > 0 and < 1"),
        ("[identification]\ndelay_model = 'pade9'\n", r"delay_model = 'pade9' has the wrong type: must be one of 'lag', 'pade2', 'samples'"),
        ("[identification]\nmin_time_s = 20\n", r"min_time_s = 20.0 must be below duration_s = 10.0"),
    ]:  # fmt: skip
        path = tmp_path / "rig.toml"
        path.write_text(AXES_TEXT + text)
        with pytest.raises(ConfigError, match=message):
            load_config(path)


@pytest.mark.slow
def test_guesses_model_and_criterion_come_from_the_rig_file(tmp_path: Path) -> None:
    cfg = emulator(PAPER)
    ic = dataclasses.replace(
        cfg.identification, initial_guess_el=(0.1, 0.3), delay_model=DelayModel.SAMPLES, relative_std=1e-3,
        relative_drift=1e-3, min_time_s=0.3, frequency_el_hz=5.3,
    )  # fmt: skip
    out: IdentifyOutcome = identify_session(session(dataclasses.replace(cfg, identification=ic), tmp_path), ("el",), 3.0)
    r = out.axes["el"].result
    assert r.initial_guess == {"J_kgm2": 0.1, "B_v_Nms_per_rad": 0.3}
    assert r.structure.delay is DelayModel.SAMPLES
    assert r.converged_at_s is not None and 0.3 <= r.converged_at_s < 0.5
    assert out.axes["el"].excitation.frequency_hz == 5.3
    assert r.inertia is not None and relative_error(r.inertia.value, 0.063) < 1e-3
    assert math.isfinite(r.inertia.model_error)


def test_a_malformed_plant_file_is_one_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "plant.json"
    for content, message in [
        ("not json", "not valid JSON (line 1: Expecting value)"),
        ('{"schema": "gimbal-rig/controller"}', "schema = 'gimbal-rig/controller' is another file's: must be 'gimbal-rig/plant-parameters'"),
        ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 3}', "schema_version = 3 is not supported: must be 2"),
        ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2}',
         "missing key 'axes' in top level (the identified axes); a plant file must state it"),
        ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {}}', "[axes] must have 'az' and/or 'el'"),
        ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"roll": {}}}',
         "unknown key 'roll' in [axes]; allowed: az, el"),
        ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"az": {"inertia_kgm2": 0.2}}}',
         "missing key 'inertia_std_kgm2' in [axes.az] (the filter's sigma of J, kg m^2); a plant file must state it"),
        ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"el": {"inertia_kgm2": -0.2, '
         '"inertia_std_kgm2": 0, "viscous_friction_Nms_per_rad": 1, "viscous_friction_std_Nms_per_rad": 0}}}',
         "[axes.el] inertia_kgm2 = -0.2 is out of range: must be >= 1e-06 and <= 10000"),
        ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"el": {"B_v_Nms_per_rad": 1}}}',
         "'B_v_Nms_per_rad' in [axes.el] is no longer used: write viscous_friction_Nms_per_rad"),
    ]:  # fmt: skip
        path.write_text(content)
        with pytest.raises(ConfigError) as info:
            with_plant_parameters(DEFAULT, path)
        assert str(info.value) == f"plant file {path}: {message}"


@pytest.mark.parametrize(
    ("evidence", "why"),
    [
        ({"adequacy": "inadequate"}, "adequacy = 'inadequate': the identification found its model does not fit the data"),
        ({"data": {"identification": {"parameters_released_at_s": None, "converged_at_s": None}}},
         "data.identification.parameters_released_at_s = null: the filter never updated J and B_v, they are its "
         "initial guesses"),
        ({"data": {"identification": {"parameters_released_at_s": 0.1, "converged_at_s": None}}},
         "data.identification.converged_at_s = null: the estimates had not converged"),
    ],
)  # fmt: skip
def test_design_refuses_a_plant_file_whose_own_evidence_says_it_is_no_result(
    tmp_path: Path, evidence: dict[str, object], why: str
) -> None:
    """An older or edited file: identify no longer writes these, design took them."""
    entry = {"inertia_kgm2": 0.3472, "inertia_std_kgm2": 0.3, "viscous_friction_Nms_per_rad": 2.3,
             "viscous_friction_std_Nms_per_rad": 3.2, **evidence}  # fmt: skip
    path = tmp_path / "plant.json"
    path.write_text(json.dumps({"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"el": entry}}))
    with pytest.raises(ConfigError) as info:
        with_plant_parameters(DEFAULT, path)
    assert str(info.value) == f"plant file {path}: [axes.el] {why}: identify this axis again"
    entry.pop("adequacy", None)
    entry["data"] = {"identification": {"parameters_released_at_s": 0.1, "converged_at_s": 0.9}}
    path.write_text(json.dumps({"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"el": entry}}))
    assert with_plant_parameters(DEFAULT, path).axes.el.inertia_kgm2 == 0.3472  # a converged one is taken


def test_design_refuses_a_plant_file_identified_through_another_K_a_K_t_or_gyro(tmp_path: Path) -> None:
    """J and B_v come out of torque = K_a K_t i and the gyro's model: a rig file
    whose [plant] says otherwise would design for a gimbal the estimates are not of."""
    identified = {name: getattr(DEFAULT.plant, name) for name in
                  ("amplifier_gain_A_per_A", "torque_constant_Nm_per_A", "gyro_natural_frequency_rad_s",
                   "gyro_damping", "gyro_delay_s")}  # fmt: skip
    entry = {"inertia_kgm2": 0.3472, "inertia_std_kgm2": 3e-4, "viscous_friction_Nms_per_rad": 2.3,
             "viscous_friction_std_Nms_per_rad": 3e-3, "data": {"plant": identified}}  # fmt: skip
    path = tmp_path / "plant.json"
    path.write_text(json.dumps({"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"az": entry}}))
    assert with_plant_parameters(DEFAULT, path).axes.az.inertia_kgm2 == 0.3472
    other = dataclasses.replace(DEFAULT, plant=dataclasses.replace(DEFAULT.plant, amplifier_gain_A_per_A=2.5, gyro_delay_s=0.003))
    with pytest.raises(ConfigError) as info:
        with_plant_parameters(other, path)
    assert str(info.value) == (
        f"plant file {path}: [axes.az] was identified through another [plant] than the rig file's {other.source}: "
        "amplifier_gain_A_per_A = 2 (the rig file: 2.5), gyro_delay_s = 0.0045 (the rig file: 0.003); J and B_v were "
        "estimated through those values (torque = K_a K_t i, the gyro's model): identify again with this rig file, "
        "or design with the rig file it was identified with"
    )
    del entry["data"]
    path.write_text(json.dumps({"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"az": entry}}))
    assert with_plant_parameters(other, path).axes.az.inertia_kgm2 == 0.3472  # written by hand: nothing to compare


def test_design_with_a_malformed_plant_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "plant.json"
    path.write_text('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"az": []}}')
    assert main(["design", "--plant", str(path), "--out", str(tmp_path / "o"), "--no-plots"]) == 2
    assert capsys.readouterr().err == f"gimbal-rig design: plant file {path}: [axes.az] must be a table, got []\n"
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_ctrl_c_ends_in_the_safe_stop_and_nothing_is_written(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    rig = tmp_path / "rig.toml"
    rig.write_text(AXES_TEXT + "[identification]\nduration_s = 60\nmin_time_s = 50\n")  # never converges before the signal
    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "identify", "--config", str(rig), "--lockstep", "--runs", str(runs)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list(runs.glob("*/samples/block-*.npy")):
            time.sleep(0.05)
        # the whole process group, as a terminal's Ctrl-C: the consumer process gets it too
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, out + err
    (run_dir,) = runs.glob("*-identify-az-el")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "interrupted" and summary["safe_stop_ok"] is True
    for axis in ("az", "el"):
        drive = summary["emulated_drives_after_stop"][axis]
        assert drive["state"] != "OPERATION_ENABLED" and drive["current_ref_A"] == 0.0
    assert not (run_dir / "plant-parameters.json").exists()
    assert "NOT written as a result: interrupted" in out
    assert "Traceback" not in err, err


@pytest.mark.slow
def test_the_model_error_run_after_the_live_filter_is_the_identifiers_own() -> None:
    """The consumer runs the model error's filter after the live one, over the same rows:
    the same numbers as :class:`OnlineIdentifier` running both side by side."""
    from identification import AxisModel, OnlineIdentifier
    from identification.ekf import EkfTuning
    from identification.model import ModelStructure
    from identification.online import reference_structure_for
    from rig.jobs.identify_live import AxisPlan, _with_model_error
    from tests.identification.truth import measured_rates, sine

    u = sine(1.0)
    y = measured_rates(u, seed=3)
    structure, criterion = ModelStructure(), ConvergenceCriterion()
    both = OnlineIdentifier(AxisModel(), 5e-4, 0.3, 0.6, structure=structure, criterion=criterion, capacity_s=1.0)
    both.feed_block(u, y)
    expected = both.result()
    plan = AxisPlan("az", AxisModel(), (0.3, 0.6, 0.0), structure, EkfTuning(), criterion)
    live, ref = plan.identifier(5e-4, 1.0), plan.identifier(5e-4, 1.0, reference_structure_for(structure))
    live.feed_block(u, y)
    ref.feed_block(u, y)
    got = _with_model_error(live.result(), ref.result())
    assert got.reference_structure == expected.reference_structure
    for p, q in zip(got.parameters, expected.parameters, strict=True):
        assert (p.name, p.value, p.filter_std, p.model_error_source) == (q.name, q.value, q.filter_std, q.model_error_source)
        assert p.model_error == pytest.approx(q.model_error, rel=1e-12, abs=1e-15)


@pytest.mark.slow
def test_drives_that_cannot_be_enabled_are_the_error_not_the_identification(tmp_path: Path) -> None:
    from rig.errors import SafetyStopError

    # an EPOS4-like drive refuses the 500 us cycle: the loop never runs
    cfg = dataclasses.replace(DEFAULT, emulator=dataclasses.replace(DEFAULT.emulator, drive_profile="epos4"))
    with pytest.raises(SafetyStopError, match=r"drives could not be enabled: node 1: the drive refuses a cycle of 500 µs") as info:
        identify_session(session(cfg, tmp_path), duration_s=2.0)
    assert "\n" not in str(info.value)
    (run_dir,) = tmp_path.glob("*-identify-az-el")
    assert not (run_dir / "plant-parameters.json").exists()
    assert json.loads((run_dir / "identification.json").read_text())["error"]
