"""The controller artifact (controller.json) and the design report written by
`design_to_directory`; `load_artifact` refuses every malformed artifact with
one ConfigError, in the rig file's words: the key, the value, what is allowed."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.artifact import SCHEMA, SIGN_CONVENTION, ControllerArtifact, check_fits
from controller.errors import ArtifactError, ControllerError
from rig.config.artifact_file import load_artifact, parse_artifact
from rig.config.rigfile import DEFAULT
from rig.errors import ConfigError
from rig.jobs.design import DesignOutputs, design_to_directory

FIGURE_KEYS = {
    "closed_loop_stable",
    "nominal_performance_peak",
    "nominal_performance_peak_hz",
    "robust_stability_peak",
    "robust_stability_peak_hz",
    "robust_performance_peak",
    "robust_performance_peak_hz",
}
LOOPS = ("continuous_full", "continuous_reduced", "discrete")


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> DesignOutputs:
    return design_to_directory(DEFAULT, tmp_path_factory.mktemp("design"), plots=False)


@pytest.fixture(scope="module")
def document(outputs: DesignOutputs) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(outputs.controller_path.read_text())
    return doc


@pytest.fixture()
def doc(document: dict[str, Any]) -> dict[str, Any]:
    """A fresh copy of the good document, to break."""
    return copy.deepcopy(document)


def artifact_error(tmp_path: Path, content: Any) -> str:
    path = tmp_path / "controller.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(ConfigError) as info:
        load_artifact(path)
    message = str(info.value)
    assert message.startswith(f"controller artifact {path}: ")
    assert "\n" not in message
    return message[len(f"controller artifact {path}: ") :]


# --- what design_to_directory writes -----------------------------------------


def test_writes_the_artifact_and_the_report(outputs: DesignOutputs) -> None:
    out_dir = outputs.controller_path.parent
    assert outputs.controller_path == out_dir / "controller.json"
    assert outputs.report_path == out_dir / "design-report.json"
    assert sorted(p.name for p in out_dir.iterdir()) == ["controller.json", "design-report.json"]
    assert outputs.plot_paths == []


def test_artifact_keys(document: dict[str, Any]) -> None:
    required = {
        "schema",
        "schema_version",
        "sample_time_s",
        "discrete",
        "continuous",
        "inputs",
        "outputs",
        "sign_convention",
        "design_inputs",
        "robustness",
        "versions",
        "computation_delay_samples",
    }
    assert required <= set(document)
    assert document["schema"] == SCHEMA == "gimbal-rig/controller"
    assert document["schema_version"] == 1
    assert document["sample_time_s"] == pytest.approx(1 / 2000, rel=1e-12)
    assert document["sign_convention"] == SIGN_CONVENTION == "u = K e, e = r - y"
    assert document["computation_delay_samples"] == 1


def test_artifact_inputs_and_outputs_have_names_and_units(document: dict[str, Any]) -> None:
    assert document["inputs"] == [
        {"name": "e_az", "unit": "rad/s"},
        {"name": "e_el", "unit": "rad/s"},
    ]
    assert document["outputs"] == [
        {"name": "i_ref_az", "unit": "A"},
        {"name": "i_ref_el", "unit": "A"},
    ]


@pytest.mark.parametrize("section", ["discrete", "continuous", "continuous_full"])
def test_matrices_are_lists_of_rows(document: dict[str, Any], section: str) -> None:
    m = document[section]
    n = len(m["A"])
    assert n == (14 if section == "continuous_full" else 12)
    for key, rows, cols in (("A", n, n), ("B", n, 2), ("C", 2, n), ("D", 2, 2)):
        assert isinstance(m[key], list) and len(m[key]) == rows
        assert all(isinstance(r, list) and len(r) == cols for r in m[key])
        assert all(isinstance(x, float) for r in m[key] for x in r)


def test_discrete_states_its_method(document: dict[str, Any]) -> None:
    assert document["discrete"]["method"] == "tustin"
    assert document["discrete"]["prewarp_hz"] is None


def test_the_design_method_and_the_delay_it_was_made_for(document: dict[str, Any]) -> None:
    assert document["design_method"] == "paper"
    assert (document["computation_delay_samples"], document["computation_delay_fraction"]) == (1, 0.0)
    assert document["tuning"] is None


def test_an_artifact_from_before_the_design_method_is_the_papers(tmp_path: Path, doc: dict[str, Any]) -> None:
    for key in ("design_method", "computation_delay_fraction", "tuning"):
        del doc[key]
    path = tmp_path / "controller.json"
    path.write_text(json.dumps(doc))
    art = load_artifact(path)
    assert (art.design_method, art.computation_delay_fraction) == ("paper", 0.0)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        (
            "design_method",
            "magic",
            "design_method = 'magic' has the wrong type: must be one of 'paper', 'delay-aware', 'pade-hold-delay'",
        ),
        ("computation_delay_fraction", 1.0, "computation_delay_fraction = 1.0 is out of range: must be >= 0 and < 1"),
        ("computation_delay_fraction", "0.5", "computation_delay_fraction = '0.5' has the wrong type: must be a number"),
    ],
)
def test_a_bad_method_or_fraction_is_refused(
    tmp_path: Path, doc: dict[str, Any], key: str, value: Any, message: str
) -> None:
    doc[key] = value
    assert artifact_error(tmp_path, doc) == message


def test_design_inputs_are_the_spec(document: dict[str, Any]) -> None:
    d = document["design_inputs"]
    assert (d["design"], d["rho"], d["sample_rate_hz"], d["reduced_order"]) == (2, 1e-4, 2000.0, 12)
    assert d["state_weight"] == "output"
    assert d["azimuth"]["inertia_kgm2"] == 0.1736
    assert d["elevation"]["viscous_friction_Nms_per_rad"] == 0.61
    assert d["weights"]["performance"] == {
        "peak_M_s": 3.162,
        "epsilon": 0.01,
        "damping_xi": 0.5,
        "bandwidth_hz": 10.0,
    }


def test_robustness_and_versions_in_the_artifact(
    document: dict[str, Any], outputs: DesignOutputs
) -> None:
    assert set(document["robustness"]) == set(LOOPS)
    for loop in LOOPS:
        assert set(document["robustness"][loop]) == FIGURE_KEYS
    assert document["robustness"]["discrete"] == outputs.result.figures_discrete.to_json()
    assert {"gimbal-rig", "control", "numpy", "scipy", "slycot"} <= set(document["versions"])
    assert document["versions"]["gimbal-rig"] == "0.1.0"


def test_report_has_the_three_tests_for_each_loop(outputs: DesignOutputs) -> None:
    report = json.loads(outputs.report_path.read_text())
    for loop in LOOPS:
        figures = report[loop]
        assert set(figures) >= FIGURE_KEYS
        assert figures["closed_loop_stable"] is True
        # design 2, rho = 1e-4 (§5.2): nominal performance and robust
        # stability hold with margin, robust performance is about 1.
        assert 0.5 < figures["nominal_performance_peak"] < 1.0
        assert 0.2 < figures["robust_stability_peak"] < 1.0
        assert figures["robust_performance_peak"] == pytest.approx(1.0, abs=0.03)
    assert (report["design"], report["rho"]) == (2, 1e-4)
    assert (report["order_full"], report["order_reduced"]) == (14, 12)
    assert report["rig_file"] == "built-in default"


# --- load_artifact ------------------------------------------------------------


def test_load_round_trips_exactly(outputs: DesignOutputs) -> None:
    art = load_artifact(outputs.controller_path)
    assert isinstance(art, ControllerArtifact)
    assert art.path == outputs.controller_path
    assert art.sample_time_s == 1 / 2000
    assert art.discrete.dt == 1 / 2000
    assert art.n_states == 12
    assert art.computation_delay_samples == 1
    for key in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(art.discrete, key), getattr(outputs.result.discrete, key))
        np.testing.assert_array_equal(getattr(art.continuous, key), getattr(outputs.result.reduced, key))
    assert art.design_inputs["rho"] == 1e-4
    assert set(art.robustness) == set(LOOPS)


def test_not_json(tmp_path: Path) -> None:
    assert artifact_error(tmp_path, "{not json") == (
        "not valid JSON (line 1: Expecting property name enclosed in double quotes)"
    )


def test_unreadable(tmp_path: Path) -> None:
    path = tmp_path / "absent.json"
    with pytest.raises(ConfigError, match=r"absent\.json: cannot be read \(No such file or directory\)"):
        load_artifact(path)


def test_not_an_object(tmp_path: Path) -> None:
    assert artifact_error(tmp_path, [1, 2]) == "top level must be a table (a JSON object), got list"


def test_wrong_schema(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["schema"] = "someone-else/controller"
    assert artifact_error(tmp_path, doc) == (
        "schema = 'someone-else/controller' is another file's: must be 'gimbal-rig/controller'"
    )


def test_wrong_schema_version(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["schema_version"] = 2
    assert artifact_error(tmp_path, doc) == "schema_version = 2 is not supported: must be 1"


def test_missing_discrete_a(tmp_path: Path, doc: dict[str, Any]) -> None:
    del doc["discrete"]["A"]
    assert artifact_error(tmp_path, doc) == (
        "missing key 'A' in [discrete] (state matrix A, n x n, a list of rows); a controller artifact must state it"
    )


def test_b_with_three_columns(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["discrete"]["B"] = [[*row, 0.0] for row in doc["discrete"]["B"]]
    assert artifact_error(tmp_path, doc) == (
        "[discrete] must be A n×n, B n×2, C 2×n, D 2×2 (2 rate errors in, 2 currents out); "
        "got A (12, 12), B (12, 3), C (2, 12), D (2, 2)"
    )


def test_ragged_matrix(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["continuous"]["C"][1] = doc["continuous"]["C"][1][:-1]
    assert artifact_error(tmp_path, doc) == (
        "[continuous] C has rows of [11, 12] numbers: a matrix has rows of one length"
    )


def test_nan_in_a_matrix(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["discrete"]["D"][0][1] = float("nan")
    assert artifact_error(tmp_path, json.dumps(doc)) == "[discrete] D[0][1] = nan is out of range: must be finite"


def test_null_in_a_matrix(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["discrete"]["A"][3][4] = None
    assert artifact_error(tmp_path, doc) == "[discrete] A[3][4] = None has the wrong type: must be a number"


def test_unstable_discrete_controller(tmp_path: Path, doc: dict[str, Any]) -> None:
    a = np.array(doc["discrete"]["A"])
    radius = np.abs(np.linalg.eigvals(a)).max()
    assert 0.99 < radius < 1.0
    doc["discrete"]["A"] = (a * 1.01 / radius).tolist()
    message = artifact_error(tmp_path, doc)
    assert message == "[discrete] the controller is unstable (|pole| = 1.01)"


def test_unstable_continuous_controller(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["continuous"]["A"] = (-np.array(doc["continuous"]["A"])).tolist()
    assert artifact_error(tmp_path, doc).startswith("[continuous] the controller is unstable (pole at ")


def test_the_full_order_controller_is_kept_for_the_record_not_judged_stable(tmp_path: Path, doc: dict[str, Any]) -> None:
    """An LQG controller need not be stable itself; the full order never runs."""
    doc["continuous_full"]["A"] = (-np.array(doc["continuous_full"]["A"])).tolist()
    path = tmp_path / "controller.json"
    path.write_text(json.dumps(doc))
    assert load_artifact(path).discrete.nstates == len(doc["discrete"]["A"])
    doc["continuous_full"]["B"] = doc["continuous_full"]["B"][:-1]  # its shape still counts
    assert artifact_error(tmp_path, doc).startswith("[continuous_full] must be A n×n, B n×2")


@pytest.mark.parametrize("digits", [400, 5000])
def test_an_integer_beyond_any_float_is_a_one_line_refusal(tmp_path: Path, doc: dict[str, Any], digits: int) -> None:
    text = json.dumps(doc).replace('"sample_time_s": 0.0005', '"sample_time_s": 1' + "0" * digits, 1)
    assert "0" * digits in text
    message = artifact_error(tmp_path, text)
    if digits < 4300:  # Python's JSON reads it: the range check refuses it
        assert message.startswith("sample_time_s = 1000") and message.endswith(
            "... is out of range: must be > 0 and < 1"
        ), message
    else:  # beyond the digits Python converts: the reader refuses it
        assert message.startswith("not valid JSON here (Exceeds the limit (4300 digits)"), message


def test_mismatched_orders(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["continuous"] = doc["continuous_full"]
    assert artifact_error(tmp_path, doc) == (
        "continuous (14 states) and discrete (12) differ in order"
    )


@pytest.mark.parametrize(
    ("dt", "message"),
    [
        (0, "sample_time_s = 0.0 is out of range: must be > 0 and < 1"),
        (-5e-4, "sample_time_s = -0.0005 is out of range: must be > 0 and < 1"),
        (1.0, "sample_time_s = 1.0 is out of range: must be > 0 and < 1"),
        ("0.0005", "sample_time_s = '0.0005' has the wrong type: must be a number"),
        (None, "sample_time_s = None has the wrong type: must be a number"),
        (True, "sample_time_s = True has the wrong type: must be a number"),
    ],
)
def test_bad_sample_time(tmp_path: Path, doc: dict[str, Any], dt: Any, message: str) -> None:
    doc["sample_time_s"] = dt
    assert artifact_error(tmp_path, doc) == message


def test_missing_sample_time(tmp_path: Path, doc: dict[str, Any]) -> None:
    del doc["sample_time_s"]
    assert artifact_error(tmp_path, doc) == (
        "missing key 'sample_time_s' in top level (the discrete controller's sample time, s); "
        "a controller artifact must state it"
    )


def test_an_unknown_key_is_refused_as_in_a_rig_file(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["discrete"]["E"] = [[1.0]]
    assert artifact_error(tmp_path, doc) == "unknown key 'E' in [discrete]; allowed: A, B, C, D, method, prewarp_hz"
    del doc["discrete"]["E"]
    doc["gain_scheduling"] = True
    assert artifact_error(tmp_path, doc).startswith("unknown key 'gain_scheduling' in top level; allowed: computation_")


def test_a_prewarp_frequency_is_a_positive_number_or_null(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["discrete"]["prewarp_hz"] = -3
    assert artifact_error(tmp_path, doc) == "[discrete] prewarp_hz = -3.0 is out of range: must be > 0"
    doc["discrete"]["prewarp_hz"] = 30.0
    path = tmp_path / "controller.json"
    path.write_text(json.dumps(doc))
    load_artifact(path)


def test_wrong_sign_convention(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["sign_convention"] = "u = -K y"
    assert artifact_error(tmp_path, doc) == (
        "sign_convention = 'u = -K y' must be 'u = K e, e = r - y'"
    )


def test_swapped_inputs(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["inputs"].reverse()
    assert artifact_error(tmp_path, doc) == (
        "inputs = [{'name': 'e_el', 'unit': 'rad/s'}, {'name': 'e_az', 'unit': 'rad/s'}] "
        "must be [{'name': 'e_az', 'unit': 'rad/s'}, {'name': 'e_el', 'unit': 'rad/s'}]"
    )


def test_parse_artifact_names_its_source(doc: dict[str, Any]) -> None:
    doc["schema_version"] = "1"
    with pytest.raises(ConfigError, match=r"^controller artifact: schema_version = '1' is not supported: must be 1$"):
        parse_artifact(doc)


def test_artifact_error_is_a_controller_error() -> None:
    assert issubclass(ArtifactError, ControllerError)


# --- check_fits ---------------------------------------------------------------


def test_check_fits_accepts_the_rig_rate(outputs: DesignOutputs) -> None:
    check_fits(load_artifact(outputs.controller_path), DEFAULT.rig.sample_time_s)


def test_check_fits_refuses_a_1_khz_artifact_on_a_2_khz_rig(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["sample_time_s"] = 1e-3
    path = tmp_path / "controller.json"
    path.write_text(json.dumps(doc))
    art = load_artifact(path)
    with pytest.raises(ArtifactError) as info:
        check_fits(art, 1 / 2000)
    assert str(info.value) == (
        f"controller artifact {path} was discretized at 1 ms (1000 Hz) but the rig samples at "
        "0.5 ms (2000 Hz); run `gimbal-rig design` for this rig"
    )


# --- one machinery: the three files' errors read alike -------------------------


def test_the_rig_file_the_artifact_and_the_plant_file_word_a_mistake_alike(tmp_path: Path, doc: dict[str, Any]) -> None:
    """The same mistake (a value out of range, an unknown key, a wrong type)
    is the same one line in every file: where, the key, the value, what is allowed."""
    from rig.config.plant_file import load_plant_parameters
    from rig.config.rigfile import load_config

    def error(load: Any, path: Path, text: str) -> str:
        path.write_text(text)
        with pytest.raises(ConfigError) as info:
            load(path)
        return str(info.value)

    rig, plant, artifact = tmp_path / "rig.toml", tmp_path / "plant.json", tmp_path / "controller.json"
    axes = "[axes.el]\ninertia_kgm2 = 0.063\nviscous_friction_Nms_per_rad = 0.61\n"
    estimate = {"inertia_std_kgm2": 0.0, "viscous_friction_Nms_per_rad": 1.15, "viscous_friction_std_Nms_per_rad": 0.0}

    def plant_text(**az: Any) -> str:
        return json.dumps({"schema": "gimbal-rig/plant-parameters", "schema_version": 2, "axes": {"az": {**estimate, **az}}})

    def rig_text(line: str) -> str:
        return f"[axes.az]\nviscous_friction_Nms_per_rad = 1.15\n{line}\n{axes}"

    out_of_range = "[axes.az] inertia_kgm2 = -0.2 is out of range: must be >= 1e-06 and <= 10000"
    assert error(load_config, rig, rig_text("inertia_kgm2 = -0.2")) == f"rig file {rig}: {out_of_range}"
    assert error(load_plant_parameters, plant, plant_text(inertia_kgm2=-0.2)) == f"plant file {plant}: {out_of_range}"
    doc["computation_delay_samples"] = -1
    assert error(load_artifact, artifact, json.dumps(doc)) == (
        f"controller artifact {artifact}: computation_delay_samples = -1 is out of range: must be >= 0"
    )
    doc["computation_delay_samples"] = 1

    wrong_type = "[axes.az] inertia_kgm2 = 'heavy' has the wrong type: must be a number"
    assert error(load_config, rig, rig_text('inertia_kgm2 = "heavy"')) == f"rig file {rig}: {wrong_type}"
    assert error(load_plant_parameters, plant, plant_text(inertia_kgm2="heavy")) == f"plant file {plant}: {wrong_type}"

    assert error(load_config, rig, rig_text("inertia_kgm2 = 0.2\ninertia = 0.2")).startswith(
        f"rig file {rig}: unknown key 'inertia' in [axes.az]; allowed: inertia_kgm2, node_id, "
    )
    assert error(load_plant_parameters, plant, plant_text(inertia_kgm2=0.2, inertia=0.2)).startswith(
        f"plant file {plant}: unknown key 'inertia' in [axes.az]; allowed: adequacy, coulomb_friction_Nm, "
    )
    doc["discrete"]["inertia"] = 0.2
    assert error(load_artifact, artifact, json.dumps(doc)) == (
        f"controller artifact {artifact}: unknown key 'inertia' in [discrete]; allowed: A, B, C, D, method, prewarp_hz"
    )


def test_check_fits_refuses_an_artifact_designed_for_another_plant(outputs: DesignOutputs) -> None:
    art = load_artifact(outputs.controller_path)
    az, el = DEFAULT.axis_parameters("az"), DEFAULT.axis_parameters("el")
    check_fits(art, DEFAULT.rig.sample_time_s, plant=(az, el))  # designed for the rig file's plant
    heavier = dataclasses.replace(el, inertia_kgm2=0.08)
    with pytest.raises(ArtifactError) as info:
        check_fits(art, DEFAULT.rig.sample_time_s, plant=(az, heavier))
    assert str(info.value) == (
        f"controller artifact {outputs.controller_path} was designed for another plant: "
        "elevation inertia_kgm2 0.063 (the rig: 0.08); "
        "give the plant-parameter file its design used (--plant) or design for this rig"
    )
    # an artifact without design inputs (written by hand) cannot be compared, and is not refused for it
    check_fits(dataclasses.replace(art, design_inputs={}), DEFAULT.rig.sample_time_s, plant=(az, heavier))
