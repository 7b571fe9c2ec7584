"""`gimbal-rig init` and `gimbal-rig design`, run in-process through rig.cli.main.main."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from rig.cli.main import main
from rig.config.artifact_file import load_artifact
from rig.config.rigfile import DEFAULT, default_config_text, load_config

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_init_writes_the_default_rig_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "rig.toml"
    assert main(["init", str(path)]) == 0
    assert path.read_text() == default_config_text()
    assert load_config(path) == DEFAULT
    assert capsys.readouterr().out == f"wrote {path}\n"


def test_init_refuses_to_overwrite_without_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "rig.toml"
    path.write_text("# mine\n")
    assert main(["init", str(path)]) == 2
    assert path.read_text() == "# mine\n"
    assert capsys.readouterr().err == f"gimbal-rig init: {path} exists; use --force to overwrite\n"
    assert main(["init", str(path), "--force"]) == 0
    assert load_config(path) == DEFAULT


@pytest.mark.slow
def test_design_writes_artifact_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["design", "--no-compare", "--out", str(out), "--no-plots"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["controller.json", "design-report.json"]
    art = load_artifact(out / "controller.json")
    assert art.sample_time_s == 1 / 2000
    report = json.loads((out / "design-report.json").read_text())
    assert (report["design"], report["rho"]) == (2, 1e-4)
    stdout = capsys.readouterr().out
    assert stdout.startswith("design 2, rho = 0.0001: controller order 14 -> 12")
    assert f"wrote {out / 'controller.json'}, {out / 'design-report.json'}\n" in stdout


def test_design_with_a_bad_config_is_one_line_naming_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(default_config_text().replace("rho = 0.0001", "rho = -1.0"))
    out = tmp_path / "out"
    assert main(["design", "--config", str(bad), "--no-compare", "--out", str(out), "--no-plots"]) == 2
    captured = capsys.readouterr()
    assert captured.err == (
        f"gimbal-rig design: rig file {bad}: [design] rho = -1.0 is out of range: must be >= 1e-12 and <= 1e+06\n"
    )
    assert captured.out == ""
    assert not out.exists()


@pytest.mark.slow
def test_design_reads_the_config(tmp_path: Path) -> None:
    cfg = tmp_path / "rig.toml"
    cfg.write_text(default_config_text().replace("sample_rate_hz = 2000.0", "sample_rate_hz = 1000.0"))
    out = tmp_path / "out"
    assert main(["design", "--config", str(cfg), "--no-compare", "--out", str(out), "--no-plots"]) == 0
    assert load_artifact(out / "controller.json").sample_time_s == 1 / 1000
    assert json.loads((out / "design-report.json").read_text())["rig_file"] == str(cfg)


@pytest.mark.slow
def test_design_1_does_not_recover(tmp_path: Path) -> None:
    """§5.1: design 1 (the eq 18 weight as shaping filter) misses nominal performance."""
    out = tmp_path / "out"
    assert main(["design", "--design", "1", "--rho", "1e-3", "--no-compare", "--out", str(out), "--no-plots"]) == 0
    report = json.loads((out / "design-report.json").read_text())
    assert (report["design"], report["rho"]) == (1, 1e-3)
    assert report["continuous_full"]["nominal_performance_peak"] > 1.0
    assert report["discrete"]["nominal_performance_peak"] > 1.0


@pytest.mark.slow
def test_design_at_1_khz_delay_aware_records_its_method_and_delay_beside_the_papers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["design", "--rate", "1000", "--method", "delay-aware", "--out", str(out), "--no-plots"]) == 0
    doc = json.loads((out / "controller.json").read_text())
    assert doc["sample_time_s"] == 1e-3
    assert (doc["design_method"], doc["computation_delay_samples"], doc["computation_delay_fraction"]) == (
        "delay-aware", 1, 0.0
    )
    assert doc["discrete"]["method"] == "discrete-synthesis"
    assert doc["tuning"]["start_rho"] == 1e-4 and doc["tuning"]["rho"] == doc["design_inputs"]["rho"]
    assert doc["design_inputs"]["method"] == "delay-aware" and doc["design_inputs"]["tune"] is False
    art = load_artifact(out / "controller.json")
    assert (art.design_method, art.n_states) == ("delay-aware", 12)
    report = json.loads((out / "design-report.json").read_text())
    side = report["comparison"]
    assert set(side) == {"delay-aware", "paper"}
    for method in side.values():
        assert set(method) >= {"continuous_full", "continuous_reduced", "discrete"}
    da, paper = side["delay-aware"]["discrete"], side["paper"]["discrete"]
    assert da["nominal_performance_peak"] < 1 and da["robust_stability_peak"] < 1
    assert da["robust_performance_peak"] <= 1.0 < paper["robust_performance_peak"]
    stdout = capsys.readouterr().out
    assert "discrete at 1000 Hz with 1 sample(s) delay (delay-aware method)" in stdout.splitlines()[0]
    rows = [line.split() for line in stdout.splitlines() if line.startswith(("paper ", "delay-aware "))]
    assert [(r[0], " ".join(r[1:4])) for r in rows] == [
        ("delay-aware", "continuous, full yes"),
        ("delay-aware", "continuous, reduced yes"),
        ("delay-aware", "sampled, 1000 Hz"),
        ("paper", "continuous, full yes"),
        ("paper", "continuous, reduced yes"),
        ("paper", "sampled, 1000 Hz"),
        ("paper", "sampled, 2000 Hz"),
    ]
    assert float(rows[2][7]) == pytest.approx(da["robust_performance_peak"], abs=1e-4)
    assert rows[2][8] == "pass" and rows[5][8] == "FAIL"


@pytest.mark.slow
def test_the_rig_files_method_and_delay_are_the_designs(tmp_path: Path) -> None:
    cfg = tmp_path / "rig.toml"
    text = default_config_text().replace('method = "paper"', 'method = "delay-aware"')
    cfg.write_text(text.replace("computation_delay_fraction = 0.0", "computation_delay_fraction = 0.25"))
    out = tmp_path / "out"
    assert main(["design", "--config", str(cfg), "--no-compare", "--out", str(out), "--no-plots"]) == 0
    art = load_artifact(out / "controller.json")
    assert (art.design_method, art.computation_delay_samples, art.computation_delay_fraction) == ("delay-aware", 1, 0.25)
    assert art.sample_time_s == 1 / 2000


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--rate", "3000"], "gimbal-rig design: --rate 3000: [rig] sample_rate_hz = 3000.0 is out of range: must be >= 125 and <= 2000\n"),
    ],
)
def test_design_refuses_a_rate_the_rig_file_would_refuse(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["design", *argv, "--out", str(tmp_path / "out"), "--no-plots"]) == 2
    assert capsys.readouterr().err == message
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_run_and_accept_refuse_a_1_khz_controller_on_the_2_khz_rig(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["design", "--rate", "1000", "--method", "delay-aware", "--no-compare", "--out", str(out), "--no-plots"]) == 0
    capsys.readouterr()
    for command in (["run", "--duration", "0.1"], ["accept"]):
        assert main([*command, "--controller", str(out / "controller.json"), "--runs", str(tmp_path / "runs")]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"gimbal-rig {command[0]}: controller artifact {out / 'controller.json'} was discretized at 1 ms")
        assert err.endswith("but the rig samples at 0.5 ms (2000 Hz); run `gimbal-rig design` for this rig\n")


def test_a_controller_whose_sampled_loop_is_unstable_is_written_but_run_accept_and_export_refuse_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """At 125 Hz with 10 samples of computation delay (both within the rig
    file's ranges) the paper's controller closes an unstable sampled-data
    loop. The design said "FAIL (unstable)" and exited 0; run then drove it."""
    rig = tmp_path / "rig.toml"
    text = default_config_text().replace("sample_rate_hz = 2000.0", "sample_rate_hz = 125.0")
    rig.write_text(text.replace("computation_delay_samples = 1", "computation_delay_samples = 10"))
    out = tmp_path / "out"
    argv = ["--config", str(rig), "--method", "paper", "--no-compare", "--out", str(out), "--no-plots"]
    assert main(["design", *argv]) == 1
    captured = capsys.readouterr()
    assert "sampled, 125 Hz            NO       inf       inf       inf   FAIL (unstable)" in captured.out
    assert captured.err.splitlines()[-1] == (
        "gimbal-rig design: the sampled-data loop this controller closes at 125 Hz is unstable: "
        "run, accept and export refuse it; design for another rate, delay or method"
    )
    controller = out / "controller.json"
    assert load_artifact(controller).robustness["discrete"]["closed_loop_stable"] is False  # kept for the record
    refusal = (
        f"controller artifact {controller}: its design found the sampled-data loop it closes unstable (at 125 Hz "
        "with 10 sample(s) of computation delay; robustness.discrete.closed_loop_stable = false): design again "
        "for another rate, delay or method\n"
    )
    runs = str(tmp_path / "runs")
    options = {
        "run": ["--lockstep", "--duration", "0.1", "--runs", runs],
        "accept": ["--lockstep", "--runs", runs],
        "export": ["--c", str(tmp_path / "c")],
    }
    for command, extra in options.items():
        code = main([command, "--config", str(rig), "--controller", str(controller), *extra])
        assert (code, capsys.readouterr().err) == (2, f"gimbal-rig {command}: {refusal}")
    assert not (tmp_path / "runs").exists() and not (tmp_path / "c").exists()  # refused before anything was made


@pytest.mark.slow
@pytest.mark.parametrize(
    "edit",
    [
        pytest.param(lambda d: {k: [[-v for v in row] for row in d[k]] for k in ("C", "D")}, id="sign-of-K"),
        pytest.param(lambda d: {k: d[k][::-1] for k in ("C", "D")}, id="az-el-outputs-swapped"),
        pytest.param(lambda d: {"B": [[10.0 * v for v in row] for row in d["B"]]}, id="B-times-10"),
    ],
)
def test_an_artifact_edited_after_its_design_is_refused_by_the_loop_it_would_close(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: Any
) -> None:
    """Each edit loads (shapes, finite, a stable controller) and its file still
    says its design passed; the loop with the rig's plant, computed at the
    check, is unstable."""
    out = tmp_path / "out"
    assert main(["design", "--no-compare", "--out", str(out), "--no-plots"]) == 0
    doc = json.loads((out / "controller.json").read_text())
    doc["discrete"].update(edit(doc["discrete"]))
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(doc))
    load_artifact(edited)  # a well-formed artifact
    capsys.readouterr()
    assert main(["run", "--lockstep", "--duration", "0.1", "--controller", str(edited), "--runs", str(tmp_path / "runs")]) == 2
    assert capsys.readouterr().err == (
        f"gimbal-rig run: controller artifact {edited}: its discrete controller closes an unstable loop with the rig's "
        "plant (2000 Hz, 1 sample(s) of computation delay): its matrices are not a stabilizing controller of this "
        "gimbal (a sign, the axis order or a value changed after the design?); design again for this rig\n"
    )
    assert not (tmp_path / "runs").exists()


def test_design_rejects_a_design_other_than_1_or_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["design", "--design", "3"])
    assert info.value.code == 2
    assert "invalid choice: 3" in capsys.readouterr().err


@pytest.mark.slow
def test_design_with_plots_writes_figures_5_6_8(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["design", "--no-compare", "--out", str(out)]) == 0
    for name in ("figure5.png", "figure6.png", "figure8.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE), name
        assert len(data) > 10_000, name
    assert (out / "controller.json").is_file()


@pytest.mark.slow
def test_run_on_the_built_in_emulator_writes_a_run_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from rig.session.runlog import read_samples

    assert main(["run", "--duration", "0.5", "--runs", str(tmp_path)]) == 0
    (run_dir,) = tmp_path.iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "completed" and summary["samples"] == 1000
    assert len(read_samples(run_dir)) == 1000
    assert {p.name for p in run_dir.iterdir()} >= {"rig.toml", "controller.json", "samples", "summary.json"}
    assert "stopped: completed" in capsys.readouterr().out


@pytest.mark.slow
def test_demo_prints_the_attenuation_next_to_the_analytic_sensitivity(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["demo", "--runs", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith(("az ", "el "))]
    assert len(rows) == 6  # 3 tones x 2 axes
    for _axis, _f, _open, _closed, measured_db, analytic_db in rows:
        assert abs(float(measured_db) - float(analytic_db)) < 0.5
    (closed_dir,) = tmp_path.glob("*-demo-closed-loop")
    assert (closed_dir / "demo-base-motion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.count("PASS  ") == 5 and "acceptance PASSED" in out  # then the acceptance test
    (accept_dir,) = tmp_path.glob("*-accept")
    assert {"acceptance.json", "figure9.png", "junit.xml", "S_o.npz"} <= {p.name for p in accept_dir.iterdir()}
    report = json.loads((accept_dir / "acceptance.json").read_text())
    # the default multisine: a 1.25 s period (its grid reaches below the design's NP peak), 2 x 5 periods
    assert report["method"] == "multisine" and report["rig_time_s"] <= 16.0
