"""Build the rig's hardware from the rig file: real drivers on real (or
separately emulated) hardware, or the drivers on the in-process emulator.

The loop never knows which: it gets a ``RateGyro`` and the amplifier pair.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import uuid
from dataclasses import dataclass, field, replace
from types import TracebackType

import can

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair, DriveAxisConfig, open_bus
from drivers.cia402.offcycle import SharedFrameTrace
from drivers.stim300 import Stim300Gyro, open_stim300
from drivers.stim300.sample_rate import STIM300_RATES_HZ, SampleRateMeasurement, measure_sample_rate
from rig.config.emulator import emulator_config
from rig.config.rigfile import AxisSection, RigConfig
from rig.emulator.config import CanEndpoint, TimeMode, Transport
from rig.emulator.emulator import Emulator
from rig.errors import ConfigError
from rig.realtime import current_cpu
from rig.session.lock import RigLock, lock_rig

_log = logging.getLogger(__name__)

#: A measured gyro rate within this factor of the rig file's passes. The
#: STIM300's rates are a factor of 2 apart, so a gyro set to another one is
#: off by 2 or more, 1.6 times outside this band; the estimator (the median of
#: half-window slopes, drivers.stim300.sample_rate) is off by 25 % only if the
#: reader is held up for about half the measurement's 0.2 s or longer.
GYRO_RATE_TOLERANCE = 1.25

#: The measurement: at least this many datagrams, over at least this long.
GYRO_RATE_SAMPLES = 200
GYRO_RATE_SPAN_S = 0.2

#: A gyro silent this long is not free running (an emulator in lockstep that
#: answers each SYNC): a STIM300 at its slowest rate (8 ms) behind a USB
#: adapter's 16 ms latency timer sends within 24 ms.
GYRO_SILENT_S = 0.1


def bus_load(cfg: RigConfig) -> float:
    """Fraction of the bus the cyclic traffic takes at worst (SYNC, 2 RPDO, TPDOs, heartbeats)."""
    return cfg.bus_load()


def amplifier_config(cfg: RigConfig) -> AmplifierConfig:
    """The CiA 402 master's configuration from the rig file."""
    p, c = cfg.plant, cfg.can

    def axis(a: AxisSection) -> DriveAxisConfig:
        return DriveAxisConfig(
            a.node_id, p.amplifier_gain_A_per_A, p.torque_constant_Nm_per_A, a.torque_basis, a.vendor_A_per_unit
        )

    return AmplifierConfig(
        az=axis(cfg.axes.az),
        el=axis(cfg.axes.el),
        master_node_id=c.master_node_id,
        cycle_period_s=cfg.rig.sample_time_s,
        master_heartbeat_period_s=c.heartbeat_period_s,
        heartbeat_consumer_timeout_s=c.consumer_timeout_s,
        command_timeout_s=c.command_timeout_s,
        tpdo_every_n_sync=c.tpdo_every_n_sync,
        tpdo_timeout_s=c.tpdo_timeout_s,
        state_timeout_s=c.state_timeout_s,
        sdo_timeout_s=c.sdo_timeout_s,
        current_limit_A=cfg.rig.limits.current_limit_A,
    )


@dataclass
class RigHardware:
    """The opened rig; ``close()`` releases everything (also as a context manager)."""

    gyro: Stim300Gyro
    amplifiers: CurrentAmplifierPair
    bus: can.BusABC
    emulator: Emulator | None = None
    description: str = ""
    #: the built-in emulator in lockstep: its gyro answers each SYNC (it has no rate of its own)
    lockstep: bool = False
    #: the session's locks on the rig's devices (given back last in close())
    lock: RigLock = field(default_factory=RigLock)
    #: (thread id, CPU set) to give back to the thread that opened the rig
    _affinity: tuple[int, set[int]] | None = field(default=None, repr=False)
    _closed: bool = field(default=False, repr=False)

    def close(self) -> None:
        """Disable the drives and release everything; in lockstep, give the
        opening thread its CPU affinity back (only when called from that
        thread: affinity is per thread, and threads the session started keep
        the pinned CPU until they end)."""
        if self._closed:
            return
        self._closed = True
        # Each step is attempted whatever the previous one did.
        with contextlib.suppress(Exception):
            self.amplifiers.disable()
        with contextlib.suppress(Exception):
            self.amplifiers.close()
        with contextlib.suppress(Exception):
            self.gyro.close()
        with contextlib.suppress(Exception):
            self.bus.shutdown()
        if self.emulator is not None:
            with contextlib.suppress(Exception):
                self.emulator.stop()
        if self._affinity is not None and self._affinity[0] == threading.get_native_id():
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._affinity[1])
        self.lock.release()

    def __enter__(self) -> RigHardware:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def uses_builtin_emulator(cfg: RigConfig) -> bool:
    """The built-in emulator stands in when the rig file names no gyro port."""
    return cfg.gyro.port == ""


def _pin_to_current_cpu() -> tuple[tuple[int, set[int]] | None, str]:
    """Pin the calling thread to the CPU it runs on; (what to restore, a note)."""
    cpu = current_cpu()
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        return None, ""
    before = os.sched_getaffinity(0)
    if before == {cpu}:
        return None, ""
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError:
        return None, ""
    return (threading.get_native_id(), before), f", pinned to CPU {cpu}"


def open_rig(cfg: RigConfig, time_mode: TimeMode | None = None, trace: SharedFrameTrace | None = None) -> RigHardware:
    """Open the rig the file describes.

    With no gyro port the in-process emulator is started and the real drivers
    are opened on it: in lockstep on its in-process link (a CAN bus pair and a
    serial line; the emulator runs in the loop's thread, inside ``send``), in
    real time on a private virtual CAN channel and a pseudo-terminal, served by
    the emulator's own thread. Otherwise the CAN bus and serial port of the
    file. With a ``trace`` (the run's CAN trace), every frame on the drives'
    bus is copied into it from the first one the master takes in
    (:meth:`CurrentAmplifierPair.record_frames`).

    In lockstep the calling thread is pinned to the CPU it is on until
    :meth:`RigHardware.close`, and the session's threads (notifier,
    heartbeats, housekeeping), started here, inherit that. Lockstep is one
    sequential computation, so a second core adds nothing but hand-overs of
    the GIL between cores: a notifier woken on the other core by each TPDO
    took the GIL at the controller's first BLAS call and cost 15-20 µs a
    sample (8x real time spread over two cores, 14-17x on one; see
    ``benchmarks/bench_emulator.py``).

    Raises
    ------
    BusError, GyroPortError
        If the bus or the port cannot be opened.
    ConfigError
        A fault the built-in emulator cannot inject.
    RigInUseError
        Another session holds the CAN channel or the gyro port (see :mod:`rig.session.lock`).
    """
    # On a failure, what was opened so far is released (in reverse order).
    with contextlib.ExitStack() as undo:
        lock = lock_rig(cfg)  # before anything is opened: one session per rig
        undo.callback(lock.release)
        emulator, affinity = None, None
        if uses_builtin_emulator(cfg):
            channel = f"gimbal-rig-{uuid.uuid4().hex[:8]}"
            emu_cfg = replace(emulator_config(cfg), can=CanEndpoint("virtual", channel))
            if time_mode is not None:
                emu_cfg = replace(emu_cfg, time_mode=time_mode)
            pinned = ""
            if emu_cfg.time_mode is TimeMode.LOCKSTEP:
                emu_cfg = replace(emu_cfg, transport=Transport.IN_PROCESS)
            try:
                emu_cfg.check_faults()
            except ValueError as exc:
                raise ConfigError(f"{cfg.source}: [emulator] faults: {exc}") from None
            if emu_cfg.time_mode is TimeMode.LOCKSTEP:
                affinity, pinned = _pin_to_current_cpu()
                undo.callback(_restore, affinity)
            emulator = Emulator(emu_cfg).start()
            undo.callback(emulator.stop)
            bus: can.BusABC
            if emulator.link is not None:
                link = emulator.link
                bus = link.master
                gyro = Stim300Gyro(link.serial, cfg.gyro_mapping(), port_name=link.serial.port, low_latency=False)
                where = f"in-process link {link.name}"
            else:
                bus = open_bus("virtual", channel, cfg.can.bitrate)
                undo.callback(bus.shutdown)
                gyro = open_stim300(emulator.gyro_port, cfg.gyro.baudrate, cfg.gyro_mapping(), low_latency=False)
                where = f"virtual CAN {channel}, gyro {emulator.gyro_port}"
            desc = f"built-in emulator ({emu_cfg.time_mode.value}, {where}{pinned})"
        else:
            bus = open_bus(cfg.can.interface, cfg.can.channel, cfg.can.bitrate)
            undo.callback(bus.shutdown)
            gyro = open_stim300(cfg.gyro.port, cfg.gyro.baudrate, cfg.gyro_mapping(), low_latency=cfg.gyro.low_latency)
            desc = f"CAN {cfg.can.interface}:{cfg.can.channel}, gyro {cfg.gyro.port}"
        undo.callback(gyro.close)
        amplifiers = CurrentAmplifierPair(bus, amplifier_config(cfg), trace)
        undo.pop_all()
    lockstep = emulator is not None and emulator.config.time_mode is TimeMode.LOCKSTEP
    return RigHardware(gyro, amplifiers, bus, emulator, desc, lockstep, lock, affinity)


def check_gyro_sample_rate(hw: RigHardware, cfg: RigConfig) -> SampleRateMeasurement | None:
    """Refuse a free-running gyro that sends at another rate than the rig file's.

    Nothing else would notice: a STIM300 set to 1 kHz under a 2 kHz rig file
    runs the 2 kHz controller at half rate with no counter gap and nothing
    stale. The rate is measured from the arrival of the first
    :data:`GYRO_RATE_SAMPLES` datagrams (over :data:`GYRO_RATE_SPAN_S` at
    least) before anything is enabled. The built-in emulator in lockstep, and
    a gyro that sends nothing until asked (a separate emulator in lockstep),
    have no rate of their own: the check does not apply (None). What was read
    is dropped; the loop drops what comes after when it starts.

    Returns
    -------
    SampleRateMeasurement, or None where the check does not apply

    Raises
    ------
    ConfigError
        the measured rate is more than a factor :data:`GYRO_RATE_TOLERANCE`
        from ``[rig] sample_rate_hz`` (the message names both and the key)
    GyroTimeoutError, GyroPortError
        the gyro stopped sending during the measurement, or cannot be read
    """
    if hw.lockstep:
        return None
    hw.gyro.discard_input()  # what came since the port was opened may be a backlog
    measured = measure_sample_rate(
        hw.gyro, samples=GYRO_RATE_SAMPLES, min_span_s=GYRO_RATE_SPAN_S, first_timeout_s=GYRO_SILENT_S
    )
    hw.gyro.discard_input()
    if measured is None:
        _log.info("gyro %s sent nothing for %g s: not free running (lockstep), no rate check", hw.gyro.port_name, GYRO_SILENT_S)
        return None
    expected = cfg.rig.sample_rate_hz
    ratio = measured.rate_hz / expected
    where = f"gyro {hw.gyro.port_name}: {measured.rate_hz:.0f} Hz measured over {measured.samples} datagrams ({measured.span_s:.2f} s)"
    if 1.0 / GYRO_RATE_TOLERANCE <= ratio <= GYRO_RATE_TOLERANCE:
        _log.info("%s, [rig] sample_rate_hz = %g: the rates agree", where, expected)
        return measured
    nearest = min(STIM300_RATES_HZ, key=lambda r: abs(math.log(r / measured.rate_hz)))
    if nearest != expected and abs(math.log(nearest / measured.rate_hz)) <= math.log(GYRO_RATE_TOLERANCE):
        other = f"or [rig] sample_rate_hz = {nearest:g} (with a controller designed for it)"
    else:
        other = "or find what slows the line (baud rate, adapter)"
    raise ConfigError(
        f"{where}, but {cfg.source} says [rig] sample_rate_hz = {expected:g}: set the gyro's sample rate "
        f"to {expected:g} Hz, {other}"
    )


def _restore(affinity: tuple[int, set[int]] | None) -> None:
    if affinity is not None:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, affinity[1])


__all__ = [
    "GYRO_RATE_TOLERANCE",
    "RigHardware",
    "amplifier_config",
    "bus_load",
    "check_gyro_sample_rate",
    "open_rig",
    "uses_builtin_emulator",
]
