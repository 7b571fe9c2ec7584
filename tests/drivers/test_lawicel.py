"""drivers.cia402.lawicel, the one LAWICEL codec: exact lines, and python-can's slcan interface as the peer.

python-can's ``slcanBus`` is an independent implementation of both directions:
its ``send`` encodes (captured without a port), and its ``recv`` on a pyserial
``loop://`` port decodes what is written to the port.
"""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest
from can.interfaces.slcan import slcanBus
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.cia402.lawicel import Frame, LawicelError, decode, encode, encode_message, identifier
from tests.drivers.python_can_peer import python_can_slcan


@pytest.fixture(scope="module")
def peer() -> Iterator[slcanBus]:
    bus = slcanBus("loop://", bitrate=1_000_000)
    while bus.recv(0.05) is not None:
        pass  # its own opening commands, looped back
    yield bus
    bus.shutdown()


def python_can_decoding(peer: slcanBus, line: bytes) -> can.Message:
    peer.serialPortOrig.write(line)
    msg = peer.recv(1.0)
    assert msg is not None, line
    return msg


def test_the_commands_of_the_cycle_are_the_documented_lines() -> None:
    assert encode(0x201, bytes.fromhex("0F002C01")) == b"t20140F002C01\r"  # RPDO1 of node 1
    assert encode(0x080) == b"t0800\r"  # SYNC
    assert encode(0x77F, b"\x05") == b"t77F105\r"  # master heartbeat, operational
    assert encode(0x702, remote=True, dlc=1) == b"r7021\r"  # node guarding request
    assert encode(0x1ABCDE01, b"\x01\x02\x03", extended=True) == b"T1ABCDE013010203\r"
    assert encode(0x123, remote=True, dlc=2, extended=True) == b"R000001232\r"


def test_lines_decode_to_their_frames_and_a_time_stamp_is_ignored() -> None:
    assert decode(b"t18163712F401D200") == Frame(0x181, False, False, 6, bytes.fromhex("3712F401D200"))
    assert decode(b"t18163712F401D2001A2B") == Frame(0x181, False, False, 6, bytes.fromhex("3712F401D200"))
    assert decode(b"r7021") == Frame(0x702, False, True, 1, b"")
    assert decode(b"T1ABCDE013010203") == Frame(0x1ABCDE01, True, False, 3, b"\x01\x02\x03")
    assert decode(b"t0800") == Frame(0x080, False, False, 0, b"")
    assert identifier(b"t18163712F401D200") == 0x181 and identifier(b"T1ABCDE013010203") == 0x1ABCDE01


@pytest.mark.parametrize(
    ("line", "says"),
    [
        (b"z", "not a frame command"),
        (b"", "not a frame command"),
        (b"tXYZ0", "no identifier"),
        (b"t12", "identifier of 3 hex digits"),
        (b"t1819", "length 0..8"),
        (b"t181", "length 0..8"),
        (b"t1812zzzz", "not hex"),
        (b"t1812000", "3 data digits for length 2"),
        (b"r70210", "a remote frame carries no data"),
    ],
)
def test_a_malformed_line_is_an_error_that_says_what_is_wrong(line: bytes, says: str) -> None:
    with pytest.raises(LawicelError, match=says):
        decode(line)


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"can_id": 0x800}, "out of range for a 11-bit"),
        ({"can_id": 0x20000000, "extended": True}, "out of range for a 29-bit"),
        ({"can_id": 0x100, "data": bytes(9)}, "0..8"),
    ],
)
def test_a_frame_that_cannot_be_a_classic_frame_is_refused(kwargs: dict[str, object], says: str) -> None:
    with pytest.raises(LawicelError, match=says):
        encode(**kwargs)  # type: ignore[arg-type]


frames = st.one_of(
    st.builds(
        lambda i, d, x: can.Message(arbitration_id=i, data=d, is_extended_id=x),
        st.integers(0, 0x7FF), st.binary(max_size=8), st.just(False),
    ),
    st.builds(
        lambda i, d: can.Message(arbitration_id=i, data=d, is_extended_id=True),
        st.integers(0, 0x1FFFFFFF), st.binary(max_size=8),
    ),
    st.builds(
        lambda i, n, x: can.Message(arbitration_id=i, is_remote_frame=True, dlc=n, is_extended_id=x),
        st.integers(0, 0x7FF), st.integers(0, 8), st.booleans(),
    ),
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(frames)
def test_the_codec_and_python_cans_slcan_agree_both_ways(peer: slcanBus, msg: can.Message) -> None:
    line = encode_message(msg)
    assert line == python_can_slcan(msg)
    frame = decode(line[:-1])
    assert (frame.can_id, frame.extended, frame.remote, frame.dlc) == (
        msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc,
    )
    assert frame.data == (b"" if msg.is_remote_frame else bytes(msg.data))
    theirs = python_can_decoding(peer, line)
    assert (theirs.arbitration_id, theirs.is_extended_id, theirs.is_remote_frame, theirs.dlc) == (
        frame.can_id, frame.extended, frame.remote, frame.dlc,
    )
    assert bytes(theirs.data) == frame.data
