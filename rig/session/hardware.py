"""Build the rig's hardware from the rig file: real drivers on real (or
separately emulated) hardware, or the drivers on the in-process emulator.

The loop never knows which: it gets a ``RateGyro`` and the amplifier pair.
"""

from __future__ import annotations

import contextlib
import os
import threading
import uuid
from dataclasses import dataclass, field, replace
from types import TracebackType

import can

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair, DriveAxisConfig, open_bus
from drivers.cia402.offcycle import SharedFrameTrace
from drivers.stim300 import Stim300Gyro, open_stim300
from rig.config.emulator import emulator_config
from rig.config.rigfile import AxisSection, RigConfig
from rig.emulator.config import CanEndpoint, TimeMode, Transport
from rig.emulator.emulator import Emulator
from rig.errors import ConfigError
from rig.realtime import current_cpu
from rig.session.lock import RigLock, lock_rig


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
    return RigHardware(gyro, amplifiers, bus, emulator, desc, lock, affinity)


def _restore(affinity: tuple[int, set[int]] | None) -> None:
    if affinity is not None:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, affinity[1])


__all__ = ["RigHardware", "amplifier_config", "bus_load", "open_rig", "uses_builtin_emulator"]
