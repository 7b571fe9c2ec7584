"""``gimbal-rig export --c DIR``: the controller as C99 header and source."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.cli import common


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser(
        "export", help="write the controller as C99 (header, source, check program) for the gimbal's own processor"
    )
    common.add_config(sp)
    sp.add_argument("--c", type=Path, required=True, metavar="DIR", help="directory for <prefix>.h, <prefix>.c, <prefix>_check.c")
    sp.add_argument("--controller", type=Path, default=None, help="controller.json; default: design one now")
    sp.add_argument("--prefix", default="gimbal_ctrl", help="C name prefix of every symbol and file (default gimbal_ctrl)")
    sp.add_argument(
        "--check", action="store_true",
        help="compile the files with the system C compiler (strict C99) and compare both C steps with the "
        "Python step on a test sequence; prints the figures",
    )  # fmt: skip
    sp.add_argument("--cc", default=None, metavar="COMPILER", help="C compiler for --check (default: cc, gcc or clang)")
    common.add_runs(sp)
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from rig.errors import CompilerError
    from rig.jobs.export import check_export, check_sequence, export_to_directory, find_compiler
    from rig.jobs.run import controller_for
    from rig.session.runlog import new_run_directory

    cfg = common.load_config(args)
    controller = args.controller
    if controller is None:
        controller = controller_for(cfg, None, new_run_directory(args.runs, "export-design"))
    out = export_to_directory(cfg, controller, args.c, args.prefix)
    print(f"wrote {', '.join(str(p) for p in out.paths)} from {controller}")
    if args.check:
        compiler = find_compiler(args.cc)
        if compiler is None:
            raise CompilerError(f"no C compiler found ({args.cc or 'cc, gcc, clang'}) for --check")
        common.progress(f"compiling with {compiler} and running both C steps against the Python step")
        figures = check_export(out.export, out.controller, check_sequence(cfg.rig.sample_time_s), compiler)
        for line in figures.lines():
            print(line)
        return 0 if figures.double_bit_for_bit and figures.float_max_abs_diff_A <= figures.float_bound_A else 1
    return 0
