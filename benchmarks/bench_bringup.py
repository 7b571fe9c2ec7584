"""Bring-up and supervision figures on every emulated drive profile.

For each profile (the lenient drive and every strict one), on the built-in
emulator's in-process link in lockstep at 1 kHz:

1. bring-up time of both drives, then 200 cycles commanding 0.5 A / -0.25 A
   (motor current 1 A / -0.5 A at K_a = 2): the motor current each emulated
   drive makes, and its error against the command; or the refusal;
2. a 0.5 s stall of the cyclic path inside the loop (every other thread
   alive): the time from the stall to zero torque on each drive, against the
   stated bound (RPDO deadline where the drive has one, else the consumer
   time + the background heartbeat's 10 ms look, plus the emulated drive's
   5 ms watchdog check), met or not, and the loop's stop reason;
3. a drive rebooting mid-run: the loop's stop reason.

    python benchmarks/bench_bringup.py
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair, DriveAxisConfig, TorqueBasis
from drivers.cia402.pair import WATCH_PERIOD_S
from drivers.errors import AmplifierError
from drivers.stim300 import Stim300Gyro
from rig.config.rigfile import DEFAULT, RigConfig
from rig.emulator.config import EmulatorConfig, Transport
from rig.emulator.emulator import (
    _HOUSEKEEPING_PERIOD_S as HOUSEKEEPING_PERIOD_S,  # the drives' watchdog look
)
from rig.emulator.emulator import Emulator
from rig.emulator.profiles import PROFILES
from rig.loop.cycle import ControlLoop
from rig.session.hardware import amplifier_config, open_rig
from rig.session.session import loop_settings

RATE_HZ = 1000.0
COMMAND_A = (0.5, -0.25)
K_A = 2.0


class _Constant:
    def __init__(self, current_A: float) -> None:
        self.u = np.full(2, current_A)
        self.saturated = np.zeros(2, dtype=bool)

    def step(self, error_rad_s: np.ndarray) -> np.ndarray:
        return self.u


class _At:
    """A zero disturbance that runs ``action`` at sample ``k``."""

    def __init__(self, k: int, action) -> None:  # type: ignore[no-untyped-def]
        self.k, self.action, self.n = k, action, 0

    def next_value(self) -> float:
        if self.n == self.k:
            self.action()
        self.n += 1
        return 0.0


def bring_up(profile: str, basis: TorqueBasis = TorqueBasis.RATED_TORQUE) -> str:
    emu = Emulator(EmulatorConfig(sample_rate_Hz=RATE_HZ, transport=Transport.IN_PROCESS, drive_profile=profile)).start()
    assert emu.link is not None
    cfg = AmplifierConfig(
        az=DriveAxisConfig(1, torque_basis=basis), el=DriveAxisConfig(2, torque_basis=basis),
        cycle_period_s=1.0 / RATE_HZ,
    )  # fmt: skip
    pair = CurrentAmplifierPair(emu.link.master, cfg)
    gyro = Stim300Gyro(emu.link.serial, port_name=emu.link.serial.port, low_latency=False)
    try:
        t0 = time.perf_counter()
        pair.enable()
        t_up = time.perf_counter() - t0
        for _ in range(200):
            pair.send_currents(*COMMAND_A)
            pair.receive()
            gyro.read(1.0)
        errors = [
            100 * (d.motor_current_A / (K_A * c) - 1) for d, c in ((emu.az, COMMAND_A[0]), (emu.el, COMMAND_A[1]))
        ]
        return (
            f"bring-up {t_up * 1e3:.0f} ms; after 200 cycles motor current az {emu.az.motor_current_A:+.4f} A, "
            f"el {emu.el.motor_current_A:+.4f} A (error {errors[0]:+.2f} %, {errors[1]:+.2f} %)"
        )
    except AmplifierError as exc:
        return f"refused: {exc}"
    finally:
        pair.disable()
        pair.close()
        emu.link.master.shutdown()
        emu.stop()


def _rig(profile: str) -> RigConfig:
    return dataclasses.replace(
        DEFAULT,
        rig=dataclasses.replace(DEFAULT.rig, sample_rate_hz=RATE_HZ),
        emulator=dataclasses.replace(DEFAULT.emulator, drive_profile=profile),
    )


def stall(profile: str) -> str:
    cfg = _rig(profile)
    mark: dict[str, float] = {}

    def sleep() -> None:
        mark["t"] = time.time()
        time.sleep(0.5)

    with open_rig(cfg) as hw:
        assert hw.emulator is not None
        loop = ControlLoop(hw.gyro, hw.amplifiers, _Constant(0.5), loop_settings(cfg))
        loop.az.disturbance = _At(300, sleep)
        result = loop.run(2.0)
        found = hw.amplifiers.az.found
        offs = [d.torque_off_at for d in (hw.emulator.az, hw.emulator.el)]
    a = amplifier_config(cfg)
    deadline = found is not None and found.rpdo_deadline
    bound = a.command_timeout_s if deadline else a.heartbeat_consumer_timeout_s + WATCH_PERIOD_S
    # the emulated drives look at their watchdogs every housekeeping period
    limit = bound + HOUSEKEEPING_PERIOD_S
    met = all(t is not None and t - mark["t"] <= limit for t in offs)
    times = ", ".join("never" if t is None else f"{(t - mark['t']) * 1e3:.1f} ms" for t in offs)
    return (
        f"0.5 s stall: zero torque after {times} (bound {bound * 1e3:.0f} ms + the drive's "
        f"{HOUSEKEEPING_PERIOD_S * 1e3:.0f} ms check: {'met' if met else 'NOT MET'}); "
        f"stop: {result.reason.value}: {result.detail[:70]}"
    )


def reboot(profile: str) -> str:
    cfg = _rig(profile)
    with open_rig(cfg) as hw:
        emulator = hw.emulator
        assert emulator is not None
        loop = ControlLoop(hw.gyro, hw.amplifiers, _Constant(0.2), loop_settings(cfg))
        loop.el.disturbance = _At(200, lambda: emulator.inject_reboot("el"))
        result = loop.run(1.0)
    return f"reboot of node 2 at sample 200: stop after {result.samples} samples: {result.reason.value}: {result.detail[:60]}"


def main() -> None:
    print(f"emulated drives at {RATE_HZ:g} Hz, command {COMMAND_A[0]} / {COMMAND_A[1]} A (motor 1 / -0.5 A)")
    for profile in ["lenient", *PROFILES]:
        print(f"{profile}:")
        print(f"    {bring_up(profile)}")
        if profile == "rated-current":
            print(f"    with torque_basis rated_current: {bring_up(profile, TorqueBasis.RATED_CURRENT)}")
            continue
        print(f"    {stall(profile)}")
        print(f"    {reboot(profile)}")


if __name__ == "__main__":
    main()
