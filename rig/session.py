"""Build the rig's hardware from the rig file: real drivers on real (or
separately emulated) hardware, or the drivers on the in-process emulator.

The loop never knows which: it gets a ``RateGyro`` and the amplifier pair.
"""

from __future__ import annotations

import contextlib
import uuid
from dataclasses import dataclass, field, replace
from types import TracebackType

import can

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair, DriveAxisConfig, open_bus
from drivers.stim300 import Stim300Gyro, open_stim300
from rig.config import RigConfig
from rig.emulator.config import CanEndpoint, TimeMode, Transport
from rig.emulator.emulator import Emulator
from rig.emulator_config import emulator_config


def amplifier_config(cfg: RigConfig) -> AmplifierConfig:
    """The CiA 402 master's configuration from the rig file."""
    p, c = cfg.plant, cfg.can
    return AmplifierConfig(
        az=DriveAxisConfig(cfg.axes.az.node_id, p.amplifier_gain_A_per_A, p.torque_constant_Nm_per_A),
        el=DriveAxisConfig(cfg.axes.el.node_id, p.amplifier_gain_A_per_A, p.torque_constant_Nm_per_A),
        master_node_id=c.master_node_id,
        cycle_period_s=cfg.rig.sample_time_s,
        master_heartbeat_period_s=c.heartbeat_period_s,
        heartbeat_consumer_timeout_s=c.consumer_timeout_s,
        tpdo_every_n_sync=c.tpdo_every_n_sync,
        state_timeout_s=c.state_timeout_s,
    )


@dataclass
class RigHardware:
    """The opened rig; ``close()`` releases everything (also as a context manager)."""

    gyro: Stim300Gyro
    amplifiers: CurrentAmplifierPair
    bus: can.BusABC
    emulator: Emulator | None = None
    description: str = ""
    _closed: bool = field(default=False, repr=False)

    def close(self) -> None:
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

    def __enter__(self) -> RigHardware:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def uses_builtin_emulator(cfg: RigConfig) -> bool:
    """The built-in emulator stands in when the rig file names no gyro port."""
    return cfg.gyro.port == ""


def open_rig(cfg: RigConfig, time_mode: TimeMode | None = None) -> RigHardware:
    """Open the rig the file describes.

    With no gyro port the in-process emulator is started and the real drivers
    are opened on it: in lockstep on its in-process link (a CAN bus pair and a
    serial line; the emulator runs in the loop's thread, inside ``send``), in
    real time on a private virtual CAN channel and a pseudo-terminal, served by
    the emulator's own thread. Otherwise the CAN bus and serial port of the
    file.

    Raises
    ------
    BusError, GyroPortError
        If the bus or the port cannot be opened.
    """
    if uses_builtin_emulator(cfg):
        channel = f"gimbal-rig-{uuid.uuid4().hex[:8]}"
        emu_cfg = replace(emulator_config(cfg), can=CanEndpoint("virtual", channel))
        if time_mode is not None:
            emu_cfg = replace(emu_cfg, time_mode=time_mode)
        if emu_cfg.time_mode is TimeMode.LOCKSTEP:
            emu_cfg = replace(emu_cfg, transport=Transport.IN_PROCESS)
        emulator = Emulator(emu_cfg).start()
        bus: can.BusABC
        try:
            if emulator.link is not None:
                link = emulator.link
                bus = link.master
                gyro = Stim300Gyro(link.serial, cfg.gyro_mapping(), port_name=link.serial.port, low_latency=False)
                where = f"in-process link {link.name}"
            else:
                bus = open_bus("virtual", channel, cfg.can.bitrate)
                gyro = open_stim300(emulator.gyro_port, cfg.gyro.baudrate, cfg.gyro_mapping(), low_latency=False)
                where = f"virtual CAN {channel}, gyro {emulator.gyro_port}"
        except BaseException:
            emulator.stop()
            raise
        desc = f"built-in emulator ({emu_cfg.time_mode.value}, {where})"
    else:
        emulator = None
        bus = open_bus(cfg.can.interface, cfg.can.channel, cfg.can.bitrate)
        try:
            gyro = open_stim300(cfg.gyro.port, cfg.gyro.baudrate, cfg.gyro_mapping(), low_latency=cfg.gyro.low_latency)
        except BaseException:
            bus.shutdown()
            raise
        desc = f"CAN {cfg.can.interface}:{cfg.can.channel}, gyro {cfg.gyro.port}"
    amplifiers = CurrentAmplifierPair(bus, amplifier_config(cfg))
    return RigHardware(gyro, amplifiers, bus, emulator, desc)


__all__ = ["RigHardware", "amplifier_config", "open_rig", "uses_builtin_emulator"]
