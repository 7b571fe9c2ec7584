"""Fault matrix: every fault the emulator can inject, against the emulator as its own process.

For each row the emulator is started as ``gimbal-rig emulate --transport slcan
--realtime --fault SPEC --events-out FILE`` (its gyro on a pty, its drives
behind an SLCAN pty, free-running; base motion on both axes so the currents
are not zero), and the stabilization loop runs on it through a ``Session``
(real-time policy as on a rig) for ``--seconds``. Printed per fault:

- the stop reason (and whether it is the expected one),
- the time from the fault to zero torque on both drives, on the emulator's
  clock (its ``--events-out``; "end" when the run completed and the zero
  current is the safe stop's at the end),
- the samples kept (rows in the run directory / samples the loop counted),
- whether ``summary.json`` was written,
- the wall time the loop took to stop after the fault.

Exit status 0 when every row is as expected. Rows are data: a new injectable
fault is one more ``Row``.

    python scripts/fault_matrix.py [--seconds S] [--at S] [--only TEXT ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import tomli_w

from rig.config.emulator import on_separate_emulator
from rig.config.rigfile import RigConfig, default_config_text, load_config
from rig.emulator.process import separate_emulator
from rig.jobs.design import design_to_directory
from rig.jobs.run import run_controller
from rig.loop.cycle import StopReason
from rig.session.runlog import read_samples
from rig.session.session import RealtimePolicy, Session

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Row:
    """One fault (``{at}`` is replaced by the injection time) and what must happen."""

    fault: str
    reason: StopReason
    max_zero_torque_s: float | None = 0.3  # None: the run goes on (a warning), no bound
    note: str = ""


ROWS = (
    Row("", StopReason.COMPLETED, None, "no fault: the baseline"),
    Row("gyro-stop@{at}", StopReason.GYRO_TIMEOUT),
    Row("gyro-drop=10@{at}", StopReason.LOST_SAMPLES),
    Row("gyro-corrupt=20@{at}", StopReason.LOST_SAMPLES),
    Row("gyro-status=0x80@{at}", StopReason.GYRO_STATUS, note="system integrity: stop"),
    Row("gyro-status=0x40@{at}", StopReason.GYRO_STATUS, note="start-up: stop"),
    Row("gyro-status=0x14@{at}", StopReason.GYRO_STATUS, note="overload on Z (azimuth): stop"),
    Row("gyro-status=0x11@{at}", StopReason.COMPLETED, None, "overload on X (no axis): counted"),
    Row("gyro-status=0x20@{at}", StopReason.COMPLETED, None, "outside operating conditions: counted"),
    Row("bus-silence@{at}", StopReason.DRIVE_FAULT, note="the TPDO1 watchdog"),
    Row("adapter-loss@{at}", StopReason.BUS_ERROR, note="the SLCAN pty closes"),
    Row("stall=0.01@{at}", StopReason.COMPLETED, None, "a 10 ms emulator stall: caught up"),
    Row("stall=0.3@{at}", StopReason.GYRO_TIMEOUT, note="a 300 ms emulator stall"),
    Row("drive-fault=el@{at}", StopReason.EMERGENCY),
    Row("emcy=az:0x2310@{at}", StopReason.EMERGENCY),
)


def emulator_rig(work: Path) -> Path:
    """The default rig with base motion on both axes (so the loop commands current)."""
    table = tomllib.loads(default_config_text())
    for axis in ("az", "el"):
        table["emulator"][axis]["base_motion_frequencies_hz"] = [1.0]
        table["emulator"][axis]["base_motion_amplitudes_rad_s"] = [0.05]
    path = work / "emulator.toml"
    path.write_text(tomli_w.dumps(table))
    load_config(path)  # valid, or say so now
    return path


def run_row(row: Row, at_s: float, seconds: float, emu_rig: Path, controller: Path, work: Path) -> dict[str, object]:
    fault = row.fault.format(at=f"{at_s:g}s")
    events_path = work / f"events-{len(list(work.glob('events-*')))}.json"
    args = ["--transport", "slcan", "--realtime", "--config", str(emu_rig), "--events-out", str(events_path)]
    if fault:
        args += ["--fault", fault]
    t_stop = None
    with separate_emulator(args, cwd=ROOT) as emu:
        cfg: RigConfig = on_separate_emulator(load_config(emu_rig), emu.can["interface"], emu.can["channel"], emu.gyro_port)
        session = Session(cfg, work / "runs", realtime=RealtimePolicy.for_rig(cfg))
        t0 = time.monotonic()
        try:
            outcome = run_controller(session, controller, seconds, label="fault")
            r = outcome.result
            reason, detail, run_dir, safe = r.reason, r.detail, outcome.run_dir, r.safe_stop_ok
            samples = r.samples
        except Exception as exc:  # a row, not the end of the matrix
            reason, detail, run_dir, safe, samples = None, f"{type(exc).__name__}: {exc}", None, False, 0
        t_stop = time.monotonic() - t0
    events = json.loads(events_path.read_text()) if events_path.exists() else {}
    rows = len(read_samples(run_dir)) if run_dir is not None else 0
    summary_written = run_dir is not None and (run_dir / "summary.json").is_file()
    zero = events.get("torque_zero_after_fault_s")
    ok = reason is row.reason and summary_written and rows == samples
    if row.max_zero_torque_s is not None:
        ok = ok and zero is not None and zero <= row.max_zero_torque_s
    return {
        "fault": fault or "(none)",
        "expected": row.reason.value,
        "reason": reason.value if reason is not None else "no result",
        "detail": detail,
        "zero_torque_s": zero,
        "rows": rows,
        "samples": samples,
        "summary": summary_written,
        "safe_stop_ok": safe,
        "stopped_after_s": t_stop,
        "ok": ok,
        "note": row.note,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=3.0, help="loop duration per row (default 3)")
    p.add_argument("--at", type=float, default=1.0, help="fault time after the first SYNC, s (default 1)")
    p.add_argument("--only", nargs="*", default=None, help="rows whose fault contains one of these texts")
    p.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    a = p.parse_args()
    rows = [r for r in ROWS if a.only is None or any(t in (r.fault or "(none)") for t in a.only)]
    results = []
    with tempfile.TemporaryDirectory(prefix="fault-matrix-") as d:
        work = Path(d)
        emu_rig = emulator_rig(work)
        print("designing the controller of the rig ...", flush=True)
        controller = design_to_directory(load_config(emu_rig), work / "design", plots=False).controller_path
        header = f"{'fault':<24} {'stop reason':<32} {'exp':<4} {'zero torque':>11} {'samples kept':>13} {'summary':>8} {'stop':>7}"
        print(header)
        print("-" * len(header))
        for row in rows:
            res = run_row(row, a.at, a.seconds, emu_rig, controller, work)
            results.append(res)
            zero = res["zero_torque_s"]
            zero_text = "end" if row.max_zero_torque_s is None else ("never" if zero is None else f"{float(zero) * 1e3:.0f} ms")
            print(
                f"{res['fault']:<24} {res['reason']:<32} {'ok' if res['ok'] else 'NO':<4} {zero_text:>11} "
                f"{res['rows']:>6}/{res['samples']:<6} {'yes' if res['summary'] else 'NO':>8} "
                f"{float(res['stopped_after_s'] or 0):>6.1f}s",
                flush=True,
            )
            if not res["ok"]:
                print(f"    expected {res['expected']}; {res['detail']}", flush=True)
            time.sleep(0.5)  # the drives' report of the master's heartbeat loss is not the next row's
    bad = [r for r in results if not r["ok"]]
    print(f"{len(results) - len(bad)}/{len(results)} rows as expected" + ("" if not bad else ": " + ", ".join(str(r["fault"]) for r in bad)))
    if a.json is not None:
        a.json.write_text(json.dumps(results, indent=1, default=str) + "\n")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
