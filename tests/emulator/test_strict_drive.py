"""The strict emulated drives enforce CiA 301 / CiA 402, checked with canopen's own SDO client.

No project master code is used here: a ``canopen.RemoteNode`` writes and reads
the dictionary and raw python-can frames drive the cyclic path, so these are
the rules of the standard as the emulator applies them, independent of the
master that is tested against them elsewhere.
"""

from __future__ import annotations

import itertools
import struct
import time
from collections.abc import Iterator

import can
import canopen
import pytest

from rig.emulator.config import CanEndpoint, EmulatorConfig
from rig.emulator.emulator import Emulator
from rig.emulator.profiles import PROFILES
from rig.emulator.strict_drive import StrictDrive

_channels = itertools.count()
NODE = 1


class Peer:
    """A plain CANopen master on the emulator's virtual channel."""

    def __init__(self, profile: str) -> None:
        channel = f"strict-{next(_channels)}"
        self.emu = Emulator(
            EmulatorConfig(can=CanEndpoint(channel=channel), drive_profile=profile, sample_rate_Hz=1000)
        ).start()
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.network = canopen.Network(self.bus)
        self.notifier = can.Notifier(self.bus, self.network.listeners, timeout=0.02)
        self.network.notifier = self.notifier
        self.node = canopen.RemoteNode(NODE, canopen.ObjectDictionary())
        self.network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = 0.5
        self.frames: list[can.Message] = []
        self.notifier.add_listener(self._record)

    def _record(self, msg: can.Message) -> None:
        self.frames.append(msg)

    @property
    def drive(self) -> StrictDrive:
        assert isinstance(self.emu.az, StrictDrive)
        return self.emu.az

    def write(self, index: int, sub: int, fmt: str, value: int) -> None:
        self.node.sdo.download(index, sub, struct.pack(fmt, value))

    def read(self, index: int, sub: int, fmt: str) -> int:
        value: int = struct.unpack_from(fmt, self.node.sdo.upload(index, sub))[0]
        return value

    def refused(self, index: int, sub: int, fmt: str, value: int) -> int:
        with pytest.raises(canopen.SdoAbortedError) as info:
            self.write(index, sub, fmt, value)
        return int(info.value.code)

    def nmt(self, state: str) -> None:
        self.node.nmt.state = state
        time.sleep(0.02)

    def send(self, can_id: int, data: bytes = b"") -> None:
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        time.sleep(0.005)

    def close(self) -> None:
        self.notifier.stop(1.0)
        self.bus.shutdown()
        self.emu.stop()
        assert self.emu.error is None


@pytest.fixture
def peer(request: pytest.FixtureRequest) -> Iterator[Peer]:
    p = Peer(getattr(request, "param", "generic"))
    yield p
    p.close()


def map_rpdo_ours(p: Peer) -> None:
    """Controlword + target torque on RPDO1, type 1, as CiA 301 requires the steps."""
    cob = p.read(0x1400, 1, "<I")
    p.write(0x1400, 1, "<I", cob | 0x8000_0000)
    p.write(0x1400, 2, "<B", 1)
    p.write(0x1600, 0, "<B", 0)
    p.write(0x1600, 1, "<I", 0x6040_0010)
    p.write(0x1600, 2, "<I", 0x6071_0010)
    p.write(0x1600, 0, "<B", 2)
    p.write(0x1400, 1, "<I", cob & ~0x8000_0000)


def test_pdo_parameters_only_in_pre_operational(peer: Peer) -> None:
    peer.nmt("OPERATIONAL")
    assert peer.refused(0x1400, 1, "<I", 0x8000_0201) == 0x0800_0022
    assert peer.refused(0x1600, 0, "<B", 0) == 0x0800_0022
    peer.nmt("PRE-OPERATIONAL")
    peer.write(0x1400, 1, "<I", 0x8000_0201)


def test_mapping_only_while_disabled_and_with_a_count_of_0(peer: Peer) -> None:
    peer.nmt("PRE-OPERATIONAL")
    assert peer.refused(0x1600, 0, "<B", 0) == 0x0800_0022  # RPDO1 is valid out of the box
    assert peer.refused(0x1400, 2, "<B", 1) == 0x0800_0022  # so is its transmission type
    peer.write(0x1400, 1, "<I", 0x8000_0201)
    assert peer.refused(0x1600, 1, "<I", 0x6071_0010) == 0x0800_0022  # count is 1
    peer.write(0x1600, 0, "<B", 0)
    peer.write(0x1600, 1, "<I", 0x6071_0010)
    assert peer.refused(0x1600, 2, "<I", 0x1234_0010) == 0x0602_0000  # no such object
    assert peer.refused(0x1600, 2, "<I", 0x6073_0010) == 0x0604_0041  # not mappable
    assert peer.refused(0x1600, 2, "<I", 0x6071_0020) == 0x0604_0041  # wrong length
    assert peer.refused(0x1600, 2, "<I", 0x6041_0010) == 0x0604_0041  # read-only in an RPDO
    for sub in (2, 3):
        peer.write(0x1600, sub, "<I", 0x607A_0020)
    assert peer.refused(0x1600, 0, "<B", 3) == 0x0604_0042  # 16 + 32 + 32 bits > 64
    assert peer.refused(0x1400, 1, "<I", 0x0000_0201) == 0x0609_0030  # nothing mapped yet
    peer.write(0x1600, 0, "<B", 2)
    peer.write(0x1400, 1, "<I", 0x0000_0201)


def test_cob_id_rules(peer: Peer) -> None:
    peer.nmt("PRE-OPERATIONAL")
    assert peer.refused(0x1400, 1, "<I", 0x0000_0202) == 0x0609_0030  # changed while valid
    assert peer.refused(0x1400, 1, "<I", 0xA000_0201) == 0x0609_0030  # 29-bit
    peer.write(0x1400, 1, "<I", 0x8000_0201)
    assert peer.refused(0x1400, 1, "<I", 0x0000_0601) == 0x0609_0030  # an SDO identifier
    assert peer.refused(0x1400, 2, "<B", 241) == 0x0609_0030  # reserved type
    assert peer.refused(0x1400, 2, "<B", 252) == 0x0609_0030  # RTR types are TPDO-only
    peer.write(0x1800, 1, "<I", 0x8000_0181)
    peer.write(0x1800, 2, "<B", 252)


@pytest.mark.parametrize("peer", ["no-rtr"], indirect=True)
def test_no_rtr_device_keeps_bit_30(peer: Peer) -> None:
    peer.nmt("PRE-OPERATIONAL")
    cob = peer.read(0x1400, 1, "<I")
    assert cob == 0x4000_0201
    assert peer.refused(0x1400, 1, "<I", 0x8000_0201) == 0x0609_0030  # bare 0x8000_0000 | id
    peer.write(0x1400, 1, "<I", cob | 0x8000_0000)  # bit 31 toggled only: accepted
    peer.write(0x1800, 1, "<I", 0xC000_0181)
    assert peer.refused(0x1800, 2, "<B", 253) == 0x0609_0030  # no RTR transmission


@pytest.mark.parametrize("peer", ["epos4"], indirect=True)
def test_epos4_like_dictionary(peer: Peer) -> None:
    assert peer.refused(0x1005, 0, "<I", 0x80) == 0x0601_0002  # const
    assert peer.read(0x1005, 0, "<I") == 0x80
    for index in (0x1006, 0x6072, 0x6073, 0x6075, 0x6078):
        with pytest.raises(canopen.SdoAbortedError) as info:
            peer.read(index, 0, "<I")
        assert info.value.code == 0x0602_0000, hex(index)
    assert peer.refused(0x60C2, 2, "<b", -4) == 0x0609_0030  # index -3 only
    assert peer.refused(0x60C2, 1, "<B", 0) == 0x0609_0032
    peer.write(0x60C2, 1, "<B", 1)  # 1 ms
    assert peer.read(0x3001, 1, "<I") == 5000  # the motor data live in a vendor record


@pytest.mark.parametrize("peer", ["guarding"], indirect=True)
def test_cycle_ranges_and_a_drive_without_0x1016(peer: Peer) -> None:
    assert peer.refused(0x1006, 0, "<I", 1) == 0x0609_0032
    assert peer.refused(0x1006, 0, "<I", 500) == 0x0609_0032  # from 1 ms on
    peer.write(0x1006, 0, "<I", 1000)
    peer.write(0x60C2, 2, "<b", -4)
    assert peer.refused(0x60C2, 1, "<B", 5) == 0x0609_0032  # 500 µs
    with pytest.raises(canopen.SdoAbortedError) as info:
        peer.read(0x1016, 1, "<I")
    assert info.value.code == 0x0602_0000
    assert peer.read(0x100C, 0, "<H") == 0


def enable_by_sdo(p: Peer) -> None:
    p.write(0x6060, 0, "<b", 10)
    for cw in (0x06, 0x07, 0x0F):
        p.write(0x6040, 0, "<H", cw)


def test_pdos_only_when_operational_and_valid_and_tpdo_from_its_mapping(peer: Peer) -> None:
    drive = peer.drive
    peer.nmt("PRE-OPERATIONAL")
    enable_by_sdo(peer)
    assert peer.read(0x6041, 0, "<H") & 0x106F == 0x1027  # enabled, target followed
    # The default RPDO1 maps the controlword only: a 4-byte frame is refused (EMCY 0x8210).
    peer.nmt("OPERATIONAL")
    peer.send(0x201, struct.pack("<Hh", 0x0F, 200))
    peer.send(0x080)
    assert drive.motor_current_A == 0.0 and drive.emcys[-1] == 0x8210
    # The default TPDO1 (type 255, on change): statusword + position actual, 6 bytes.
    tpdo = [m for m in peer.frames if m.arbitration_id == 0x181]
    assert tpdo and len(tpdo[-1].data) == 6 and struct.unpack("<Hi", tpdo[-1].data)[0] & 0x6F == 0x27
    # Leaving operational while enabled is a communication loss: 0x6007 = 1, fault.
    peer.nmt("PRE-OPERATIONAL")
    assert drive.state.name == "FAULT"
    peer.write(0x6040, 0, "<H", 0x80)
    # Mapped as CiA 301 says, in pre-operational: now the target acts at SYNC,
    map_rpdo_ours(peer)
    enable_by_sdo(peer)
    peer.nmt("OPERATIONAL")
    peer.send(0x201, struct.pack("<Hh", 0x0F, 200))
    assert drive.motor_current_A == 0.0  # latched until the SYNC
    peer.send(0x080)
    # 200 ‰ of 10.9 Nm = 2.18 Nm = 1 A at the drive's own 2.18 Nm/A
    assert drive.motor_current_A == pytest.approx(1.0)
    assert peer.read(0x6078, 0, "<h") == 200
    # but not while RPDO1 is disabled.
    peer.write(0x6040, 0, "<H", 0x00)
    peer.nmt("PRE-OPERATIONAL")
    peer.write(0x1400, 1, "<I", 0x8000_0201)
    enable_by_sdo(peer)
    peer.nmt("OPERATIONAL")
    peer.send(0x201, struct.pack("<Hh", 0x0F, 400))
    peer.send(0x080)
    assert drive.motor_current_A == pytest.approx(1.0)  # the last target, not the frame's


@pytest.mark.parametrize("peer", ["rated-current"], indirect=True)
def test_rated_current_drive_scales_0x6071_by_0x6075(peer: Peer) -> None:
    peer.nmt("PRE-OPERATIONAL")
    map_rpdo_ours(peer)
    enable_by_sdo(peer)
    peer.nmt("OPERATIONAL")
    peer.send(0x201, struct.pack("<Hh", 0x0F, 200))
    peer.send(0x080)
    # 200 ‰ of 5 A, whatever 0x6076 says (7986 mNm, not 2.18 Nm/A x 5 A)
    assert peer.drive.motor_current_A == pytest.approx(1.0)
    assert peer.read(0x6076, 0, "<I") == 7986


@pytest.mark.parametrize("peer", ["interpolation"], indirect=True)
def test_target_followed_only_while_0x60c2_is_the_sync_period(peer: Peer) -> None:
    peer.nmt("PRE-OPERATIONAL")
    enable_by_sdo(peer)
    assert (peer.read(0x60C2, 1, "<B"), peer.read(0x60C2, 2, "<b")) == (4, -3)
    assert peer.read(0x6041, 0, "<H") & 0x1000 == 0  # 4 ms against a 1 ms SYNC
    peer.write(0x60C2, 1, "<B", 1)
    assert peer.read(0x6041, 0, "<H") & 0x1000 == 0x1000


def test_reset_node_restores_defaults_with_a_boot_up_frame(peer: Peer) -> None:
    peer.nmt("PRE-OPERATIONAL")
    peer.write(0x1400, 1, "<I", 0x8000_0201)
    peer.write(0x1017, 0, "<H", 20)
    peer.frames.clear()
    peer.node.nmt.send_command(0x81)
    time.sleep(0.05)
    assert any(m.arbitration_id == 0x701 and bytes(m.data) == b"\x00" for m in peer.frames)
    assert peer.read(0x1400, 1, "<I") == 0x201
    assert peer.read(0x1017, 0, "<H") == 0


def test_rpdo_deadline_faults_an_enabled_drive_per_0x6007(peer: Peer) -> None:
    drive = peer.drive
    peer.nmt("PRE-OPERATIONAL")
    map_rpdo_ours(peer)
    peer.write(0x1400, 1, "<I", 0x8000_0201)
    peer.write(0x1400, 5, "<H", 20)
    peer.write(0x1400, 1, "<I", 0x0000_0201)
    enable_by_sdo(peer)
    peer.nmt("OPERATIONAL")
    peer.send(0x201, struct.pack("<Hh", 0x0F, 200))
    last = time.time()
    peer.send(0x080)
    assert drive.motor_current_A == pytest.approx(1.0)
    time.sleep(0.1)
    assert drive.state.name == "FAULT" and drive.motor_current_A == 0.0
    assert drive.emcys[-1] == 0x8250
    assert drive.torque_off_at is not None and drive.torque_off_at - last < 0.02 + 0.02
    assert peer.read(0x1003, 0, "<B") >= 1 and peer.read(0x1003, 1, "<I") & 0xFFFF == 0x8250


def test_every_strict_profile_is_a_cia402_drive_with_cst() -> None:
    for profile in PROFILES.values():
        assert profile.device_type & 0xFFFF == 402
        assert profile.supported_modes & (1 << 9), profile.name
