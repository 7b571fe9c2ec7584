"""The CiA 402 master brought up on every emulated drive profile, then 200 cycles at 1 ms.

What a drive makes is read from the emulated drive's own motor current (its
own scaling of 0x6071 from its own motor data), compared with what the
command asks for: K_a · i_ref of the rig's nominal K_a. A drive the master
cannot drive correctly must be refused before it is enabled, with the reason.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass, replace

import pytest

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair, DriveAxisConfig, TorqueBasis
from drivers.errors import (
    AmplifierConfigError,
    AmplifierEmergencyError,
    AmplifierFaultError,
    AmplifierRebootError,
)
from drivers.stim300 import Stim300Gyro
from rig.emulator.config import EmulatorConfig, Transport
from rig.emulator.emulator import Emulator
from rig.emulator.profiles import PROFILES
from rig.emulator.strict_drive import StrictDrive

ALL_PROFILES = ["lenient", *PROFILES]
CURRENT_AZ_A, CURRENT_EL_A = 0.5, -0.25  # motor current 1 A and -0.5 A at K_a = 2
K_A = 2.0


@dataclass
class Bench:
    emu: Emulator
    pair: CurrentAmplifierPair
    gyro: Stim300Gyro

    def cycles(self, n: int, az: float = CURRENT_AZ_A, el: float = CURRENT_EL_A) -> None:
        for _ in range(n):
            self.pair.send_currents(az, el)
            self.pair.receive()
            self.gyro.read(1.0)


def open_bench(profile: str, rate_hz: float = 1000.0, **axis: object) -> Bench:
    emu = Emulator(
        EmulatorConfig(sample_rate_Hz=rate_hz, transport=Transport.IN_PROCESS, drive_profile=profile)
    ).start()
    assert emu.link is not None
    cfg = AmplifierConfig(
        az=DriveAxisConfig(1, **axis),  # type: ignore[arg-type]
        el=DriveAxisConfig(2, **axis),  # type: ignore[arg-type]
        cycle_period_s=1.0 / rate_hz,
    )
    pair = CurrentAmplifierPair(emu.link.master, cfg)
    gyro = Stim300Gyro(emu.link.serial, port_name=emu.link.serial.port, low_latency=False)
    return Bench(emu, pair, gyro)


def close_bench(b: Bench) -> None:
    b.pair.disable()
    b.pair.close()
    assert b.emu.link is not None
    b.emu.link.master.shutdown()
    b.emu.stop()
    assert b.emu.error is None


@pytest.fixture
def bench(request: pytest.FixtureRequest) -> Iterator[Bench]:
    b = open_bench(request.param)
    yield b
    close_bench(b)


def motor_currents_A(b: Bench) -> tuple[float, float]:
    return b.emu.az.motor_current_A, b.emu.el.motor_current_A


@pytest.mark.parametrize("bench", [p for p in ALL_PROFILES if p != "rated-current"], indirect=True)
def test_bring_up_and_200_cycles_at_1_ms_make_the_commanded_current(bench: Bench) -> None:
    bench.pair.enable()
    bench.cycles(200)
    az, el = motor_currents_A(bench)
    assert az == pytest.approx(K_A * CURRENT_AZ_A, rel=0.01)
    assert el == pytest.approx(K_A * CURRENT_EL_A, rel=0.01)
    for drive in (bench.pair.az, bench.pair.el):
        assert drive.actual_checks > 0 or not drive.found.current_actual  # type: ignore[union-attr]
        assert drive.statusword & 0x1200 == 0x1200  # remote, target followed


def test_rated_current_drive_without_its_basis_is_refused_never_run_hot() -> None:
    b = open_bench("rated-current")
    try:
        with pytest.raises(AmplifierConfigError, match=r"node 1: rated torque 0x6076 = 7986 mNm but "
                           r"K_t·0x6075 = .* = 10900 mNm \(\+36.5 %.*rated_current"):
            b.pair.enable()
        assert b.emu.az.state.name == "SWITCH_ON_DISABLED" and b.emu.az.motor_current_A == 0.0
    finally:
        close_bench(b)


@pytest.mark.parametrize(
    "axis",
    [{"torque_basis": TorqueBasis.RATED_CURRENT},
     {"torque_basis": TorqueBasis.VENDOR, "vendor_A_per_unit": 0.005}],  # 5 A / 1000
    ids=["rated_current", "vendor"],
)  # fmt: skip
def test_rated_current_drive_with_its_basis_makes_the_commanded_current(axis: dict[str, object]) -> None:
    b = open_bench("rated-current", **axis)
    try:
        b.pair.enable()
        b.cycles(200)
        az, el = motor_currents_A(b)
        assert az == pytest.approx(K_A * CURRENT_AZ_A, rel=0.01)
        assert el == pytest.approx(K_A * CURRENT_EL_A, rel=0.01)
    finally:
        close_bench(b)


def test_a_wrong_vendor_factor_is_caught_by_the_first_cycles_comparison() -> None:
    b = open_bench("rated-current", torque_basis=TorqueBasis.VENDOR, vendor_A_per_unit=0.004)
    try:
        b.pair.enable()
        with pytest.raises(AmplifierFaultError, match=r"node 1: the drive reports current actual 0x6078 .*"
                           r"\+25.0 %.*torque_basis = 'vendor'"):
            b.cycles(200)
    finally:
        close_bench(b)


@pytest.mark.parametrize("profile", [p for p, d in PROFILES.items() if d.min_cycle_us > 500])
def test_a_cycle_the_drive_refuses_is_refused_before_enabling(profile: str) -> None:
    b = open_bench(profile, rate_hz=2000.0)
    try:
        with pytest.raises(AmplifierConfigError, match=r"node 1: the drive refuses a cycle of 500 µs in "
                           r"0x(1006|60C2) .* the shortest it accepts is 1000 µs: set \[rig\] sample_rate_hz = 1000"):
            b.pair.enable()
        assert b.emu.az.state.name == "SWITCH_ON_DISABLED"
    finally:
        close_bench(b)


@pytest.mark.parametrize("profile", ["lenient", "generic"])
def test_2_khz_runs_on_the_drives_that_take_500_us(profile: str) -> None:
    b = open_bench(profile, rate_hz=2000.0)
    try:
        b.pair.enable()
        b.cycles(200)
        assert motor_currents_A(b)[0] == pytest.approx(K_A * CURRENT_AZ_A, rel=0.01)
    finally:
        close_bench(b)


def test_enabled_but_ignoring_the_target_is_an_error() -> None:
    b = open_bench("interpolation")
    try:
        b.pair.enable()
        b.cycles(100)
        assert motor_currents_A(b)[0] == pytest.approx(1.0, rel=0.01)
        # 0x60C2 becomes 2 ms behind the master's back: the drive stops following
        drive = b.emu.az
        assert isinstance(drive, StrictDrive)
        b.emu._calls.put(lambda: drive._store(0x60C2, 1, 2))
        with pytest.raises(AmplifierFaultError, match=r"node 1: enabled but ignoring the target torque: "
                           r"statusword 0x0237 has bit 12 \(target followed\) = 0 .*0x60C2"):
            b.cycles(200)
        assert b.emu.az.motor_current_A == 0.0
    finally:
        close_bench(b)


@pytest.mark.parametrize("profile", ["lenient", "generic", "guarding"])
def test_a_drive_rebooting_mid_run_is_reported_as_a_reboot(profile: str) -> None:
    b = open_bench(profile)
    try:
        b.pair.enable()
        b.cycles(50)
        b.emu.inject_reboot("el")
        with pytest.raises(AmplifierRebootError, match=r"node 2 rebooted \(boot-up frame on 0x702\)"):
            b.cycles(50)
        assert b.pair.el.scaling is None  # brought up again by the next enable()
        b.pair.disable()
        b.pair.enable()
        b.cycles(100)
        assert motor_currents_A(b)[1] == pytest.approx(K_A * CURRENT_EL_A, rel=0.01)
    finally:
        close_bench(b)


def test_a_warning_emcy_does_not_stop_an_error_emcy_does() -> None:
    b = open_bench("generic")
    try:
        b.pair.enable()
        b.cycles(20)
        b.emu._calls.put(lambda: b.emu.az.send_emcy(0x8120, register=0x10))  # CAN error passive
        b.cycles(20)
        assert [w.error_code for w in b.pair.az.warnings] == [0x8120]
        b.emu.inject_emcy("az", 0x4310)  # register 0x01: an error
        with pytest.raises(AmplifierEmergencyError, match=r"node 1: EMCY 0x4310 excess drive temperature, "
                           r"error register 0x01 \(class: temperature\)"):
            b.cycles(20)
    finally:
        close_bench(b)


def test_master_without_supervision_objects_is_refused() -> None:
    """A drive that could not watch the master at all is not brought up."""
    b = open_bench("guarding")
    try:
        drive = b.emu.az
        assert isinstance(drive, StrictDrive)
        # the same drive without node guarding and without an RPDO deadline
        drive.profile = replace(drive.profile, node_guarding=False, rpdo_deadline=False)
        del drive.node.object_dictionary[0x100C]
        del drive.node.object_dictionary[0x100D]
        del drive.node.object_dictionary[0x1400][5]
        with pytest.raises(AmplifierConfigError, match="node 1: the drive cannot watch the master"):
            b.pair.az.configure()
    finally:
        close_bench(b)


def test_the_sdo_abort_of_a_cob_id_names_node_object_value_and_hint() -> None:
    """What the master of before would have written on a no-RTR drive (bit 30 cleared)."""
    b = open_bench("no-rtr")
    try:
        b.pair.az._nmt("PRE-OPERATIONAL")
        with pytest.raises(AmplifierConfigError, match=r"node 1: writing 0x1400 sub 1 = 0x80000201 "
                           r"\(2147484161\) refused, abort 0x06090030 invalid value for parameter: the COB-ID "
                           r"was refused.*bit 30"):
            b.pair.az.sdo_write(0x1400, 1, struct.Struct("<I"), 0x8000_0201)
        b.pair.enable()  # the master's own read-modify-write keeps bit 30
        b.cycles(20)
    finally:
        close_bench(b)


def test_a_backlog_of_tpdos_under_a_moving_command_is_no_false_mismatch() -> None:
    """The actual-current check judges a TPDO1 only against the commands it can
    answer: a backlog taken in at once (a stalled or loaded master) holds actual
    values of commands long gone, while the RPDO buffer holds the latest."""
    b = open_bench("generic")
    try:
        b.pair.enable()
        period_s = 1e-3
        for k in range(1000):  # 1 s of a 1 A (motor 2 A) sine at 4 Hz, the TPDO1s taken in every 60 cycles
            current_A = 1.0 * math.sin(2 * math.pi * 4.0 * k * period_s)
            b.pair.send_currents(current_A, -current_A)
            if k % 60 == 59:
                b.pair.receive()
            b.gyro.read(1.0)
        b.pair.receive()
        b.pair.send_currents(0.0, 0.0)  # raises if a mismatch had blocked the cyclic path
    finally:
        close_bench(b)


def test_the_check_still_judges_on_time_tpdos_under_a_moving_command() -> None:
    """Near the sine's crests the command is steady over the cycles a TPDO1 can answer."""
    b = open_bench("rated-current", torque_basis=TorqueBasis.VENDOR, vendor_A_per_unit=0.004)
    try:
        b.pair.enable()
        with pytest.raises(AmplifierFaultError, match=r"node 1: the drive reports current actual 0x6078 .*\+25.0 %"):
            for k in range(2000):
                current_A = 1.0 * math.sin(2 * math.pi * 4.0 * k * 1e-3)
                b.pair.send_currents(current_A, -current_A)
                b.pair.receive()
                b.gyro.read(1.0)
    finally:
        close_bench(b)


def test_a_drive_limiting_its_current_itself_shows_it_in_the_pairs_status() -> None:
    """The EPOS4-like drive's own output current limit (motor data 0x3001:2) at 3 A, below the
    5 A asked (i_ref 2.5 A): the strict drive (written without the master's code) sets statusword
    bit 11; the pair takes it from each TPDO1 and counts it. Below the limit it stays clear."""
    b = open_bench("epos4")
    try:
        b.pair.enable()
        b.cycles(40, az=0.5, el=0.5)
        assert (b.pair.az.internal_limit, b.pair.internal_limit_tpdos) == (False, (0, 0))
        b.emu.az._store(0x3001, 2, 3000)  # type: ignore[attr-defined]
        b.cycles(40, az=2.5, el=0.5)
        assert b.emu.az.motor_current_A == pytest.approx(3.0)
        assert b.pair.az.internal_limit and not b.pair.el.internal_limit
        assert b.pair.az.statusword & 0x0800
        az_count, el_count = b.pair.internal_limit_tpdos
        assert az_count >= 3 and el_count == 0  # a TPDO1 every 10 SYNCs
    finally:
        close_bench(b)


def test_on_the_rated_torque_basis_without_0x6075_the_current_is_said_to_be_unverified() -> None:
    """The EPOS4-like drive's own torque constant (0x3001:5) at 1.50 Nm/A, the rig file's 2.18:
    it makes 2.18 / 1.50 times the current, and its 0x6077, computed with the same constant,
    agrees with the command. Nothing the drive reports can show it: the bring-up says so."""
    b = open_bench("epos4")
    try:
        b.emu.az._store(0x3001, 5, 1500)  # type: ignore[attr-defined]
        b.pair.enable()
        b.cycles(200)
        assert b.emu.az.motor_current_A == pytest.approx(K_A * CURRENT_AZ_A * 2.18 / 1.50, rel=0.01)
        assert b.pair.az.actual_checks > 0  # the same-constant 0x6077 agrees: no check at all
        for drive in (b.pair.az, b.pair.el):
            assert drive.current_unverified.startswith("WARNING: current unverified: on the rated-torque")
            assert drive.current_unverified in drive.setup_notes
            assert "K_t = 2.18 Nm/A" in drive.current_unverified
    finally:
        close_bench(b)


@pytest.mark.parametrize("profile", ["generic", "rated-current"])
def test_a_drive_with_0x6075_is_not_said_to_be_unverified(profile: str) -> None:
    axis = {"torque_basis": TorqueBasis.RATED_CURRENT} if profile == "rated-current" else {}
    b = open_bench(profile, **axis)
    try:
        b.pair.enable()
        assert b.pair.az.current_unverified == ""
        assert not any("unverified" in note for note in b.pair.az.setup_notes)
    finally:
        close_bench(b)
