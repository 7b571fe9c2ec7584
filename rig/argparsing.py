"""Command-line parsing that refuses bad input in one line (the rig's own utility, like rig.realtime).

argparse prints the usage (several lines) and then the error; on a bench,
the error is what matters: ``gimbal-rig run: argument --duration: -1 s:
must be a finite number of seconds > 0 (gimbal-rig run --help)``.
"""

from __future__ import annotations

import argparse
import math
from typing import NoReturn

__all__ = ["OneLineParser", "finite_number"]


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr and exit status 2
    (its subparsers are of the same class)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def finite_number(text: str, *, positive: bool = True, what: str = "") -> float:
    """An argparse converter: a finite number (> 0 when ``positive``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number{what}") from None
    if not math.isfinite(value) or (positive and not value > 0):
        raise argparse.ArgumentTypeError(f"{text}{what}: must be a finite number{' > 0' if positive else ''}")
    return value
