"""Fault injection written as text, so that fault campaigns are scripts.

One fault is ``KIND[=VALUE]@WHEN``:

==================  ==========================  =======================================
kind                value                       what the emulator does
==================  ==========================  =======================================
``gyro-corrupt``    datagrams (default 1)       flips a byte in each (CRC errors)
``gyro-drop``       datagrams (default 1)       skips them (a counter gap)
``gyro-stop``       --                          the gyro goes quiet
``gyro-status``     the status byte, 0..255     the following datagrams carry it
``bus-silence``     --                          the drives transmit nothing more
``adapter-loss``    --                          the SLCAN adapter's pty is closed
``stall``           seconds (default 0.1)       the emulator does nothing for that long
``drive-fault``     ``az`` or ``el``            the drive faults (zero current, EMCY)
``emcy``            ``az|el[:CODE]``            the drive sends an EMCY (default 0x4210)
==================  ==========================  =======================================

``WHEN`` is a sample (``@2000``: the 2000th gyro sample after the master's
first SYNC, i.e. the loop's sample 2000 in lockstep) or a time on the
emulator's sample clock (``@1.5s``: sample 1.5 s / T). Examples::

    gimbal-rig emulate --transport slcan --realtime --fault gyro-status=0x80@1s
    [emulator] faults = ["stall=0.15@2000", "drive-fault=el@3s"]
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass

__all__ = ["FaultKind", "FaultSpec", "parse_fault", "parse_faults"]


class FaultKind(enum.Enum):
    GYRO_CORRUPT = "gyro-corrupt"
    GYRO_DROP = "gyro-drop"
    GYRO_STOP = "gyro-stop"
    GYRO_STATUS = "gyro-status"
    BUS_SILENCE = "bus-silence"
    ADAPTER_LOSS = "adapter-loss"
    STALL = "stall"
    DRIVE_FAULT = "drive-fault"
    EMCY = "emcy"


#: kinds that take no value
_NO_VALUE = frozenset({FaultKind.GYRO_STOP, FaultKind.BUS_SILENCE, FaultKind.ADAPTER_LOSS})
_MAX_STALL_S = 60.0
_SYNTAX = "KIND[=VALUE]@SAMPLE or KIND[=VALUE]@SECONDSs, e.g. 'gyro-stop@1.5s' or 'gyro-drop=10@2000'"
_WHEN = re.compile(r"^(?:(?P<sample>\d+)|(?P<seconds>\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)s)$")


@dataclass(frozen=True)
class FaultSpec:
    """One fault to inject.

    Attributes
    ----------
    kind : what happens
    value : the kind's value (a count, a status byte, seconds, an axis; None when it takes none)
    code : the EMCY error code (``emcy`` only)
    at_sample : the gyro sample after the first SYNC at which it happens (None: see ``at_s``)
    at_s : the time on the emulator's sample clock at which it happens (None: see ``at_sample``)
    text : the specification as written
    """

    kind: FaultKind
    value: int | float | str | None
    at_sample: int | None
    at_s: float | None
    text: str
    code: int = 0x4210

    def sample_index(self, sample_period_s: float) -> int:
        """The gyro sample (after the first SYNC) at which the fault happens."""
        if self.at_sample is not None:
            return self.at_sample
        assert self.at_s is not None
        return round(self.at_s / sample_period_s)


def _int(text: str, what: str, low: int, high: int, spec: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise ValueError(f"fault {spec!r}: {what} {text!r} is not an integer") from None
    if not low <= value <= high:
        raise ValueError(f"fault {spec!r}: {what} {value} must be {low}..{high}")
    return value


def parse_fault(text: str) -> FaultSpec:
    """One fault from its text (see the module docstring).

    Raises
    ------
    ValueError
        One line naming the text and what is allowed.
    """
    spec = text.strip()
    head, sep, when = spec.rpartition("@")
    if not sep or not head:
        raise ValueError(f"fault {spec!r}: no '@WHEN'; write {_SYNTAX}")
    name, has_value, raw = head.partition("=")
    try:
        kind = FaultKind(name.strip())
    except ValueError:
        kinds = ", ".join(k.value for k in FaultKind)
        raise ValueError(f"fault {spec!r}: unknown kind {name.strip()!r}; one of {kinds}") from None
    m = _WHEN.match(when.strip())
    if m is None:
        raise ValueError(f"fault {spec!r}: when {when!r} must be a sample number or seconds with 's'; write {_SYNTAX}")
    at_sample = int(m["sample"]) if m["sample"] is not None else None
    at_s = float(m["seconds"]) if m["seconds"] is not None else None
    if at_s is not None and not (math.isfinite(at_s) and at_s <= 1e6):
        raise ValueError(f"fault {spec!r}: {when!r} must be at most 1e6 s")
    if at_sample is not None and at_sample > 10**9:
        raise ValueError(f"fault {spec!r}: sample {at_sample} must be at most 1e9")
    raw = raw.strip()
    if kind in _NO_VALUE:
        if has_value:
            raise ValueError(f"fault {spec!r}: {kind.value} takes no value")
        return FaultSpec(kind, None, at_sample, at_s, spec)
    value: int | float | str
    code = 0x4210
    if kind in (FaultKind.GYRO_CORRUPT, FaultKind.GYRO_DROP):
        value = _int(raw, "datagrams", 1, 1_000_000, spec) if has_value else 1
    elif kind is FaultKind.GYRO_STATUS:
        if not has_value:
            raise ValueError(f"fault {spec!r}: gyro-status needs the status byte, e.g. gyro-status=0x80@1s")
        value = _int(raw, "status byte", 0, 255, spec)
    elif kind is FaultKind.STALL:
        try:
            value = float(raw) if has_value else 0.1
        except ValueError:
            raise ValueError(f"fault {spec!r}: stall {raw!r} is not a number of seconds") from None
        if not (math.isfinite(value) and 0.0 < value <= _MAX_STALL_S):
            raise ValueError(f"fault {spec!r}: stall {raw} s must be > 0 and at most {_MAX_STALL_S:g} s")
    else:  # DRIVE_FAULT, EMCY
        axis, colon, code_text = raw.partition(":")
        if axis not in ("az", "el"):
            raise ValueError(f"fault {spec!r}: {kind.value} needs an axis, az or el (e.g. {kind.value}=az@1s)")
        if colon and kind is FaultKind.DRIVE_FAULT:
            raise ValueError(f"fault {spec!r}: drive-fault takes an axis only")
        if colon:
            code = _int(code_text, "EMCY error code", 1, 0xFFFF, spec)
        value = axis
    return FaultSpec(kind, value, at_sample, at_s, spec, code)


def parse_faults(texts: tuple[str, ...] | list[str]) -> tuple[FaultSpec, ...]:
    """Every fault of a list, in the order given.

    Raises
    ------
    ValueError
        The first that does not parse.
    """
    return tuple(parse_fault(t) for t in texts)
