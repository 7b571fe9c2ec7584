"""The bring-up's decisions, on a dictionary-backed SDO fake: the exact writes.

The fake answers reads from a dict and records writes; objects absent from
the dict abort with 0x06020000, and a ``refuse`` table aborts chosen writes,
as a drive does. The numbers of the scaling checks are worked by hand here.
"""

from __future__ import annotations

import struct

import pytest

from drivers.cia402 import AmplifierConfig, DriveAxisConfig, TorqueBasis, build_scaling
from drivers.cia402.bringup import (
    PdoSetup,
    check_drive,
    check_pdo_ids,
    configure_cycle,
    configure_pdo,
    configure_supervision,
    configure_sync_cob_id,
    discover,
    interpolation_period,
    mode_names,
)
from drivers.cia402.scaling import RatedValues, check_current_limit
from drivers.cia402.sdo import abort_hint, abort_text
from drivers.errors import AmplifierConfigError, AmplifierSdoAbortError


class FakeSdo:
    def __init__(self, objects: dict[tuple[int, int], int], refuse: dict[tuple[int, int], object] | None = None):
        self.node_id = 5
        self.objects = dict(objects)
        self.refuse = refuse or {}
        self.writes: list[tuple[int, int, int]] = []

    def _abort(self, index: int, sub: int, code: int, value: int | None) -> AmplifierSdoAbortError:
        return AmplifierSdoAbortError(
            f"abort 0x{code:08X}", node_id=5, index=index, subindex=sub, code=code, value=value
        )

    def sdo_read(self, index: int, subindex: int, fmt: struct.Struct) -> int:
        if (index, subindex) not in self.objects:
            raise self._abort(index, subindex, 0x06020000, None)
        return self.objects[(index, subindex)]

    def sdo_read_optional(self, index: int, subindex: int, fmt: struct.Struct) -> int | None:
        return self.objects.get((index, subindex))

    def sdo_write(self, index: int, subindex: int, fmt: struct.Struct, value: int, hint: str | None = None) -> None:
        rule = self.refuse.get((index, subindex))
        if rule is not None and (not callable(rule) or rule(value)):
            raise self._abort(index, subindex, 0x06090032, value)
        self.writes.append((index, subindex, value))
        self.objects[(index, subindex)] = value


GENERIC = {
    (0x1000, 0): 0x0002_0192, (0x1018, 1): 0xFB, (0x6502, 0): 0x0000_0200, (0x1005, 0): 0x80,
    (0x1006, 0): 0, (0x60C2, 1): 1, (0x60C2, 2): -3, (0x1016, 0): 1, (0x1017, 0): 0,
    (0x1400, 5): 0, (0x6007, 0): 1, (0x6076, 0): 10900, (0x6075, 0): 5000,
    (0x6077, 0): 0, (0x6078, 0): 0, (0x1001, 0): 0,
}  # fmt: skip


def test_discover_reads_what_exists() -> None:
    found = discover(FakeSdo(GENERIC))
    assert found.profile == 402 and found.supports_cst
    assert found.identity.vendor_id == 0xFB and found.identity.product_code is None
    assert found.interpolation == (1, -3) and found.cycle_period_us == 0
    assert found.heartbeat_consumers == 1 and not found.node_guarding and found.rpdo_deadline
    assert found.rated == RatedValues(5000, 10900, None, None)
    assert mode_names(0x0000_03AD) == "pp, pv, tq, hm, csp, csv, cst"


def test_a_drive_without_cst_or_not_cia402_is_refused() -> None:
    with pytest.raises(AmplifierConfigError, match=r"node 5: the drive does not support cyclic synchronous "
                       r"torque: supported drive modes 0x6502 = 0x00000085 \(pp, pv, csp\)"):
        check_drive(discover(FakeSdo({**GENERIC, (0x6502, 0): 0x85})), 5)
    with pytest.raises(AmplifierConfigError, match="is profile 401, not a CiA 402 drive"):
        check_drive(discover(FakeSdo({**GENERIC, (0x1000, 0): 0x0001_0191})), 5)


def test_sync_cob_id_is_written_only_if_it_differs() -> None:
    sdo = FakeSdo(GENERIC)
    configure_sync_cob_id(sdo, discover(sdo))
    assert sdo.writes == []
    sdo = FakeSdo({**GENERIC, (0x1005, 0): 0x8000_0081})
    configure_sync_cob_id(sdo, discover(sdo))
    assert sdo.writes == [(0x1005, 0, 0x8000_0080)]  # bit 31 kept


def test_cob_ids_toggle_bit_31_only_and_the_drives_identifier_is_used() -> None:
    sdo = FakeSdo({(0x1400, 1): 0x4000_0211})  # no RTR, a non-default identifier
    cob = configure_pdo(sdo, PdoSetup(0x1400, 0x1600, 1, (0x6040_0010, 0x6071_0010), 20))
    assert cob == 0x211
    assert sdo.writes == [
        (0x1400, 1, 0xC000_0211), (0x1400, 2, 1), (0x1400, 5, 20), (0x1600, 0, 0),
        (0x1600, 1, 0x6040_0010), (0x1600, 2, 0x6071_0010), (0x1600, 0, 2), (0x1400, 1, 0x4000_0211),
    ]  # fmt: skip
    with pytest.raises(AmplifierConfigError, match="29-bit COB-ID"):
        configure_pdo(FakeSdo({(0x1800, 1): 0x2000_0181}), PdoSetup(0x1800, 0x1A00, 10, (0x6041_0010,)))


def test_interpolation_period_pairs() -> None:
    assert interpolation_period(1000) == [(1, -3), (10, -4), (100, -5)]
    assert interpolation_period(500) == [(5, -4), (50, -5)]
    assert interpolation_period(250) == [(25, -5), (250, -6)]


def test_cycle_goes_where_the_drive_has_it_and_a_refusal_names_the_shortest() -> None:
    sdo = FakeSdo(GENERIC)
    assert configure_cycle(sdo, discover(sdo), 0.0005) == "0x1006 and 0x60C2 set to 500 µs"
    assert sdo.writes == [(0x1006, 0, 500), (0x60C2, 2, -4), (0x60C2, 1, 5)]
    # a drive that takes 0x60C2 index -3 only and no 0x1006 (EPOS4-like)
    objects = {k: v for k, v in GENERIC.items() if k != (0x1006, 0)}
    sdo = FakeSdo(objects, refuse={(0x60C2, 2): lambda v: v != -3, (0x60C2, 1): lambda v: v < 1})
    with pytest.raises(AmplifierConfigError, match=r"node 5: the drive refuses a cycle of 500 µs in 0x60C2 "
                       r".*the shortest it accepts is 1000 µs: set \[rig\] sample_rate_hz = 1000"):
        configure_cycle(sdo, discover(sdo), 0.0005)
    sdo = FakeSdo(GENERIC, refuse={(0x1006, 0): lambda v: True})
    with pytest.raises(AmplifierConfigError, match=r"refuses a cycle of 500 µs in 0x1006 .*try 1 ms"):
        configure_cycle(sdo, discover(sdo), 0.0005)


def test_supervision_heartbeat_else_node_guarding_else_refused() -> None:
    cfg = AmplifierConfig()
    sdo = FakeSdo(GENERIC)
    guarded, note = configure_supervision(sdo, discover(sdo), cfg)
    assert not guarded and (0x1016, 1, (0x7F << 16) | 200) in sdo.writes and (0x6007, 0, 1) in sdo.writes
    objects = {k: v for k, v in GENERIC.items() if k != (0x1016, 0)}
    sdo = FakeSdo({**objects, (0x100C, 0): 0, (0x100D, 0): 0})
    guarded, note = configure_supervision(sdo, discover(sdo), cfg)
    assert guarded and note.startswith("node guarding 50 ms x 4")
    assert (0x100C, 0, 50) in sdo.writes and (0x100D, 0, 4) in sdo.writes
    bare = {k: v for k, v in objects.items() if k != (0x1400, 5)}
    with pytest.raises(AmplifierConfigError, match="node 5: the drive cannot watch the master"):
        configure_supervision(FakeSdo(bare), discover(FakeSdo(bare)), cfg)


AXIS = DriveAxisConfig(3)


def test_scaling_rated_torque_with_the_cross_check() -> None:
    s = build_scaling(AXIS, RatedValues(5000, 10900, 2000, 2000), 0.02)
    assert s.gain_permille_per_A == pytest.approx(400.0) and s.limit_permille == 2000
    assert s.current_permille_per_unit == pytest.approx(1.0)
    with pytest.raises(AmplifierConfigError, match=r"node 3: rated torque 0x6076 = 7986 mNm but K_t·0x6075 = "
                       r"2.18 Nm/A x 5000 mA = 10900 mNm \(\+36.5 %, tolerance 2 %\).*1.365 times"):
        build_scaling(AXIS, RatedValues(5000, 7986, None, None), 0.02)
    only_torque = build_scaling(AXIS, RatedValues(None, 10900, None, None), 0.02)  # EPOS4-like: no 0x6075
    assert only_torque.current_permille_per_unit is None and only_torque.limit_permille == 32767
    with pytest.raises(AmplifierConfigError, match="needs the motor rated torque 0x6076"):
        build_scaling(AXIS, RatedValues(5000, None, None, None), 0.02)


def test_scaling_rated_current_and_vendor() -> None:
    by_current = DriveAxisConfig(3, torque_basis=TorqueBasis.RATED_CURRENT)
    s = build_scaling(by_current, RatedValues(5000, 7986, 1500, None), 0.02)
    # 1 A reference -> 2 A motor current -> 400 ‰ of 5 A; limit 1500 ‰ of 0x6075
    assert s.gain_permille_per_A == pytest.approx(400.0) and s.limit_permille == 1500
    assert s.torque_permille_per_unit == pytest.approx(2.18 * 5000 / 7986)
    vendor = DriveAxisConfig(3, torque_basis=TorqueBasis.VENDOR, vendor_A_per_unit=0.01)
    v = build_scaling(vendor, RatedValues(5000, 10900, 2000, None), 0.02)
    assert v.gain_permille_per_A == pytest.approx(200.0)  # 2 A / 0.01 A per unit
    assert v.current_permille_per_unit == pytest.approx(2.0) and v.limit_permille == 1000
    with pytest.raises(AmplifierConfigError, match="needs vendor_A_per_unit > 0"):
        DriveAxisConfig(3, torque_basis=TorqueBasis.VENDOR)


def test_abort_texts_and_hints() -> None:
    assert abort_text(0x06010002) == "0x06010002 attempt to write a read-only object"
    assert abort_text(0x12345678) == "0x12345678 vendor-specific abort code"
    assert "bit 30" in abort_hint(0x1400, 1, 0x06090030, 0x8000_0201)
    assert "fixed" in abort_hint(0x1005, 0, 0x06010002, 0x80)
    assert "pre-operational" in abort_hint(0x1600, 1, 0x08000022, 0)


def test_pdo_ids_that_two_drives_share_or_another_service_uses_are_refused() -> None:
    """Node 2's RPDO1 COB-ID stored under node id 1 (0x201): both would act on azimuth's command."""
    check_pdo_ids(((1, 0x201, 0x181), (2, 0x202, 0x182)), 0x7F)  # the predefined set
    check_pdo_ids(((1, 0x211, 0x191), (2, 0x212, 0x192)), 0x7F)  # the drives' own, distinct
    with pytest.raises(AmplifierConfigError) as info:
        check_pdo_ids(((1, 0x201, 0x181), (2, 0x201, 0x182)), 0x7F)
    assert str(info.value) == (
        "node 2: RPDO1 COB-ID 0x1400:1 = 0x201 is also node 1's RPDO1 (0x1400:1) (a COB-ID stored "
        "under an earlier node id?): one frame would be taken for another; set 0x1400:1 of node 2 "
        "to 0x202 (0x200 + node id) with the drive's tool and store it (0x1010), or restore its "
        "defaults (0x1011)"
    )
    cases = {
        ((1, 0x201, 0x181), (2, 0x202, 0x181)): "node 2: TPDO1 COB-ID 0x1800:1 = 0x181 is also node 1's TPDO1",
        ((1, 0x201, 0x201), (2, 0x202, 0x182)): "node 1: TPDO1 COB-ID 0x1800:1 = 0x201 is also node 1's RPDO1",
        ((1, 0x201, 0x181), (2, 0x181, 0x182)): "node 2: RPDO1 COB-ID 0x1400:1 = 0x181 is also node 1's TPDO1",
        ((1, 0x080, 0x181), (2, 0x202, 0x182)): "node 1: RPDO1 .* = 0x080 is also SYNC",
        ((1, 0x201, 0x082), (2, 0x202, 0x182)): "node 1: TPDO1 .* = 0x082 is also node 2's EMCY",
        ((1, 0x201, 0x181), (2, 0x581, 0x182)): "node 2: RPDO1 .* = 0x581 is also node 1's SDO answers",
        ((1, 0x602, 0x181), (2, 0x202, 0x182)): "node 1: RPDO1 .* = 0x602 is also node 2's SDO requests",
        ((1, 0x201, 0x702), (2, 0x202, 0x182)): "node 1: TPDO1 .* = 0x702 is also node 2's heartbeat",
        ((1, 0x201, 0x181), (2, 0x77F, 0x182)): "node 2: RPDO1 .* = 0x77F is also the master's heartbeat",
        ((1, 0x000, 0x181), (2, 0x202, 0x182)): "node 1: RPDO1 .* = 0x000 is also NMT",
    }
    for pdos, message in cases.items():
        with pytest.raises(AmplifierConfigError, match=message):
            check_pdo_ids(pdos, 0x7F)


def test_a_drive_limit_below_the_rigs_current_limit_is_refused() -> None:
    """0x6073 = 1000 ‰ of 5 A: 5 A of motor current, i_ref 2.5 A at K_a = 2 (400 units per A on
    the rated-torque basis, 0x6076 = K_t·0x6075); the rig's 4 A would ask for 8 A."""
    axis = DriveAxisConfig(1)
    rated = RatedValues(5000, 10900, 1000, None)
    s = build_scaling(axis, rated, 0.02)
    assert (s.gain_permille_per_A, s.limit_permille) == (pytest.approx(400.0), 1000)
    check_current_limit(axis, rated, s, 2.5)  # exactly what the drive makes
    with pytest.raises(AmplifierConfigError) as info:
        check_current_limit(axis, rated, s, 4.0)
    assert str(info.value) == (
        "node 1: max current 0x6073 = 1000 ‰ allows 5 A of motor current (i_ref 2.5 A), but the "
        "rig's current_limit_A = 4 A asks for 8 A (K_a = 2); the drive would clip silently between "
        "the two: raise 0x6073 to at least 1600 ‰ or lower current_limit_A to 2.5 A"
    )
    by_torque = RatedValues(5000, 10900, 2000, 1500)  # 1500 units: i_ref 3.75 A
    with pytest.raises(AmplifierConfigError, match=r"^node 1: max torque 0x6072 = 1500 ‰ allows 7.5 A of "
                       r"motor current \(i_ref 3.75 A\), .* raise 0x6072 to at least 1600 ‰ or lower "
                       r"current_limit_A to 3.75 A$"):
        check_current_limit(axis, by_torque, build_scaling(axis, by_torque, 0.02), 4.0)
    # no motor data to name: the int16 range of 0x6071 (32767 units / 20000 per A = 1.638 A)
    vendor = DriveAxisConfig(1, torque_basis=TorqueBasis.VENDOR, vendor_A_per_unit=0.0001)
    with pytest.raises(AmplifierConfigError, match=r"^node 1: the target torque 0x6071 \(at most 32767 units "
                       r"on the 'vendor' basis\) allows 3.28 A .* lower current_limit_A to 1.638 A$"):
        check_current_limit(vendor, RatedValues(), build_scaling(vendor, RatedValues(), 0.02), 4.0)
    with pytest.raises(AmplifierConfigError, match=r"current_limit_A must be > 0 \(inf: no check\), got 0.0"):
        AmplifierConfig(current_limit_A=0.0)


def test_the_current_is_unverified_only_on_the_rated_torque_basis_without_0x6075() -> None:
    from drivers.cia402.scaling import unverified_current

    axis = DriveAxisConfig(1)
    assert unverified_current(axis, RatedValues(None, 10900, None, None)) == (
        "WARNING: current unverified: on the rated-torque basis without the motor rated current "
        "0x6075 the drive turns torque into current with its own torque constant and computes its "
        "torque actual 0x6077 with the same constant, so nothing it reports can show a wrong one: "
        "check the drive's motor data (torque constant) against the rig file's K_t = 2.18 Nm/A "
        "with the drive's tool, or measure the motor current"
    )
    assert unverified_current(axis, RatedValues(5000, 10900, None, None)) == ""  # 0x6076 vs K_t·0x6075
    by_current = DriveAxisConfig(1, torque_basis=TorqueBasis.RATED_CURRENT)
    assert unverified_current(by_current, RatedValues(None, 10900, None, None)) == ""
