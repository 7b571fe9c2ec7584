"""The exported C step against the Python step: agreement and cost per step.

For the paper's controller at 2 kHz and the delay-aware one at 1 kHz (both
with the rig's ±4 A clamp, a 2000 A/s slew limit that binds, the observer
anti-windup), on the 3 s check sequence of ``gimbal-rig export --check``:
max |u_C - u_Python| in double (0: bit for bit) and in float (with its
first-order bound), and the median cost per step of the Python step and of
the C steps (check program built with -std=c99 -O2). Targets: double bit for
bit; float within its bound and below one drive LSB (2.5 mA).

Run: ``.venv/bin/python benchmarks/bench_export_c.py [--runs N]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

from controller.delay_aware import DesignMethod
from controller.export_c import export_c
from controller.runtime import AntiWindup
from rig.config.rigfile import DEFAULT, RigConfig, with_sample_rate
from rig.jobs.design import design_to_directory
from rig.jobs.export import C_FLAGS, check_export, check_sequence, find_compiler
from rig.jobs.run import runtime_controller

SLEW_A_PER_S = 2000.0
DRIVE_LSB_A = 2.5e-3


def _rig(rate_hz: float) -> RigConfig:
    cfg = with_sample_rate(DEFAULT, rate_hz)
    limits = dataclasses.replace(cfg.rig.limits, slew_limit_A_per_s=SLEW_A_PER_S)
    return dataclasses.replace(cfg, rig=dataclasses.replace(cfg.rig, limits=limits))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="timing runs, median taken (default 5)")
    args = parser.parse_args(argv)
    compiler = find_compiler()
    if compiler is None:
        print("no C compiler (cc, gcc, clang): nothing to measure")
        return 1
    from rig.config.artifact_file import load_artifact

    print(f"compiler {compiler} {' '.join(C_FLAGS)}; medians of {args.runs} runs; shared machine, noisy")
    ok = True
    for label, rate, method in (("paper, 2 kHz", 2000.0, DesignMethod.PAPER), ("delay-aware, 1 kHz", 1000.0, DesignMethod.DELAY_AWARE)):
        cfg = _rig(rate)
        with tempfile.TemporaryDirectory() as tmp:
            path = design_to_directory(cfg, Path(tmp), plots=False, method=method).controller_path
            ctrl = runtime_controller(cfg, load_artifact(path), AntiWindup.OBSERVER)
        f = check_export(export_c(ctrl), ctrl, check_sequence(cfg.rig.sample_time_s), compiler, args.runs)
        ok = ok and f.double_bit_for_bit and f.float_max_abs_diff_A <= min(f.float_bound_A, DRIVE_LSB_A)
        print(f"{label} ({ctrl.n_states} states):")
        for line in f.lines():
            print(f"  {line}")
        print(f"  C double is {f.python_step_s / f.c_double_step_s:.0f}x faster than the Python step")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
