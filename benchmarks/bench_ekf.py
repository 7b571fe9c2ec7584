"""Per-sample cost of the identification EKF (median, p99) per model and discretization, and its accuracy.

Target: <= 100 us a sample at 2 kHz (median and p99), with the accuracy of the
RK4 reference. Data: the emulator's truth (exact 4.5 ms delay, STIM300 noise
and quantization), a 1 A current sine at 4 Hz, the paper's azimuth (J 0.1736,
B_v 1.15; with Coulomb friction 0.2 Nm for the Coulomb models), guesses
0.5x. Each row times ``ParameterEKF.step`` sample by sample over the whole
run, start-up included; ``OnlineIdentifier`` rows time ``feed`` (the filter,
its model-error reference, the history and the convergence checks: what a
live session runs per sample). The cost is the thread's CPU time per sample
(CLOCK_THREAD_CPUTIME_ID: on a shared machine the wall clock's percentiles
measure the other processes); the wall-clock median is printed beside it,
and, as the machine's own spread, the p99/median of a fixed numpy workload of
about the same size timed the same way in the same run. ``refreshes``
counts the samples that recomputed Q_d (Van Loan: the start-up, and with
the Coulomb term the zero crossings of the rate).

Run: ``.venv/bin/python benchmarks/bench_ekf.py [--seconds S]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from identification import (
    AxisModel,
    DelayModel,
    Discretization,
    EkfTuning,
    MeasurementUpdate,
    ModelStructure,
    OnlineIdentifier,
    ParameterEKF,
)
from rig.emulator.plant import AxisTruth, DiscreteTruth, GimbalTruth

TARGET_US = 100.0
T_S = 1 / 2000
J_TRUE, B_TRUE, FC_TRUE = 0.1736, 1.15, 0.2


def truth_data(seconds: float, coulomb_Nm: float, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(u, y) from the emulator's truth, y_k before u_k acts."""
    u = np.sin(2 * np.pi * 4.0 * np.arange(round(seconds / T_S)) * T_S)
    axis = AxisTruth(inertia_kgm2=J_TRUE, viscous_friction_Nms_per_rad=B_TRUE, coulomb_Nm=coulomb_Nm, gyro_arw_deg_sqrt_h=0.15)
    plant = DiscreteTruth(GimbalTruth(az=axis), T_S)
    stepper = plant.stepper()
    rng = np.random.default_rng(seed)
    y = np.empty(u.size)
    rate = 0.0
    for k in range(u.size):
        y[k] = rate
        rate, _ = stepper.step(float(u[k]), 0.0, rng.standard_normal(2) * plant.noise_std_rad_s)
    return u, y


def time_per_sample(step: Callable[[float, float], object], u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(CPU time, wall time) of each call, us."""
    cpu = np.empty(u.size)
    wall = np.empty(u.size)
    thread, clock = time.thread_time_ns, time.perf_counter_ns
    for k, (uk, yk) in enumerate(zip(u.tolist(), y.tolist(), strict=True)):
        w0 = clock()
        c0 = thread()
        step(uk, yk)
        cpu[k] = thread() - c0
        wall[k] = clock() - w0
    return cpu / 1e3, wall / 1e3


def machine_spread(samples: int) -> tuple[float, float]:
    """(median, p99) CPU us of a fixed workload: 24 products of 7 x 7 matrices."""
    A = np.random.default_rng(0).random((7, 7)) * 0.1
    P = np.eye(7)

    def work(_u: float, _y: float) -> None:
        x = P
        for _ in range(12):
            x = A @ x @ A.T + P

    cpu, _ = time_per_sample(work, np.zeros(samples), np.zeros(samples))
    return float(np.median(cpu)), float(np.percentile(cpu, 99))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds of 2 kHz data per row (default 3)")
    args = parser.parse_args(argv)
    if not args.seconds >= 0.5:
        parser.error(f"--seconds {args.seconds!r} must be at least 0.5")
    clean = truth_data(args.seconds, 0.0)
    coulomb = truth_data(args.seconds, FC_TRUE)
    rows: list[tuple[str, str, str, ModelStructure, EkfTuning]] = []
    for delay in DelayModel:
        for disc in (Discretization.EXACT, Discretization.RK4):
            rows.append((delay.value, disc.value, "scalar", ModelStructure(delay), EkfTuning(discretization=disc)))
    rows.append(("lag", "exact", "filterpy", ModelStructure(), EkfTuning(update=MeasurementUpdate.FILTERPY)))
    for delay in (DelayModel.LAG, DelayModel.SAMPLES):
        rows.append((f"{delay.value}+coulomb", "exact", "scalar", ModelStructure(delay, coulomb=True), EkfTuning()))
    rows.append(("lag+coulomb", "rk4", "scalar", ModelStructure(coulomb=True), EkfTuning(discretization=Discretization.RK4)))

    print(
        f"identification EKF, {args.seconds:g} s of 2 kHz data per row (the emulator's truth, STIM300 noise, "
        f"1 A at 4 Hz; guesses 0.5x); us per sample; errors against the truth at the end"
    )
    header = (
        f"{'model':16s} {'time update':11s} {'update':8s} {'CPU median':>10s} {'mean':>6s} {'p99':>7s} {'wall median':>11s}   "
        f"{'J err':>8s} {'B_v err':>8s} {'F_c err':>8s}  {'sigma J':>7s} {'sigma B':>7s} {'refreshes':>9s}"
    )
    print(header)
    medians: dict[tuple[str, str], float] = {}
    worst_median = worst_p99 = 0.0
    for label, disc, update, structure, tuning in rows:
        u, y = coulomb if structure.coulomb else clean
        ekf = ParameterEKF(AxisModel(), T_S, 0.5 * J_TRUE, 0.5 * B_TRUE, tuning, initial_rate_rad_s=float(y[0]), structure=structure)
        us, wall = time_per_sample(ekf.step, u, y)
        med, p99 = float(np.median(us)), float(np.percentile(us, 99))
        medians[(label, disc)] = med
        if disc == "exact" and update == "scalar":
            worst_median, worst_p99 = max(worst_median, med), max(worst_p99, p99)
        fc = f"{100 * (ekf.coulomb_friction_Nm / FC_TRUE - 1):+7.3f}%" if structure.coulomb else f"{'':8s}"
        print(
            f"{label:16s} {disc:11s} {update:8s} {med:10.1f} {us.mean():6.1f} {p99:7.1f} {np.median(wall):11.1f}   "
            f"{100 * (ekf.inertia_kgm2 / J_TRUE - 1):+7.3f}% {100 * (ekf.viscous_friction_Nms_per_rad / B_TRUE - 1):+7.3f}% {fc}  "
            f"{100 * ekf.inertia_std_kgm2 / J_TRUE:6.3f}% {100 * ekf.viscous_friction_std_Nms_per_rad / B_TRUE:6.3f}% "
            f"{ekf.noise_refreshes if disc == 'exact' else '-':>9}"
        )
    for structure in (ModelStructure(), ModelStructure(DelayModel.SAMPLES)):
        u, y = clean
        ident = OnlineIdentifier(AxisModel(), T_S, 0.5 * J_TRUE, 0.5 * B_TRUE, structure=structure)
        us, wall = time_per_sample(ident.feed, u, y)
        est = ident.estimate()
        print(
            f"{'live ' + structure.label:16s} {'exact':11s} {'scalar':8s} {np.median(us):10.1f} {us.mean():6.1f} {np.percentile(us, 99):7.1f} {np.median(wall):11.1f}   "
            f"{100 * (est.inertia.value / J_TRUE - 1):+7.3f}% {100 * (est.viscous_friction.value / B_TRUE - 1):+7.3f}% {'':8s}  "
            f"{100 * est.inertia.filter_std / J_TRUE:6.3f}% {100 * est.viscous_friction.filter_std / B_TRUE:6.3f}%"
            f"   (two filters: it and the {ident.reference_structure.label if ident.reference_structure else '-'} "
            f"model for the model error; converged at {est.converged_at_s} s)"
        )
    m_med, m_p99 = machine_spread(clean[0].size)
    print(f"machine: a fixed workload's CPU time median {m_med:.1f} us, p99 {m_p99:.1f} us (p99/median {m_p99 / m_med:.2f}), same run")
    ratios = ", ".join(
        f"{d.value} {medians[(d.value, 'rk4')] / medians[(d.value, 'exact')]:.1f}x" for d in DelayModel
    )
    print(f"RK4 (4 substeps) / exact, median, same run: {ratios}")
    print(
        f"exact, written-out update, one filter: worst median {worst_median:.1f} us a sample, target <= {TARGET_US:g} us: "
        f"{'met' if worst_median <= TARGET_US else 'NOT met'}; worst p99 {worst_p99:.1f} us "
        f"({'met' if worst_p99 <= TARGET_US else 'NOT met'}; compare the machine's p99 above)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
