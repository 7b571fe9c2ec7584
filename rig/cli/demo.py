"""``gimbal-rig demo``: the whole chain on the built-in emulator, no hardware."""

from __future__ import annotations

import argparse

from rig.cli import common


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser("demo", help="the whole chain on the built-in rig, no hardware")
    common.add_config(sp)
    common.add_runs(sp)
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from rig.jobs.accept import result_lines, run_acceptance
    from rig.jobs.demo import attenuation_lines, demo_attenuation
    from rig.jobs.design import design_to_directory, summary_lines
    from rig.session.session import RealtimePolicy, Session

    cfg = common.load_config(args)
    session = Session(cfg, args.runs, realtime=RealtimePolicy(enabled=False), progress=common.progress)
    print(f"gimbal-rig demo on the {cfg.source} rig")
    out = design_to_directory(cfg, session.new_run_directory("demo-design"), plots=True, progress=common.progress)
    for line in summary_lines(out.result):
        print(line)
    print("\nstabilization loop on the built-in emulator (lockstep, base motion as the disturbance):")
    for line in attenuation_lines(demo_attenuation(session, out.controller_path)):
        print(line)
    print(
        f"\nacceptance test on the {cfg.source} rig ({cfg.acceptance.method.value}, policy "
        f"{cfg.acceptance.policy.value}): S_o measured on the running loop, then stability, validity, "
        "eq 23-25, nominal performance, inside the uncertainty set:"
    )
    accepted = run_acceptance(session, out.controller_path)
    for line in result_lines(accepted):
        print(line)
    print(f"\nartifacts, run directories and plots in {args.runs.resolve()}")
    return 0 if accepted.passed else 1
