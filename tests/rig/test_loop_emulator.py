"""The stabilization loop on the built-in emulator: attenuation
against the analytic sampled-data S_o, anti-windup, and every safe stop."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from controller.design import run_design
from controller.errors import ArtifactError
from controller.runtime import AntiWindup, RuntimeController
from rig.analysis.sampled_loop import emulated_sensitivity, tone_amplitudes
from rig.config.emulator import emulator_config
from rig.config.rigfile import DEFAULT
from rig.jobs.run import open_loop_controller
from rig.loop.cycle import ControlLoop, StopReason
from rig.loop.injection import Samples
from rig.session.hardware import open_rig
from rig.session.session import loop_settings
from tests.rig.loop_helpers import (
    T_S,
    Trigger,
    controller_from,
    run_loop,
    with_base_motion,
    with_limits,
)

FREQS_HZ = (1.0, 5.0, 20.0)
AMPS_RAD_S = (0.1, 0.05, 0.02)


@pytest.fixture(scope="module")
def discrete():
    return run_design(DEFAULT.design_spec()).discrete


def disabled_at_zero(drives) -> bool:
    return all(state != "OPERATION_ENABLED" and current == 0.0 for state, current in drives.values())


@pytest.mark.slow
def test_base_motion_is_attenuated_by_the_analytic_sensitivity_of_the_sampled_loop(discrete, tmp_path):
    cfg = with_base_motion(DEFAULT, FREQS_HZ, AMPS_RAD_S)
    settle = int(2.0 / T_S)
    closed, y_cl, _ = run_loop(cfg, controller_from(discrete), 6.0, tmp_path / "closed")
    assert closed.reason is StopReason.COMPLETED, closed.detail
    opened, y_ol, _ = run_loop(cfg, open_loop_controller(T_S), 6.0, tmp_path / "open")
    assert opened.reason is StopReason.COMPLETED, opened.detail
    truth = emulator_config(cfg).truth
    S = emulated_sensitivity(truth.az, truth.el, discrete, np.array(FREQS_HZ))
    for i, axis in enumerate(("az", "el")):
        cl = tone_amplitudes(y_cl[f"rate_{axis}_rad_s"][settle:], FREQS_HZ, T_S)
        ol = tone_amplitudes(y_ol[f"rate_{axis}_rad_s"][settle:], FREQS_HZ, T_S)
        for j, f in enumerate(FREQS_HZ):
            measured_db = 20 * np.log10(abs(cl[j]) / abs(ol[j]))
            analytic_db = 20 * np.log10(abs(S[j, i, i]))
            assert measured_db == pytest.approx(analytic_db, abs=0.5), (axis, f)
    # the loop really attenuates at low frequency (about -42 dB at 1 Hz)
    assert 20 * np.log10(abs(S[0, 0, 0])) < -30


def saturating_pulse(loop, hw):
    # 0.5 s of a 3 rad/s output disturbance on azimuth, from 0.1 s on
    start, n = int(0.1 / T_S), int(0.5 / T_S)
    loop.az.set_disturbance(Samples(np.r_[np.zeros(start), np.full(n, 3.0)]))


@pytest.mark.slow
def test_saturation_for_half_a_second_recovers_without_windup(discrete, tmp_path):
    cfg = with_limits(DEFAULT, current_limit_A=0.5, max_saturation_s=2.0)
    end = int(0.6 / T_S)
    results = {}
    for aw in (AntiWindup.OBSERVER, AntiWindup.NONE):
        result, y, _ = run_loop(cfg, controller_from(discrete, cfg, aw), 2.0, tmp_path / aw.value, saturating_pulse)
        assert result.reason is StopReason.COMPLETED, (result.reason, result.detail)
        sat = y["saturated_az"]
        assert sat[int(0.15 / T_S) : end].mean() > 0.9  # saturated during the pulse
        error = np.abs(y["error_az_rad_s"][end:])
        saturated_after = sat[end:].sum() * T_S
        results[aw] = (error[int(0.3 / T_S) :].max(), saturated_after)
    (err_aw, sat_aw), (err_none, sat_none) = results[AntiWindup.OBSERVER], results[AntiWindup.NONE]
    # with anti-windup: out of saturation within 0.15 s of the pulse's end and
    # settled (|e| < 20 mrad/s) 0.3 s after it (measured: 0.09 s, 9 mrad/s)
    assert sat_aw < 0.15
    assert err_aw < 0.02
    # without: the wound-up states hold the current saturated four times as
    # long and the error is still large 0.3 s on (measured: 0.59 s, 1.3 rad/s)
    assert sat_none > 4 * sat_aw
    assert err_none > 20 * err_aw


K0 = 2000  # the fault is injected at this sample (1 s)


@pytest.mark.parametrize(
    ("name", "inject", "reason", "bound_samples"),
    [
        ("gyro stops", lambda emu: emu.stop_gyro(), StopReason.GYRO_TIMEOUT, 1),
        ("drive fault without EMCY", lambda emu: emu.inject_drive_fault("az", emcy=False), StopReason.DRIVE_FAULT, 12),
        ("drive fault with EMCY", lambda emu: emu.inject_drive_fault("el"), StopReason.EMERGENCY, 3),
        ("EMCY", lambda emu: emu.inject_emcy("az", 0x4210), StopReason.EMERGENCY, 3),
    ],
)
@pytest.mark.slow
def test_safe_stop_on_emulator_faults(discrete, tmp_path, name, inject, reason, bound_samples):
    def prepare(loop, hw):
        loop.el.set_disturbance(Trigger(K0, lambda: inject(hw.emulator)))

    result, y, drives = run_loop(DEFAULT, controller_from(discrete), 5.0, tmp_path, prepare)
    assert result.reason is reason, result.detail
    assert K0 <= result.samples <= K0 + bound_samples
    assert result.safe_stop_ok
    assert disabled_at_zero(drives), drives
    assert len(y) == result.samples  # every sample up to the stop is in the run directory


class ControllerFailsAtK0(RuntimeController):
    """A controller whose step raises at sample K0 (a bug in the step; the
    loop steps a RuntimeController through its float form, output_values)."""

    calls = 0

    def output_values(self, error_rad_s):
        if self.calls == K0:
            raise ZeroDivisionError("controller blew up")
        self.calls += 1
        return super().output_values(error_rad_s)


def test_safe_stop_on_an_exception_inside_the_step(discrete, tmp_path):
    ctrl = ControllerFailsAtK0(discrete.A, discrete.B, discrete.C, discrete.D, T_S, 4.0)
    result, _, drives = run_loop(DEFAULT, ctrl, 5.0, tmp_path)
    assert result.reason is StopReason.EXCEPTION
    assert "ZeroDivisionError: controller blew up" in result.detail
    assert result.samples == K0
    assert disabled_at_zero(drives)


def test_saturation_longer_than_the_bound_is_a_safe_stop(discrete, tmp_path):
    cfg = with_limits(DEFAULT, current_limit_A=0.5, max_saturation_s=0.2)
    result, y, drives = run_loop(cfg, controller_from(discrete, cfg), 2.0, tmp_path, saturating_pulse)
    assert result.reason is StopReason.SATURATION
    first_saturated = int(np.argmax(y["saturated_az"] > 0))
    assert result.samples - first_saturated == pytest.approx(0.2 / T_S + 2, abs=2)
    assert disabled_at_zero(drives)


def test_master_heartbeat_runs_only_while_the_loop_is_alive(discrete, tmp_path):
    seen = {}
    with open_rig(DEFAULT) as hw:
        loop = ControlLoop(hw.gyro, hw.amplifiers, controller_from(discrete), loop_settings(DEFAULT))
        assert not hw.amplifiers.heartbeat_running
        loop.az.set_disturbance(Trigger(100, lambda: seen.setdefault("during", hw.amplifiers.heartbeat_running)))
        result = loop.run(0.2)
        assert result.reason is StopReason.COMPLETED, (result.reason, result.detail)
        assert seen["during"] is True
        assert not hw.amplifiers.heartbeat_running


@pytest.mark.slow
def test_corrupt_gyro_stream_in_real_time_is_a_safe_stop_on_lost_samples(discrete, tmp_path):
    cfg = dataclasses.replace(DEFAULT, emulator=dataclasses.replace(DEFAULT.emulator, time_mode="realtime"))

    emulators = []

    def prepare(loop, hw):
        emulators.append(hw.emulator)
        loop.el.set_disturbance(Trigger(400, lambda: hw.emulator.corrupt_datagrams(20)))

    result, samples, drives = run_loop(cfg, controller_from(discrete), 3.0, tmp_path, prepare)
    assert result.reason is StopReason.LOST_SAMPLES, result.detail
    corrupted = emulators[0].gyro.corrupted_counters
    assert corrupted == [(corrupted[0] + i) & 0xFF for i in range(20)]
    # the first valid datagram after the 20 corrupt ones stops the loop; the
    # datagrams on their way when the fault was injected (the emulator
    # free-runs: a few at 2 kHz, more on a loaded machine) are taken before
    assert result.detail.startswith(
        f"20 consecutive gyro samples lost before counter {(corrupted[-1] + 1) & 0xFF} "
    ), result.detail
    assert result.samples >= 400
    assert int(samples["counter"][-1]) % 256 == (corrupted[0] - 1) & 0xFF
    assert disabled_at_zero(drives)


@pytest.mark.slow
def test_can_send_error_stops_the_loop_and_the_drives_stop_themselves(discrete, tmp_path):
    with open_rig(DEFAULT) as hw:
        loop = ControlLoop(hw.gyro, hw.amplifiers, controller_from(discrete), loop_settings(DEFAULT))
        loop.az.set_disturbance(Trigger(K0, hw.bus.shutdown))
        result = loop.run(5.0)
        assert result.reason is StopReason.BUS_ERROR, result.detail
        assert result.samples == K0
        # nothing can reach the drives any more: their heartbeat consumer
        # (0.2 s) must disable them
        assert hw.emulator is not None
        deadline = time.monotonic() + DEFAULT.can.consumer_timeout_s + 0.3
        while time.monotonic() < deadline and hw.emulator.az.state.name == "OPERATION_ENABLED":
            time.sleep(0.01)
        for d in (hw.emulator.az, hw.emulator.el):
            assert d.state.name != "OPERATION_ENABLED" and d.current_ref_A == 0.0


@pytest.mark.slow
def test_an_artifact_for_another_sample_rate_is_refused_before_anything_is_enabled(tmp_path):
    cfg_1k = dataclasses.replace(DEFAULT, rig=dataclasses.replace(DEFAULT.rig, sample_rate_hz=1000.0))
    from rig.jobs.design import design_to_directory
    from rig.jobs.run import run_controller
    from rig.session.session import Session

    art = design_to_directory(cfg_1k, tmp_path / "design", plots=False).controller_path
    with pytest.raises(ArtifactError, match=r"1000 Hz.*2000 Hz"):
        run_controller(Session(DEFAULT, tmp_path / "runs"), art, 1.0)
