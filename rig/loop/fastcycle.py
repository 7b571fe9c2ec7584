"""The loop's steady-state cycle compiled (``rig/loop/_fastcycle.c``), and its hand-over.

The Python cycle (:meth:`rig.loop.cycle.ControlLoop._cycle_all`) is the
reference. The compiled one runs whole cycles of it, bit for bit, while
nothing but the usual happens: valid datagrams with the next counters and
status 0 (one per read, or several read at once with none stale: a backlog
left part way goes back to the gyro's queue, ``take_backlog``), no
injection, no scheduled call due, no stop asked; on the CAN side
acknowledgements, other nodes' frames and the drives' bookkeeping TPDO1s.
Anything else it hands back before consuming it (bytes it read go back to
their reader: the gyro's parser, the SLCAN bus's buffer) and the Python
cycle takes that sample, or the rest of that cycle.

It applies only where it does all of the cycle itself: a
:class:`~drivers.stim300.Stim300Gyro` read on its file descriptor with the
monotonic clock, a :class:`~drivers.cia402.CurrentAmplifierPair` on a plain
SLCAN link (traced or not; SocketCAN and python-can's generic path stay on
the Python cycle), a :class:`~controller.runtime.RuntimeController` in its
scalar form with two inputs and two outputs, and the sample recorder of
:mod:`rig.session.runlog` (or none). Each of them hands over its own
parameters (``cyclic_parameters()``) and its state (``cyclic_state()``,
``restore_cyclic_state()``); this module only carries them, so a driver
without those methods simply runs on the Python cycle.

The state is carried in arrays of doubles whose layouts the extension
names (``LOOP_STATE``, ``GYRO_STATE`` ...); an owner whose fields differ
(``CYCLIC_STATE``) is refused, with the reason, at the start of the run.
"""

from __future__ import annotations

import importlib
import logging
import math
import sys
from array import array
from collections.abc import Callable
from typing import Any

_log = logging.getLogger(__name__)

_ext: Any
try:
    _ext = importlib.import_module("rig.loop._fastcycle")  # the C extension (no stubs)
except ImportError as exc:  # built optionally: no compiler at install time
    _ext = None
    UNAVAILABLE = f"the compiled cycle is not built ({exc})"
else:
    UNAVAILABLE = ""

#: how many cycles the compiled one runs before it hands back once (the
#: owners' state, stale meanwhile except the loop's figures, is then fresh)
MAX_CYCLES = 1000

#: the loop's part of the state, as rig.loop.cycle writes and reads it (``FastCycle.loop_state``)
_LOOP_STATE = (
    "k", "n_gyro", "sat_since", "u_az", "u_el", "t_prev", "due", "timeout", "sq_az", "sq_el",
    "saturated_samples", "drive_limited_samples", "last_latency_s", "drive_limited_samples_az",
    "drive_limited_samples_el", "now",
)  # fmt: skip

#: the extension's return codes by value
CODES = ("boundary", "again", "gyro", "timeout", "send", "saturated", "receive", "watch")

__all__ = ["CODES", "MAX_CYCLES", "UNAVAILABLE", "FastCycle", "prepare"]


class FastCycle:
    """One run's compiled cycle: the extension's ``Cycle`` and the owners it hands back to."""

    def __init__(self, ext: Any, owners: dict[str, Any], params: dict[str, Any], n_states: int) -> None:
        self._ext = ext
        self.loop_state: array[float] = params["loop_state"]
        self._gyro_state: array[float] = params["gyro_state"]
        self._ctrl_state: array[float] = params["controller_state"]
        self._pair_state: array[float] = params["pair_state"]
        self._az_state: array[float] = params["az_state"]
        self._el_state: array[float] = params["el_state"]
        self._gyro, self._ctrl, self._pair = owners["gyro"], owners["controller"], owners["pair"]
        self._cycle = ext.Cycle(params)
        #: the pair's TPDO1 watchdog and checks (the end of its receive())
        self.watch: Callable[[float], None] = self._pair.watch
        #: the gyro's own handling of bytes read and not handled, and its timeout error
        self.take_bytes: Callable[[bytes], None] = self._gyro.take_bytes
        self.timeout_error: Callable[[float], Exception] = self._gyro.timeout_error
        self._n = n_states
        self.codes = ext
        #: how often each code was returned (``CODES``' names): what the Python cycle took over
        self.handbacks: dict[str, int] = dict.fromkeys(CODES, 0)

    def run(self, n_samples: float) -> tuple[int, bytes | None]:
        """The owners' state into the arrays, compiled cycles, the arrays back into the owners.

        Returns the extension's code (where the Python cycle takes over) and
        the bytes of the gyro it read and did not handle (or None); None as
        the code when an owner's state does not allow a compiled cycle now
        (the Python cycle then runs this sample).
        """
        gyro_state = self._gyro.cyclic_state()
        if gyro_state is None:
            return None, None  # type: ignore[return-value]
        self._gyro_state[:] = array("d", gyro_state)
        self._ctrl_state[:] = array("d", self._ctrl.cyclic_state())
        self._pair_state[:] = array("d", self._pair.cyclic_state())
        az, el = self._pair.drive_states()
        self._az_state[:] = array("d", az)
        self._el_state[:] = array("d", el)
        try:
            code, data = self._cycle.run(n_samples)
            self.handbacks[CODES[code]] += 1
            return code, data
        finally:
            try:
                self._gyro.restore_cyclic_state(self._gyro_state.tolist())
            finally:
                rest = self._cycle.take_backlog()
                if rest is not None:  # a backlog read at once, handed back part way: the gyro queues the rest
                    self._gyro.take_backlog(*rest)
            self._ctrl.restore_cyclic_state(self._ctrl_state.tolist())
            self._pair.restore_cyclic_state(
                self._pair_state.tolist(), self._az_state.tolist(), self._el_state.tolist()
            )


def _fields_match(owner: object, name: str, expected: tuple[str, ...]) -> str:
    fields = getattr(owner, "CYCLIC_STATE", None)
    if fields != expected:
        return f"{type(owner).__name__}'s cyclic state {fields!r} is not the compiled cycle's {name} {expected!r}"
    return ""


def prepare(
    gyro: object,
    amplifiers: object,
    controller: object,
    recorder: object | None,
    *,
    stats: object,
    control: array[float],
    injections: tuple[object, object],
    buffers: tuple[array[float], array[float], array[float]],
    sample_time_s: float,
    gyro_timeout_s: float,
    stale_after_s: float,
    spin_s: float,
    use_wait: bool,
    max_saturation_samples: int,
) -> tuple[FastCycle | None, str]:
    """The run's compiled cycle, or None and why not (a line for the log and the status).

    Asked after the amplifiers are enabled (their cyclic link exists then).
    """
    ext = _ext
    if ext is None:
        return None, UNAVAILABLE
    gyro_params = _call(gyro, "cyclic_parameters")
    if gyro_params is None:
        return None, f"the gyro ({type(gyro).__name__}) is not read on a file descriptor by the compiled cycle"
    get_pair = getattr(amplifiers, "cyclic_pair", None)
    pair: Any = get_pair() if callable(get_pair) else amplifiers
    pair_params = _call(pair, "cyclic_parameters")
    if pair_params is None:
        return None, (
            f"the amplifiers ({type(pair).__name__}) are not on an SLCAN link "
            "(SocketCAN and python-can's generic path use the Python cycle)"
        )
    ctrl_params = _call(controller, "cyclic_parameters")
    if ctrl_params is None:
        return None, f"the controller ({type(controller).__name__}) has no 2 x 2 scalar form"
    record_room: Callable[[], object] | None = None
    record_written: Callable[[int], None] | None = None
    if recorder is not None:
        record_room = getattr(recorder, "cyclic_room", None)
        record_written = getattr(recorder, "cyclic_written", None)
        if record_room is None or record_written is None or getattr(recorder, "_width", 21) != 21:
            return None, f"the recorder ({type(recorder).__name__}) does not take rows in place"
    if ext.LOOP_STATE != _LOOP_STATE:
        return None, f"the compiled cycle's loop state {ext.LOOP_STATE!r} is not the loop's {_LOOP_STATE!r}"
    for owner, name, expected in (
        (gyro, "GYRO_STATE", ext.GYRO_STATE),
        (controller, "CONTROLLER_STATE", ext.CONTROLLER_STATE),
        (pair, "PAIR_STATE", ext.PAIR_STATE),
        (pair.az, "DRIVE_STATE", ext.DRIVE_STATE),
    ):
        why = _fields_match(owner, name, expected)
        if why:
            return None, why
    if pair.az.TARGET_HISTORY != ext.RING:
        return None, f"the drives keep {pair.az.TARGET_HISTORY} targets, the compiled cycle {ext.RING}"
    n = ctrl_params.n_states
    sum_sq, last_rate, latencies = buffers
    drive_width = len(ext.DRIVE_STATE) + ext.RING
    params: dict[str, Any] = {
        "n_states": n,
        "loop_state": array("d", bytes(8 * len(ext.LOOP_STATE))),
        "control": control,
        "sum_sq": sum_sq,
        "last_rate": last_rate,
        "latencies": latencies,
        "controller_state": array("d", bytes(8 * (n + len(ext.CONTROLLER_STATE)))),
        "gyro_state": array("d", bytes(8 * len(ext.GYRO_STATE))),
        "pair_state": array("d", bytes(8 * len(ext.PAIR_STATE))),
        "az_state": array("d", bytes(8 * drive_width)),
        "el_state": array("d", bytes(8 * drive_width)),
        "sample_time_s": sample_time_s,
        "spin_s": spin_s,
        "gyro_timeout_s": gyro_timeout_s,
        "stale_after_s": stale_after_s,
        "max_saturation_samples": max_saturation_samples,
        "max_cycles": MAX_CYCLES,
        "use_wait": int(use_wait),
        "stats": stats,
        "injection_az": injections[0],
        "injection_el": injections[1],
        "gyro_fd": gyro_params.fd,
        "az_channel": gyro_params.az_channel,
        "az_scale": gyro_params.az_scale,
        "el_channel": gyro_params.el_channel,
        "el_scale": gyro_params.el_scale,
        "M": ctrl_params.M,
        "H": ctrl_params.H,
        "limit_A": ctrl_params.limit_A,
        "max_step_A": ctrl_params.max_step_A,
        "can_fd": pair_params.fd,
        "text": pair_params.text,
        "slot_az": pair_params.slots[0],
        "slot_el": pair_params.slots[1],
        "n_plain": pair_params.n_plain,
        "n_all": len(pair_params.text),
        "hb_every": pair_params.hb_every,
        "subscribers": pair_params.subscribers,
        "rx_lock": pair_params.rx_lock,
        "unread": pair_params.unread,
        "write_rest": pair_params.write_rest,
        "trace_frames": None,
        "live": pair_params.live,
        "recorder_room": record_room,
        "recorder_written": record_written,
    }
    for axis, d in (("az", pair_params.az), ("el", pair_params.el)):
        params.update({
            f"{axis}_rpdo": d.rpdo_data,
            f"{axis}_cob_id": d.tpdo_cob_id,
            f"{axis}_tpdo_bytes": d.tpdo_bytes,
            f"{axis}_torque_at": d.torque_at,
            f"{axis}_current_at": d.current_at,
            f"{axis}_every_n_sync": d.every_n_sync,
            f"{axis}_gain": d.gain,
            f"{axis}_limit": float(d.limit),
            f"{axis}_tpdo_timeout_s": d.tpdo_timeout_s,
            f"{axis}_blocked": d.blocked,
        })  # fmt: skip
    trace = pair_params.trace
    if trace is not None:
        if trace.record_format != ext.TRACE_RECORD_FORMAT or sys.byteorder != "little":
            return None, (
                f"the CAN trace's records ({trace.record_format!r}) are not the compiled cycle's "
                f"({ext.TRACE_RECORD_FORMAT!r} on a little-endian host)"
            )
        if len(trace.frames) > ext.TRACE_FRAMES:
            return None, f"{len(trace.frames)} frames a cycle to trace, the compiled cycle takes {ext.TRACE_FRAMES}"
        params.update({
            "trace_frames": trace.frames,
            "trace_ring": trace.ring,
            "trace_positions": trace.positions,
            "trace_capacity": trace.capacity,
            "trace_n_plain": trace.n_plain,
            "trace_rx_flags": trace.rx_flags,
        })  # fmt: skip
    if len(pair_params.slots) != 2 or not all(math.isfinite(v) for v in (*ctrl_params.M, *ctrl_params.H)):
        return None, "the cyclic frames or the coefficients do not fit the compiled cycle"
    owners = {"gyro": gyro, "controller": controller, "pair": pair}
    return FastCycle(ext, owners, params, n), ""


def _call(owner: object, name: str) -> Any:
    method = getattr(owner, name, None)
    return method() if callable(method) else None
