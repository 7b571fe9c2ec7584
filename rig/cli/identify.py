"""``gimbal-rig identify``: both axes (or one) excited by current sines, J and B_v estimated live by the EKF."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.cli import common

_MODELS = ("lag", "samples", "pade2")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser(
        "identify",
        help="excite both axes (or one) with current sines in open loop, estimate J and B_v live with the EKF",
    )
    common.add_config(sp)
    sp.add_argument(
        "--axis", default="both", metavar="az|el|both",
        help="the axes to excite, in one session, each at its own frequency (default both)",
    )  # fmt: skip
    sp.add_argument(
        "--duration", type=common.seconds, default=None,
        help="longest excitation, s; the session ends earlier once the estimates converged (default: the rig file's, 10)",
    )  # fmt: skip
    sp.add_argument(
        "--amplitude-A",
        dest="amplitude_A",
        type=float,
        default=None,
        help="current amplitude, A (default 1)",
    )
    sp.add_argument(
        "--frequency-az-hz",
        dest="frequency_az_hz",
        type=float,
        default=None,
        help="azimuth's frequency (default 4)",
    )
    sp.add_argument(
        "--frequency-el-hz",
        dest="frequency_el_hz",
        type=float,
        default=None,
        help="elevation's frequency (default 3.3)",
    )
    for axis in ("az", "el"):
        sp.add_argument(
            f"--guess-{axis}", dest=f"guess_{axis}", type=float, nargs="+", default=None, metavar="X",
            help=f"initial guess of {axis}: J B_v [F_c] (default: the rig file's)",
        )  # fmt: skip
    sp.add_argument(
        "--model", choices=_MODELS, default=None,
        help="the EKF's delay model: lag (the paper's eq 15, default), samples or pade2 (delay-consistent)",
    )  # fmt: skip
    sp.add_argument(
        "--coulomb", action="store_true", default=None, help="estimate a Coulomb friction F_c too"
    )
    sp.add_argument(
        "--plant", type=Path, default=None,
        help="plant-parameters file to write, or to merge the axes into (default: in the run directory)",
    )  # fmt: skip
    common.add_runs(sp)
    common.add_loop_options(sp)
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from identification.model import DelayModel
    from rig.errors import ConfigError
    from rig.jobs.identify import identify_session, summary_lines
    from rig.loop.cycle import StopReason

    if args.axis not in ("az", "el", "both"):
        raise ConfigError(f"--axis {args.axis!r}: must be az, el or both")
    axes = ("az", "el") if args.axis == "both" else (args.axis,)
    cfg = common.load_config(args)
    print(f"gimbal-rig identify {'+'.join(axes)} on the {cfg.source} rig")
    freqs = {
        a: f
        for a, f in (("az", args.frequency_az_hz), ("el", args.frequency_el_hz))
        if f is not None
    }
    guesses = {a: g for a, g in (("az", args.guess_az), ("el", args.guess_el)) if g is not None}
    outcome = identify_session(
        common.session(args, cfg), axes, args.duration, args.amplitude_A, freqs, guesses,
        DelayModel(args.model) if args.model else None, args.coulomb, plant_path=args.plant,
    )  # fmt: skip
    for line in summary_lines(outcome):
        print(line)
    if outcome.problem:
        print(
            f"NOT written as a result: {outcome.problem}; the evidence is in {outcome.run_dir}/identification.json "
            f"and {outcome.plot_path}"
        )
        return 130 if outcome.loop.reason is StopReason.INTERRUPTED else 1
    print(f"wrote {outcome.plant_path}, {outcome.plot_path}; run directory {outcome.run_dir}")
    return 0
