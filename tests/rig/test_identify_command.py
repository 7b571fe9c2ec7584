"""`gimbal-rig identify` on the built-in emulator, the plant file, and `design --plant`.

Figure: a 4 s identification of azimuth on an emulator whose truth (J 0.2,
B_v 0.9) is not the rig file's (0.1736, 1.15: the EKF's initial guess) recovers
the truth within 2 % (measured: J and B_v about 0.6-0.8 % low, the cost of the
lag of eq 12 against the emulator's exact delay).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from controller.artifact import load_artifact
from rig.cli.main import main
from rig.config.plant_file import load_plant_parameters, with_plant_parameters
from rig.config.rigfile import DEFAULT, RigConfig
from rig.errors import ConfigError
from rig.jobs.identify import identify_session
from rig.procedures.excitation import SineExcitation
from rig.session.runlog import read_samples
from rig.session.session import Session

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def with_truth(cfg: RigConfig, axis: str, J: float, B: float) -> RigConfig:
    e = cfg.emulator
    section = dataclasses.replace(getattr(e, axis), inertia_kgm2=J, viscous_friction_Nms_per_rad=B)
    return dataclasses.replace(cfg, emulator=dataclasses.replace(e, **{axis: section}))


def test_identify_on_the_emulator_recovers_its_truth(tmp_path: Path) -> None:
    cfg = with_truth(DEFAULT, "az", 0.2, 0.9)
    messages: list[str] = []
    out = identify_session(Session(cfg, tmp_path, progress=messages.append), "az", 4.0, 0.5, 4.0)
    e = out.estimate
    assert abs(e.J_kgm2 / 0.2 - 1) < 0.02, e
    assert abs(e.B_v_Nms_per_rad / 0.9 - 1) < 0.02, e
    # started from the rig file's values, far from the truth
    assert out.result.inertia_kgm2[0] == pytest.approx(0.1736, rel=0.05)
    assert e.J_std_kgm2 < out.result.inertia_std_kgm2[0] / 100
    assert out.loop.reason.value == "completed" and out.loop.samples == 8000
    # the log fed to the EKF: the sine on az, nothing on el
    samples = read_samples(out.run_dir)
    t = np.arange(samples.size) / 2000
    np.testing.assert_allclose(samples["applied_az_A"], 0.5 * np.sin(2 * np.pi * 4.0 * t), atol=1e-12)
    assert not samples["applied_el_A"].any()
    doc = json.loads(out.plant_path.read_text())
    assert list(doc["axes"]) == ["az"]
    assert doc["axes"]["az"]["J_kgm2"] == e.J_kgm2
    assert doc["axes"]["az"]["data"]["samples"] == 8000
    assert doc["axes"]["az"]["data"]["columns"] == ["applied_az_A", "rate_az_rad_s"]
    assert "filterpy" in doc["axes"]["az"]["versions"]
    assert out.plot_path.read_bytes().startswith(PNG_SIGNATURE)
    assert any(m.startswith("EKF") for m in messages)


def test_cli_identify_then_design_reads_the_plant_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs"
    assert main(["identify", "--axis", "el", "--duration", "1.5", "--runs", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert stdout.startswith("gimbal-rig identify el on the built-in default rig\nel: J = ")
    (run_dir,) = out.glob("*-identify-el")
    plant = run_dir / "plant-parameters.json"
    estimates = load_plant_parameters(plant)
    assert list(estimates) == ["el"]
    el = estimates["el"]
    assert abs(el.J_kgm2 / 0.063 - 1) < 0.02 and abs(el.B_v_Nms_per_rad / 0.61 - 1) < 0.02
    assert (run_dir / "identification-el.png").read_bytes().startswith(PNG_SIGNATURE)

    # a second session on the other axis keeps the first one's entry
    doc = json.loads(plant.read_text())
    doc["axes"]["az"] = {**doc["axes"]["el"], "J_kgm2": 0.25, "B_v_Nms_per_rad": 1.5}
    plant.write_text(json.dumps(doc))
    cfg = with_plant_parameters(DEFAULT, plant)
    spec = cfg.design_spec()
    assert (spec.azimuth.inertia_kgm2, spec.azimuth.viscous_friction_Nms_per_rad) == (0.25, 1.5)
    assert (spec.elevation.inertia_kgm2, spec.elevation.viscous_friction_Nms_per_rad) == (
        el.J_kgm2,
        el.B_v_Nms_per_rad,
    )
    assert cfg.axes.az.node_id == DEFAULT.axes.az.node_id
    assert "plant parameters (az+el)" in cfg.source

    design = tmp_path / "design"
    assert main(["design", "--plant", str(plant), "--out", str(design), "--no-plots"]) == 0
    inputs = load_artifact(design / "controller.json").design_inputs
    assert inputs["azimuth"]["inertia_kgm2"] == 0.25
    assert inputs["elevation"]["viscous_friction_Nms_per_rad"] == el.B_v_Nms_per_rad


def test_a_session_merges_into_an_existing_plant_file(tmp_path: Path) -> None:
    session, plant = Session(DEFAULT, tmp_path), tmp_path / "plant-parameters.json"
    first = identify_session(session, "el", 1.0, 0.5, 4.0, plant_path=plant)
    second = identify_session(session, "az", 1.0, 0.5, 4.0, plant_path=plant)
    assert first.plant_path == second.plant_path == plant
    assert first.run_dir != second.run_dir
    both = load_plant_parameters(second.plant_path)
    assert sorted(both) == ["az", "el"]
    assert both["el"].J_kgm2 == first.estimate.J_kgm2


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("not json", "not valid JSON"),
        ('{"schema": "gimbal-rig/controller"}', "schema is 'gimbal-rig/controller'"),
        ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 2}', "schema_version is 2, expected 1"),
        ('{"schema": "gimbal-rig/plant-parameters", "schema_version": 1, "axes": {}}', "'axes' must be a table"),
        (
            '{"schema": "gimbal-rig/plant-parameters", "schema_version": 1, "axes": {"roll": {}}}',
            "unknown axis 'roll'",
        ),
        (
            '{"schema": "gimbal-rig/plant-parameters", "schema_version": 1, "axes": {"az": {"J_kgm2": 0.2}}}',
            "axes.az.J_std_kgm2 is missing",
        ),
        (
            '{"schema": "gimbal-rig/plant-parameters", "schema_version": 1, "axes": {"el": {"J_kgm2": -0.2, '
            '"J_std_kgm2": 0, "B_v_Nms_per_rad": 1, "B_v_std_Nms_per_rad": 0}}}',
            r"axes.el.J_kgm2 = -0.2 must be a finite number > 0",
        ),
        (
            '{"schema": "gimbal-rig/plant-parameters", "schema_version": 1, "axes": {"el": {"J_kgm2": 0.2, '
            '"J_std_kgm2": 0, "B_v_Nms_per_rad": "1", "B_v_std_Nms_per_rad": 0}}}',
            r"axes.el.B_v_Nms_per_rad = '1' must be a finite number > 0",
        ),
    ],
)
def test_a_malformed_plant_file_is_one_clear_error(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "plant.json"
    path.write_text(content)
    with pytest.raises(ConfigError, match=message):
        with_plant_parameters(DEFAULT, path)


def test_design_with_a_malformed_plant_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "plant.json"
    path.write_text('{"schema": "gimbal-rig/plant-parameters", "schema_version": 1, "axes": {"az": []}}')
    assert main(["design", "--plant", str(path), "--out", str(tmp_path / "o"), "--no-plots"]) == 2
    assert capsys.readouterr().err == f"gimbal-rig design: plant file {path}: axes.az must be a table\n"
    assert not (tmp_path / "o").exists()
    missing = tmp_path / "nope.json"
    assert main(["design", "--plant", str(missing), "--no-plots"]) == 2
    assert "cannot be read" in capsys.readouterr().err


def test_identify_refuses_bad_arguments_before_enabling_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["identify", "--amplitude-A", "5", "--runs", str(out)]) == 2
    assert "at most the rig's current limit 4 A" in capsys.readouterr().err
    assert main(["identify", "--frequency-hz", "1500", "--runs", str(out)]) == 2
    assert "below the Nyquist frequency 1000 Hz" in capsys.readouterr().err
    assert main(["identify", "--duration", "0.2", "--runs", str(out)]) == 2
    assert "at least 1 s" in capsys.readouterr().err
    assert not out.exists()


def test_the_excitation_is_a_sine_on_one_axis_clamped() -> None:
    x = SineExcitation("el", 1.0, 4.0, 1 / 2000, current_limit_A=4.0)
    u = np.array([x.step(np.zeros(2)).copy() for _ in range(500)])
    t = np.arange(500) / 2000
    np.testing.assert_allclose(u[:, 1], np.sin(2 * np.pi * 4 * t), atol=1e-12)
    assert not u[:, 0].any() and not x.saturated.any()
    x = SineExcitation("az", 2.0, 4.0, 1 / 2000, current_limit_A=2.0)
    x.current_limit_A = 1.0  # e.g. a limit lowered after construction: the clamp holds
    applied, computed, saturated = [], [], []
    for _ in range(500):
        applied.append(x.step(np.zeros(2))[0])
        computed.append(x.u[0])
        saturated.append(bool(x.saturated[0]))
    assert max(applied) == 1.0 and min(applied) == -1.0
    assert max(computed) == pytest.approx(2.0, rel=1e-3)  # ``u`` is the unclamped command, as logged
    assert saturated == [abs(c) > 1.0 for c in computed] and any(saturated)
    with pytest.raises(ConfigError, match="'roll' must be 'az' or 'el'"):
        SineExcitation("roll", 1.0, 4.0, 1 / 2000, 4.0)
