"""``gimbal-rig run``: the stabilization loop on the rig (or the built-in emulator)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rig.cli import common, polarity


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser("run", help="run the stabilization loop (built-in emulator unless the rig file names hardware)")
    common.add_config(sp)
    sp.add_argument("--controller", type=Path, default=None, help="controller.json; default: design one now")
    sp.add_argument("--duration", type=common.seconds, default=10.0, help="seconds (default 10)")
    common.add_runs(sp)
    sp.add_argument("--no-anti-windup", action="store_true", help="for comparison only")
    polarity.add_require_option(sp)
    common.add_loop_options(sp)
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from controller.runtime import AntiWindup
    from rig.jobs.run import run_controller
    from rig.loop.cycle import StopReason

    cfg = common.load_config(args)
    if args.check_polarity:
        polarity.check_pulse_options(args, cfg)
    session = common.session(args, cfg)
    if args.check_polarity and not polarity.run_check(args, session, "gimbal-rig run"):
        return 1
    anti_windup = AntiWindup.NONE if args.no_anti_windup else AntiWindup.OBSERVER
    outcome = run_controller(session, args.controller, args.duration, anti_windup)
    r = outcome.result
    if r.reason is StopReason.ENABLE_FAILED:  # nothing ran: one line, as for any refusal
        print(f"gimbal-rig run: {r.reason.value}: {r.detail} (run directory {outcome.run_dir})", file=sys.stderr)
        return 1
    latency = outcome.summary.get("latency_s") or {}
    assert isinstance(latency, dict)
    own_limit = f" (the drives' own limit {r.drive_limited_time_s:.3f} s)" if r.drive_limited_time_s else ""
    print(
        f"stopped: {r.reason.value}{': ' + r.detail if r.detail else ''}\n"
        f"{r.samples} samples, {r.lost_samples} lost, RMS rate error az {r.rms_error_rad_s[0] * 1e3:.4f} "
        f"el {r.rms_error_rad_s[1] * 1e3:.4f} mrad/s, saturated {r.saturated_time_s:.3f} s{own_limit}\n"
        f"latency p50 {latency.get('p50', float('nan')) * 1e6:.0f} us, "
        f"p99 {latency.get('p99', float('nan')) * 1e6:.0f} us, "
        f"cycle: {r.cycle}{' (' + r.cycle_note + ')' if r.cycle_note else ''}\n"
        f"run directory: {outcome.run_dir}"
    )
    if r.reason is StopReason.INTERRUPTED:
        return 130
    return 1 if r.fault else 0
