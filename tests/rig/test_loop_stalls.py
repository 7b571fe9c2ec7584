"""Loop stalls against a free-running emulator in its own process (SLCAN + gyro pty, real time).

The loop's own thread is held up for 20 to 150 ms at a sample boundary (a
scheduled call that sleeps, as a page fault or another process would hold
it). Meanwhile the gyro keeps sending: the loop must not replay the backlog
as a burst of commands and SYNCs, must not mistake it for a drive fault, and
must record the stall; beyond ``max_stall_s`` it stops, saying so.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from rig.config.emulator import on_separate_emulator
from rig.config.rigfile import DEFAULT, RigConfig, default_config_text
from rig.emulator.process import EmulatorProcess, separate_emulator
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import StopReason
from rig.reports.run_figures import latency_figure, saturation_figure
from rig.session.runlog import read_samples
from rig.session.session import RealtimePolicy, Session, loop_settings
from tests.rig.loop_helpers import T_S, with_limits

STALL_AT = 1000  # sample 1000: 0.5 s into the run


@pytest.fixture(scope="module")
def emulator(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[EmulatorProcess, RigConfig]]:
    rig = tmp_path_factory.mktemp("emulator") / "rig.toml"
    rig.write_text(default_config_text())
    with separate_emulator(["--transport", "slcan", "--realtime", "--config", str(rig)]) as emu:
        yield emu, on_separate_emulator(DEFAULT, emu.can["interface"], emu.can["channel"], emu.gyro_port)


def run_with_stall(cfg: RigConfig, runs: Path, stall_s: float, seconds: float = 1.5):  # type: ignore[no-untyped-def]
    def prepare(loop, hw):  # type: ignore[no-untyped-def]
        loop.at_sample(STALL_AT, lambda: time.sleep(stall_s))

    session = Session(cfg, runs, realtime=RealtimePolicy.for_rig(cfg))
    try:
        return session.run(open_loop_controller(T_S), label="stall", duration_s=seconds, prepare=prepare)
    finally:
        # The drives report the end of the master's heartbeat (EMCY 0x8130)
        # one consumer time after the session: the next session must not
        # start before, or it takes that report for its own.
        time.sleep(cfg.can.consumer_timeout_s + 0.2)


@pytest.mark.slow
@pytest.mark.parametrize("stall_s", [0.02, 0.05, 0.1, 0.15])
def test_a_stalled_loop_drops_the_backlog_resynchronizes_and_records_the_stall(
    emulator: tuple[EmulatorProcess, RigConfig], tmp_path: Path, stall_s: float
) -> None:
    _, cfg = emulator
    # riding a 150 ms stall through: the drives' heartbeat watch must let it pass
    # (consumer_timeout_s - heartbeat_period_s - 10 ms > max_stall_s, as the rig file demands)
    cfg = dataclasses.replace(with_limits(cfg, max_stall_s=0.2), can=dataclasses.replace(cfg.can, consumer_timeout_s=0.5))
    out = run_with_stall(cfg, tmp_path, stall_s)
    r = out.result
    # no false drive fault (the TPDO watchdog counts SYNCs: no burst of them), nothing lost
    assert r.reason is StopReason.COMPLETED, r.detail
    assert r.lost_samples == 0
    # the stall is in the result and in summary.json, as long as it was
    (stall,) = [s for s in r.stalls if STALL_AT - 1 <= s.sample <= STALL_AT]
    assert stall_s <= stall.behind_s <= stall_s + 0.03, stall
    summary = json.loads((out.run_dir / "summary.json").read_text())
    assert summary["stalls"]["longest_s"] >= stall_s and summary["stalls"]["count"] == r.stall_count
    assert summary["stale_samples"] == r.stale_samples >= stall.dropped
    # every gyro sample is a row; the dropped ones are marked and carry no command
    y = read_samples(out.run_dir)
    assert len(y) == r.samples and np.all(np.diff(y["counter"]) % 256 == 1)
    stale = y["stale"] == 1
    assert stale.sum() == r.stale_samples and np.all(np.isnan(y["latency_s"][stale]))
    assert np.all(stale[stall.sample : stall.sample + stall.dropped])
    assert not stale[stall.sample + stall.dropped]  # back in step
    # what was acted on was fresh
    stale_after_s = loop_settings(cfg).stale_after_s
    assert np.all(y["age_s"][~stale] <= stale_after_s + 1e-9)
    # no stale burst: from the first command after the stall, at most the
    # samples inside the age bound come faster than one a period
    sent = (y["time_s"] + y["latency_s"])[~stale]
    first = int(np.searchsorted(sent, sent[STALL_AT - 1] + stall_s * 0.9))
    in_5_ms = int(np.searchsorted(sent, sent[first] + 0.005) - first)
    assert in_5_ms <= 0.005 / T_S + stale_after_s / T_S + 4, in_5_ms
    # the run's report shows the latency of what was sent, and the stall
    figure = latency_figure(y, T_S)
    assert figure.axes[0].get_title() == f"loop latency, {int((~stale).sum())} samples"
    legend = saturation_figure(y, np.arange(len(y)) * T_S).axes[0].get_legend_handles_labels()[1]
    assert "stale, dropped (a stall)" in legend


@pytest.mark.slow
def test_a_stall_beyond_the_limit_is_a_safe_stop_that_says_so(
    emulator: tuple[EmulatorProcess, RigConfig], tmp_path: Path
) -> None:
    _, cfg = emulator
    assert cfg.rig.limits.max_stall_s == 0.1  # the default
    out = run_with_stall(cfg, tmp_path, 0.15)
    r = out.result
    assert r.reason is StopReason.STALLED
    assert r.detail.startswith("loop stalled 1") and "ms (limit 100 ms)" in r.detail, r.detail
    assert r.safe_stop_ok
    assert r.samples == STALL_AT + 1  # stopped at the stale sample, nothing acted on after the stall
    summary = json.loads((out.run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "loop stalled" and summary["stalls"]["longest_s"] >= 0.15
    assert len(read_samples(out.run_dir)) == r.samples  # the stale sample that stopped it is in the record


@pytest.mark.slow
def test_stale_samples_never_trip_a_lockstep_run(tmp_path: Path) -> None:
    """In lockstep the next sample waits for this one's SYNC: a slow scheduled call is no stall."""
    out = run_with_stall(DEFAULT, tmp_path, 0.05, seconds=1.0)
    assert out.result.reason is StopReason.COMPLETED, out.result.detail
    assert out.result.stale_samples == 0 and out.result.stall_count == 0
