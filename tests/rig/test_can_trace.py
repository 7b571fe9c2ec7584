"""The CAN trace: raw records packed on the loop's thread, python-can's formats written by a converter process."""

from __future__ import annotations

import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.cia402.offcycle import OffCycleRecorder
from rig.config.run_records import TraceFormat
from rig.session.can_trace import RX, CanTrace, read_raw


def _traffic(trace: CanTrace, t0: float) -> None:
    trace.record(t0 + 0.0000, 0x201, bytes.fromhex("6400"), 0)  # RPDO1 of node 1: 100 per mille
    trace.record(t0 + 0.0001, 0x080, b"", 0)  # SYNC
    trace.record(t0 + 0.0004, 0x181, bytes.fromhex("3716640000"), RX)  # TPDO1 of node 1


def test_a_raw_record_is_the_documented_24_bytes(tmp_path: Path) -> None:
    trace = CanTrace(tmp_path, TraceFormat.LOG)
    trace.record(12.5, 0x201, bytes.fromhex("6400"), RX)
    trace.close()
    raw = (tmp_path / "can-trace.raw").read_bytes()
    assert raw[:8] == b"GRCANTR1" and len(raw) == 16 + 24
    assert raw[16:] == struct.pack("<d", 12.5) + bytes.fromhex("01020000" "01" "02" "0000" "6400000000000000")


@pytest.mark.parametrize(
    ("trace_format", "reader"),
    [(TraceFormat.BLF, can.BLFReader), (TraceFormat.ASC, can.ASCReader), (TraceFormat.LOG, can.CanutilsLogReader)],
)
def test_python_can_reads_back_every_frame_with_its_direction_and_time(
    tmp_path: Path, trace_format: TraceFormat, reader: type
) -> None:
    trace = CanTrace(tmp_path, trace_format)
    t0 = time.monotonic()
    for k in range(1000):
        _traffic(trace, t0 + k * 5e-4)
    summary = trace.close()
    assert summary.converted and summary.error is None, summary
    assert summary.frames == 3000 and summary.frames_dropped == 0
    messages = list(reader(summary.path))
    assert len(messages) == 3000
    rpdo, sync, tpdo = messages[-3:]
    assert (rpdo.arbitration_id, bytes(rpdo.data)) == (0x201, bytes.fromhex("6400"))
    assert (sync.arbitration_id, sync.dlc) == (0x080, 0)
    assert (tpdo.arbitration_id, bytes(tpdo.data)) == (0x181, bytes.fromhex("3716640000"))
    if trace_format is not TraceFormat.LOG:  # candump's log has no direction
        assert (rpdo.is_rx, tpdo.is_rx) == (False, True)
    # wall-clock times, spaced as recorded (the ASC format keeps microseconds, relative to its start)
    assert tpdo.timestamp - rpdo.timestamp == pytest.approx(4e-4, abs=2e-6)
    if trace_format is TraceFormat.BLF:
        assert abs(messages[0].timestamp - time.time()) < 60.0


def test_a_full_ring_drops_and_counts_frames_instead_of_blocking_the_loop(tmp_path: Path) -> None:
    trace = CanTrace(tmp_path, TraceFormat.LOG, capacity_frames=16, flush_interval_s=60.0)
    for k in range(40):
        trace.record(float(k), 0x80, b"", 0)
    summary = trace.close()
    assert (summary.frames, summary.frames_dropped) == (16, 24)
    assert len(list(can.CanutilsLogReader(summary.path))) == 16


def test_the_ring_wraps_without_losing_order(tmp_path: Path) -> None:
    trace = CanTrace(tmp_path, TraceFormat.LOG, capacity_frames=8, flush_interval_s=60.0)
    for k in range(30):
        trace.record(float(k), 0x100 + k, bytes([k]), 0)
        if k % 5 == 4:
            trace._flush()  # as the writer thread does
    trace.close()
    with open(tmp_path / "can-trace.raw", "rb") as fh:
        _, frames = read_raw(fh)
    assert [f[1] for f in frames] == [0x100 + k for k in range(30)]
    assert [f[3] for f in frames] == [bytes([k]) for k in range(30)]


def test_a_failed_conversion_keeps_the_raw_trace_and_says_why(tmp_path: Path) -> None:
    trace = CanTrace(tmp_path, TraceFormat.BLF)
    trace.path.mkdir()  # the converter cannot create its file
    _traffic(trace, 0.0)
    summary = trace.close()
    assert not summary.converted and summary.path is None
    assert summary.error is not None and "can-trace.blf" in summary.error
    with open(summary.raw_path, "rb") as fh:
        assert len(read_raw(fh)[1]) == 3


@pytest.mark.slow
def test_the_raw_trace_converts_again_from_the_command_line(tmp_path: Path) -> None:
    trace = CanTrace(tmp_path, TraceFormat.LOG)
    _traffic(trace, 0.0)
    trace.close()
    out = tmp_path / "again.asc"
    done = subprocess.run(
        [sys.executable, "-m", "rig.session.can_trace", str(tmp_path / "can-trace.raw"), str(out)],
        capture_output=True, text=True, timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert [m.arbitration_id for m in can.ASCReader(out)] == [0x201, 0x080, 0x181]
    bad = subprocess.run(
        [sys.executable, "-m", "rig.session.can_trace", str(out), str(tmp_path / "x.blf")],
        capture_output=True, text=True, timeout=60,
    )
    assert bad.returncode == 1 and "not a gimbal-rig raw CAN trace" in bad.stderr


# --- a run's trace, whole system ------------------------------------------------
def _stabilizing_run(tmp_path: Path, trace_format: TraceFormat, duration_s: float = 0.5):  # type: ignore[no-untyped-def]
    import dataclasses

    from controller.runtime import AntiWindup
    from rig.config.artifact_file import load_artifact
    from rig.config.rigfile import DEFAULT
    from rig.jobs.demo import with_demo_base_motion
    from rig.jobs.design import design_to_directory
    from rig.jobs.run import runtime_controller
    from rig.session.session import Session

    # base motion at 1, 5 and 20 Hz, so that the loop commands currents
    cfg = with_demo_base_motion(
        dataclasses.replace(DEFAULT, records=dataclasses.replace(DEFAULT.records, can_trace=trace_format))
    )
    session = Session(cfg, tmp_path / "runs")
    design = design_to_directory(cfg, tmp_path / "design", plots=False)
    controller = runtime_controller(cfg, load_artifact(design.controller_path), AntiWindup.OBSERVER)
    return session.run(controller, label="traced", duration_s=duration_s, artifact_path=design.controller_path)


@pytest.mark.slow
def test_a_run_keeps_its_cycle_traffic_as_blf_that_python_can_reads_frame_for_sample(tmp_path: Path) -> None:
    from rig.session.runlog import read_samples

    out = _stabilizing_run(tmp_path, TraceFormat.BLF)
    doc = out.summary["can_trace"]
    assert doc["converted"] and doc["error"] is None and doc["frames_dropped"] == 0
    assert doc["path"] == str(out.run_dir / "can-trace.blf")
    messages = list(can.BLFReader(doc["path"]))
    assert len(messages) == doc["frames"]
    samples = read_samples(out.run_dir)
    sent = [m for m in messages if not m.is_rx]
    rpdo_az = [m for m in sent if m.arbitration_id == 0x201]
    syncs = [m for m in sent if m.arbitration_id == 0x080]
    # one RPDO1 per axis and one SYNC per sample acted on, after the cycle
    # that enable() sends with zero torque, and one more of each at the safe
    # stop (decoded here from CiA 301/402: RPDO1 = 0x200 + node, controlword
    # u16 then target torque i16; "disable voltage" is controlword 0)
    assert len(rpdo_az) == len(syncs) == samples.size + 2 == 1002
    assert bytes(rpdo_az.pop().data) == bytes(4)
    controlword, first_torque = struct.unpack_from("<Hh", bytes(rpdo_az[0].data))
    assert (controlword & 0x0F, first_torque) == (0x0F, 0)  # enable operation, no torque yet
    torque_az = np.array([struct.unpack_from("<Hh", bytes(m.data))[1] for m in rpdo_az[1:]])
    command = np.asarray(samples["applied_az_A"])
    strong = np.abs(command) > 0.05
    assert strong.sum() > 100
    assert np.all(np.sign(torque_az[strong]) == np.sign(command[strong]))
    # one scale (units of 0x6071 per ampere of command) fits every frame to its rounding
    scale = float(torque_az @ command / (command @ command))
    assert np.max(np.abs(torque_az - scale * command)) <= 0.51
    assert {0x181, 0x182} <= {m.arbitration_id for m in messages if m.is_rx}  # the drives' TPDO1s


@pytest.mark.slow
def test_a_run_with_the_trace_off_has_none(tmp_path: Path) -> None:
    out = _stabilizing_run(tmp_path, TraceFormat.OFF)
    assert "can_trace" not in out.summary
    assert not list(out.run_dir.glob("can-trace.*"))


@pytest.mark.parametrize(
    ("trace_format", "reader"), [(TraceFormat.BLF, can.BLFReader), (TraceFormat.ASC, can.ASCReader)]
)
def test_a_29_bit_frame_with_a_small_number_stays_a_29_bit_frame_in_the_trace(
    tmp_path: Path, trace_format: TraceFormat, reader: type
) -> None:
    """A 29-bit 0x00000081 (another protocol's) was written as an 11-bit 0x081:
    node 1's EMCY, in a trace that a bench reads to find why a drive stopped."""
    trace = CanTrace(tmp_path, trace_format)
    received = OffCycleRecorder(trace)
    received.on_message_received(can.Message(arbitration_id=0x081, data=b"\x10\x23\x01", is_extended_id=True))
    received.on_message_received(can.Message(arbitration_id=0x081, data=b"\x10\x23\x01", is_extended_id=False))
    summary = trace.close()
    assert summary.converted, summary
    got = [(m.arbitration_id, m.is_extended_id, m.is_rx, bytes(m.data)) for m in reader(summary.path)]
    assert got == [(0x081, True, True, b"\x10\x23\x01"), (0x081, False, True, b"\x10\x23\x01")]


def test_frames_from_other_threads_are_counted_and_come_out_in_time_order(tmp_path: Path) -> None:
    trace = CanTrace(tmp_path, TraceFormat.ASC, flush_interval_s=0.01)
    t0 = time.monotonic()
    for k in range(200):  # the cycle's frames, 0.5 ms apart
        trace.record(t0 + k * 5e-4, 0x201, bytes([k]), 0)
    time.sleep(0.1)  # written, and read by the converter, before the off-cycle frames below come
    # an SDO exchange and a heartbeat recorded from three threads, between those frames in time
    shared = [
        (t0 + 0.01001, 0x601, bytes.fromhex("4041600000000000"), 0),
        (t0 + 0.01002, 0x581, bytes.fromhex("4b41600027120000"), RX),
        (t0 + 0.05001, 0x77F, bytes.fromhex("05"), 0),
    ]
    threads = [threading.Thread(target=trace.record_shared, args=frame) for frame in reversed(shared)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    summary = trace.close()
    trace.record_shared(t0 + 1.0, 0x700, b"", 0)  # after close: no part of the file
    assert summary.frames == 203 and summary.frames_dropped == 0 and summary.converted
    messages = list(can.ASCReader(summary.path))
    assert len(messages) == 203
    times = [m.timestamp for m in messages]
    assert times == sorted(times)
    ids = [m.arbitration_id for m in messages]
    assert ids[21:23] == [0x601, 0x581] and ids[103] == 0x77F  # after the frames at 10 ms and at 50 ms
    request, answer = messages[21], messages[22]
    assert (bytes(request.data), request.is_rx) == (bytes.fromhex("4041600000000000"), False)
    assert (bytes(answer.data), answer.is_rx) == (bytes.fromhex("4b41600027120000"), True)
    with open(summary.raw_path, "rb") as fh:
        assert [f[1] for f in read_raw(fh)[1]] == ids  # the raw file read back in the same order


@pytest.mark.slow
def test_a_run_keeps_the_whole_conversation_from_the_first_sdo_to_the_last_disable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every frame on the in-process link (an independent record of the wire,
    both ends' sends) is in the trace once, in order, with its direction; the
    frames are read with python-can's own readers of each format."""
    from collections import Counter

    from rig.emulator.inproc import InProcessBus
    from rig.session.can_trace import convert

    wire: list[tuple[bool, int, bytes]] = []  # (received by the master, id, data)
    send = InProcessBus.send

    def send_and_witness(self: InProcessBus, msg: can.Message, timeout: float | None = None) -> None:
        wire.append((not self.channel.endswith("-master"), msg.arbitration_id, bytes(msg.data)))
        send(self, msg, timeout)

    monkeypatch.setattr(InProcessBus, "send", send_and_witness)
    out = _stabilizing_run(tmp_path, TraceFormat.BLF, duration_s=0.05)
    doc = out.summary["can_trace"]
    assert doc["converted"] and doc["frames_dropped"] == 0
    run = out.run_dir
    convert(run / "can-trace.raw", run / "again.asc")
    convert(run / "can-trace.raw", run / "again.log")
    blf = list(can.BLFReader(run / "can-trace.blf"))
    asc = list(can.ASCReader(run / "again.asc"))
    log = list(can.LogReader(run / "again.log"))
    assert len(blf) == len(asc) == len(log) == doc["frames"] == len(wire) > 500
    for messages in (blf, asc, log):
        assert [(m.arbitration_id, bytes(m.data)) for m in messages] == [(m.arbitration_id, bytes(m.data)) for m in blf]
    times = [m.timestamp for m in blf]
    assert times == sorted(times)
    frames = [(m.is_rx, m.arbitration_id, bytes(m.data)) for m in blf]
    assert [m.is_rx for m in asc] == [f[0] for f in frames]  # (candump's log has no direction)
    # none twice, none missing: what each end sent, as a whole and, the master's
    # heartbeat (its own thread) aside, in the order sent
    assert Counter(frames) == Counter(wire)
    assert [f for f in frames if f[1] != 0x77F] == [f for f in wire if f[1] != 0x77F]

    def sdo(node: int, request: str, answer: str) -> list[tuple[bool, int, bytes]]:
        return [(False, 0x600 + node, bytes.fromhex(request)), (True, 0x580 + node, bytes.fromhex(answer))]

    def index(pattern: list[tuple[bool, int, bytes]], start: int = 0) -> int:
        return next(i for i in range(start, len(frames)) if frames[i : i + len(pattern)] == pattern)

    # CiA 301: SDO upload of 0x1000 (ccs 2: 0x40), answered expedited with 4 bytes
    # (0x43): device type 0x00020192, the CiA 402 profile (0x192) of a servo drive
    first_sdo = next(i for i, f in enumerate(frames) if 0x601 <= f[1] <= 0x67F and not f[0])
    assert frames[first_sdo : first_sdo + 2] == sdo(1, "4000100000000000", "4300100092010200")
    assert index(sdo(2, "4000100000000000", "4300100092010200")) > first_sdo
    # before it: each drive's boot-up (0x700 + id, state 0) and the master's first heartbeat (0x77F: 0x05)
    assert frames[:first_sdo][:2] == [(True, 0x701, b"\x00"), (True, 0x702, b"\x00")]
    assert (False, 0x77F, b"\x05") in frames[:first_sdo]
    # NMT start (0x000: command 0x01, node) and the enable by SDO: controlword
    # 0x6040 written (0x2B, u16) with 6, 7, 15, the statusword 0x6041 read (0x40 -> 0x4B, u16) after each
    for node in (1, 2):
        start = index([(False, 0x000, bytes([0x01, node]))])
        enable = [
            *sdo(node, "4041600000000000", "4b41600040020000"),  # switch on disabled (0x0040), remote
            *sdo(node, "2b40600006000000", "6040600000000000"),
            *sdo(node, "4041600000000000", "4b41600021020000"),  # ready to switch on
            *sdo(node, "2b40600007000000", "6040600000000000"),
            *sdo(node, "4041600000000000", "4b41600023020000"),  # switched on
            *sdo(node, "2b4060000f000000", "6040600000000000"),
            *sdo(node, "4041600000000000", "4b41600027120000"),  # operation enabled, target followed
        ]
        assert index(enable, start) > start
    # the cycle: RPDO1 of both drives and the SYNC, then the TPDO1s
    cycle_start = index([(False, 0x201, bytes.fromhex("0f000000")), (False, 0x202, bytes.fromhex("0f000000"))])
    assert frames[cycle_start + 2] == (False, 0x080, b"")
    assert sum(1 for f in frames if f[1] == 0x080) > 100
    assert {(True, 0x181), (True, 0x182)} <= {(f[0], f[1]) for f in frames[cycle_start:]}
    # the safe stop: RPDO1 "disable voltage, 0 torque" and a SYNC, then by SDO to each drive
    # target torque 0x6071 = 0, controlword 0x6040 = 0, statusword read back: switch on disabled
    stop = index([(False, 0x201, bytes(4)), (False, 0x202, bytes(4)), (False, 0x080, b"")], cycle_start)
    for node in (1, 2):
        disable = [
            *sdo(node, "2b71600000000000", "6071600000000000"),
            *sdo(node, "2b40600000000000", "6040600000000000"),
            *sdo(node, "4041600000000000", "4b41600040020000"),
        ]
        assert index(disable, stop) > stop
    # and the last exchange of the run (the master's heartbeat runs until the rig closes)
    assert [f for f in frames if f[1] != 0x77F][-2:] == sdo(2, "4041600000000000", "4b41600040020000")


@pytest.mark.slow
def test_the_compiled_cycle_writes_the_ring_as_python_cans_reader_reads_it_back(tmp_path: Path) -> None:
    """Over SLCAN to an emulator process the compiled cycle records its frames
    into the run's ring itself: the BLF, converted by python-can's writer and
    read by its reader, holds each sample's RPDO1s and SYNC with the torque
    commanded, and the drives' TPDO1s."""
    import json
    import tomllib

    import tomli_w

    from rig.config.rigfile import default_config_text, load_config
    from rig.jobs.design import design_to_directory
    from rig.jobs.run import run_controller
    from rig.session.runlog import read_samples
    from rig.session.session import Session

    rig = tomllib.loads(default_config_text())
    for axis in ("az", "el"):  # base motion, so that the loop commands currents
        rig["emulator"][axis]["base_motion_frequencies_hz"] = [5.0, 20.0]
        rig["emulator"][axis]["base_motion_amplitudes_rad_s"] = [0.02, 0.01]
    emulator_file = tmp_path / "emulator.toml"
    emulator_file.write_text(tomli_w.dumps(rig))
    emulator = subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "emulate", "--transport", "slcan", "--lockstep",
         "--config", str(emulator_file)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert emulator.stdout is not None
        endpoints = json.loads(emulator.stdout.readline())
        rig["can"]["interface"] = "slcan"
        rig["can"]["channel"] = endpoints["can"]["channel"]
        rig["gyro"]["port"] = endpoints["gyro"]
        rig_file = tmp_path / "rig.toml"
        rig_file.write_text(tomli_w.dumps(rig))
        cfg = load_config(rig_file)
        design = design_to_directory(cfg, tmp_path / "design", plots=False)
        out = run_controller(Session(cfg, tmp_path / "runs"), design.controller_path, 0.5, label="slcan-traced")
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
    assert out.summary["cycle"] == "compiled", out.summary.get("cycle_note")
    doc = out.summary["can_trace"]
    assert doc["converted"] and doc["error"] is None and doc["frames_dropped"] == 0
    messages = list(can.BLFReader(doc["path"]))
    assert len(messages) == doc["frames"]
    samples = read_samples(out.run_dir)
    sent = [m for m in messages if not m.is_rx]
    rpdo_az = [m for m in sent if m.arbitration_id == 0x201]
    syncs = [m for m in sent if m.arbitration_id == 0x080 and m.dlc == 0]
    # enable()'s cycle with zero torque, one per sample, one at the safe stop
    assert len(rpdo_az) == len(syncs) == samples.size + 2 == 1002
    torque_az = np.array([struct.unpack_from("<Hh", bytes(m.data))[1] for m in rpdo_az[1:-1]])
    command = np.asarray(samples["applied_az_A"])
    strong = np.abs(command) > 0.02
    assert strong.sum() > 100
    scale = float(torque_az @ command / (command @ command))
    assert scale > 0 and np.max(np.abs(torque_az - scale * command)) <= 0.51
    # each sample's RPDO1 in its cycle: the trace's time (the epoch's) less the
    # sample's (the monotonic clock's) is one offset, to the cycle's latency
    offset = np.array([m.timestamp for m in rpdo_az[1:-1]]) - np.asarray(samples["time_s"])
    assert np.percentile(np.abs(offset - np.median(offset)), 99) < 0.005
    # and every drive's TPDO1, one each tpdo_every_n_sync SYNCs
    every = cfg.can.tpdo_every_n_sync
    for cob_id in (0x181, 0x182):
        tpdos = sum(1 for m in messages if m.is_rx and m.arbitration_id == cob_id)
        assert abs(tpdos - samples.size / every) <= 3, (hex(cob_id), tpdos)
