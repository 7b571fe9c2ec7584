"""The socketcan path for real: SocketCAN vcan0 in a stock Linux kernel under qemu.

This machine's kernel may have no CAN (a container, a CI machine), so
``scripts/vcan-qemu`` boots Debian's kernel in qemu (software emulation where
there is no usable KVM) with this machine's tree shared read-only; inside,
the emulator serves its drives on vcan0 as its own process
(``gimbal-rig emulate --transport socketcan``), and ``gimbal-rig run``
reaches it through python-can's socketcan interface, in lockstep.

``gimbal-rig accept`` in the guest passed too, with the in-process
emulator's S_o to 1e-12, but it tripled the test's time on a quiet machine
(3 more minutes) and took over 25 on a crowded one: it is left out.

Software emulation runs Python 10-250 times slower, hence the rig file's
generous set-up timeouts, and minutes of a full CPU: run this test alone
with ``pytest -m qemu``, leave it out with ``-m "not qemu"``. It is skipped,
with the reason, where the machine cannot run the guest (not x86-64 Linux,
no qemu and no way to install it, no package registry).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from rig.config.rigfile import default_config_text
from rig.session.runlog import read_samples

ROOT = Path(__file__).resolve().parents[2]
VCAN_QEMU = ROOT / "scripts" / "vcan-qemu"
GUEST_JOB = Path(__file__).with_name("socketcan_guest_job.sh")
GIMBAL_RIG = Path(sys.executable).with_name("gimbal-rig")  # the guest runs this machine's .venv
SETUP_TIMEOUT_S = 900  # from clean: packages and the kernel, ~30 s with a near registry
GUEST_TIMEOUT_S = 1200  # boot, emulate and run: ~3 min on a quiet 2-core machine, ~10 on a crowded one

pytestmark = [pytest.mark.slow, pytest.mark.qemu]


@pytest.fixture(scope="module")
def vcan_guest() -> None:
    """The guest's kernel and initramfs in the cache (skip where it cannot be run)."""
    started = time.monotonic()
    proc = subprocess.run(
        [str(VCAN_QEMU / "setup.sh")], capture_output=True, text=True, timeout=SETUP_TIMEOUT_S
    )
    if proc.returncode == 77:
        pytest.skip(proc.stderr.strip().splitlines()[-1])
    assert proc.returncode == 0, proc.stderr
    print(f"vcan guest set up in {time.monotonic() - started:.1f} s: {proc.stdout.strip()}")


def _rig_file(path: Path) -> None:
    rig = tomllib.loads(default_config_text())
    rig["can"].update(interface="socketcan", channel="vcan0")
    # The emulated drive starts its heartbeat watch when the master writes
    # 0x1016; the master's remaining set-up is 100x slower under emulation
    # and outlasts the default 0.2 s (EMCY 0x8130 before the first heartbeat).
    # Beyond that, a guest that this machine's other work starves stalls for
    # seconds at a time (a 5 s gyro timeout was seen to expire): lockstep
    # does not mind a stall, so the timeouts only bound a hang.
    rig["can"].update(consumer_timeout_s=30.0, state_timeout_s=30.0, sdo_timeout_s=10.0, tpdo_timeout_s=10.0)
    rig["rig"]["limits"]["gyro_timeout_s"] = 30.0  # allowed in lockstep only (run --lockstep)
    path.write_text(tomli_w.dumps(rig))


def _run(args: list[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)


def _only(pattern: str, where: Path) -> Path:
    found = sorted(where.glob(pattern))
    assert len(found) == 1, f"{pattern} under {where}: {found}"
    return found[0]


def test_emulate_and_run_over_vcan0_in_a_linux_guest(vcan_guest: None, tmp_path: Path) -> None:
    work = tmp_path
    _rig_file(work / "rig.toml")
    # The controller is designed here, where Python runs at full speed.
    design = _run([str(GIMBAL_RIG), "design", "--config", str(work / "rig.toml"), "--out", str(work), "--no-plots"], 300)
    assert design.returncode == 0, design.stderr

    started = time.monotonic()
    guest = _run(
        [str(VCAN_QEMU / "run.sh"), "--timeout", str(GUEST_TIMEOUT_S), str(work),
         "bash", str(GUEST_JOB), str(work), str(GIMBAL_RIG)],
        GUEST_TIMEOUT_S + 60,
    )  # fmt: skip
    wall_s = time.monotonic() - started
    console = guest.stdout[-6000:] + guest.stderr[-2000:]
    print(f"guest: boot, emulate and run in {wall_s:.0f} s\n{console}")
    assert guest.returncode == 0, console

    # The emulator served SocketCAN vcan0, said so, and stopped cleanly on SIGTERM.
    endpoints = json.loads((work / "emulate.out").read_text())
    assert endpoints["can"] == {"interface": "socketcan", "channel": "vcan0"}
    assert endpoints["time_mode"] == "lockstep"
    assert (
        f'[can] interface = "socketcan", channel = "vcan0" and [gyro] port = "{endpoints["gyro"]}"'
        in (work / "emulate.err").read_text()
    )
    assert (work / "emulate.status").read_text().strip() == "0", (work / "emulate.err").read_text()

    # gimbal-rig run --lockstep --duration 1: every sample, none lost, a clean stop.
    assert (work / "run.status").read_text().strip() == "0", (work / "run.err").read_text()
    run_dir = _only("*-run", work / "runs")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["rig"] == f"CAN socketcan:vcan0, gyro {endpoints['gyro']}"
    assert summary["stop_reason"] == "completed", summary
    assert (summary["samples"], summary["lost_samples"]) == (2000, 0)
    assert summary["safe_stop_ok"] is True
    samples = read_samples(run_dir)
    assert len(samples) == 2000
    assert np.all(np.diff(samples["counter"]) % 256 == 1)  # the gyro counter steps by one
