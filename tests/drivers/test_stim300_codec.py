"""Exact-byte tests of the STIM300 CRC and datagram codecs."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.errors import CrcError, FrameError
from drivers.stim300 import (
    DATAGRAM_FORMATS,
    RATE_RAW_MAX,
    RATE_RAW_MIN,
    GyroStatus,
    RateDatagram,
    crc32,
    crc32_mpeg2,
    crc32_mpeg2_table,
    decode_datagram,
    decode_rate_datagram,
    encode_datagram,
    encode_rate_datagram,
    encode_rate_datagram_deg_s,
    rate_raw_from_deg_s,
    rate_raw_from_rad_s,
)


def crc_bitwise(data: bytes) -> int:
    """Independent reference: CRC-32/MPEG-2 one input bit at a time."""
    reg = 0xFFFFFFFF
    for byte in data:
        for i in range(7, -1, -1):
            feedback = ((reg >> 31) & 1) ^ ((byte >> i) & 1)
            reg = (reg << 1) & 0xFFFFFFFF
            if feedback:
                reg ^= 0x04C11DB7
    return reg


# --- CRC ---------------------------------------------------------------------
def test_check_value_of_the_catalogue() -> None:
    assert crc_bitwise(b"123456789") == 0x0376E6E7
    assert crc32_mpeg2(b"123456789") == 0x0376E6E7
    assert crc32_mpeg2_table(b"123456789") == 0x0376E6E7


def test_crc_of_empty_input_is_the_initial_value() -> None:
    assert crc32_mpeg2(b"") == 0xFFFFFFFF
    assert crc32_mpeg2_table(b"") == 0xFFFFFFFF


@given(st.binary(max_size=80))
def test_fast_and_table_crc_agree_with_bitwise_reference(data: bytes) -> None:
    expected = crc_bitwise(data)
    assert crc32_mpeg2(data) == expected
    assert crc32_mpeg2_table(data) == expected
    assert crc32_mpeg2(bytearray(data)) == expected


@given(st.binary(max_size=70))
def test_datagram_crc_pads_inside_to_a_multiple_of_four(data: bytes) -> None:
    padded = data + b"\x00" * ((4 - len(data) % 4) % 4)
    assert len(padded) % 4 == 0
    assert crc32(data) == crc_bitwise(padded)


def test_datagram_crc_pads_fourteen_bytes_with_two() -> None:
    body = bytes(range(14))
    assert crc32(body) == crc_bitwise(body + b"\x00\x00")
    assert crc32(body) != crc_bitwise(body)


# --- 0x90 exact bytes ----------------------------------------------------------
# X = +1 deg/s (raw 16384 = 0x004000), Y = -1 raw count (0xFFFFFF),
# Z = -400 deg/s (raw -6553600 = 0x9C0000), status 0, counter 42, latency 500 µs.
BODY = bytes(
    [0x90, 0x00, 0x40, 0x00, 0xFF, 0xFF, 0xFF, 0x9C, 0x00, 0x00, 0x00, 0x2A, 0x01, 0xF4]
)
CRC = 0x66C7BECE  # crc_bitwise(BODY + b"\x00\x00"), checked below
DATAGRAM = BODY + bytes([0x66, 0xC7, 0xBE, 0xCE])


def test_exact_bytes_of_a_rate_datagram() -> None:
    assert crc_bitwise(BODY + b"\x00\x00") == CRC
    assert crc32(BODY) == CRC
    encoded = encode_rate_datagram((16384, -1, -6553600), status=0, counter=42, latency_us=500)
    assert encoded == DATAGRAM
    assert len(encoded) == 18
    assert encode_rate_datagram_deg_s((1.0, -1 / 16384, -400.0), counter=42, latency_us=500) == (
        DATAGRAM
    )


def test_decode_of_the_exact_bytes() -> None:
    dg = decode_rate_datagram(DATAGRAM)
    assert dg == RateDatagram(0x90, 16384, -1, -6553600, 0, 42, 500)
    assert dg.rates_deg_s == (1.0, -1 / 16384, -400.0)
    assert dg.rates_rad_s[2] == pytest.approx(math.radians(-400.0), rel=1e-15)
    assert decode_datagram(DATAGRAM) == dg


def test_crlf_termination() -> None:
    encoded = encode_rate_datagram((16384, -1, -6553600), counter=42, latency_us=500, crlf=True)
    assert encoded == DATAGRAM + b"\r\n"
    assert decode_rate_datagram(encoded) == decode_rate_datagram(DATAGRAM)
    with pytest.raises(FrameError, match="20 ending in CR LF"):
        decode_rate_datagram(DATAGRAM + b"\n\r")


@pytest.mark.parametrize("bit", range(18 * 8))
def test_every_single_bit_flip_is_rejected(bit: int) -> None:
    corrupt = bytearray(DATAGRAM)
    corrupt[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(FrameError):  # CrcError, or wrong identifier for byte 0
        decode_rate_datagram(bytes(corrupt))
    if bit >= 8:
        with pytest.raises(CrcError, match="CRC 0x"):
            decode_rate_datagram(bytes(corrupt))


def test_decode_rejects_wrong_length_and_identifier() -> None:
    with pytest.raises(FrameError, match="17 bytes received, 18 expected"):
        decode_rate_datagram(DATAGRAM[:17])
    with pytest.raises(FrameError, match="identifier 0x91 received, 0x90 expected"):
        decode_rate_datagram(b"\x91" + DATAGRAM[1:])
    with pytest.raises(FrameError, match="0 bytes"):
        decode_datagram(b"")
    with pytest.raises(FrameError, match="0x42 is not recognized"):
        decode_datagram(b"\x42" + DATAGRAM[1:])


def test_crc_error_is_a_frame_error_and_a_value_error() -> None:
    corrupt = DATAGRAM[:17] + bytes([DATAGRAM[17] ^ 0x01])
    with pytest.raises(CrcError) as info:
        decode_rate_datagram(corrupt)
    assert isinstance(info.value, FrameError)
    assert isinstance(info.value, ValueError)
    assert "0x66C7BECF received" in str(info.value)
    assert "0x66C7BECE expected" in str(info.value)


# --- ranges and round trips ------------------------------------------------------
@pytest.mark.parametrize(
    "raw", [RATE_RAW_MIN, RATE_RAW_MIN + 1, -1, 0, 1, RATE_RAW_MAX - 1, RATE_RAW_MAX]
)
def test_round_trip_at_the_24_bit_limits(raw: int) -> None:
    for rates in [(raw, 0, 0), (0, raw, 0), (0, 0, raw), (raw, raw, raw)]:
        dg = decode_rate_datagram(
            encode_rate_datagram(rates, status=0xFF, counter=255, latency_us=0xFFFF)
        )
        assert (dg.rate_x_raw, dg.rate_y_raw, dg.rate_z_raw) == rates
        assert (dg.status, dg.counter, dg.latency_us) == (0xFF, 255, 0xFFFF)


def test_24_bit_limits_on_the_wire() -> None:
    assert encode_rate_datagram((RATE_RAW_MAX, RATE_RAW_MIN, -1))[1:10] == bytes.fromhex(
        "7FFFFF800000FFFFFF"
    )


@given(
    st.tuples(*[st.floats(min_value=-400.0, max_value=400.0, allow_nan=False)] * 3),
    st.integers(0, 255),
    st.integers(0, 255),
    st.integers(0, 0xFFFF),
    st.booleans(),
)
def test_round_trip_across_400_deg_s(
    rates: tuple[float, float, float], status: int, counter: int, latency: int, crlf: bool
) -> None:
    wire = encode_rate_datagram_deg_s(
        rates, status=status, counter=counter, latency_us=latency, crlf=crlf
    )
    dg = decode_rate_datagram(wire)
    for got, want in zip(dg.rates_deg_s, rates, strict=True):
        assert abs(got - want) <= 0.5 / 16384
    assert (dg.status, dg.counter, dg.latency_us) == (status, counter, latency)


@given(st.tuples(*[st.integers(RATE_RAW_MIN, RATE_RAW_MAX)] * 3))
def test_raw_round_trip_is_exact(rates: tuple[int, int, int]) -> None:
    dg = decode_rate_datagram(encode_rate_datagram(rates))
    assert (dg.rate_x_raw, dg.rate_y_raw, dg.rate_z_raw) == rates


def test_out_of_range_values_raise_naming_the_value() -> None:
    with pytest.raises(FrameError, match="raw rate Y = 8388608 out of range"):
        encode_rate_datagram((0, RATE_RAW_MAX + 1, 0))
    with pytest.raises(FrameError, match="raw rate Z = -8388609 out of range"):
        encode_rate_datagram((0, 0, RATE_RAW_MIN - 1))
    with pytest.raises(FrameError, match="status = 256"):
        encode_rate_datagram((0, 0, 0), status=256)
    with pytest.raises(FrameError, match="counter = -1"):
        encode_rate_datagram((0, 0, 0), counter=-1)
    with pytest.raises(FrameError, match="latency_us = 65536"):
        encode_rate_datagram((0, 0, 0), latency_us=65536)
    with pytest.raises(FrameError, match=r"rate 512\.0 deg/s out of range"):
        rate_raw_from_deg_s(512.0)
    with pytest.raises(FrameError, match="finite"):
        rate_raw_from_deg_s(math.nan)
    with pytest.raises(FrameError, match="an integer expected"):
        encode_rate_datagram((0.5, 0, 0))  # type: ignore[arg-type]


def test_quantization_helpers() -> None:
    assert rate_raw_from_deg_s(400.0) == 400 * 16384
    assert rate_raw_from_deg_s(-400.0) == -400 * 16384
    assert rate_raw_from_deg_s(RATE_RAW_MAX / 16384) == RATE_RAW_MAX
    assert rate_raw_from_deg_s(RATE_RAW_MIN / 16384) == RATE_RAW_MIN
    assert rate_raw_from_rad_s(math.radians(90.0)) == 90 * 16384


# --- the family's other datagrams -----------------------------------------------
# Lengths from the datasheet's block structure: identifier, 10 bytes per inertial
# sensor (3 x 24 bit + status), 7 per sensor with temperature (3 x 16 bit + status),
# 4 for aux (24 bit + status), counter, latency, CRC.
EXPECTED_LENGTHS = {
    0x90: 18, 0x91: 28, 0x92: 28, 0x93: 38,
    0x94: 25, 0xA5: 42, 0xA6: 42, 0xA7: 59,
    0x98: 22, 0x99: 32, 0x9A: 32, 0x9B: 42,
    0x9C: 29, 0xAD: 46, 0xAE: 46, 0xAF: 63,
}  # fmt: skip


def test_recognized_identifiers_and_lengths() -> None:
    assert {i: f.length for i, f in DATAGRAM_FORMATS.items()} == EXPECTED_LENGTHS
    assert DATAGRAM_FORMATS[0x90].pad_length == 2
    assert DATAGRAM_FORMATS[0x91].pad_length == 0
    assert DATAGRAM_FORMATS[0xA7].pad_length == 1
    assert DATAGRAM_FORMATS[0x94].pad_length == 3


@pytest.mark.parametrize("ident", sorted(EXPECTED_LENGTHS))
def test_other_datagrams_round_trip_their_gyro_part(ident: int) -> None:
    fmt = DATAGRAM_FORMATS[ident]
    middle = bytes((7 * i + 1) & 0xFF for i in range(fmt.middle_length))
    wire = encode_datagram(
        ident, (-5, 6, RATE_RAW_MAX), status=0x81, counter=7, latency_us=1234, middle=middle
    )
    assert len(wire) == EXPECTED_LENGTHS[ident]
    assert wire[-4:] == crc_bitwise(wire[:-4] + b"\x00" * fmt.pad_length).to_bytes(4, "big")
    assert wire[11 : 11 + fmt.middle_length] == middle
    assert decode_datagram(wire) == RateDatagram(ident, -5, 6, RATE_RAW_MAX, 0x81, 7, 1234)
    assert decode_datagram(wire + b"\r\n") == decode_datagram(wire)
    corrupt = bytearray(wire)
    corrupt[len(wire) // 2] ^= 0x10
    with pytest.raises(CrcError):
        decode_datagram(bytes(corrupt))


def test_encode_datagram_checks_its_inputs() -> None:
    with pytest.raises(FrameError, match="0x95 is not recognized"):
        encode_datagram(0x95, (0, 0, 0))
    with pytest.raises(FrameError, match="middle block of 3 bytes, 10 expected"):
        encode_datagram(0x91, (0, 0, 0), middle=b"abc")


def test_encode_datagram_0x90_equals_the_rate_encoder() -> None:
    assert encode_datagram(0x90, (16384, -1, -6553600), counter=42, latency_us=500) == DATAGRAM


def test_status_flags() -> None:
    status = decode_rate_datagram(encode_rate_datagram((0, 0, 0), status=0x91)).status
    flags = GyroStatus(status)
    assert GyroStatus.SYSTEM_INTEGRITY in flags
    assert GyroStatus.OVERLOAD in flags
    assert GyroStatus.X_CHANNEL in flags
    assert GyroStatus.STARTUP not in flags
