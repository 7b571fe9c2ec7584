"""Acceptance benchmark: rig time and wall time of each method at the accuracy asked for.

On the built-in emulator in lockstep, with realistic gyro noise (angle
random walk 0.15 deg/sqrt(h) and the 0x90 datagram's 2^-14 deg/s
quantization), the default gimbal:

- multisine, the default plan (every bin of a 0.5 s period from 2 Hz to a
  fifth of the sample rate, two experiments): target <= 5 s of rig time;
- stepped sine, 40 frequencies from 0.5 to 400 Hz (and the points the
  refinement adds): target <= 31 s of rig time.

Each at the accuracy: the measured S_o within 0.3 dB and 2 degrees of the
analytic sampled-data S_o wherever |S_o| > -30 dB (printed, worst point),
and all five checks passed. Rig time is the loop time from the first sample
to the end of the procedure's last dwell (deterministic in lockstep); wall
time the median of ``--runs`` runs of the whole acceptance (design
excluded), on a machine that may be shared.

    python benchmarks/bench_accept.py [--runs N]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from rig.analysis.sampled_loop import emulated_sensitivity
from rig.config.acceptance import Method, Verdict
from rig.config.artifact_file import load_artifact
from rig.config.emulator import emulator_config
from rig.config.rigfile import DEFAULT, RigConfig
from rig.jobs.accept import AcceptanceOptions, AcceptanceResult, run_acceptance
from rig.jobs.accept_plan import FrequencyOption
from rig.jobs.design import design_to_directory
from rig.session.session import Session

TARGET_RIG_S = {Method.MULTISINE: 5.0, Method.STEPPED: 31.0}
ACCURACY_DB, ACCURACY_DEG, FLOOR_DB = 0.3, 2.0, -30.0


def noisy_rig() -> RigConfig:
    """The built-in rig with realistic gyro noise; the emulated drives' heartbeat consumer
    at 5 s (in lockstep the loop outruns the wall clock, and a process paused for 0.2 s
    on a shared machine would end the sweep in a heartbeat EMCY, which is not measured here)."""
    e = DEFAULT.emulator
    az = dataclasses.replace(e.az, gyro_arw_deg_sqrt_h=0.15, gyro_quantization=True)
    el = dataclasses.replace(e.el, gyro_arw_deg_sqrt_h=0.15, gyro_quantization=True)
    can = dataclasses.replace(DEFAULT.can, consumer_timeout_s=5.0)
    return dataclasses.replace(DEFAULT, can=can, emulator=dataclasses.replace(e, az=az, el=el))


def worst_error(cfg: RigConfig, result: AcceptanceResult) -> tuple[float, float]:
    """Largest |dB| and degrees of S_o11, S_o22 from the analytic S_o where |S_o| > -30 dB."""
    m = result.measurement
    assert m is not None
    truth = emulator_config(cfg).truth
    controller = load_artifact(result.run.run_dir / "controller.json").discrete
    exact = emulated_sensitivity(truth.az, truth.el, controller, m.frequencies_hz)
    db = deg = 0.0
    for i in range(2):
        keep = np.abs(exact[:, i, i]) > 10 ** (FLOOR_DB / 20)
        ratio = m.S_o[keep, i, i] / exact[keep, i, i]
        db = max(db, float(np.max(np.abs(20 * np.log10(np.abs(ratio))))))
        deg = max(deg, float(np.max(np.abs(np.degrees(np.angle(ratio))))))
    return db, deg


def measure(method: Method, runs: int, controller: Path, root: Path) -> tuple[AcceptanceResult, list[float]]:
    cfg = noisy_rig()
    options = AcceptanceOptions(method=method)
    if method is Method.STEPPED:
        options = AcceptanceOptions(method=method, frequencies=FrequencyOption(0.5, 400.0, 40))
    walls, result = [], None
    for _ in range(runs):
        started = time.perf_counter()
        result = run_acceptance(Session(cfg, root), controller, options)
        walls.append(time.perf_counter() - started)
    assert result is not None
    return result, walls


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="runs of each method (default 3)")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f"--runs {args.runs}: at least 1")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        controller = design_to_directory(DEFAULT, root / "design", plots=False).controller_path
        for method in (Method.MULTISINE, Method.STEPPED):
            result, walls = measure(method, args.runs, controller, root)
            rig_s = result.measurement_time_s
            db, deg = worst_error(noisy_rig(), result)
            m = result.measurement
            points = 0 if m is None else m.frequencies_hz.size
            passed = all(c.verdict is Verdict.PASSED for c in result.checks)
            accurate = db < ACCURACY_DB and deg < ACCURACY_DEG
            target = TARGET_RIG_S[method]
            print(
                f"{method.value:>9}: rig time {rig_s:6.2f} s (target <= {target:g} s: "
                f"{'met' if rig_s <= target else 'NOT met'}), wall time median {statistics.median(walls):6.2f} s "
                f"(min {min(walls):.2f}, max {max(walls):.2f}, {len(walls)} runs); {points} frequencies; "
                f"worst error {db:.3f} dB / {deg:.2f} deg where |S_o| > {FLOOR_DB:g} dB "
                f"({'within' if accurate else 'NOT within'} {ACCURACY_DB:g} dB / {ACCURACY_DEG:g} deg); "
                f"all five checks {'passed' if passed else 'NOT passed'}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
