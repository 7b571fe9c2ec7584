"""The CAN trace: raw records packed on the loop's thread, python-can's formats written by a converter process."""

from __future__ import annotations

import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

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
def _stabilizing_run(tmp_path: Path, trace_format: TraceFormat):  # type: ignore[no-untyped-def]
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
    return session.run(controller, label="traced", duration_s=0.5, artifact_path=design.controller_path)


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
    # that enable() sends with zero torque (decoded here from CiA 301/402:
    # RPDO1 = 0x200 + node, controlword u16 then target torque i16)
    assert len(rpdo_az) == len(syncs) == samples.size + 1 == 1001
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


def test_a_run_with_the_trace_off_has_none(tmp_path: Path) -> None:
    out = _stabilizing_run(tmp_path, TraceFormat.OFF)
    assert "can_trace" not in out.summary
    assert not list(out.run_dir.glob("can-trace.*"))
