"""The `gimbal-rig` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from rig.config.rigfile import RigConfig, default_config_text, load_config
from rig.emulator.config import TimeMode
from rig.errors import RIG_ERRORS

DEFAULT_RT_PRIORITY = 50


def _progress(message: str) -> None:
    print(f"  .. {message}", file=sys.stderr, flush=True)


def _cmd_init(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if path.exists() and not args.force:
        print(f"gimbal-rig init: {path} exists; use --force to overwrite", file=sys.stderr)
        return 2
    path.write_text(default_config_text())
    print(f"wrote {path}")
    return 0


def _cmd_design(args: argparse.Namespace, cfg: RigConfig) -> int:
    from rig.jobs.design import design_to_directory, summary_lines

    if args.plant is not None:
        from rig.config.plant_file import with_plant_parameters

        cfg = with_plant_parameters(cfg, args.plant)
        _progress(f"design inputs: {cfg.source}")
    out = design_to_directory(cfg, Path(args.out), args.design, args.rho, not args.no_plots, _progress)
    for line in summary_lines(out.result):
        print(line)
    print(f"wrote {out.controller_path}, {out.report_path}" + "".join(f", {p}" for p in out.plot_paths))
    return 0


def _cmd_demo(args: argparse.Namespace, cfg: RigConfig) -> int:
    from rig.jobs.accept import default_plan, result_lines, run_acceptance
    from rig.jobs.demo import attenuation_lines, demo_attenuation
    from rig.jobs.design import design_to_directory, summary_lines

    print(f"gimbal-rig demo on the {cfg.source} rig")
    out = design_to_directory(cfg, Path(args.out), plots=True, progress=_progress)
    for line in summary_lines(out.result):
        print(line)
    print("\nstabilization loop on the built-in emulator (lockstep, base motion as the disturbance):")
    rows = demo_attenuation(cfg, out.controller_path, Path(args.out), _progress)
    for line in attenuation_lines(rows):
        print(line)
    plan = default_plan(cfg, out.controller_path)
    print(
        f"\nacceptance test on the {cfg.source} rig: swept sine on d_az then d_el, "
        f"{len(plan.frequencies_hz)} frequencies {plan.frequencies_hz[0]:g}..{plan.frequencies_hz[-1]:g} Hz, "
        "the tests of eq 23-25 on the measured S_o:"
    )
    accepted = run_acceptance(cfg, out.controller_path, Path(args.out) / "runs", plan)
    for line in result_lines(accepted):
        print(line)
    print(f"\nartifacts, run directories and plots in {Path(args.out).resolve()}")
    return 0 if accepted.passed else 1


def _cmd_run(args: argparse.Namespace, cfg: RigConfig) -> int:
    from controller.runtime import AntiWindup
    from rig.jobs.run import run_session
    from rig.loop.cycle import StopReason

    mode, realtime = _time_mode(args), _realtime(args, cfg)
    outcome = run_session(
        cfg,
        args.controller,
        args.duration,
        Path(args.runs),
        mode,
        AntiWindup.NONE if args.no_anti_windup else AntiWindup.OBSERVER,
        status=sys.stderr,  # the real-time line goes there too
        realtime=realtime,
        rt_priority=DEFAULT_RT_PRIORITY if args.rt_priority is None else args.rt_priority,
        cpu=args.cpu,
    )
    r = outcome.result
    print(
        f"stopped: {r.reason.value}{': ' + r.detail if r.detail else ''}\n"
        f"{r.samples} samples, {r.lost_samples} lost, RMS rate error az {r.rms_error_rad_s[0] * 1e3:.4f} "
        f"el {r.rms_error_rad_s[1] * 1e3:.4f} mrad/s, saturated {r.saturated_time_s:.3f} s\n"
        f"latency p50 {r.latency_s.get('p50', float('nan')) * 1e6:.0f} us, "
        f"p99 {r.latency_s.get('p99', float('nan')) * 1e6:.0f} us\n"
        f"run directory: {outcome.run_dir}"
    )
    if r.reason is StopReason.INTERRUPTED:
        return 130
    return 1 if r.fault else 0


def _time_mode(args: argparse.Namespace) -> TimeMode | None:
    return TimeMode.REALTIME if args.realtime else TimeMode.LOCKSTEP if args.lockstep else None


def _realtime(args: argparse.Namespace, cfg: RigConfig) -> bool:
    """On a rig (real hardware or a separate emulator process) the loop asks
    for real-time priority by default; the built-in emulator shares this
    process, where a FIFO loop thread would starve it."""
    from rig.session.hardware import uses_builtin_emulator

    on_rig = not uses_builtin_emulator(cfg)
    return not args.no_rt and (args.rt_priority is not None or args.cpu is not None or on_rig)


def _cmd_accept(args: argparse.Namespace, cfg: RigConfig) -> int:
    from rig.jobs.accept import AcceptanceCriteria, default_plan, result_lines, run_acceptance
    from rig.procedures.swept_sine import SweptSinePlan, log_frequencies

    plan = None  # the default, with the design's peak frequencies on the grid
    if args.frequencies is not None or args.amplitude is not None:
        plan = default_plan(cfg, args.controller)
        freqs = plan.frequencies_hz
        if args.frequencies is not None:
            f_min, f_max, n = args.frequencies
            freqs = log_frequencies(f_min, f_max, int(n))
        try:
            plan = SweptSinePlan(
                freqs, plan.amplitude_rad_s if args.amplitude is None else args.amplitude, plan.sample_time_s
            )
        except ValueError as exc:
            print(f"gimbal-rig accept: {exc}", file=sys.stderr)
            return 2
    result = run_acceptance(
        cfg, args.controller, Path(args.runs), plan, AcceptanceCriteria(rp_limit=args.rp_limit),
        _time_mode(args), status=sys.stderr, progress=_progress, realtime=_realtime(args, cfg),
        rt_priority=DEFAULT_RT_PRIORITY if args.rt_priority is None else args.rt_priority, cpu=args.cpu,
    )  # fmt: skip
    for line in result_lines(result):
        print(line)
    return 0 if result.passed else 1


def _cmd_identify(args: argparse.Namespace, cfg: RigConfig) -> int:
    from rig.jobs.identify import identify_session, summary_lines
    from rig.loop.cycle import StopReason

    print(f"gimbal-rig identify {args.axis} on the {cfg.source} rig")
    outcome = identify_session(
        cfg, args.axis, args.duration, args.amplitude_A, args.frequency_hz, Path(args.out), progress=_progress
    )
    for line in summary_lines(outcome):
        print(line)
    print(f"wrote {outcome.plant_path}, {outcome.plot_path}; run directory {outcome.run_dir}")
    if outcome.loop.reason is StopReason.INTERRUPTED:
        return 130
    return 1 if outcome.loop.fault else 0


def _cmd_emulate(argv: list[str]) -> int:
    from rig.config.emulator import emulator_config
    from rig.emulator.process import main as emulate_main

    return emulate_main(argv, lambda path: emulator_config(load_config(path)))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gimbal-rig",
        description="Bench, HIL and acceptance software for a two-axis gimbal (robust LQG/LTR loop).",
    )
    sub = p.add_subparsers(dest="command", required=True)

    def with_config(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--config", type=Path, default=None, help="rig file (TOML); default: built-in rig")

    def with_loop_options(sp: argparse.ArgumentParser) -> None:
        mode = sp.add_mutually_exclusive_group()
        mode.add_argument("--realtime", action="store_true", help="emulator free-runs on its clock")
        mode.add_argument("--lockstep", action="store_true", help="emulator advances one sample per SYNC")
        sp.add_argument(
            "--rt-priority", type=int, default=None, metavar="N",
            help=f"run the loop at SCHED_FIFO priority N when the system allows it (default {DEFAULT_RT_PRIORITY} "
            "on a rig with hardware or a separate emulator; pins to --cpu, default the first CPU)",
        )  # fmt: skip
        sp.add_argument("--no-rt", action="store_true", help="no real-time priority or CPU pinning")
        sp.add_argument(
            "--cpu", type=int, default=None, metavar="N",
            help="pin the loop to CPU N (a separate emulator takes the last CPU by default)",
        )  # fmt: skip

    sp = sub.add_parser("init", help="write the built-in rig file, commented, for editing")
    sp.add_argument("file", nargs="?", default="rig.toml")
    sp.add_argument("--force", action="store_true", help="overwrite an existing file")

    sp = sub.add_parser("design", help="design, verify, reduce and discretize the controller")
    with_config(sp)
    sp.add_argument("--design", type=int, choices=(1, 2), default=None, help="default: the rig file's (2)")
    sp.add_argument("--rho", type=float, default=None, help="default: the rig file's (1e-4)")
    sp.add_argument("--out", default="out", help="output directory (default: out)")
    sp.add_argument("--no-plots", action="store_true")
    sp.add_argument(
        "--plant", type=Path, default=None, help="plant-parameters.json from identify: its axes' J and B_v override the rig file's"
    )

    sp = sub.add_parser("run", help="run the stabilization loop (built-in emulator unless the rig file names hardware)")
    with_config(sp)
    sp.add_argument("--controller", type=Path, default=None, help="controller.json; default: design one now")
    sp.add_argument("--duration", type=float, default=10.0, help="seconds (default 10)")
    sp.add_argument("--runs", default="runs", help="where run directories go (default: runs)")
    sp.add_argument("--no-anti-windup", action="store_true", help="for comparison only")
    with_loop_options(sp)

    sp = sub.add_parser(
        "accept", help="acceptance test: swept-sine S_o measurement and the tests of eq 23-25 on it, with a report"
    )
    with_config(sp)
    sp.add_argument("--controller", type=Path, default=None, help="controller.json; default: design one now")
    sp.add_argument("--runs", default="runs", help="where run directories go (default: runs)")
    sp.add_argument(
        "--frequencies", type=float, nargs=3, default=None, metavar=("F_MIN", "F_MAX", "N"),
        help="N log-spaced frequencies from F_MIN to F_MAX Hz (default 1 Hz to a fifth of the sample rate, 20)",
    )
    sp.add_argument("--amplitude", type=float, default=None, help="sine amplitude, rad/s (default 0.05)")
    sp.add_argument("--rp-limit", type=float, default=1.05, help="robust-performance pass limit (default 1.05)")
    with_loop_options(sp)

    sp = sub.add_parser("identify", help="excite one axis with a current sine (open loop), estimate J and B_v with the EKF")
    with_config(sp)
    sp.add_argument("--axis", choices=("az", "el"), default="az", help="axis to excite (default az)")
    sp.add_argument("--duration", type=float, default=10.0, help="seconds of excitation (default 10)")
    sp.add_argument("--amplitude-A", dest="amplitude_A", type=float, default=0.5, help="current amplitude, A (default 0.5)")
    sp.add_argument("--frequency-hz", dest="frequency_hz", type=float, default=4.0, help="excitation frequency, Hz (default 4)")
    sp.add_argument("--out", default="out", help="output directory for plant-parameters.json and the plot (default: out)")

    sub.add_parser("emulate", help="the plant emulator as its own process", add_help=False)

    sp = sub.add_parser("demo", help="the whole chain on the built-in rig, no hardware")
    with_config(sp)
    sp.add_argument("--out", default="out/demo", help="output directory (default: out/demo)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["emulate"]:
        return _cmd_emulate(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        if args.command == "init":
            return _cmd_init(args)
        cfg = load_config(args.config)
        if args.command == "design":
            return _cmd_design(args, cfg)
        if args.command == "demo":
            return _cmd_demo(args, cfg)
        if args.command == "run":
            return _cmd_run(args, cfg)
        if args.command == "identify":
            return _cmd_identify(args, cfg)
        if args.command == "accept":
            return _cmd_accept(args, cfg)
    except RIG_ERRORS as exc:
        print(f"gimbal-rig {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gimbal-rig {args.command}: interrupted", file=sys.stderr)
        return 130
    raise AssertionError(f"unhandled command {args.command}")


if __name__ == "__main__":
    sys.exit(main())
