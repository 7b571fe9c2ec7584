"""The live status line of a running loop: what a technician watches.

One line of at most 79 characters (it fits an 80-column terminal), redrawn
in place on a terminal and written every 5 s otherwise (a log file, a CI
job). Figures are over the last window (the time since the previous line),
not since the start, so a change shows at once::

    t 12.5s OE/OE az +0.0123 el -0.004 rms 0.21/0.09 mrad/s p99 182us lost 0 sat 0%

- ``az``/``el``: the latest rates, mrad/s; ``rms``: RMS rate error over the
  window, mrad/s;
- ``p99``: the 99th percentile of the loop's latency (datagram in to SYNC
  out) over the window;
- ``lost``: gyro samples lost since the start; ``sat``: the share of the
  window's samples in which the current was limited;
- with a job's own figures (``detail``: an identification's live J and B_v)
  they follow the time and the states in place of the rates and errors;
- first the drives' CiA 402 states (OE: operation enabled, SOD: switch-on
  disabled, NRDY: not ready to switch on, RTSO: ready to switch on, SO:
  switched on, QS: quick stop active, FLT: fault, ?: not known yet).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from typing import Protocol, TextIO

import numpy as np

from drivers.cia402.codec import DriveState, decode_state
from rig.loop.cycle import ControlLoop

__all__ = ["MAX_WIDTH", "StatusLine"]

MAX_WIDTH = 79

_STATE = {
    DriveState.NOT_READY_TO_SWITCH_ON: "NRDY",
    DriveState.OPERATION_ENABLED: "OE",
    DriveState.SWITCH_ON_DISABLED: "SOD",
    DriveState.READY_TO_SWITCH_ON: "RTSO",
    DriveState.SWITCHED_ON: "SO",
    DriveState.QUICK_STOP_ACTIVE: "QS",
    DriveState.FAULT: "FLT",
    DriveState.FAULT_REACTION_ACTIVE: "FLT",
}


class _Drive(Protocol):
    @property
    def statusword(self) -> int | None: ...


class _Pair(Protocol):
    @property
    def az(self) -> _Drive: ...
    @property
    def el(self) -> _Drive: ...


class StatusLine:
    """Writes the loop's state every ``period_s`` on ``stream`` (a thread; a context manager).

    ``detail``, if given, is called for the rest of the line after the time
    and the drives' states (in place of the rates, errors and latency).
    """

    def __init__(
        self,
        loop: ControlLoop,
        amplifiers: _Pair,
        stream: TextIO,
        period_s: float = 0.5,
        detail: Callable[[], str] | None = None,
    ) -> None:
        self.loop, self.amplifiers, self.stream = loop, amplifiers, stream
        self.detail = detail
        self._tty = bool(getattr(stream, "isatty", lambda: False)())
        self.period_s = period_s if self._tty else max(period_s, 5.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="status-line", daemon=True)
        self._last = (0, 0.0, 0.0, 0)  # samples, sum of squares az, el, saturated samples

    def __enter__(self) -> StatusLine:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        if self._tty:
            self.stream.write("\n")
            self.stream.flush()

    def line(self) -> str:
        """The line for the window since the previous call (and it starts the next window)."""
        s = self.loop.stats
        n = s.samples
        sq_az, sq_el = (float(v) for v in s.sum_sq_error_rad_s)
        sat = s.saturated_samples
        n0, sq_az0, sq_el0, sat0 = self._last
        self._last = (n, sq_az, sq_el, sat)
        dn = n - n0
        T = self.loop.settings.sample_time_s
        rate = s.last_rate_rad_s * 1e3
        if dn > 0:
            rms_az = np.sqrt(max(sq_az - sq_az0, 0.0) / dn) * 1e3
            rms_el = np.sqrt(max(sq_el - sq_el0, 0.0) / dn) * 1e3
            rms = f"{rms_az:.3g}/{rms_el:.3g}"
            p99 = f"{_window_p99(s.latencies_s, n0, n) * 1e6:.0f}us"
            sat_pct = f"{100.0 * (sat - sat0) / dn:.0f}%"
        else:
            rms, p99, sat_pct = "-/-", "-", "-"
        states = "/".join(_state(d.statusword) for d in (self.amplifiers.az, self.amplifiers.el))
        if self.detail is not None:
            return f"t {n * T:.1f}s {states} {self.detail()}"[:MAX_WIDTH]
        # the most important first: a line cut at the width loses the least
        text = (
            f"t {n * T:.1f}s {states} az {rate[0]:+.4g} el {rate[1]:+.4g} rms {rms} mrad/s "
            f"p99 {p99} lost {s.lost_samples} sat {sat_pct}"
        )
        return text[:MAX_WIDTH]

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            with contextlib.suppress(Exception):
                text = self.line()
                if self._tty:
                    self.stream.write("\r" + text.ljust(MAX_WIDTH))
                else:
                    self.stream.write(text + "\n")
                self.stream.flush()


def _window_p99(ring: np.ndarray, start: int, end: int) -> float:
    """p99 of samples ``start``..``end`` of the loop's latency ring (the newest if it wrapped)."""
    size = ring.size
    if size == 0 or end <= start:
        return float("nan")
    start = max(start, end - size)
    idx = np.arange(start, end) % size
    return float(np.percentile(ring[idx], 99.0))


def _state(statusword: int | None) -> str:
    if statusword is None:
        return "?"
    return _STATE.get(decode_state(statusword), "?")
