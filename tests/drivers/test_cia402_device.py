"""The CiA 402 master against a scripted CANopen peer on python-can's virtual bus.

The peer is a ``canopen.LocalNode`` built from the shipped EDS, on its own
Network on the same virtual channel, plus a small drive-state script that
answers controlword writes (SDO or RPDO at SYNC) and sends TPDO1 every N SYNCs.
"""

from __future__ import annotations

import dataclasses
import itertools
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

import can
import canopen
import pytest

from drivers.cia402 import AmplifierConfig, CurrentAmplifierPair, DriveAxisConfig, eds_path
from drivers.cia402.bus import open_bus
from drivers.cia402.codec import (
    STATUSWORD_OF_STATE,
    DriveState,
    decode_rpdo1,
    encode_emcy,
    encode_tpdo1,
)
from drivers.errors import (
    AmplifierConfigError,
    AmplifierEmergencyError,
    AmplifierFaultError,
    AmplifierInFaultError,
    AmplifierTimeoutError,
    BusError,
)
from drivers.roles import CurrentAmplifiers

S = DriveState
_channels = itertools.count()


def wait_until(predicate: Callable[[], bool], timeout_s: float = 1.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.001)
    return predicate()


def receive_until(pair: CurrentAmplifierPair, predicate: Callable[[], bool], timeout_s: float = 1.0) -> bool:
    """The cyclic path's reception, as the loop calls it, until ``predicate()``
    (in the cyclic phase no notifier dispatches anything)."""

    def received() -> bool:
        pair.receive()
        return predicate()

    return wait_until(received, timeout_s)


class ScriptedDrive:
    """Drive side of one node: EDS object dictionary + CiA 402 state script."""

    def __init__(self, network: canopen.Network, node_id: int, *, refuse: int | None = None):
        self.node_id = node_id
        self.network = network
        self.node = canopen.LocalNode(node_id, str(eds_path()))
        network.add_node(self.node)
        self.node.add_write_callback(self._on_write)
        self.refuse = refuse  # a controlword the script ignores (a drive that never gets there)
        self.state = S.SWITCH_ON_DISABLED
        self.controlwords: list[int] = []
        self.rpdos: list[bytes] = []
        self.syncs = 0
        self.mute_tpdo = False
        self.ignore_target = False
        self.limiting = False  # statusword bit 11, internal limit active
        self._last_cw = 0
        self._rpdo_cw: int | None = None
        self._publish()
        network.subscribe(0x200 + node_id, self._on_rpdo)
        network.subscribe(0x80, self._on_sync)

    def od(self, index: int, sub: int | None = None) -> int:
        var = self.node.sdo[index] if sub is None else self.node.sdo[index][sub]
        value: int = var.raw
        return value

    @property
    def statusword(self) -> int:
        """Bit 9 (remote) always; bit 12 (target followed) while enabled unless ``ignore_target``."""
        sw = STATUSWORD_OF_STATE[self.state] | 0x0200
        if self.state is S.OPERATION_ENABLED and not self.ignore_target:
            sw |= 0x1000
        if self.limiting:
            sw |= 0x0800
        return sw

    def _publish(self) -> None:
        self.node.set_data(0x6041, 0, struct.pack("<H", self.statusword))

    def _apply(self, cw: int) -> None:
        rising = cw & 0x80 and not self._last_cw & 0x80
        self._last_cw = cw
        if cw == self.refuse:
            return
        s = self.state
        if s is S.FAULT:
            if rising:
                self.state = S.SWITCH_ON_DISABLED
        elif cw & 0x02 == 0:
            self.state = S.SWITCH_ON_DISABLED
        elif cw & 0x04 == 0:
            self.state = S.QUICK_STOP_ACTIVE if s is S.OPERATION_ENABLED else S.SWITCH_ON_DISABLED
        elif cw & 0x0F == 0x06 and s is not S.QUICK_STOP_ACTIVE:
            self.state = S.READY_TO_SWITCH_ON
        elif cw & 0x0F == 0x07 and s in (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED):
            self.state = S.SWITCHED_ON
        elif cw & 0x0F == 0x0F and s in (S.SWITCHED_ON, S.QUICK_STOP_ACTIVE):
            self.state = S.OPERATION_ENABLED
        self._publish()

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == 0x6040:
            cw = struct.unpack("<H", data)[0]
            self.controlwords.append(cw)
            self._apply(cw)
        elif index == 0x6060:
            self.node.set_data(0x6061, 0, data)

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.rpdos.append(bytes(data))
        self._rpdo_cw = decode_rpdo1(data)[0]

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.syncs += 1
        if self._rpdo_cw is not None:
            self._apply(self._rpdo_cw)
        if not self.mute_tpdo and self.syncs % self.od(0x1800, 2) == 0:
            self.network.send_message(0x180 + self.node_id, encode_tpdo1(self.statusword, 0, 0))

    def fault(self, code: int | None = None) -> None:
        """Fall in fault (optionally sending an EMCY first)."""
        if code is not None:
            self.network.send_message(0x80 + self.node_id, encode_emcy(code, 0x01, b"\x11"))
        self.state = S.FAULT
        self._publish()


class Rig:
    def __init__(self, channel: str, config: AmplifierConfig, **peer: Any) -> None:
        self.channel = channel
        self.master_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.peer_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.peer_net = canopen.Network(self.peer_bus)
        self.peer_notifier = can.Notifier(self.peer_bus, self.peer_net.listeners, timeout=0.05)
        self.drives: dict[str, ScriptedDrive] = {}
        self.config = config
        self.pair: CurrentAmplifierPair | None = None
        self._peer = peer

    def start_peer(self, which: tuple[str, ...] = ("az", "el")) -> None:
        for name in which:
            axis = getattr(self.config, name)
            self.drives[name] = ScriptedDrive(self.peer_net, axis.node_id, **self._peer)

    def make_pair(self) -> CurrentAmplifierPair:
        self.pair = CurrentAmplifierPair(self.master_bus, self.config)
        return self.pair

    def close(self) -> None:
        if self.pair is not None:
            self.pair.close()
        self.peer_notifier.stop(timeout=1.0)
        self.master_bus.shutdown()
        self.peer_bus.shutdown()


# the scripted peer reports no actual current: no actual check. Short
# timeouts for the tests whose subject is a timeout (fast_rig) ...
FAST = AmplifierConfig(
    az=DriveAxisConfig(1), el=DriveAxisConfig(2),
    tpdo_every_n_sync=2, tpdo_timeout_s=0.02, actual_check_sync=0, follow_grace_sync=4,
    sdo_timeout_s=0.1, state_timeout_s=0.2,
    master_heartbeat_period_s=0.01, heartbeat_consumer_timeout_s=0.05,
)
# ... and longer ones (the defaults' SDO timeout, ten times the TPDO and
# five times the state timeouts) for every other test: on a loaded machine
# the peer's thread answered an SDO later than 0.1 s and a correct exchange failed
PATIENT = dataclasses.replace(FAST, tpdo_timeout_s=0.5, sdo_timeout_s=0.3, state_timeout_s=1.0)


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig(f"cia402-{next(_channels)}", PATIENT)
    yield r
    r.close()


@pytest.fixture
def fast_rig() -> Iterator[Rig]:
    r = Rig(f"cia402-{next(_channels)}", FAST)
    yield r
    r.close()


def enabled(rig: Rig, **peer: Any) -> CurrentAmplifierPair:
    rig._peer = peer
    rig.start_peer()
    pair = rig.make_pair()
    pair.enable()
    return pair


def test_pair_satisfies_the_role(rig: Rig) -> None:
    amps: CurrentAmplifiers = rig.make_pair()
    assert isinstance(amps, CurrentAmplifierPair)


def test_bring_up_and_enable_sequence(rig: Rig) -> None:
    pair = enabled(rig)
    for name, drive in rig.drives.items():
        nid = drive.node_id
        assert drive.state is S.OPERATION_ENABLED, name
        assert drive.controlwords == [0x06, 0x07, 0x0F]
        assert drive.od(0x6060) == 10 and drive.od(0x6061) == 10
        assert drive.od(0x1005) == 0x80
        assert drive.od(0x1006) == 500
        assert drive.od(0x1016, 1) == (0x7F << 16) | 50
        assert drive.od(0x1017) == 100
        assert (drive.od(0x1400, 1), drive.od(0x1400, 2)) == (0x200 + nid, 1)
        assert (drive.od(0x1800, 1), drive.od(0x1800, 2)) == (0x180 + nid, 2)
        assert [drive.od(0x1600, i) for i in range(3)] == [2, 0x60400010, 0x60710010]
        assert [drive.od(0x1A00, i) for i in range(4)] == [3, 0x60410010, 0x60770010, 0x60780010]
        assert drive.node.nmt.state == "OPERATIONAL"
    assert pair.az.scaling is not None and pair.az.scaling.limit_permille == 2000
    assert pair.heartbeat_running


def test_two_drives_on_one_pdo_identifier_are_refused_before_either_is_enabled(rig: Rig) -> None:
    """Node 2 keeps an RPDO1 COB-ID stored under node id 1 (0x201): the master would send both
    axes' commands on 0x201 and both drives would apply whichever came last. The pair refuses,
    nothing is enabled, and once the drive is fixed the next enable reads it again."""
    rig.start_peer()
    el = rig.drives["el"]
    el.node.set_data(0x1400, 1, struct.pack("<I", 0x201))
    pair = rig.make_pair()
    with pytest.raises(AmplifierConfigError, match=r"^node 2: RPDO1 COB-ID 0x1400:1 = 0x201 is also node 1's "
                       r"RPDO1 \(0x1400:1\) .* set 0x1400:1 of node 2 to 0x202 "):
        pair.enable()
    assert rig.drives["az"].controlwords == [] and el.controlwords == []
    assert pair.az.scaling is None and pair.el.scaling is None
    el.node.set_data(0x1400, 1, struct.pack("<I", 0x202))
    pair.enable()
    assert (pair.az.rpdo.arbitration_id, pair.el.rpdo.arbitration_id) == (0x201, 0x202)
    assert el.state is S.OPERATION_ENABLED


def test_two_drives_on_one_tpdo_identifier_are_refused(rig: Rig) -> None:
    """Node 2's TPDO1 on node 1's 0x181: each drive object would read the other's statusword."""
    rig.start_peer()
    rig.drives["el"].node.set_data(0x1800, 1, struct.pack("<I", 0x181))
    pair = rig.make_pair()
    with pytest.raises(AmplifierConfigError, match=r"^node 2: TPDO1 COB-ID 0x1800:1 = 0x181 is also node 1's TPDO1"):
        pair.enable()
    assert rig.drives["el"].controlwords == []


def test_a_drive_that_cannot_make_the_rigs_current_limit_is_refused_at_bring_up() -> None:
    """The peer's 0x6073 = 2000 ‰ of 5 A: 10 A of motor current, i_ref 5 A at K_a = 2."""
    r = Rig(f"cia402-{next(_channels)}", dataclasses.replace(PATIENT, current_limit_A=5.0))
    try:
        pair = enabled(r)  # 5 A: exactly what the drives make
        pair.disable()
        r.drives["el"].node.set_data(0x6073, 0, struct.pack("<H", 1600))
        pair.az.scaling = pair.el.scaling = None
        with pytest.raises(AmplifierConfigError, match=r"^node 2: max current 0x6073 = 1600 ‰ allows 8 A of "
                           r"motor current \(i_ref 4 A\), but the rig's current_limit_A = 5 A asks for 10 A"):
            pair.enable()
        assert r.drives["el"].controlwords[-1] == 0x00  # the last enable never got to it
    finally:
        r.close()


def test_cyclic_frames_exact_bytes_and_clamp(rig: Rig) -> None:
    pair = enabled(rig)
    pair.send_currents(1.0, -0.5)
    assert (pair.clamped_az, pair.clamped_el) == (False, False)
    pair.send_currents(9.0, -9.0)
    assert (pair.clamped_az, pair.clamped_el) == (True, True)
    az, el = rig.drives["az"], rig.drives["el"]
    assert wait_until(lambda: az.syncs == 2 and el.syncs == 2)
    assert az.rpdos == [b"\x0f\x00\x90\x01", b"\x0f\x00\xd0\x07"]
    assert el.rpdos == [b"\x0f\x00\x38\xff", b"\x0f\x00\x30\xf8"]
    assert receive_until(pair, lambda: pair.az.tpdo_count == 1 and pair.el.tpdo_count == 1)
    assert pair.az.statusword == STATUSWORD_OF_STATE[S.OPERATION_ENABLED] | 0x1200  # remote, target followed


def test_statusword_bit_11_internal_limit_is_taken_from_each_tpdo_and_counted(rig: Rig) -> None:
    pair = enabled(rig)
    _cycles(pair, 4)
    assert (pair.az.internal_limit, pair.el.internal_limit, pair.internal_limit_tpdos) == (False, False, (0, 0))
    rig.drives["el"].limiting = True
    _cycles(pair, 6)  # three TPDO1, one per two SYNCs
    assert receive_until(pair, lambda: pair.internal_limit_tpdos[1] >= 3)
    assert pair.el.internal_limit and not pair.az.internal_limit
    assert pair.el.statusword == 0x1A27 and pair.internal_limit_tpdos[0] == 0
    rig.drives["el"].limiting = False
    count = pair.internal_limit_tpdos[1]
    _cycles(pair, 2)
    assert receive_until(pair, lambda: not pair.el.internal_limit)
    assert pair.internal_limit_tpdos[1] <= count + 1  # at most the one on its way
    pair.disable()
    assert not pair.el.internal_limit


def test_a_remote_frame_on_a_drives_tpdo_identifier_does_not_stop_the_run(rig: Rig) -> None:
    """Any node's RTR on 0x181 (or a 29-bit frame numbered 0x181) is no TPDO1: it used to block
    the drive as "TPDO1 of 0 bytes"."""
    pair = enabled(rig)
    _cycles(pair, 2)
    rig.peer_bus.send(can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=6, is_extended_id=False))
    rig.peer_bus.send(can.Message(arbitration_id=0x181, data=b"\x00\x00", is_extended_id=True))
    count = pair.az.tpdo_count
    _cycles(pair, 6)  # raises if either was taken for a TPDO1
    assert receive_until(pair, lambda: pair.az.tpdo_count >= count + 3)
    pair.send_currents(0.0, 0.0)


def test_a_29_bit_frame_numbered_like_a_drives_emcy_is_ignored_during_set_up(rig: Rig) -> None:
    """canopen dispatches by number alone: another protocol's 29-bit frame
    0x00000081 (J1939 shares buses with CANopen) was taken during set-up for
    node 1's EMCY "over-current, error register 0x01", and the drive refused
    to enable."""
    rig.start_peer()
    pair = rig.make_pair()
    assert not pair.cyclic  # the notifier dispatches
    rig.peer_bus.send(can.Message(arbitration_id=0x081, data=encode_emcy(0x2310, 0x01, b"\x11"), is_extended_id=True))
    rig.peer_bus.send(can.Message(arbitration_id=0x082, is_remote_frame=True, dlc=8, is_extended_id=False))
    time.sleep(0.1)  # dispatched by now, if at all (the notifier polls every few ms)
    assert (pair.az.emergency, pair.el.emergency) == (None, None)
    pair.enable()
    assert rig.drives["az"].state is S.OPERATION_ENABLED


def test_the_cyclic_phase_has_one_reader_and_any_sdo_ends_it(rig: Rig) -> None:
    rig.start_peer()
    pair = rig.make_pair()
    assert not pair.cyclic  # set-up: the notifier dispatches (SDO answers)
    pair.enable()
    assert pair.cyclic
    pair.send_currents(0.0, 0.0)
    pair.send_currents(0.0, 0.0)  # TPDO1 every 2 SYNCs
    assert wait_until(lambda: rig.drives["az"].syncs == 2)
    time.sleep(0.05)
    assert pair.az.tpdo_count == 0  # nothing dispatched behind the cyclic path's back
    assert receive_until(pair, lambda: pair.az.tpdo_count == 1)
    assert pair.az.read_state()[1] is S.OPERATION_ENABLED  # an SDO of a drive's own ...
    assert not pair.cyclic  # ... brings the notifier back
    pair.enable()
    assert pair.cyclic
    pair.disable()
    assert not pair.cyclic


def test_not_enabled_refuses_to_send(rig: Rig) -> None:
    rig.start_peer()
    pair = rig.make_pair()
    with pytest.raises(AmplifierFaultError, match="node 1: not enabled"):
        pair.send_currents(0.0, 0.0)
    assert rig.drives["az"].rpdos == []


def test_fault_raises_on_next_cycle_then_reset_and_reenable(rig: Rig) -> None:
    pair = enabled(rig)
    rig.drives["el"].fault()
    pair.send_currents(0.1, 0.1)
    pair.send_currents(0.1, 0.1)  # TPDO every 2 SYNCs carries the fault
    left = r"node 2: left 'operation enabled', statusword 0x0208 \(fault\)"
    with pytest.raises(AmplifierFaultError, match=left):
        receive_until(pair, lambda: False)
    sent = len(rig.drives["el"].rpdos)
    with pytest.raises(AmplifierFaultError, match=left):
        pair.send_currents(0.1, 0.1)
    assert len(rig.drives["el"].rpdos) == sent  # nothing more is sent to it
    with pytest.raises(AmplifierFaultError, match="node 2: in fault"):
        pair.el.enable()
    pair.fault_reset()
    assert rig.drives["el"].state is S.SWITCH_ON_DISABLED
    assert rig.drives["el"].controlwords[-2:] == [0x00, 0x80]  # rising edge of bit 7
    pair.enable()
    pair.send_currents(0.2, 0.2)
    assert rig.drives["el"].state is S.OPERATION_ENABLED


def test_emcy_raises_on_next_cycle(rig: Rig) -> None:
    pair = enabled(rig)
    pair.send_currents(0.0, 0.0)
    rig.drives["az"].fault(0x2310)
    emcy = "node 1: EMCY 0x2310 continuous over-current, error register 0x01"
    with pytest.raises(AmplifierEmergencyError, match=emcy):
        receive_until(pair, lambda: False)
    assert pair.az.emergency is not None
    with pytest.raises(AmplifierEmergencyError, match=emcy):
        pair.send_currents(0.0, 0.0)
    with pytest.raises(AmplifierInFaultError, match=r"EMCY .* pending; it needs a fault reset"):
        pair.az.enable()
    pair.fault_reset()
    assert pair.az.emergency is None
    pair.enable()
    pair.send_currents(0.0, 0.0)


def test_quick_stop_and_disable(rig: Rig) -> None:
    pair = enabled(rig)
    pair.quick_stop()
    assert rig.drives["az"].state is S.QUICK_STOP_ACTIVE
    with pytest.raises(AmplifierFaultError, match="quick stop"):
        pair.send_currents(0.0, 0.0)
    pair.enable()
    assert rig.drives["az"].state is S.OPERATION_ENABLED
    report = pair.disable()
    for drive in rig.drives.values():
        assert drive.state is S.SWITCH_ON_DISABLED
        assert drive.rpdos[-1] == b"\x00\x00\x00\x00"  # disable voltage, zero torque
        assert drive.od(0x6071) == 0
    # confirmed by the statusword read back by SDO: "switch on disabled", remote
    assert report.confirmed and report.failed == ""
    assert [(d.name, d.confirmed, d.statusword, d.via) for d in report.drives] == [
        ("az (node 1)", True, 0x0240, "SDO"), ("el (node 2)", True, 0x0240, "SDO"),
    ]  # fmt: skip
    assert pair.disable() is report  # nothing enabled since: the same report, no second round of SDOs


def test_disable_never_raises_without_drives_and_confirms_nothing(rig: Rig) -> None:
    pair = rig.make_pair()
    started = time.monotonic()
    report = pair.disable()  # nobody answers
    assert time.monotonic() - started < 1.5
    assert not report.confirmed
    assert [(d.name, d.confirmed, d.statusword) for d in report.drives] == [
        ("az (node 1)", False, None), ("el (node 2)", False, None),
    ]  # fmt: skip
    assert report.failed.startswith("az (node 1): not confirmed: disable by SDO: node 1: ")
    assert "; el (node 2): not confirmed: disable by SDO: node 2: " in report.failed
    assert report.failed.endswith("no TPDO1 since")


def test_a_drive_whose_sdo_server_is_silent_confirms_the_disable_by_its_tpdo(rig: Rig) -> None:
    """The SDO read-back fails; the disable frames, repeated each cycle, bring a TPDO1 whose
    statusword shows "switch on disabled": confirmed, by TPDO, with the SDO failure named."""
    pair = enabled(rig)
    _cycles(pair, 4)
    peer = rig.drives["el"]
    rig.peer_net.unsubscribe(0x600 + peer.node_id)  # its SDO server hears nothing more
    report = pair.disable()
    assert peer.state is S.SWITCH_ON_DISABLED  # the RPDO1 "disable voltage" at the SYNC did it
    assert report.confirmed
    az, el = report.drives
    assert (az.via, az.failed) == ("SDO", "")
    assert (el.confirmed, el.via, el.statusword) == (True, "TPDO", 0x0240)
    assert el.failed.startswith("disable by SDO: node 2: ")
    assert report.failed == f"el (node 2): {el.failed}"


def test_tpdo_loss_raises_timeout(fast_rig: Rig) -> None:
    pair = enabled(fast_rig)
    fast_rig.drives["az"].mute_tpdo = True
    started = time.monotonic()
    with pytest.raises(AmplifierTimeoutError, match=r"node 1: no TPDO1 \(0x181\) for \d+ ms after the SYNC"):
        while time.monotonic() - started < 1.0:
            pair.send_currents(0.0, 0.0)
            time.sleep(0.001)  # el's TPDO1 arrives and is counted; only az's is missing
            pair.receive()
    # due at the second SYNC, raised once tpdo_timeout_s had passed after it
    assert FAST.tpdo_timeout_s <= time.monotonic() - started < FAST.tpdo_timeout_s + 0.2


def _cycles(pair: CurrentAmplifierPair, n: int, period_s: float = 0.0005) -> None:
    for _ in range(n):
        pair.send_currents(0.0, 0.0)
        time.sleep(period_s)
        pair.receive()


@pytest.mark.slow
@pytest.mark.parametrize("every_n_sync", [1, 2, 99, 240])
def test_the_tpdo_watchdog_is_timed_from_the_due_sync_whatever_the_tpdo_period(every_n_sync: int) -> None:
    """No false trip for any TPDO period the schema allows (1..240 SYNCs): the bound starts at the
    SYNC that was due to bring the TPDO1, not at the last one (a SYNC count tripped at N >= 99)."""
    cfg = dataclasses.replace(FAST, tpdo_every_n_sync=every_n_sync, tpdo_timeout_s=0.01)
    r = Rig(f"cia402-{next(_channels)}", cfg)
    try:
        pair = enabled(r)
        _cycles(pair, 3 * every_n_sync + 5)  # at least three TPDO1 each, 0.5 ms apart
        assert pair.az.tpdo_count >= 3 and pair.el.tpdo_count >= 3
        r.drives["el"].mute_tpdo = True  # and a silent drive still trips, within the bound after its due SYNC
        with pytest.raises(AmplifierTimeoutError, match="node 2: no TPDO1"):
            _cycles(pair, every_n_sync + 200, period_s=0.001)
    finally:
        r.close()


@pytest.mark.slow
def test_a_stalled_cycle_is_not_a_silent_drive(fast_rig: Rig) -> None:
    """The cycle stops right after the SYNC that brings a TPDO1 (a page fault, another process) for
    ten times the watchdog's bound: the TPDO1 is waiting when it resumes, and nothing trips."""
    pair = enabled(fast_rig)
    _cycles(pair, 9)
    pair.send_currents(0.0, 0.0)  # the tenth SYNC: a TPDO1 due (every 2)
    time.sleep(10 * FAST.tpdo_timeout_s)
    pair.receive()
    _cycles(pair, 20)
    pair.send_currents(0.0, 0.0)  # an odd SYNC: the next TPDO1 is due at the next one
    pair.receive()
    time.sleep(10 * FAST.tpdo_timeout_s)
    _cycles(pair, 20)  # the stall was between SYNCs: no SYNC went out, no TPDO1 was due


def test_master_heartbeat_on_the_bus(rig: Rig) -> None:
    observer = can.Bus(interface="virtual", channel=rig.channel, ignore_config=True)
    try:
        pair = rig.make_pair()
        pair.start_heartbeat()
        frames = []
        deadline = time.monotonic() + 0.2
        while time.monotonic() < deadline:
            msg = observer.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x77F:
                frames.append(msg)
        assert len(frames) >= 5  # 10 ms period over 200 ms
        assert all(bytes(m.data) == b"\x05" for m in frames)
        pair.stop_heartbeat()
        assert not pair.heartbeat_running
        time.sleep(0.03)
        while observer.recv(0) is not None:
            pass
        assert observer.recv(0.1) is None
    finally:
        observer.shutdown()


class _ListTrace:
    """A trace that keeps, for each frame, which way in it took and from which thread."""

    def __init__(self) -> None:
        self.frames: list[tuple[str, str, float, int, bytes, int]] = []

    def record(self, timestamp_s: float, can_id: int, data: bytes | bytearray, flags: int = 0) -> None:
        self.frames.append(("cycle", threading.current_thread().name, timestamp_s, can_id, bytes(data), flags))

    def record_shared(self, timestamp_s: float, can_id: int, data: bytes | bytearray, flags: int = 0) -> None:
        self.frames.append(("shared", threading.current_thread().name, timestamp_s, can_id, bytes(data), flags))


def _witness(bus: can.BusABC, into: list[tuple[int, bytes]]) -> None:
    send = bus.send

    def send_and_witness(msg: can.Message, timeout: float | None = None) -> None:
        into.append((msg.arbitration_id, bytes(msg.data)))
        send(msg, timeout)

    bus.send = send_and_witness  # type: ignore[method-assign]


def test_a_traced_pair_records_every_frame_once_the_cycle_s_from_its_thread(rig: Rig) -> None:
    """Bring-up, a hand-over with background heartbeats, cycles, an SDO in the
    cycle, the disable: each frame either end sent is in the trace once, the
    cyclic path's by ``record`` from the cycle's thread, all else by ``record_shared``."""
    sent: list[tuple[int, bytes]] = []
    answered: list[tuple[int, bytes]] = []
    _witness(rig.master_bus, sent)
    _witness(rig.peer_bus, answered)
    rig.start_peer()
    pair = rig.make_pair()
    trace = _ListTrace()
    pair.record_frames(trace)
    pair.enable()
    enabled_at = time.monotonic()
    time.sleep(5 * FAST.master_heartbeat_period_s)  # the hand-over: the background thread keeps the heartbeat
    _cycles(pair, 6)
    assert pair.az.read_state()[1] is S.OPERATION_ENABLED  # an SDO in the cyclic phase
    _cycles(pair, 6)
    pair.disable()
    time.sleep(0.1)  # the notifier takes in the last answers
    pair.close()
    tx = [(f[3], f[4]) for f in trace.frames if not f[5] & 1]
    rx = [(f[3], f[4]) for f in trace.frames if f[5] & 1]
    assert Counter(tx) == Counter(sent)
    assert not Counter(rx) - Counter(answered)
    # not taken in: at most a peer's heartbeat sent as the notifier stopped
    assert {f[0] for f in Counter(answered) - Counter(rx)} <= {0x701, 0x702}
    cycle = [f for f in trace.frames if f[0] == "cycle"]
    assert {f[1] for f in cycle} == {threading.current_thread().name}
    assert {0x080, 0x201, 0x202, 0x181, 0x182} <= {f[3] for f in cycle} <= {0x080, 0x201, 0x202, 0x77F, 0x181, 0x182, 0x701, 0x702}
    assert len([f for f in cycle if f[3] == 0x080]) == 12
    shared_ids = {f[3] for f in trace.frames if f[0] == "shared"}
    assert {0x000, 0x601, 0x602, 0x581, 0x582, 0x77F} <= shared_ids
    first_cycle = next(f[2] for f in trace.frames if f[0] == "cycle")
    handover = [f for f in trace.frames if f[1] == "master-heartbeat" and enabled_at < f[2] < first_cycle]
    assert handover and {(f[0], f[3], f[4]) for f in handover} == {("shared", 0x77F, b"\x05")}
    pair.record_frames(None)
    assert "send_message" not in pair.network.__dict__


def test_sdo_timeout_names_the_node(fast_rig: Rig) -> None:
    fast_rig.start_peer(("az",))  # node 2 is absent
    pair = fast_rig.make_pair()
    pair.az.configure()
    with pytest.raises(AmplifierTimeoutError, match=r"node 2: no SDO answer reading 0x1000 sub 0"):
        pair.el.configure()


def test_drive_that_never_reaches_switched_on(fast_rig: Rig) -> None:
    fast_rig._peer = {"refuse": 0x07}
    fast_rig.start_peer()
    pair = fast_rig.make_pair()
    started = time.monotonic()
    with pytest.raises(AmplifierTimeoutError, match=r"node 1: expected state 'switched on' "
                       r"within 0.2 s after controlword 0x07 \(SWITCH_ON\); last statusword "
                       r"0x0221 \(ready to switch on\)"):
        pair.enable()
    assert 0.2 <= time.monotonic() - started < 1.0


class _FlakyBus(can.BusABC):
    """A virtual bus whose sends fail on demand, as an unplugged adapter does."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self.inner = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.channel_info = f"flaky {channel}"
        self.fail = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail:
            raise can.CanOperationError("adapter gone")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


def test_send_errors_become_bus_errors(rig: Rig) -> None:
    rig.master_bus.shutdown()
    flaky = _FlakyBus(rig.channel)
    rig.master_bus = flaky
    pair = enabled(rig)
    pair.send_currents(0.0, 0.0)
    pair.stop_heartbeat()  # its thread would die on the failing bus too
    flaky.fail = True
    with pytest.raises(BusError, match=r"flaky cia402-[0-9]+: cyclic frames not sent"):
        pair.send_currents(0.0, 0.0)
    with pytest.raises(BusError, match="node 1: NMT PRE-OPERATIONAL not sent"):
        pair.az.configure()
    started = time.monotonic()
    pair.disable()  # never raises
    assert time.monotonic() - started < 1.5


def test_open_bus() -> None:
    bus = open_bus("virtual", "cia402-open", 1_000_000)
    try:
        assert isinstance(bus, can.BusABC)
    finally:
        bus.shutdown()
    with pytest.raises(BusError, match="interface='no-such-interface' channel='can9'"):
        open_bus("no-such-interface", "can9", 500_000)
    with pytest.raises(BusError, match="interface='slcan' channel='/nonexistent/ttyACM9'"):
        open_bus("slcan", "/nonexistent/ttyACM9", 1_000_000)
