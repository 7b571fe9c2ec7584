"""`gimbal-rig export --c DIR`: the C99 controller, compiled with the system
compiler and run against the Python step.

Double: bit for bit. Float: bit for bit against an independent float32
model of the same step written here with numpy (so the C float code itself
is checked exactly), and within the first-order rounding bound of
``controller.export_c.float_error_bound`` of the double step.
"""

from __future__ import annotations

import dataclasses
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from controller.design import run_design
from controller.errors import ExportError
from controller.export_c import export_c, float_error_bound
from controller.runtime import AntiWindup, RuntimeController
from rig.cli.main import main
from rig.config.rigfile import DEFAULT, default_config_text, with_sample_rate
from rig.jobs.design import design_to_directory
from rig.jobs.export import (
    C_FLAGS,
    build_check_program,
    check_export,
    check_sequence,
    export_to_directory,
    find_compiler,
    python_record,
    run_check_program,
)

COMPILER = find_compiler()
needs_compiler = pytest.mark.skipif(
    COMPILER is None, reason="no C compiler (cc, gcc or clang) on this machine: the compiled checks of the C export are skipped"
)
#: a slew limit that binds inside the +-4 A clamp (the rig default, 20000 A/s, is 10 A per sample at 2 kHz)
TIGHT_SLEW_A_PER_S = 2000.0


@pytest.fixture(scope="module")
def paper_2khz() -> RuntimeController:
    kd = run_design(DEFAULT.design_spec()).discrete
    return RuntimeController(kd.A, kd.B, kd.C, kd.D, kd.dt, 4.0, TIGHT_SLEW_A_PER_S, AntiWindup.OBSERVER)


@pytest.fixture(scope="module")
def delay_aware_1khz(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, RuntimeController]:
    cfg = with_sample_rate(DEFAULT, 1000.0)
    cfg = dataclasses.replace(
        cfg, rig=dataclasses.replace(cfg.rig, limits=dataclasses.replace(cfg.rig.limits, slew_limit_A_per_s=TIGHT_SLEW_A_PER_S))
    )
    from controller.delay_aware import DesignMethod

    out = design_to_directory(cfg, tmp_path_factory.mktemp("design"), plots=False, method=DesignMethod.DELAY_AWARE)
    exported = export_to_directory(cfg, out.controller_path, tmp_path_factory.mktemp("c"))
    return out.controller_path, exported.controller


def float32_reference(ctrl: RuntimeController, errors: np.ndarray) -> np.ndarray:
    """The step in IEEE single precision, statement for statement as the C
    float step is specified (numpy float32 arithmetic: one rounding per
    operation), written independently of the generator."""
    f32 = np.float32
    M = np.block([[ctrl.C, ctrl.D], [ctrl.A, ctrl.B]]).astype(f32)
    H = np.asarray(ctrl.H).astype(f32)
    lim, step = ctrl.limit_A.astype(f32), ctrl.max_step_A.astype(f32)
    n, p = ctrl.n_states, ctrl.C.shape[0]
    x = np.zeros(n, f32)
    ua = np.zeros(p, f32)

    def window(ua: np.ndarray) -> tuple[list[np.float32], list[np.float32]]:
        lo = [(-lim[i] if (ua[i] - step[i]) < -lim[i] else ua[i] - step[i]) for i in range(p)]
        hi = [(lim[i] if (ua[i] + step[i]) > lim[i] else ua[i] + step[i]) for i in range(p)]
        return lo, hi

    lo, hi = window(ua)
    rows = []
    for e in errors:
        z = np.concatenate([x, e.astype(f32)])
        ux = np.add.accumulate(M * z, axis=1)[:, -1]  # float32 products, float32 running sums
        assert ux.dtype == f32
        u, x = ux[:p].copy(), ux[p:].copy()
        sat = np.zeros(p)
        for i in range(p):
            a = u[i] if u[i] >= lo[i] else lo[i]
            a = hi[i] if a > hi[i] else a
            ua[i] = a
            sat[i] = float(a != u[i])
        if sat.any():
            du = ua - u
            x = x + np.add.accumulate(H * du, axis=1)[:, -1]
        lo, hi = window(ua)
        rows.append(np.r_[u.astype(float), ua.astype(float), x.astype(float), sat])
    return np.array(rows)


@pytest.mark.slow
@needs_compiler
@pytest.mark.parametrize("which", ["paper, 2 kHz", "delay-aware, 1 kHz"])
def test_the_c_steps_match_the_python_step(
    which: str, paper_2khz: RuntimeController, delay_aware_1khz: tuple[Path, RuntimeController], tmp_path: Path
) -> None:
    ctrl = paper_2khz if which.startswith("paper") else delay_aware_1khz[1]
    errors = check_sequence(ctrl.sample_time_s)
    p, n = ctrl.C.shape[0], ctrl.n_states
    exe = build_check_program(export_c(ctrl), tmp_path, str(COMPILER))
    py = python_record(ctrl, errors)
    # the sequence drives every path: clamp, slew limit, anti-windup
    ua = py[:, p : 2 * p]
    prev = np.vstack([np.zeros(p), ua[:-1]])
    assert np.any(np.abs(ua) == ctrl.limit_A)
    assert np.any((np.abs(ua - prev) == ctrl.max_step_A) & (np.abs(ua) < ctrl.limit_A))
    assert 50 < py[:, -p:].any(axis=1).sum() < len(errors) // 2
    c_double = run_check_program(exe, "d", errors, p, n)
    assert np.array_equal(c_double.view(np.uint64), py.view(np.uint64))  # u, u_applied, x, flags: every bit
    c_float = run_check_program(exe, "f", errors, p, n)
    reference = float32_reference(ctrl, errors)
    assert np.array_equal(c_float.view(np.uint64), reference.view(np.uint64))
    drift = np.abs(c_float[:, p : 2 * p] - ua).max()
    bound = float_error_bound(ctrl, errors)
    assert 0.0 < drift <= bound.bound_A
    # measured: about 1e-5 A; the worst-case bound is below 0.02 A; one drive LSB is 2.5 mA
    assert drift < 1e-4 and bound.bound_A < 0.02


@pytest.mark.slow
@needs_compiler
def test_the_float_bound_is_not_vacuous(paper_2khz: RuntimeController, tmp_path: Path) -> None:
    """A float step with one coefficient off by 1e-4 relative drifts beyond
    the bound: the bound separates rounding from a wrong table."""
    ctrl = paper_2khz
    errors = check_sequence(ctrl.sample_time_s, duration_s=1.5)
    A = ctrl.A.copy()
    A[0, 0] *= 1 + 1e-4
    wrong = RuntimeController(A, ctrl.B, ctrl.C, ctrl.D, ctrl.sample_time_s, ctrl.limit_A, TIGHT_SLEW_A_PER_S)
    exe = build_check_program(export_c(wrong), tmp_path, str(COMPILER))
    c_float = run_check_program(exe, "f", errors, 2, ctrl.n_states)
    ua = python_record(ctrl, errors)[:, 2:4]
    assert np.abs(c_float[:, 2:4] - ua).max() > float_error_bound(ctrl, errors).bound_A


#: A caller of the exported step, written here: good errors, then NaN, +inf and
#: -inf in one input each, then good errors again; it prints every step's
#: return, its u_applied and whether the state is the one of a controller
#: that was only ever given the good errors.
_BAD_INPUT_CALLER = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "gimbal_ctrl.h"

int main(void)
{
    const double good[3][2] = {{0.01, -0.02}, {0.03, 0.005}, {-0.04, 0.02}};
    double bad[3][2];
    double u[2], u_ref[2];
    gimbal_ctrl_state_d s, ref;
    int k, r;
    bad[0][0] = NAN; bad[0][1] = 0.0;
    bad[1][0] = 0.0; bad[1][1] = INFINITY;
    bad[2][0] = -INFINITY; bad[2][1] = 0.0;
    gimbal_ctrl_init_d(&s);
    gimbal_ctrl_init_d(&ref);
    for (k = 0; k < 3; ++k) {
        r = gimbal_ctrl_step_d(&s, good[k], u);
        gimbal_ctrl_step_d(&ref, good[k], u_ref);
        printf("good %d %.17g %.17g\n", r, u[0], u[1]);
    }
    for (k = 0; k < 3; ++k) {
        u[0] = u[1] = 99.0;
        r = gimbal_ctrl_step_d(&s, bad[k], u);
        printf("bad %d %.17g %.17g state %s\n", r, u[0], u[1], memcmp(&s, &ref, sizeof s) ? "changed" : "kept");
    }
    r = gimbal_ctrl_step_d(&s, good[0], u);
    gimbal_ctrl_step_d(&ref, good[0], u_ref);
    printf("after %d %s\n", r, memcmp(u, u_ref, sizeof u) == 0 && memcmp(&s, &ref, sizeof s) == 0 ? "same" : "differs");
    {
        gimbal_ctrl_state_f sf;
        float ef[2], uf[2];
        gimbal_ctrl_init_f(&sf);
        ef[0] = NAN; ef[1] = 0.0f;
        uf[0] = uf[1] = 99.0f;
        r = gimbal_ctrl_step_f(&sf, ef, uf);
        printf("float %d %g %g\n", r, uf[0], uf[1]);
    }
    return 0;
}
"""


@needs_compiler
def test_a_nan_or_infinite_error_is_refused_with_zero_current_and_the_state_kept(
    paper_2khz: RuntimeController, tmp_path: Path
) -> None:
    """A NaN would make the state NaN for good and, converted to a drive's
    integer, is undefined behaviour in C: the step returns GIMBAL_CTRL_BAD_INPUT."""
    exported = export_c(paper_2khz)
    assert "#define GIMBAL_CTRL_BAD_INPUT 1" in exported.header
    for name, text in exported.files().items():
        (tmp_path / name).write_text(text)
    (tmp_path / "caller.c").write_text(_BAD_INPUT_CALLER)
    exe = tmp_path / "caller"
    subprocess.run(
        [str(COMPILER), *C_FLAGS, "-o", str(exe), str(tmp_path / exported.source_name), str(tmp_path / "caller.c"), "-lm"],
        check=True, capture_output=True,
    )  # fmt: skip
    lines = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.splitlines()
    assert [line.split()[:2] for line in lines[:3]] == [["good", "0"]] * 3
    assert lines[3:6] == ["bad 1 0 0 state kept"] * 3
    assert lines[6:] == ["after 0 same", "float 1 0 0"]


@pytest.mark.slow
@needs_compiler
def test_gimbal_rig_export_check_prints_the_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(default_config_text().replace("slew_limit_A_per_s = 20000.0", "slew_limit_A_per_s = 2000.0"))
    design_to_directory(DEFAULT, tmp_path / "d", plots=False)
    out = tmp_path / "c"
    code = main(["export", "--config", str(rig), "--controller", str(tmp_path / "d" / "controller.json"), "--c", str(out), "--check"])
    stdout = capsys.readouterr().out
    assert code == 0, stdout
    assert sorted(p.name for p in out.iterdir()) == ["gimbal_ctrl.c", "gimbal_ctrl.h", "gimbal_ctrl_check.c"]
    lines = stdout.splitlines()
    assert re.fullmatch(r"6000 steps: \d+ clamped, [1-9]\d* slew-limited, \d+ with the anti-windup term", lines[1])
    assert lines[2] == "double: bit for bit (max |u_C - u_Python| 0 A)"
    assert re.fullmatch(r"float: max \|u_C - u_Python\| \S+ A, bound \S+ A \(within\)", lines[3])
    assert re.fullmatch(r"per step: Python \S+ us, C double \d+ ns, C float \d+ ns", lines[4])


def test_the_source_has_no_mutable_globals_and_allocates_nothing(paper_2khz: RuntimeController) -> None:
    ex = export_c(paper_2khz, prefix="az_el")
    file_scope_objects = [
        line for line in ex.source.splitlines()
        if re.match(r"(static\s+)?(const\s+)?(double|float|int|long|char)\b[^(]*(=|;|\[)", line)
    ]  # fmt: skip
    assert file_scope_objects and all(line.startswith("static const ") for line in file_scope_objects)
    for text in (ex.header, ex.source):
        assert not re.search(r"\b(malloc|calloc|realloc|free|alloca)\b", text)
    assert "#define AZ_EL_N_STATES 12" in ex.header and "int az_el_step_f(az_el_state_f *s" in ex.header
    assert ex.files().keys() == {"az_el.h", "az_el.c", "az_el_check.c"}


def test_coefficients_are_written_exactly(paper_2khz: RuntimeController) -> None:
    src = export_c(paper_2khz).source
    table = src[src.index("gimbal_ctrl_M_d[14][14] = {") :].split("};")[0]
    values = [float.fromhex(v) for v in re.findall(r"-?0x[0-9a-f.]+p[+-]\d+", table)]
    M = np.block([[paper_2khz.C, paper_2khz.D], [paper_2khz.A, paper_2khz.B]])
    assert values == M.ravel().tolist()
    table_f = src[src.index("gimbal_ctrl_M_f[14][14] = {") :].split("};")[0]
    values_f = [float.fromhex(v) for v in re.findall(r"-?0x[0-9a-f.]+p[+-]\d+(?=f)", table_f)]
    assert values_f == M.astype(np.float32).astype(float).ravel().tolist()


def test_an_unlimited_slew_is_infinity_in_c() -> None:
    c = RuntimeController(np.eye(1) * 0.5, np.ones((1, 2)), np.ones((2, 1)), np.zeros((2, 2)), 1e-3, 1.0)
    src = export_c(c).source
    assert "gimbal_ctrl_max_step_d[2] = {((double)INFINITY), ((double)INFINITY)}" in src
    assert "gimbal_ctrl_max_step_f[2] = {INFINITY, INFINITY}" in src


@pytest.mark.parametrize("prefix", ["1ctrl", "my-ctrl", "", "x" * 32])
def test_a_bad_prefix_is_refused(prefix: str, paper_2khz: RuntimeController) -> None:
    with pytest.raises(ExportError, match="must be a C identifier"):
        export_c(paper_2khz, prefix=prefix)


@pytest.mark.slow
def test_export_of_a_bad_prefix_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    design_to_directory(DEFAULT, tmp_path / "d", plots=False)
    code = main(["export", "--controller", str(tmp_path / "d" / "controller.json"), "--c", str(tmp_path / "c"), "--prefix", "a-b"])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("gimbal-rig export: prefix 'a-b' must be a C identifier") and err.count("\n") == 1


def test_export_into_a_file_instead_of_a_folder_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    design_to_directory(DEFAULT, tmp_path / "d", plots=False)
    in_the_way = tmp_path / "c"
    in_the_way.write_text("not a folder")
    code = main(["export", "--controller", str(tmp_path / "d" / "controller.json"), "--c", str(in_the_way)])
    assert (code, capsys.readouterr().err) == (
        2, f"gimbal-rig export: export folder {in_the_way}: a file is in the way, a folder is needed\n"
    )


@pytest.mark.slow
def test_export_refuses_an_artifact_of_another_rate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], delay_aware_1khz: tuple[Path, RuntimeController]
) -> None:
    code = main(["export", "--controller", str(delay_aware_1khz[0]), "--c", str(tmp_path / "c")])
    assert code == 2
    err = capsys.readouterr().err
    assert "(1000 Hz) but the rig samples at 0.5 ms (2000 Hz)" in err
    assert not (tmp_path / "c").exists()


@pytest.mark.slow
@needs_compiler
def test_check_export_reports_what_it_measured(paper_2khz: RuntimeController) -> None:
    errors = check_sequence(paper_2khz.sample_time_s, duration_s=1.0)
    figures = check_export(export_c(paper_2khz), paper_2khz, errors, str(COMPILER), timing_runs=1)
    assert figures.steps == len(errors) and figures.double_bit_for_bit
    assert figures.clamped_steps > 0 and figures.slew_limited_steps > 0 and figures.anti_windup_steps > 0
    assert 0 < figures.float_max_abs_diff_A <= figures.float_bound_A
    assert 0 < figures.c_double_step_s < figures.python_step_s
