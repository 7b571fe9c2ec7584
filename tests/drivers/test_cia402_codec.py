"""Exact-byte tests of the CiA 402 codec (docs/wire-contract.md)."""

from __future__ import annotations

import math

import canopen
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.cia402 import codec, eds_path
from drivers.cia402.codec import (
    Controlword,
    DriveState,
    TorqueScaling,
    current_to_target_torque,
    decode_emcy,
    decode_rpdo1,
    decode_state,
    decode_tpdo1,
    emcy_text,
    encode_emcy,
    encode_rpdo1,
    encode_tpdo1,
    target_torque_to_current,
)
from drivers.errors import AmplifierCommandError, AmplifierConfigError, FrameError

# The emulated drive's defaults and the paper's K_a = 2 A/A, K_t = 2.18 Nm/A.
DEFAULT = TorqueScaling.from_drive(
    K_a=2.0,
    K_t=2.18,
    rated_current_mA=5000,
    rated_torque_mNm=10900,
    max_current_permille=2000,
    max_torque_permille=2000,
)


def test_default_scaling_figures() -> None:
    # 1 A reference -> 2 A motor current -> 4.36 Nm -> 400 per-thousand of 10.9 Nm
    assert DEFAULT.gain_permille_per_A == pytest.approx(400.0)
    # both limits give 2000: 2000 ‰ max torque; 10 A max current * 2.18 = 21.8 Nm
    assert DEFAULT.limit_permille == 2000
    assert DEFAULT.max_current_A == pytest.approx(5.0)


@pytest.mark.parametrize(
    ("current_A", "expected", "clamped", "frame"),
    [
        (0.0, 0, False, b"\x0f\x00\x00\x00"),
        (1.0, 400, False, b"\x0f\x00\x90\x01"),
        (-0.5, -200, False, b"\x0f\x00\x38\xff"),
        (0.00125, 1, False, b"\x0f\x00\x01\x00"),  # 0.5 ‰: half away from zero
        (-0.00125, -1, False, b"\x0f\x00\xff\xff"),
        (0.001, 0, False, b"\x0f\x00\x00\x00"),  # 0.4 ‰ rounds to 0
        (0.00375, 2, False, b"\x0f\x00\x02\x00"),  # 1.5 ‰ -> 2 (banker's would give 2 too)
        (0.00625, 3, False, b"\x0f\x00\x03\x00"),  # 2.5 ‰ -> 3 (banker's would give 2)
        (5.0, 2000, False, b"\x0f\x00\xd0\x07"),  # exactly at the limit: not clamped
        (5.1, 2000, True, b"\x0f\x00\xd0\x07"),
        (-7.0, -2000, True, b"\x0f\x00\x30\xf8"),
        (math.inf, 2000, True, b"\x0f\x00\xd0\x07"),
        (-math.inf, -2000, True, b"\x0f\x00\x30\xf8"),
    ],
)
def test_rpdo_bytes_for_currents(
    current_A: float, expected: int, clamped: bool, frame: bytes
) -> None:
    torque, was_clamped = current_to_target_torque(current_A, DEFAULT)
    assert (torque, was_clamped) == (expected, clamped)
    assert encode_rpdo1(Controlword.ENABLE_OPERATION, torque) == frame
    buf = bytearray(4)
    codec.pack_rpdo1_into(buf, Controlword.ENABLE_OPERATION, torque)
    assert bytes(buf) == frame
    assert decode_rpdo1(frame) == (0x0F, expected)


def test_limit_from_current_and_int16() -> None:
    by_current = TorqueScaling.from_drive(
        K_a=2.0, K_t=2.18, rated_current_mA=5000, rated_torque_mNm=10900,
        max_current_permille=1500, max_torque_permille=3000,
    )
    # 7.5 A motor current * 2.18 Nm/A = 16.35 Nm = 1500 ‰
    assert by_current.limit_permille == 1500
    huge = TorqueScaling.from_drive(
        K_a=2.0, K_t=2.18, rated_current_mA=5000, rated_torque_mNm=10,
        max_current_permille=60000, max_torque_permille=65535,
    )
    assert huge.limit_permille == 32767
    assert current_to_target_torque(1e9, huge) == (32767, True)
    assert current_to_target_torque(-1e9, huge) == (-32767, True)
    assert encode_rpdo1(0x0F, -32767) == b"\x0f\x00\x01\x80"


def test_nan_current_is_refused() -> None:
    with pytest.raises(AmplifierCommandError, match="not a number"):
        current_to_target_torque(math.nan, DEFAULT)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"K_a": 0.0}, {"K_t": -1.0}, {"rated_current_mA": 0}, {"rated_torque_mNm": 0},
        {"max_current_permille": -1},
    ],
)
def test_bad_scaling_inputs(kwargs: dict[str, float]) -> None:
    args: dict[str, float] = {
        "K_a": 2.0, "K_t": 2.18, "rated_current_mA": 5000, "rated_torque_mNm": 10900,
        "max_current_permille": 2000, "max_torque_permille": 2000,
    }
    args.update(kwargs)
    with pytest.raises(AmplifierConfigError):
        TorqueScaling.from_drive(**args)  # type: ignore[arg-type]


@given(st.floats(min_value=-4.99, max_value=4.99))
def test_inverse_scaling_within_half_a_step(current_A: float) -> None:
    torque, clamped = current_to_target_torque(current_A, DEFAULT)
    assert not clamped
    back = target_torque_to_current(torque, DEFAULT)
    assert abs(back - current_A) <= 0.5 / DEFAULT.gain_permille_per_A + 1e-12
    assert current_to_target_torque(-current_A, DEFAULT)[0] == -torque  # symmetric


def test_tpdo_bytes() -> None:
    frame = encode_tpdo1(0x0627, 400, -800)
    assert frame == b"\x27\x06\x90\x01\xe0\xfc"
    tpdo = decode_tpdo1(frame)
    assert tpdo == (0x0627, 400, -800)
    assert decode_state(tpdo.statusword) is DriveState.OPERATION_ENABLED
    with pytest.raises(FrameError, match="6 bytes"):
        decode_tpdo1(frame[:5])


def test_emcy_bytes_and_text() -> None:
    frame = encode_emcy(0x2310, 0x03, b"\x01\x02")
    assert frame == b"\x10\x23\x03\x01\x02\x00\x00\x00"
    emcy = decode_emcy(frame)
    assert (emcy.error_code, emcy.error_register, emcy.vendor) == (
        0x2310, 0x03, b"\x01\x02\x00\x00\x00",
    )
    assert emcy.text == "0x2310 continuous over-current"
    assert not emcy.is_reset
    assert decode_emcy(bytes(8)).is_reset
    with pytest.raises(FrameError, match="8 bytes"):
        decode_emcy(frame[:7])


@pytest.mark.parametrize(
    ("code", "text"),
    [
        (0x0000, "0x0000 error reset or no error"),
        (0x1000, "0x1000 generic error"),
        (0x3210, "0x3210 DC link over-voltage"),
        (0x3220, "0x3220 DC link under-voltage"),
        (0x4310, "0x4310 excess drive temperature"),
        (0x7500, "0x7500 communication"),
        (0x8110, "0x8110 CAN overrun (objects lost)"),
        (0x8130, "0x8130 life guard error or heartbeat error"),
        (0x8611, "0x8611 following error"),
        (0xFF00, "0xFF00 device specific"),
        (0xFF42, "0xFF42 manufacturer specific"),
        (0x2311, "0x2311 current, device output side"),  # falls back to the class
        (0x4ABC, "0x4ABC temperature"),
    ],
)
def test_emcy_table(code: int, text: str) -> None:
    assert emcy_text(code) == text


# every statusword pattern of the CiA 402 table, with unrelated bits set or not
@pytest.mark.parametrize(
    ("statusword", "state"),
    [
        (0x0000, DriveState.NOT_READY_TO_SWITCH_ON),
        (0x0020, DriveState.NOT_READY_TO_SWITCH_ON),
        (0x0040, DriveState.SWITCH_ON_DISABLED),
        (0x0260, DriveState.SWITCH_ON_DISABLED),
        (0x0021, DriveState.READY_TO_SWITCH_ON),
        (0x0231, DriveState.READY_TO_SWITCH_ON),
        (0x0023, DriveState.SWITCHED_ON),
        (0x0027, DriveState.OPERATION_ENABLED),
        (0x1637, DriveState.OPERATION_ENABLED),
        (0x0007, DriveState.QUICK_STOP_ACTIVE),
        (0x000F, DriveState.FAULT_REACTION_ACTIVE),
        (0x002F, DriveState.FAULT_REACTION_ACTIVE),
        (0x0008, DriveState.FAULT),
        (0x0028, DriveState.FAULT),
        (0x0001, DriveState.UNKNOWN),
        (0x0041, DriveState.UNKNOWN),
    ],
)
def test_state_decoding(statusword: int, state: DriveState) -> None:
    assert decode_state(statusword) is state


def test_statusword_of_state_round_trips() -> None:
    for state, sw in codec.STATUSWORD_OF_STATE.items():
        assert decode_state(sw) is state
    assert len(codec.STATUSWORD_OF_STATE) == len(DriveState) - 1  # all but UNKNOWN


def test_controlword_values() -> None:
    assert [int(c) for c in Controlword] == [0x00, 0x02, 0x06, 0x07, 0x0F, 0x80]


def test_eds_loads_on_both_sides() -> None:
    local = canopen.LocalNode(3, str(eds_path()))
    assert local.sdo[0x1400][1].raw == 0x203
    assert local.sdo[0x1800][1].raw == 0x183
    assert local.sdo[0x1800][2].raw == 10
    assert local.sdo[0x1400][2].raw == 1
    assert [local.sdo[0x1600][i].raw for i in (1, 2)] == [0x60400010, 0x60710010]
    assert [local.sdo[0x1A00][i].raw for i in (1, 2, 3)] == [0x60410010, 0x60770010, 0x60780010]
    assert (local.sdo[0x6075].raw, local.sdo[0x6076].raw) == (5000, 10900)
    assert (local.sdo[0x6073].raw, local.sdo[0x6072].raw) == (2000, 2000)
    remote = canopen.RemoteNode(1, str(eds_path()))
    od = remote.object_dictionary
    for index in (0x1000, 0x1001, 0x1005, 0x1006, 0x1016, 0x1017, 0x1018, 0x6040, 0x6041,
                  0x6060, 0x6061, 0x6071, 0x6072, 0x6073, 0x6075, 0x6076, 0x6077, 0x6078):
        assert index in od
    assert od[0x6071].data_type == canopen.objectdictionary.INTEGER16
