"""``gimbal-rig init``: write the built-in rig file, commented, for editing."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sp = sub.add_parser("init", help="write the built-in rig file, commented, for editing")
    sp.add_argument("file", nargs="?", default="rig.toml")
    sp.add_argument("--force", action="store_true", help="overwrite an existing file")
    sp.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from rig.config.files import check_writable
    from rig.config.rigfile import default_config_text

    path = Path(args.file)
    if path.exists() and not path.is_dir() and not args.force:
        print(f"gimbal-rig init: {path} exists; use --force to overwrite", file=sys.stderr)
        return 2
    check_writable(path, "rig file")  # a ConfigError: one line from main
    try:
        path.write_text(default_config_text())
    except OSError as exc:
        print(f"gimbal-rig init: {path} cannot be written ({exc.strerror or exc})", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0
