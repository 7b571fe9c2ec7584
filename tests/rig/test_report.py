"""`gimbal-rig report` and the Python API: a finished run read back, drawn and paged."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from rig.cli.main import main
from rig.config.rigfile import DEFAULT
from rig.errors import ConfigError
from rig.jobs.run import open_loop_controller
from rig.reports.run_figures import envelope
from rig.session.runs import open_run
from rig.session.session import Session

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    session = Session(DEFAULT, tmp_path_factory.mktemp("runs"))
    return session.run(open_loop_controller(DEFAULT.rig.sample_time_s), duration_s=0.5).run_dir


def test_a_run_reads_back_as_a_dataframe_with_units_and_metadata(run_dir: Path) -> None:
    run = open_run(run_dir)
    df = run.frame()
    assert len(df) == 1000 and df.index.name == "t_s"
    # the rig's sample clock, not the reading computer's (lockstep runs faster than real time)
    np.testing.assert_allclose(df.index.to_numpy(), np.arange(1000) / 2000, rtol=0, atol=1e-12)
    assert df.attrs["units"]["rate_az_rad_s"] == "rad/s"
    assert df.attrs["units"]["applied_el_A"] == "A"
    assert df.attrs["units"]["latency_s"] == "s" and df.attrs["units"]["counter"] == "1"
    assert df.attrs["run"]["stop_reason"] == "completed" and df.attrs["run"]["path"] == str(run_dir)
    np.testing.assert_array_equal(df["rate_el_rad_s"].to_numpy(), run.samples["rate_el_rad_s"])
    assert run.config == DEFAULT and run.summary["samples"] == 1000


@pytest.mark.slow
def test_report_writes_the_figures_and_a_page(run_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(run_dir)]) == 0
    for name in ("rates", "currents", "latency", "saturation"):
        assert (run_dir / f"{name}.png").read_bytes().startswith(PNG), name
    page = (run_dir / "report.html").read_text()
    assert "stopped: <span class='pass'>completed</span>" in page
    assert re.search(r"<th>samples</th><td>1000</td>", page)
    assert all(f"src='{n}.png'" in page for n in ("rates", "currents", "latency", "saturation"))
    assert capsys.readouterr().out.startswith(f"wrote {run_dir / 'report.html'}")


@pytest.mark.slow
def test_report_renders_an_acceptance_report_when_there_is_one(run_dir: Path) -> None:
    (run_dir / "report.md").write_text("# Acceptance: PASSED\n\n| check | verdict |\n|---|---|\n| NP | pass |\n")
    try:
        assert main(["report", str(run_dir)]) == 0
        page = (run_dir / "report.html").read_text()
        assert "<h1>Acceptance: PASSED</h1>" in page and "<td>NP</td>" in page
    finally:
        (run_dir / "report.md").unlink()


def test_report_of_a_folder_that_is_no_run_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"gimbal-rig report: {tmp_path} is not a run directory (no samples/ and no summary.json in it)\n"
    with pytest.raises(ConfigError):
        open_run(tmp_path / "missing")


def test_the_envelope_keeps_every_bins_extremes_in_time_order() -> None:
    t = np.arange(100_000, dtype=float)
    y = np.zeros_like(t)
    y[12_345], y[67_890] = 5.0, -7.0  # two one-sample spikes
    te, ye = envelope(t, y, max_points=1000)
    assert te.size <= 1000 and np.all(np.diff(te) >= 0)  # a flat bin gives its point twice
    assert ye.max() == 5.0 and ye.min() == -7.0
    assert 12_345.0 in te and 67_890.0 in te
    short = np.arange(10.0)
    assert envelope(short, short)[1] is short  # nothing to thin


def test_the_sample_clock_counts_lost_samples() -> None:
    from rig.session.runlog import DTYPE, sample_clock_s

    log = np.zeros(5, dtype=DTYPE)
    log["lost_samples"] = [0, 0, 2, 0, 1]  # two lost before row 2, one before row 4
    np.testing.assert_allclose(sample_clock_s(log, 0.5e-3), np.array([0, 1, 4, 5, 7]) * 0.5e-3)


@pytest.mark.slow
def test_the_worked_example_of_docs_scripting_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    doc = (Path(__file__).parents[2] / "docs" / "scripting.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", doc, flags=re.S)
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    exec(compile(code, "docs/scripting.md", "exec"), namespace)
    (run_dir,) = (tmp_path / "runs").glob("*-tone")
    assert (run_dir / "report.html").is_file()
    assert namespace["window"].stop - namespace["window"].start == 4000  # type: ignore[attr-defined]
