"""`gimbal-rig export --c DIR`: the controller as C99 for the gimbal's processor.

The artifact's discrete controller with the rig file's current and slew
limits (the run-time controller the loop would run) goes through
:func:`controller.export_c.export_c`; the files are written here. With a C
compiler at hand, :func:`check_export` builds the generated check program
with strict flags and runs both C steps on an error sequence against the
Python step: the double step must match bit for bit, the float step within
the first-order bound of :func:`controller.export_c.float_error_bound`.
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.artifact import check_fits
from controller.export_c import CExport, export_c, float_error_bound
from controller.runtime import AntiWindup, RuntimeController
from rig.config.artifact_file import load_artifact
from rig.config.files import make_directory
from rig.config.rigfile import RigConfig
from rig.errors import CompilerError, RecordError
from rig.jobs.run import runtime_controller

#: The flags the export is checked with: strict ISO C99 (GCC's ISO modes do
#: not contract a * b + c into a fused multiply-add).
C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2")


@dataclass(frozen=True)
class ExportOutputs:
    export: CExport
    controller: RuntimeController
    paths: list[Path]


def export_to_directory(cfg: RigConfig, controller_path: Path, out_dir: Path, prefix: str = "gimbal_ctrl") -> ExportOutputs:
    """Write ``<prefix>.h``, ``<prefix>.c`` and ``<prefix>_check.c`` into ``out_dir``.

    Raises
    ------
    ConfigError
        If the artifact cannot be read or is malformed.
    ArtifactError
        If it was made for another sample rate than the rig file's (the
        slew limit per sample depends on it).
    ExportError
        If the prefix is not a C identifier.
    """
    artifact = load_artifact(controller_path)
    check_fits(artifact, cfg.rig.sample_time_s, loop=cfg.sampled_loop())
    ctrl = runtime_controller(cfg, artifact, AntiWindup.OBSERVER)
    lim = cfg.rig.limits
    sd = artifact.robustness.get("discrete") or {}
    figures = ", ".join(
        f"{name} {sd[key]:.4f}" for name, key in
        (("NP", "nominal_performance_peak"), ("RS", "robust_stability_peak"), ("RP", "robust_performance_peak"))
        if isinstance(sd.get(key), float)
    )  # fmt: skip
    description = [
        f"controller: {controller_path.name}, {artifact.design_method} method, {artifact.n_states} states,",
        f"  {'verified with' if artifact.design_method == 'paper' else 'designed for'} "
        f"{artifact.computation_delay_samples + artifact.computation_delay_fraction:g} sample(s) "
        f"of computation delay at {1 / artifact.sample_time_s:g} Hz; sampled-data loop {figures or 'figures not recorded'}",
        f"limits from {cfg.source}: +-{lim.current_limit_A:g} A, {lim.slew_limit_A_per_s:g} A/s; observer anti-windup",
    ]
    export = export_c(ctrl, prefix, description)
    make_directory(out_dir, "export folder")
    paths = []
    for name, text in export.files().items():
        path = out_dir / name
        try:
            path.write_text(text)
        except OSError as exc:
            raise RecordError(f"{path} cannot be written ({exc.strerror or exc})") from None
        paths.append(path)
    return ExportOutputs(export, ctrl, paths)


def check_sequence(sample_time_s: float, duration_s: float = 3.0, seed: int = 0) -> np.ndarray:
    """A rate-error sequence (steps, 2) that drives every path of the step.

    Base motion at 1 and 5 Hz with STIM300-like gyro noise, quantized to the
    gyro's 1/2^14 deg/s, throughout; then a 1 rad/s rate step (0.2 s) that
    saturates the current, an alternating +-0.5 rad/s at a fifth of the
    sample rate that meets the slew limit (where the rig's allows it), and
    rest, where the anti-windup brings the controller back.
    """
    n = round(duration_s / sample_time_s)
    rng = np.random.default_rng(seed)
    t = np.arange(n) * sample_time_s
    e = np.column_stack([0.02 * np.sin(2 * np.pi * 1.0 * t), 0.01 * np.sin(2 * np.pi * 5.0 * t + 1.0)])
    e += rng.normal(0.0, 2e-3, size=(n, 2))
    step = (t >= 0.2 * duration_s) & (t < 0.2 * duration_s + 0.2)
    e[step] += [1.0, -1.0]
    fast = (t >= 0.5 * duration_s) & (t < 0.5 * duration_s + 0.1)
    e[fast, 0] += 0.5 * np.where(np.arange(fast.sum()) % 10 < 5, 1.0, -1.0)
    lsb = np.deg2rad(2.0**-14)
    return np.asarray(np.round(e / lsb) * lsb)


@dataclass(frozen=True)
class CheckFigures:
    """The C steps against the Python step on one sequence."""

    steps: int
    clamped_steps: int  # steps where an axis sat at its current limit
    slew_limited_steps: int  # steps where an axis moved by exactly limit·T inside the limits
    anti_windup_steps: int  # steps where the anti-windup term acted
    double_bit_for_bit: bool
    double_max_abs_diff_A: float
    float_max_abs_diff_A: float
    float_bound_A: float
    python_step_s: float  # median over the timing runs
    c_double_step_s: float
    c_float_step_s: float

    def lines(self) -> list[str]:
        return [
            f"{self.steps} steps: {self.clamped_steps} clamped, {self.slew_limited_steps} slew-limited, "
            f"{self.anti_windup_steps} with the anti-windup term",
            f"double: {'bit for bit' if self.double_bit_for_bit else 'DIFFERS'} "
            f"(max |u_C - u_Python| {self.double_max_abs_diff_A:.3g} A)",
            f"float: max |u_C - u_Python| {self.float_max_abs_diff_A:.3g} A, bound {self.float_bound_A:.3g} A "
            f"({'within' if self.float_max_abs_diff_A <= self.float_bound_A else 'OUTSIDE'})",
            f"per step: Python {self.python_step_s * 1e6:.2f} us, C double {self.c_double_step_s * 1e9:.0f} ns, "
            f"C float {self.c_float_step_s * 1e9:.0f} ns",
        ]


def find_compiler(compiler: str | None = None) -> str | None:
    """``compiler`` if given and found, else the system's cc, gcc or clang; None if none."""
    for name in (compiler,) if compiler else ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path is not None:
            return path
    return None


def build_check_program(export: CExport, workdir: Path, compiler: str) -> Path:
    """Compile the generated source and check program with :data:`C_FLAGS`.

    Raises
    ------
    CompilerError
        With the compiler's messages, if it fails.
    """
    for name, text in export.files().items():
        (workdir / name).write_text(text)
    exe = workdir / "check"
    cmd = [compiler, *C_FLAGS, "-o", str(exe), str(workdir / export.source_name), str(workdir / export.check_name), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise CompilerError(f"{' '.join(cmd)} failed:\n{done.stderr.strip()}")
    return exe


def run_check_program(exe: Path, precision: str, errors_rad_s: np.ndarray, n_outputs: int, n_states: int) -> np.ndarray:
    """(steps, 3 p + n): u, u_applied, x and the saturated flags of each step."""
    data = np.ascontiguousarray(errors_rad_s, dtype=np.float64).tobytes()
    done = subprocess.run([str(exe), precision], input=data, capture_output=True, check=True)
    return np.frombuffer(done.stdout, dtype=np.float64).reshape(len(errors_rad_s), 3 * n_outputs + n_states)


def python_record(ctrl: RuntimeController, errors_rad_s: np.ndarray) -> np.ndarray:
    """What the check program writes, from the Python step."""
    ctrl.reset()
    rows = []
    for e in errors_rad_s:
        ua = ctrl.step(e)
        rows.append(np.r_[ctrl.u, ua, ctrl.x, ctrl.saturated.astype(float)])
    return np.array(rows)


def _c_step_s(exe: Path, precision: str, errors_rad_s: np.ndarray, repeat: int) -> float:
    data = np.ascontiguousarray(errors_rad_s, dtype=np.float64).tobytes()
    done = subprocess.run([str(exe), precision, str(repeat)], input=data, capture_output=True, check=True)
    return float(done.stderr.split()[0]) * 1e-9


def _python_step_s(ctrl: RuntimeController, errors_rad_s: np.ndarray) -> float:
    ctrl.reset()
    step = ctrl.step
    start = time.perf_counter()
    for e in errors_rad_s:
        step(e)
    return (time.perf_counter() - start) / len(errors_rad_s)


def check_export(
    export: CExport, ctrl: RuntimeController, errors_rad_s: np.ndarray, compiler: str, timing_runs: int = 5
) -> CheckFigures:
    """Build the export, run both C steps and the Python step on ``errors_rad_s``, compare and time them.

    Raises
    ------
    CompilerError
        If the compiler fails on the generated code.
    """
    p, n = ctrl.C.shape[0], ctrl.n_states
    e = np.asarray(errors_rad_s, dtype=float)
    with tempfile.TemporaryDirectory(prefix="gimbal-rig-export-") as tmp:
        exe = build_check_program(export, Path(tmp), compiler)
        py = python_record(ctrl, e)
        c_d = run_check_program(exe, "d", e, p, n)
        c_f = run_check_program(exe, "f", e, p, n)
        c_double = statistics.median(_c_step_s(exe, "d", e, 20) for _ in range(timing_runs))
        c_float = statistics.median(_c_step_s(exe, "f", e, 20) for _ in range(timing_runs))
    python = statistics.median(_python_step_s(ctrl, e) for _ in range(timing_runs))
    ua = py[:, p : 2 * p]
    previous = np.vstack([np.zeros(p), ua[:-1]])
    at_limit = np.isclose(np.abs(ua), ctrl.limit_A)
    slewed = np.isclose(np.abs(ua - previous), ctrl.max_step_A) & ~at_limit
    bound = float_error_bound(ctrl, e)
    return CheckFigures(
        steps=len(e),
        clamped_steps=int(np.any(at_limit, axis=1).sum()),
        slew_limited_steps=int(np.any(slewed, axis=1).sum()),
        anti_windup_steps=int(np.any(py[:, -p:] > 0, axis=1).sum()),
        double_bit_for_bit=bool(np.array_equal(c_d.view(np.uint64), py.view(np.uint64))),
        double_max_abs_diff_A=float(np.max(np.abs(c_d[:, p : 2 * p] - ua))),
        float_max_abs_diff_A=float(np.max(np.abs(c_f[:, p : 2 * p] - ua))),
        float_bound_A=bound.bound_A,
        python_step_s=python,
        c_double_step_s=c_double,
        c_float_step_s=c_float,
    )
