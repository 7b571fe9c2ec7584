"""Fault matrix: every fault the emulator can inject, against the emulator as its own process.

For each row the emulator is started as ``gimbal-rig emulate --transport slcan
--realtime --fault SPEC --events-out FILE`` (its gyro on a pty, its drives
behind an SLCAN pty, free-running; base motion on both axes so the currents
are not zero), and ``gimbal-rig run`` runs the stabilization loop on it for
``--seconds`` (real-time policy as on a rig), killed if it has not ended 30 s
after that. Printed per fault:

- the stop reason (and whether it is the expected one),
- the time from the fault to zero torque on both drives, on the emulator's
  clock (its ``--events-out``; "end" when the run completed and the zero
  current is the safe stop's at the end),
- the samples kept (rows in the run directory / samples the loop counted),
- whether ``summary.json`` was written,
- whether the drives confirmed the safe stop (``safe_stop_ok``: each drive's
  statusword read back after the disable; not possible through a silent bus
  or a lost adapter, and then expected to say so),
- the time from the fault to the exit of ``gimbal-rig run`` (both clocks are
  this machine's monotonic clock),
- the wall time ``gimbal-rig run`` took from start to exit.

Exit status 0 when every row is as expected. Rows are data: a new injectable
fault is one more ``Row``.

    python scripts/fault_matrix.py [--seconds S] [--at S] [--only TEXT ...] [--no-rt] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import tomli_w

from rig.config.rigfile import default_config_text, load_config
from rig.emulator.process import separate_emulator
from rig.jobs.design import design_to_directory
from rig.loop.cycle import StopReason
from rig.session.runlog import read_samples

ROOT = Path(__file__).resolve().parents[1]

#: A row whose loop has not ended this long after its duration is killed (and fails).
HANG_S = 30.0
#: ... and one that ends, but later than this after its duration, fails (start-up, bring-up and safe stop included).
EXIT_S = 20.0


@dataclass(frozen=True)
class Row:
    """One fault (``{at}`` is replaced by the injection time) and what must happen."""

    fault: str
    reason: StopReason
    max_zero_torque_s: float | None = 0.3  # None: the run goes on (a warning), no bound
    note: str = ""
    #: the drives can confirm the disable (statusword read back by SDO or TPDO1)
    confirmed: bool = True
    #: a known gap that another part of the project closes: the row is printed
    #: and listed, not counted as a failure of what this matrix checks
    pending: str = ""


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
    Row("bus-silence@{at}", StopReason.DRIVE_FAULT, note="the TPDO1 watchdog; nothing answers the disable",
        confirmed=False),
    Row("adapter-loss@{at}", StopReason.BUS_ERROR, note="the SLCAN pty closes; the drives' heartbeat consumer",
        confirmed=False),
    Row("stall=0.01@{at}", StopReason.COMPLETED, None, "a 10 ms emulator stall: caught up"),
    Row("stall=0.3@{at}", StopReason.GYRO_TIMEOUT, 0.35, "a 300 ms emulator stall: its drives zero after it"),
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


def run_row(
    row: Row, at_s: float, seconds: float, emu_rig: Path, controller: Path, work: Path, realtime: bool
) -> dict[str, object]:
    """One row: the emulator with the fault, ``gimbal-rig run`` on it (killed if it does not end in time)."""
    fault = row.fault.format(at=f"{at_s:g}s")
    n = len(list(work.glob("events-*")))
    events_path = work / f"events-{n}.json"
    args = ["--transport", "slcan", "--realtime", "--config", str(emu_rig), "--events-out", str(events_path)]
    if not realtime:
        args += ["--rt-priority", "0"]
    if fault:
        args += ["--fault", fault]
    runs = work / f"runs-{n}"
    with separate_emulator(args, cwd=ROOT) as emu:
        table = tomllib.loads(emu_rig.read_text())
        table["can"]["interface"], table["can"]["channel"] = emu.can["interface"], emu.can["channel"]
        table["gyro"]["port"] = emu.gyro_port
        loop_rig = work / f"loop-{n}.toml"
        loop_rig.write_text(tomli_w.dumps(table))
        cmd = [sys.executable, "-m", "rig.cli.main", "run", "--config", str(loop_rig), "--controller", str(controller),
               "--duration", f"{seconds:g}", "--runs", str(runs)] + ([] if realtime else ["--no-rt"])  # fmt: skip
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _, err = proc.communicate(timeout=seconds + HANG_S)
            hung = False
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
            hung = True
        exited_at = time.monotonic()
        stopped_after = exited_at - t0
    events = json.loads(events_path.read_text()) if events_path.exists() else {}
    faults = events.get("faults") or []
    exit_after_fault = exited_at - float(faults[0]["time_s"]) if faults else None
    run_dirs = sorted(runs.glob("*-run"))
    run_dir = run_dirs[-1] if run_dirs else None
    summary_path = run_dir / "summary.json" if run_dir is not None else None
    summary = json.loads(summary_path.read_text()) if summary_path is not None and summary_path.is_file() else {}
    rows = len(read_samples(run_dir)) if run_dir is not None else 0
    samples = int(summary.get("samples", -1))
    reason = str(summary.get("stop_reason", "killed: no summary" if hung else "no summary"))
    zero = events.get("torque_zero_after_fault_s")
    ok = reason == row.reason.value and bool(summary) and rows == samples and not hung
    ok = ok and stopped_after <= seconds + EXIT_S
    ok = ok and summary.get("safe_stop_ok") is row.confirmed
    if row.max_zero_torque_s is not None:
        ok = ok and zero is not None and zero <= row.max_zero_torque_s
    detail = str(summary.get("stop_detail", "")) or (err.strip().splitlines() or [""])[-1]
    return {
        "fault": fault or "(none)",
        "expected": row.reason.value,
        "reason": reason,
        "detail": (f"the loop did not end within {seconds + HANG_S:g} s and was killed; " if hung else "") + detail,
        "zero_torque_s": zero,
        "rows": rows,
        "samples": samples,
        "summary": bool(summary),
        "safe_stop_ok": summary.get("safe_stop_ok"),
        "safe_stop_failed": (summary.get("safe_stop") or {}).get("failed", ""),
        "exit_after_fault_s": exit_after_fault,
        "stopped_after_s": stopped_after,
        "ok": ok,
        "note": row.note,
        "pending": row.pending,
    }


def _ms(seconds: object) -> str | None:
    """``12 ms`` for a number of seconds; None for anything else (not measured)."""
    return f"{seconds * 1e3:.0f} ms" if isinstance(seconds, (int, float)) else None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=3.0, help="loop duration per row (default 3)")
    p.add_argument("--at", type=float, default=1.0, help="fault time after the first SYNC, s (default 1)")
    p.add_argument("--only", nargs="*", default=None, help="rows whose fault contains one of these texts")
    p.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    p.add_argument(
        "--no-rt", action="store_true",
        help="no SCHED_FIFO for the loop or the emulator (a shared machine whose real-time budget others use up)",
    )  # fmt: skip
    a = p.parse_args()
    rows = [r for r in ROWS if a.only is None or any(t in (r.fault or "(none)") for t in a.only)]
    results = []
    with tempfile.TemporaryDirectory(prefix="fault-matrix-") as d:
        work = Path(d)
        emu_rig = emulator_rig(work)
        print("designing the controller of the rig ...", flush=True)
        controller = design_to_directory(load_config(emu_rig), work / "design", plots=False).controller_path
        header = (
            f"{'fault':<24} {'stop reason':<32} {'exp':<4} {'zero torque':>11} {'samples kept':>13} {'summary':>8} "
            f"{'safe stop':>12} {'exit after fault':>16} {'run':>6}"
        )
        print(header)
        print("-" * len(header))
        for row in rows:
            t_row = time.monotonic()
            res = run_row(row, a.at, a.seconds, emu_rig, controller, work, not a.no_rt)
            res["row_wall_s"] = time.monotonic() - t_row
            results.append(res)
            zero = _ms(res["zero_torque_s"])
            zero_text = "end" if row.max_zero_torque_s is None else ("never" if zero is None else zero)
            safe = "confirmed" if res["safe_stop_ok"] is True else "unconfirmed" if res["safe_stop_ok"] is False else "?"
            print(
                f"{res['fault']:<24} {res['reason']:<32} {'ok' if res['ok'] else 'NO':<4} {zero_text:>11} "
                f"{res['rows']:>6}/{res['samples']:<6} {'yes' if res['summary'] else 'NO':>8} "
                f"{safe:>12} {_ms(res['exit_after_fault_s']) or '-':>16} {res['stopped_after_s']:>5.1f}s",
                flush=True,
            )
            if not res["ok"]:
                expected_stop = "confirmed" if row.confirmed else "unconfirmed"
                print(
                    f"    expected {res['expected']}, safe stop {expected_stop}, within {a.seconds + EXIT_S:g} s; "
                    f"{res['detail']}; safe stop: {res['safe_stop_failed'] or '-'}",
                    flush=True,
                )
                if row.pending:
                    print(f"    known: {row.pending}", flush=True)
            time.sleep(0.5)  # the drives' report of the master's heartbeat loss is not the next row's
    bad = [r for r in results if not r["ok"] and not r["pending"]]
    known = [r for r in results if not r["ok"] and r["pending"]]
    print(
        f"{len(results) - len(bad) - len(known)}/{len(results)} rows as expected"
        + ("" if not bad else "; unexpected: " + ", ".join(str(r["fault"]) for r in bad))
        + ("" if not known else "; known, pending elsewhere: " + ", ".join(str(r["fault"]) for r in known))
    )
    if a.json is not None:
        a.json.write_text(json.dumps(results, indent=1, default=str) + "\n")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
