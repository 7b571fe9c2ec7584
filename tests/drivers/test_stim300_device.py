"""Stim300Gyro on real pyserial transports: ``loop://`` and a pseudo-terminal."""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Iterator

import pytest
import serial

from drivers.errors import GyroConfigError, GyroError, GyroPortError, GyroTimeoutError
from drivers.roles import Arrival, RateSample
from drivers.stim300 import (
    AxisMapping,
    GyroChannel,
    Stim300Gyro,
    enable_low_latency,
    encode_datagram,
    encode_rate_datagram,
    open_stim300,
)

RAD_PER_RAW = math.pi / 180.0 / 16384
LoopGyro = tuple[Stim300Gyro, serial.SerialBase]


def rate(counter: int, x: int = 0, y: int = 0, z: int = 0, status: int = 0) -> bytes:
    return encode_rate_datagram((x, y, z), status=status, counter=counter, latency_us=250)


@pytest.fixture
def loop_gyro() -> Iterator[tuple[Stim300Gyro, serial.SerialBase]]:
    port = serial.serial_for_url("loop://", timeout=0.1)
    gyro = Stim300Gyro(port, port_name="loop://")
    yield gyro, port
    gyro.close()


# --- loop:// -------------------------------------------------------------------
def test_read_returns_rate_sample_with_default_mapping(loop_gyro: LoopGyro) -> None:
    gyro, port = loop_gyro
    port.write(rate(7, x=111, y=-2000, z=16384, status=0x20))
    t0 = time.monotonic()
    s = gyro.read(timeout_s=1.0)
    assert isinstance(s, RateSample)
    assert s.rate_az_rad_s == pytest.approx(math.radians(1.0), rel=1e-12)  # +Z
    assert s.rate_el_rad_s == pytest.approx(-2000 * RAD_PER_RAW, rel=1e-12)  # +Y
    assert (s.counter, s.status, s.lost_before) == (7, 0x20, 0)
    assert s.latency_s == pytest.approx(250e-6)
    assert t0 <= s.time_s <= time.monotonic()


def test_nonzero_status_is_surfaced_not_raised(loop_gyro: LoopGyro) -> None:
    gyro, port = loop_gyro
    port.write(rate(1, status=0x80))
    assert gyro.read(1.0).status == 0x80


@pytest.mark.parametrize(
    ("mapping", "expected"),
    [
        (AxisMapping(), (3.0, 2.0)),
        (AxisMapping(az=GyroChannel.X, az_sign=-1, el=GyroChannel.Z, el_sign=-1), (-1.0, -3.0)),
        (AxisMapping.from_strings("-Y", "+X"), (-2.0, 1.0)),
        (AxisMapping.from_strings("z", "-y"), (3.0, -2.0)),
    ],
)
def test_mapping_and_signs(mapping: AxisMapping, expected: tuple[float, float]) -> None:
    port = serial.serial_for_url("loop://", timeout=0.1)
    gyro = Stim300Gyro(port, mapping)
    port.write(rate(0, x=1 * 16384, y=2 * 16384, z=3 * 16384))
    s = gyro.read(1.0)
    assert (s.rate_az_rad_s, s.rate_el_rad_s) == pytest.approx(
        (math.radians(expected[0]), math.radians(expected[1])), rel=1e-12
    )
    gyro.close()


def test_bad_mappings_are_refused() -> None:
    with pytest.raises(GyroConfigError, match="both on channel Y"):
        AxisMapping(az=GyroChannel.Y, el=GyroChannel.Y)
    with pytest.raises(GyroConfigError, match="az_sign = 2"):
        AxisMapping(az_sign=2)
    with pytest.raises(GyroConfigError, match="el_sign = True"):
        AxisMapping(el_sign=True)
    with pytest.raises(GyroConfigError, match="'W'"):
        AxisMapping.from_strings("W", "Y")
    with pytest.raises(GyroConfigError, match="'--Z'"):
        AxisMapping.from_strings("--Z", "Y")
    with pytest.raises(GyroConfigError, match="az = 'Z'"):
        AxisMapping(az="Z")  # type: ignore[arg-type]


def test_timeout_raises_gyro_timeout_error(loop_gyro: LoopGyro) -> None:
    gyro, _ = loop_gyro
    t0 = time.monotonic()
    with pytest.raises(GyroTimeoutError, match=r"loop://.*within 0\.05 s") as info:
        gyro.read(timeout_s=0.05)
    elapsed = time.monotonic() - t0
    assert 0.05 <= elapsed < 0.5
    assert isinstance(info.value, TimeoutError)
    assert isinstance(info.value, GyroError)


def test_garbage_only_times_out_and_is_counted(loop_gyro: LoopGyro) -> None:
    gyro, port = loop_gyro
    bad = bytearray(rate(0))
    bad[3] ^= 0xFF
    port.write(b"\x00\x01" + bytes(bad))
    with pytest.raises(GyroTimeoutError, match="1 CRC errors"):
        gyro.read(0.05)
    assert gyro.crc_errors == 1
    assert gyro.framing_bytes_dropped == 20
    port.write(rate(1, x=5))
    assert gyro.read(1.0).rate_az_rad_s == 0.0  # x is not mapped by default
    assert gyro.stats().samples == 1


def test_a_gyro_on_another_datagram_identifier_is_named_in_the_timeout(loop_gyro: LoopGyro) -> None:
    """A STIM300 left on 0x93 (rate, acceleration, inclination): valid datagrams, no samples."""
    gyro, port = loop_gyro
    with pytest.raises(GyroTimeoutError) as quiet:
        gyro.read(0.02)
    assert "0 datagrams of another identifier" in str(quiet.value)
    assert "service mode" not in str(quiet.value)  # no hint without a reason for it
    port.write(b"".join(encode_datagram(0x93, (0, 0, 0), counter=k) for k in range(3)))
    with pytest.raises(GyroTimeoutError) as info:
        gyro.read(0.05)
    text = str(info.value)
    assert "0 samples, 3 datagrams of another identifier, 0 CRC errors" in text
    assert text.endswith(
        ": the gyro sends valid datagrams of identifier 0x93, not 0x90; set its datagram format "
        "(service mode) to the one the rig reads"
    )


def test_zero_timeout_polls(loop_gyro: LoopGyro) -> None:
    gyro, port = loop_gyro
    with pytest.raises(GyroTimeoutError):
        gyro.read(0.0)
    port.write(rate(3))
    time.sleep(0.01)
    assert gyro.read(0.0).counter == 3


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_bad_timeout_is_refused(loop_gyro: LoopGyro, bad: float) -> None:
    gyro, _ = loop_gyro
    with pytest.raises(GyroConfigError, match="timeout_s"):
        gyro.read(bad)


def test_samples_arriving_together_come_out_in_order_with_losses(loop_gyro: LoopGyro) -> None:
    gyro, port = loop_gyro
    port.write(rate(10) + rate(11) + encode_datagram(0x91, (0, 0, 0), counter=12) + rate(14))
    time.sleep(0.01)
    got = [gyro.read(1.0) for _ in range(3)]
    assert [(s.counter, s.lost_before) for s in got] == [(10, 0), (11, 0), (14, 2)]
    assert gyro.lost_samples == 2
    assert gyro.stats().other_datagrams == 1


def test_discard_input_drops_stale_samples(loop_gyro: LoopGyro) -> None:
    gyro, port = loop_gyro
    port.write(rate(1) + rate(2) + rate(3))
    time.sleep(0.01)
    assert gyro.read(1.0).counter == 1
    gyro.discard_input()
    assert gyro.queued == 0
    port.write(rate(9))
    s = gyro.read(1.0)
    assert (s.counter, s.lost_before) == (9, 0)


def test_closed_port_raises_gyro_port_error() -> None:
    port = serial.serial_for_url("loop://", timeout=0.1)
    gyro = Stim300Gyro(port, port_name="loop://")
    gyro.close()
    with pytest.raises(GyroPortError, match="loop://"):
        gyro.read(0.1)


def test_open_failure_raises_gyro_port_error() -> None:
    with pytest.raises(GyroPortError, match="/nonexistent/tty"):
        open_stim300("/nonexistent/tty")


def test_open_loop_url_reports_low_latency_unsupported() -> None:
    gyro = open_stim300("loop://")
    assert gyro.low_latency is False
    assert gyro.port_name == "loop://"
    gyro.close()


# --- reading strategy, on a scripted port --------------------------------------
class ScriptedPort:
    """A minimal port: delivers scripted chunks, records what the driver asked."""

    def __init__(self, chunks: list[bytes]) -> None:
        self._data = bytearray(b"".join(chunks))
        self._chunks = [len(c) for c in chunks]  # bytes visible per in_waiting poll
        self.reads: list[int] = []
        self.timeout_sets = 0
        self._timeout: float | None = None
        self.port = "scripted"

    @property
    def in_waiting(self) -> int:
        return 0  # force the blocking path: read exactly what is needed

    @property
    def timeout(self) -> float | None:
        return self._timeout

    @timeout.setter
    def timeout(self, value: float | None) -> None:
        self.timeout_sets += 1
        self._timeout = value

    def read(self, size: int = 1) -> bytes:
        self.reads.append(size)
        out = bytes(self._data[:size])
        del self._data[:size]
        return out

    def reset_input_buffer(self) -> None:
        self._data.clear()

    def close(self) -> None:
        pass


def test_blocking_reads_ask_only_for_the_bytes_of_the_datagram_in_progress() -> None:
    stream = rate(0) + b"\r\n" + rate(1) + rate(2)
    port = ScriptedPort([stream])
    gyro = Stim300Gyro(port)  # type: ignore[arg-type]
    assert [gyro.read(0.5).counter for _ in range(3)] == [0, 1, 2]
    # 18 for the first datagram; then CR LF + 16 bytes, 2 to complete; then 18
    assert port.reads == [18, 18, 2, 18]
    assert port.timeout_sets == 1  # the port timeout is not rewritten per sample


# --- pseudo-terminal -------------------------------------------------------------
@pytest.fixture
def pty_gyro() -> Iterator[tuple[Stim300Gyro, int]]:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    gyro = open_stim300(path, mapping=AxisMapping.from_strings("+Z", "-Y"))
    yield gyro, master
    gyro.close()
    os.close(master)
    os.close(slave)


def test_pty_stream_with_a_writer_thread(pty_gyro: tuple[Stim300Gyro, int]) -> None:
    gyro, master = pty_gyro
    assert gyro.low_latency is False  # a pty has no serial_struct: reported, not raised
    counters = [c & 0xFF for c in range(250, 250 + 40) if c != 260]  # one lost sample

    def write() -> None:
        for c in counters:
            os.write(master, rate(c, y=c * 10, z=-c))
            time.sleep(0.0005)

    writer = threading.Thread(target=write)
    writer.start()
    got = [gyro.read(timeout_s=2.0) for _ in counters]
    writer.join()
    assert [s.counter for s in got] == counters
    assert sum(s.lost_before for s in got) == 1
    assert [s.lost_before for s in got].index(1) == counters.index(261 & 0xFF)
    times = [s.time_s for s in got]
    assert times == sorted(times)
    s = got[0]
    assert s.rate_az_rad_s == pytest.approx(-250 * RAD_PER_RAW)
    assert s.rate_el_rad_s == pytest.approx(-2500 * RAD_PER_RAW)
    assert gyro.crc_errors == 0


def test_pty_timeout_and_recovery_after_split_datagram(pty_gyro: tuple[Stim300Gyro, int]) -> None:
    gyro, master = pty_gyro
    wire = rate(42, z=16384)
    os.write(master, wire[:7])
    with pytest.raises(GyroTimeoutError, match="7 pending"):
        gyro.read(0.05)
    os.write(master, wire[7:])
    s = gyro.read(1.0)
    assert s.counter == 42
    assert s.rate_az_rad_s == pytest.approx(math.radians(1.0))


def test_enable_low_latency_on_objects_without_support() -> None:
    assert enable_low_latency(object()) is False

    class Refuses:
        def set_low_latency_mode(self, on: bool) -> None:
            raise ValueError("Failed to update ASYNC_LOW_LATENCY flag")

    class Accepts:
        def __init__(self) -> None:
            self.on = False

        def set_low_latency_mode(self, on: bool) -> None:
            self.on = on

    assert enable_low_latency(Refuses()) is False
    accepts = Accepts()
    assert enable_low_latency(accepts) is True
    assert accepts.on is True


def test_arrival_tells_a_waited_sample_from_a_backlog(pty_gyro: tuple[Stim300Gyro, int]) -> None:
    """A backlog read in one go gets one stamp: ``arrival`` says so, so the loop can tell its age."""
    gyro, master = pty_gyro

    def later() -> None:
        time.sleep(0.02)
        os.write(master, rate(1))

    # the reader blocks, then the datagram comes: its stamp is its arrival
    writer = threading.Thread(target=later)
    writer.start()
    s = gyro.read(1.0)
    writer.join()
    assert (s.counter, s.arrival) == (1, Arrival.WAITED)
    # one datagram already waiting, alone
    os.write(master, rate(2))
    time.sleep(0.01)
    assert gyro.read(1.0).arrival == Arrival.WAITING
    # wait_for_input saw nothing waiting, then the datagram came
    writer = threading.Thread(target=later)
    writer.start()
    assert gyro.wait_for_input(time.monotonic() + 1.0, time.monotonic() + 1.0)
    writer.join()
    assert gyro.read(1.0).arrival == Arrival.WAITED
    # ten datagrams queued while nobody read: all BACKLOG, one stamp
    os.write(master, b"".join(rate(c) for c in range(10, 20)))
    time.sleep(0.01)
    got = [gyro.read(1.0) for _ in range(10)]
    assert [g.counter for g in got] == list(range(10, 20))
    assert {g.arrival for g in got} == {Arrival.BACKLOG}
    assert len({g.time_s for g in got}) == 1
    assert [g.behind for g in got] == list(range(9, -1, -1))  # the age the counter tells


def test_a_blocking_read_with_more_input_behind_it_is_a_backlog() -> None:
    """A kernel hands a large backlog over in chunks: nothing is waiting when
    the read starts, but the chunk is there behind the datagram it blocked for."""

    class Chunked(ScriptedPort):
        polls = 0

        @property
        def in_waiting(self) -> int:
            self.polls += 1
            return 0 if self.polls % 2 else len(self._data)

    gyro = Stim300Gyro(Chunked([rate(5) + rate(6)]))  # type: ignore[arg-type]
    assert gyro.read(0.5).arrival == Arrival.BACKLOG
    # and the scripted port with nothing behind: a blocking read is an arrival
    gyro = Stim300Gyro(ScriptedPort([rate(7)]))  # type: ignore[arg-type]
    assert gyro.read(0.5).arrival == Arrival.WAITED


def test_a_port_on_a_descriptor_is_read_with_os_read_not_pyserials_read() -> None:
    """On a tty the gyro reads the descriptor itself (pyserial's read costs an
    ioctl, a select and a read per call); samples, splits and timeouts as before."""
    master, slave = os.openpty()
    port = serial.serial_for_url(os.ttyname(slave), timeout=0.1)

    def no_pyserial(*args: object) -> bytes:
        raise AssertionError("pyserial's read was called")

    port.read = no_pyserial  # type: ignore[method-assign]
    gyro = Stim300Gyro(port)
    try:
        assert gyro.wait_for_input(time.monotonic() + 0.01, time.monotonic() + 0.02) is False
        os.write(master, rate(7, z=16384) + rate(8)[:5])
        assert gyro.wait_for_input(time.monotonic() + 0.5, time.monotonic() + 0.5) is True
        first = gyro.read(1.0)
        assert (first.counter, first.rate_az_rad_s) == (7, pytest.approx(math.radians(1.0)))
        assert first.arrival == Arrival.BACKLOG  # part of the next one was behind it
        threading.Timer(0.05, os.write, (master, rate(8)[5:])).start()
        second = gyro.read(1.0)
        assert (second.counter, second.arrival) == (8, Arrival.WAITED)  # the rest of a split datagram, waited for
        with pytest.raises(GyroTimeoutError):
            gyro.read(0.02)
    finally:
        gyro.close()
        os.close(master)
        os.close(slave)
    with pytest.raises(GyroPortError, match="read failed"):
        gyro.read(0.01)
