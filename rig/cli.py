"""The `gimbal-rig` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from rig.config import RigConfig, default_config_text, load_config
from rig.errors import RIG_ERRORS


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
    from rig.design_command import design_to_directory, summary_lines

    out = design_to_directory(cfg, Path(args.out), args.design, args.rho, not args.no_plots, _progress)
    for line in summary_lines(out.result):
        print(line)
    print(f"wrote {out.controller_path}, {out.report_path}" + "".join(f", {p}" for p in out.plot_paths))
    return 0


def _cmd_demo(args: argparse.Namespace, cfg: RigConfig) -> int:
    from rig.design_command import design_to_directory, summary_lines

    print(f"gimbal-rig demo on the {cfg.source} rig")
    out = design_to_directory(cfg, Path(args.out), plots=True, progress=_progress)
    for line in summary_lines(out.result):
        print(line)
    print(f"artifacts in {Path(args.out).resolve()}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gimbal-rig",
        description="Bench, HIL and acceptance software for a two-axis gimbal (robust LQG/LTR loop).",
    )
    sub = p.add_subparsers(dest="command", required=True)

    def with_config(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--config", type=Path, default=None, help="rig file (TOML); default: built-in rig")

    sp = sub.add_parser("init", help="write the built-in rig file, commented, for editing")
    sp.add_argument("file", nargs="?", default="rig.toml")
    sp.add_argument("--force", action="store_true", help="overwrite an existing file")

    sp = sub.add_parser("design", help="design, verify, reduce and discretize the controller")
    with_config(sp)
    sp.add_argument("--design", type=int, choices=(1, 2), default=None, help="default: the rig file's (2)")
    sp.add_argument("--rho", type=float, default=None, help="default: the rig file's (1e-4)")
    sp.add_argument("--out", default="out", help="output directory (default: out)")
    sp.add_argument("--no-plots", action="store_true")

    sp = sub.add_parser("demo", help="the whole chain on the built-in rig, no hardware")
    with_config(sp)
    sp.add_argument("--out", default="out/demo", help="output directory (default: out/demo)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "init":
            return _cmd_init(args)
        cfg = load_config(args.config)
        if args.command == "design":
            return _cmd_design(args, cfg)
        if args.command == "demo":
            return _cmd_demo(args, cfg)
    except RIG_ERRORS as exc:
        print(f"gimbal-rig {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gimbal-rig {args.command}: interrupted", file=sys.stderr)
        return 130
    raise AssertionError(f"unhandled command {args.command}")


if __name__ == "__main__":
    sys.exit(main())
