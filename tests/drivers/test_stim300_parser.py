"""The resynchronizing STIM300 stream parser: deterministic cases and properties."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from drivers.errors import FrameError
from drivers.stim300 import (
    DATAGRAM_FORMATS,
    RateDatagram,
    Stim300Parser,
    decode_datagram,
    encode_datagram,
    encode_rate_datagram,
)


def rate(counter: int, x: int = 0, y: int = 0, z: int = 0, status: int = 0) -> bytes:
    return encode_rate_datagram((x, y, z), status=status, counter=counter, latency_us=300)


def feed_all(parser: Stim300Parser, chunks: list[bytes]) -> list[tuple[RateDatagram, int]]:
    out = []
    for chunk in chunks:
        out += [(s.datagram, s.lost_before) for s in parser.feed(chunk)]
    return out


def assert_conservation(parser: Stim300Parser) -> None:
    s = parser.stats()
    assert s.bytes_received == (
        s.datagram_bytes + s.framing_bytes_dropped + s.crlf_bytes + s.pending_bytes
    )


# --- deterministic cases -----------------------------------------------------
def test_clean_stream_yields_every_sample_with_no_error() -> None:
    p = Stim300Parser()
    stream = b"".join(rate(c, x=c, y=-c, z=1000 * c) for c in range(10))
    got = feed_all(p, [stream])
    assert [d.counter for d, _ in got] == list(range(10))
    assert [(d.rate_x_raw, d.rate_y_raw, d.rate_z_raw) for d, _ in got][3] == (3, -3, 3000)
    assert all(lost == 0 for _, lost in got)
    s = p.stats()
    assert (s.samples, s.crc_errors, s.framing_bytes_dropped, s.pending_bytes) == (10, 0, 0, 0)


def test_one_datagram_per_feed() -> None:
    p = Stim300Parser()
    bad = bytearray(rate(2))
    bad[9] ^= 0x01
    chunks = [rate(0), b"\r\n", rate(1), bytes(bad), rate(3), rate(4)[:9], rate(4)[9:], rate(5)]
    got = feed_all(p, chunks)
    assert [(d.counter, lost) for d, lost in got] == [(0, 0), (1, 0), (3, 1), (4, 0), (5, 0)]
    s = p.stats()
    assert (s.crlf_bytes, s.crc_errors, s.framing_bytes_dropped, s.samples) == (2, 1, 18, 5)
    assert_conservation(p)


def test_byte_by_byte_feeding_yields_the_sample_on_its_last_byte() -> None:
    p = Stim300Parser()
    wire = rate(5, x=77)
    for i, byte in enumerate(wire):
        got = p.feed(bytes([byte]))
        assert (len(got) == 1) == (i == len(wire) - 1)
    assert got[0].datagram.rate_x_raw == 77


def test_resync_after_garbage_and_bit_flip() -> None:
    p = Stim300Parser()
    bad = bytearray(rate(1))
    bad[5] ^= 0x04
    stream = b"\x90\x01\x02" + rate(0) + bytes(bad) + rate(2) + b"\xff" * 7 + rate(3)
    got = feed_all(p, [stream])
    assert [(d.counter, lost) for d, lost in got] == [(0, 0), (2, 1), (3, 0)]
    s = p.stats()
    assert s.framing_bytes_dropped == 3 + 18 + 7
    assert s.crc_errors >= 2  # the stray 0x90 and the flipped datagram
    assert s.lost_samples == 1
    assert_conservation(p)


def test_counter_wraps_without_loss_and_gaps_across_the_wrap_are_counted() -> None:
    p = Stim300Parser()
    got = feed_all(p, [rate(c) for c in (253, 254, 255, 0, 1, 3, 255)])
    assert [lost for _, lost in got] == [0, 0, 0, 0, 0, 1, 251]
    assert p.lost_samples == 252


def test_status_and_latency_are_surfaced() -> None:
    p = Stim300Parser()
    (s,) = p.feed(encode_rate_datagram((1, 2, 3), status=0x48, counter=9, latency_us=1234))
    assert (s.datagram.status, s.datagram.latency_us) == (0x48, 1234)


def test_crlf_terminated_stream_in_any_split() -> None:
    stream = b"".join(rate(c) + b"\r\n" for c in range(6))
    for split in range(1, len(stream)):
        p = Stim300Parser()
        got = feed_all(p, [stream[:split], stream[split:]])
        assert [d.counter for d, _ in got] == list(range(6))
        assert p.framing_bytes_dropped == 0
        assert p.crlf_bytes == 12
        assert_conservation(p)


def test_crlf_not_after_a_datagram_is_dropped() -> None:
    p = Stim300Parser()
    feed_all(p, [b"\r\n" + rate(0)])
    assert (p.crlf_bytes, p.framing_bytes_dropped, p.samples) == (0, 2, 1)


def test_other_identifiers_are_recognized_and_skipped() -> None:
    p = Stim300Parser()
    stream = rate(0) + encode_datagram(0x93, (9, 9, 9), counter=1) + rate(2)
    got = feed_all(p, [stream])
    assert [d.counter for d, _ in got] == [0, 2]
    assert (p.other_datagrams, p.crc_errors, p.framing_bytes_dropped) == (1, 0, 0)
    assert p.stats().datagram_bytes == 18 + 38 + 18


def test_other_identifiers_can_be_samples() -> None:
    p = Stim300Parser(sample_identifiers=(0x90, 0x93))
    stream = rate(0) + encode_datagram(0x93, (9, 8, 7), counter=1) + rate(2)
    got = feed_all(p, [stream])
    assert [(d.identifier, d.counter, d.rate_y_raw) for d, _ in got] == [
        (0x90, 0, 0),
        (0x93, 1, 8),
        (0x90, 2, 0),
    ]


def test_unknown_sample_identifier_is_refused() -> None:
    with pytest.raises(FrameError, match="0x95"):
        Stim300Parser(sample_identifiers=(0x95,))


def test_a_stray_long_identifier_does_not_hold_a_sample_back() -> None:
    # 0xAF announces 63 bytes; in lockstep no more bytes come until the loop
    # answers, so the complete datagram after it must be returned now.
    p = Stim300Parser()
    got = feed_all(p, [b"\xaf" + rate(4)])
    assert [d.counter for d, _ in got] == [4]
    assert (p.truncated_datagrams, p.framing_bytes_dropped, p.pending_bytes) == (1, 1, 0)


def test_incomplete_candidate_waits_for_its_bytes() -> None:
    p = Stim300Parser()
    wire = encode_datagram(0xA7, (1, 2, 3), counter=1)
    assert p.feed(wire[:30]) == []
    assert p.pending_bytes == 30
    assert p.bytes_needed() == 59 - 30
    assert p.feed(wire[30:]) == []
    assert (p.other_datagrams, p.pending_bytes, p.framing_bytes_dropped) == (1, 0, 0)
    assert p.bytes_needed() == 18


def test_bytes_needed() -> None:
    p = Stim300Parser()
    assert p.bytes_needed() == 18
    p.feed(rate(0)[:5])
    assert p.bytes_needed() == 13


def test_clear_drops_buffer_and_forgets_counter() -> None:
    p = Stim300Parser()
    p.feed(rate(0) + rate(1)[:4])
    p.clear()
    assert p.pending_bytes == 0
    assert p.framing_bytes_dropped == 4
    (s,) = p.feed(rate(9))
    assert s.lost_before == 0
    assert_conservation(p)


def test_reset_counters() -> None:
    p = Stim300Parser()
    p.feed(b"\x00\x00" + rate(0))
    p.reset_counters()
    assert p.stats().framing_bytes_dropped == 0
    assert p.stats().samples == 0


# --- properties ------------------------------------------------------------------
@dataclass
class Stream:
    """A generated byte stream and what a correct parser must make of it."""

    data: bytes
    good: list[bytes]  # intact sample datagrams, in order
    good_counters: list[int]
    others: int  # intact datagrams of other identifiers
    other_bytes: int
    corrupt_bytes: int  # bytes of every non-intact segment
    detectable: list[int]  # starts of corrupt segments whose CRC check must fail
    valid_starts: set[int]  # starts of the intact datagrams
    boundaries: list[int]  # offsets where segments start


OTHER_IDS = sorted(i for i in DATAGRAM_FORMATS if i != 0x90)


@st.composite
def streams(draw: st.DrawFn) -> Stream:
    kinds = draw(
        st.lists(
            st.sampled_from(["good", "good", "good", "flip", "trunc", "insert", "delete",
                             "garbage", "other"]),
            max_size=25,
        )
    )  # fmt: skip
    counter = draw(st.integers(0, 255))
    data = bytearray()
    s = Stream(b"", [], [], 0, 0, 0, [], set(), [])
    for kind in kinds:
        rates = draw(st.tuples(*[st.integers(-(1 << 23), (1 << 23) - 1)] * 3))
        status = draw(st.sampled_from([0, 0, 0, 0x01, 0x10, 0x80]))
        wire = encode_rate_datagram(rates, status=status, counter=counter, latency_us=500)
        start = len(data)
        s.boundaries.append(start)
        if kind == "good":
            crlf = draw(st.booleans())
            s.valid_starts.add(start)
            data += wire
            s.good.append(wire)
            s.good_counters.append(counter)
            if crlf:
                data += b"\r\n"
                s.corrupt_bytes += 2  # consumed as CR LF, accounted with the corrupt bytes
        elif kind == "flip":
            bit = draw(st.integers(0, 18 * 8 - 1))
            bad = bytearray(wire)
            bad[bit // 8] ^= 1 << (bit % 8)
            data += bad
            s.corrupt_bytes += 18
            if bit >= 8:  # identifier intact: its CRC must be checked
                s.detectable.append(start)
        elif kind == "trunc":
            n = draw(st.integers(1, 17))
            data += wire[:n]
            s.corrupt_bytes += n
        elif kind == "insert":
            at = draw(st.integers(1, 17))
            data += wire[:at] + bytes([draw(st.integers(0, 255))]) + wire[at:]
            s.corrupt_bytes += 19
            s.detectable.append(start)
        elif kind == "delete":
            at = draw(st.integers(1, 17))
            data += wire[:at] + wire[at + 1 :]
            s.corrupt_bytes += 17
        elif kind == "garbage":
            junk = draw(st.binary(min_size=1, max_size=40))
            data += junk
            s.corrupt_bytes += len(junk)
        else:
            ident = draw(st.sampled_from(OTHER_IDS))
            other = encode_datagram(ident, rates, counter=counter, latency_us=7)
            data += other
            s.valid_starts.add(start)
            s.others += 1
            s.other_bytes += len(other)
        if kind != "other":
            counter = (counter + 1) & 0xFF
    s.data = bytes(data)
    return s


def valid_positions(data: bytes) -> set[int]:
    """Brute force: every offset at which a CRC-valid recognized datagram starts."""
    found = set()
    for i, ident in enumerate(data):
        fmt = DATAGRAM_FORMATS.get(ident)
        if fmt is None or i + fmt.length > len(data):
            continue
        try:
            decode_datagram(data[i : i + fmt.length])
        except FrameError:
            continue
        found.add(i)
    return found


def expected_lost(counters: list[int]) -> list[int]:
    if not counters:
        return []
    return [0] + [(b - a - 1) & 0xFF for a, b in itertools.pairwise(counters)]


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(streams(), st.data())
def test_stream_property(stream: Stream, data: st.DataObject) -> None:
    """Never a wrong sample, every intact one found (resync within one datagram),
    every byte accounted for and every detectable corruption counted, whatever
    the chunking."""
    # pieces of corrupt datagrams can, by coincidence, join into an intact one
    # (a truncated datagram followed by its own missing bytes): such streams
    # have no single right answer here and are left out
    assume(valid_positions(stream.data) == stream.valid_starts)
    if data.draw(st.booleans()):  # one feed per segment, as a reader of whole datagrams
        cuts = stream.boundaries
    else:
        cuts = sorted(data.draw(st.lists(st.integers(0, len(stream.data)), max_size=8)))
    chunks = [stream.data[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream.data)], strict=True)]
    p = Stim300Parser()
    got = feed_all(p, chunks)
    # never a wrong sample: each accepted one re-encodes to bytes of the input
    for dg, _ in got:
        wire = encode_rate_datagram(
            (dg.rate_x_raw, dg.rate_y_raw, dg.rate_z_raw),
            status=dg.status, counter=dg.counter, latency_us=dg.latency_us,
        )  # fmt: skip
        assert wire in stream.data
    # exactly the intact ones, in order, with their counter gaps
    assert [decode(dg) for dg, _ in got] == stream.good
    assert [lost for _, lost in got] == expected_lost(stream.good_counters)
    st_ = p.stats()
    assert st_.samples == len(stream.good)
    assert st_.other_datagrams == stream.others
    assert st_.datagram_bytes == 18 * len(stream.good) + stream.other_bytes
    assert st_.framing_bytes_dropped + st_.crlf_bytes + st_.pending_bytes == stream.corrupt_bytes
    checked = [a for a in stream.detectable if a < len(stream.data) - st_.pending_bytes]
    assert st_.crc_errors >= len(checked)
    assert st_.lost_samples == sum(expected_lost(stream.good_counters))
    assert st_.pending_bytes <= 62
    assert_conservation(p)


def decode(dg: RateDatagram) -> bytes:
    return encode_rate_datagram(
        (dg.rate_x_raw, dg.rate_y_raw, dg.rate_z_raw),
        status=dg.status, counter=dg.counter, latency_us=dg.latency_us,
    )  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(1, 64), max_size=20))
def test_random_garbage_never_yields_a_sample_absent_from_it(junk: bytes, sizes: list[int]) -> None:
    p = Stim300Parser()
    pos = 0
    got = []
    for size in [*sizes, len(junk)]:
        got += p.feed(junk[pos : pos + size])
        pos += size
        assert_conservation(p)
    for s in got:
        assert decode(s.datagram) in junk
    assert p.pending_bytes <= 62


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=100), st.integers(0, 255))
def test_resynchronizes_within_one_datagram_after_any_garbage(junk: bytes, counter: int) -> None:
    p = Stim300Parser()
    first = rate(counter, x=123)
    second = rate((counter + 1) & 0xFF, x=456)
    got = feed_all(p, [junk + first + second])
    assert [decode(d) for d, _ in got][-2:] == [first, second]
