"""``gimbal-rig accept``: the acceptance test (S_o measured on the running loop, five checks), with a report."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from rig.cli import common, polarity

METHODS = ("multisine", "stepped")
POLICIES = ("production", "paper")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser(
        "accept",
        help="acceptance test: S_o measured on the running loop (multisine or stepped sine); stability, "
        "validity, eq 23-25, nominal performance, inside the uncertainty set; a report",
    )
    common.add_config(sp)
    sp.add_argument("--controller", type=Path, default=None, help="controller.json; default: design one now")
    common.add_runs(sp)
    sp.add_argument(
        "--method", choices=METHODS, default=None,
        help="multisine: both axes at once, every DFT bin of the period (default, about 11 s); "
        "stepped: the paper's stepped sine, d_az then d_el (default: the rig file's [acceptance] method)",
    )  # fmt: skip
    sp.add_argument(
        "--policy", choices=POLICIES, default=None,
        help="which checks decide: production (stable, valid, nominal performance, inside the uncertainty set) "
        "or paper (stable, valid, eq 23-25); default: the rig file's [acceptance] policy",
    )  # fmt: skip
    sp.add_argument(
        "--frequencies", nargs=3, default=None, metavar=("F_MIN", "F_MAX", "N"),
        help="stepped: N log-spaced frequencies from F_MIN to F_MAX Hz; multisine: the period is 1/F_MIN, "
        "bins up to F_MAX, N of them log-spaced (all of them if N is at least their number)",
    )  # fmt: skip
    from rig.config.acceptance import AcceptanceSection

    a = AcceptanceSection()
    sp.add_argument(
        "--amplitude", type=str, default=None,
        help=f"stepped sine: amplitude on d, rad/s (default: the rig file's stepped_amplitude_rad_s, {a.stepped_amplitude_rad_s:g}, "
        "lower where the current would exceed current_fraction)",
    )  # fmt: skip
    sp.add_argument(
        "--rp-limit", type=str, default=None,
        help=f"robust-performance limit of eq 25 (default: the rig file's rp_limit, {a.rp_limit:g})",
    )  # fmt: skip
    common.add_plant(
        sp,
        "plant-parameters.json the controller was designed with (design --plant): its axes' J and B_v "
        "override the rig file's",
    )
    sp.add_argument("--serial", default="", help="the unit's serial number, for the records")
    sp.add_argument("--operator", default="", help="who runs the test (default: the rig file's)")
    sp.add_argument("--station", default="", help="the test station (default: the rig file's)")
    polarity.add_require_option(sp)
    common.add_loop_options(sp)
    sp.set_defaults(handler=main)


def _positive(option: str, text: str | None) -> float | None:
    """A finite number > 0, or ValueError naming the option."""
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{option}: {text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{option}: {text} must be a finite number > 0")
    return value


def _rp_limit(text: str | None) -> float | None:
    """--rp-limit within the rig file's range for rp_limit."""
    from rig.config.acceptance import AcceptanceSection
    from rig.config.schema import check_setting

    value = _positive("--rp-limit", text)
    return None if value is None else check_setting(AcceptanceSection, "rp_limit", value, "--rp-limit")


def main(args: argparse.Namespace) -> int:
    from rig.config.acceptance import Method, VerdictPolicy
    from rig.jobs.accept import AcceptanceOptions, result_lines, run_acceptance
    from rig.jobs.accept_plan import FrequencyOption

    cfg = common.with_plant(args, common.load_config(args))
    try:
        # every option checked before anything runs: one line, exit status 2
        method = Method(args.method) if args.method else cfg.acceptance.method
        frequencies = None
        if args.frequencies is not None:
            frequencies = FrequencyOption.parse(list(args.frequencies), cfg.rig.sample_rate_hz)
            frequencies.check(method, cfg.rig.sample_time_s)
        amplitude = _positive("--amplitude", args.amplitude)
        if amplitude is not None and method is not Method.STEPPED:
            raise ValueError("--amplitude sets the stepped sine's amplitude: use it with --method stepped")
        options = AcceptanceOptions(
            method=method,
            policy=VerdictPolicy(args.policy) if args.policy else None,
            frequencies=frequencies,
            amplitude_rad_s=amplitude,
            rp_limit=_rp_limit(args.rp_limit),
            unit_serial=args.serial,
            operator=args.operator,
            station=args.station,
        )
        session = common.session(args, cfg)
        if args.controller is not None:  # a bad artifact is refused before a run directory is made
            from rig.config.artifact_file import load_artifact
            from rig.jobs.accept import check_acceptable

            check_acceptable(cfg, load_artifact(args.controller))
        if args.check_polarity:
            polarity.check_pulse_options(args, cfg)
            if not polarity.run_check(args, session, "gimbal-rig accept"):
                return 1
        result = run_acceptance(session, args.controller, options)
    except ValueError as exc:
        print(f"gimbal-rig accept: {exc}", file=sys.stderr)
        return 2
    for line in result_lines(result):
        print(line)
    if result.interrupted:
        return 130
    return 0 if result.passed else 1
