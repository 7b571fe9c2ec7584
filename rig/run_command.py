"""`gimbal-rig run`: the stabilization loop on the rig or the emulator.

A session: load (or design) the controller, check that it fits the rig, open
the rig, make the run directory, run the loop with a live status line, write
the summary. Ctrl-C and SIGTERM stop it through the loop's safe stop.
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TextIO

from controller.artifact import ControllerArtifact, check_fits, load_artifact
from controller.runtime import AntiWindup, RuntimeController
from drivers.cia402.codec import decode_state
from rig.config import RigConfig
from rig.emulator.config import TimeMode
from rig.loop import ControlLoop, LoopResult, LoopSettings
from rig.runlog import SampleRecorder, new_run_directory, write_json
from rig.schema import to_toml
from rig.session import RigHardware, open_rig

# CAN frame lengths for the bus-load estimate: 47 bits of overhead + 8 per
# data byte, plus about 10 % stuffing (DESIGN.md: an 8-byte frame is 111-135 bits).
_STUFFING = 1.1


def bus_load(cfg: RigConfig) -> float:
    """Fraction of the bus the cyclic traffic takes (SYNC, 2 RPDO, TPDOs)."""
    bits = lambda dlc: (47 + 8 * dlc) * _STUFFING  # noqa: E731
    per_cycle = bits(0) + 2 * bits(4) + 2 * bits(6) / cfg.can.tpdo_every_n_sync
    return per_cycle * cfg.rig.sample_rate_hz / cfg.can.bitrate


def controller_for(cfg: RigConfig, path: Path | None, out_dir: Path) -> Path:
    """The artifact to run: ``path``, or a fresh design of the rig file."""
    if path is not None:
        return path
    from rig.design_command import design_to_directory

    return design_to_directory(cfg, out_dir, plots=False).controller_path


def runtime_controller(cfg: RigConfig, artifact: ControllerArtifact, anti_windup: AntiWindup) -> RuntimeController:
    k = artifact.discrete
    lim = cfg.rig.limits
    return RuntimeController(
        k.A, k.B, k.C, k.D, artifact.sample_time_s, lim.current_limit_A, lim.slew_limit_A_per_s, anti_windup
    )


def loop_settings(cfg: RigConfig) -> LoopSettings:
    lim = cfg.rig.limits
    return LoopSettings(cfg.rig.sample_time_s, lim.gyro_timeout_s, lim.max_lost_samples, lim.max_saturation_s)


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM stops the loop like Ctrl-C (through its safe stop)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class StatusLine:
    """Prints the loop's state every ``period_s`` on ``stream`` (a thread)."""

    def __init__(self, loop: ControlLoop, hw: RigHardware, cfg: RigConfig, stream: TextIO, period_s: float = 0.5) -> None:
        self.loop, self.hw, self.cfg, self.stream, self.period_s = loop, hw, cfg, stream, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="status-line", daemon=True)
        self._tty = stream.isatty()

    def __enter__(self) -> StatusLine:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        if self._tty:
            self.stream.write("\n")

    def line(self) -> str:
        s = self.loop.stats
        rms = s.rms_error_rad_s() * 1e3
        rate = s.last_rate_rad_s * 1e3
        states = "/".join(decode_state(d.statusword).name.lower() if d.statusword is not None else "?"
                          for d in (self.hw.amplifiers.az, self.hw.amplifiers.el))
        t = s.samples * self.cfg.rig.sample_time_s
        return (
            f"t {t:7.2f} s | rate az {rate[0]:+8.3f} el {rate[1]:+8.3f} mrad/s | RMS error az {rms[0]:7.3f} "
            f"el {rms[1]:7.3f} mrad/s | latency {s.last_latency_s * 1e6:6.0f} us | lost {s.lost_samples} | "
            f"bus {100 * bus_load(self.cfg):4.1f} % | drives {states}"
        )

    def _run(self) -> None:
        period = self.period_s if self._tty else max(self.period_s, 5.0)
        while not self._stop.wait(period):
            with contextlib.suppress(Exception):
                self.stream.write(("\r" if self._tty else "") + self.line() + ("" if self._tty else "\n"))
                self.stream.flush()


@dataclass(frozen=True)
class RunOutcome:
    run_dir: Path
    result: LoopResult
    summary: dict[str, object]


def run_session(
    cfg: RigConfig,
    controller_path: Path | None = None,
    duration_s: float | None = 10.0,
    runs_root: Path = Path("runs"),
    time_mode: TimeMode | None = None,
    anti_windup: AntiWindup = AntiWindup.OBSERVER,
    status: TextIO | None = None,
    prepare: Callable[[ControlLoop, RigHardware], None] | None = None,
    label: str = "run",
) -> RunOutcome:
    """One loop session; returns its run directory and result.

    ``prepare`` may set injections or fault triggers before the loop starts
    (procedures and tests use it).

    Raises
    ------
    ArtifactError, ConfigError, BusError, GyroPortError
        Before the loop starts (nothing was enabled).
    """
    run_dir = new_run_directory(runs_root, label)
    path = controller_for(cfg, controller_path, run_dir)
    artifact = load_artifact(path)
    check_fits(artifact, cfg.rig.sample_time_s)
    (run_dir / "rig.toml").write_text(
        f"# resolved rig file of this run (from {cfg.source})\n" + to_toml(cfg)
    )
    if path.resolve() != (run_dir / "controller.json").resolve():
        shutil.copyfile(path, run_dir / "controller.json")
    controller = runtime_controller(cfg, artifact, anti_windup)
    started = time.time()
    with open_rig(cfg, time_mode) as hw:
        recorder = SampleRecorder(run_dir)
        loop = ControlLoop(hw.gyro, hw.amplifiers, controller, loop_settings(cfg), recorder)
        if prepare is not None:
            prepare(loop, hw)
        hw.gyro.discard_input()
        try:
            with terminate_as_interrupt():
                if status is not None:
                    with StatusLine(loop, hw, cfg, status):
                        result = loop.run(duration_s)
                else:
                    result = loop.run(duration_s)
        finally:
            recorder.close()
        emulated_drives = None
        if hw.emulator is not None:
            emulated_drives = {
                axis: {"state": d.state.name, "current_ref_A": d.current_ref_A}
                for axis, d in (("az", hw.emulator.az), ("el", hw.emulator.el))
            }
        summary = {
            **result.summary(),
            "rig": hw.description,
            "controller": str(path),
            "started_unix_s": started,
            "sample_rate_hz": cfg.rig.sample_rate_hz,
            "anti_windup": anti_windup.value,
            "bus_load_estimate": bus_load(cfg),
            "rows_written": recorder.rows_written,
            "emulator_error": repr(hw.emulator.error) if hw.emulator and hw.emulator.error else None,
            "emulated_drives_after_stop": emulated_drives,
        }
    write_json(run_dir / "summary.json", summary)
    return RunOutcome(run_dir, result, summary)

