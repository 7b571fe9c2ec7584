"""The gyro's sample rate from its datagrams' arrival: the estimator against
arrival models with a known true rate (even spacing, a USB adapter's latency
timer, a reader held up, lost datagrams), and the measurement's reading."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.errors import GyroConfigError, GyroTimeoutError
from drivers.roles import RateSample
from drivers.stim300 import estimate_period_s, measure_sample_rate


def emission_times(rate_hz: float, n: int, t0: float = 10.0) -> np.ndarray:
    return t0 + np.arange(n) / rate_hz


def test_evenly_spaced_arrivals_give_the_period_exactly() -> None:
    t = emission_times(2000.0, 400)
    assert estimate_period_s(list(t), list(range(400))) == pytest.approx(1 / 2000, rel=1e-9)


@pytest.mark.parametrize("rate_hz", [125.0, 250.0, 500.0, 1000.0, 2000.0])
def test_a_latency_timer_batching_arrivals_every_16_ms_moves_the_estimate_by_under_5_percent(rate_hz: float) -> None:
    # an FTDI adapter without low-latency mode hands bytes over every 16 ms:
    # each datagram arrives at the next multiple of 16 ms after it was sent
    n = max(200, round(0.2 * rate_hz)) + 1
    t = np.ceil(emission_times(rate_hz, n, 0.0123) / 0.016) * 0.016
    period = estimate_period_s(list(t), list(range(n)))
    assert period * rate_hz == pytest.approx(1.0, abs=0.05)
    if rate_hz >= 500.0:  # 8 or more a batch: the median of single intervals is 0
        assert float(np.median(np.diff(t))) == 0.0


def test_a_reader_held_up_for_80_ms_of_a_200_ms_window_does_not_move_the_estimate() -> None:
    rate_hz, n = 2000.0, 401
    t = emission_times(rate_hz, n)
    stalled = (t > t[100]) & (t < t[100] + 0.08)
    t[stalled] = t[100] + 0.08  # all that came during the stall is read at its end
    assert estimate_period_s(list(t), list(range(n))) * rate_hz == pytest.approx(1.0, abs=1e-9)
    # a least-squares slope would not be robust to it: it moves by percents
    slope = np.polyfit(np.arange(n), t, 1)[0]
    assert abs(slope * rate_hz - 1.0) > 0.01


def test_lost_datagrams_are_counted_by_their_indices() -> None:
    rate_hz = 1000.0
    keep = [i for i in range(300) if i % 7 != 3]  # every seventh lost
    t = emission_times(rate_hz, 300)[keep]
    assert estimate_period_s(list(t), keep) * rate_hz == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize(
    ("times", "indices", "message"),
    [
        ([0.0, 1.0, 2.0], [0, 1, 2], "3 times and 3 indices given, at least 4"),
        ([0.0, 1.0, 2.0, 3.0], [0, 1, 2], "4 times and 3 indices given"),
        ([0.0, 1.0, 2.0, 3.0], [0, 1, 1, 2], "indices must increase strictly"),
    ],
)
def test_unusable_input_is_refused_in_one_line(times: list[float], indices: list[int], message: str) -> None:
    with pytest.raises(GyroConfigError, match=message):
        estimate_period_s(times, indices)


class ScriptedGyro:
    """A RateGyro that returns scripted samples and then times out."""

    def __init__(self, samples: list[RateSample]) -> None:
        self.samples = list(samples)
        self.timeouts: list[float] = []

    def read(self, timeout_s: float) -> RateSample:
        self.timeouts.append(timeout_s)
        if not self.samples:
            raise GyroTimeoutError(f"no datagram within {timeout_s} s")
        return self.samples.pop(0)


def scripted(rate_hz: float, n: int, lost_every: int = 0) -> list[RateSample]:
    out: list[RateSample] = []
    k, counter = 0, 0
    while len(out) < n:
        lost = 1 if lost_every and len(out) and len(out) % lost_every == 0 else 0
        k += lost
        counter = (counter + lost) & 0xFF
        out.append(RateSample(5.0 + k / rate_hz, 0.0, 0.0, counter, 0, 0.0, lost))
        k += 1
        counter = (counter + 1) & 0xFF
    return out


def test_the_measurement_reads_the_samples_and_the_span_asked_for() -> None:
    gyro = ScriptedGyro(scripted(1000.0, 1000, lost_every=50))
    m = measure_sample_rate(gyro, samples=200, min_span_s=0.3, first_timeout_s=0.05, timeout_s=0.02)
    assert m is not None
    assert m.rate_hz == pytest.approx(1000.0, rel=1e-6)
    assert m.span_s >= 0.3 and m.samples < 1000  # stopped once both were reached (300 ms: about 295 samples)
    assert m.lost == sum(1 for i in range(1, m.samples) if i % 50 == 0)
    assert gyro.timeouts[0] == 0.05 and set(gyro.timeouts[1:]) == {0.02}


def test_a_silent_gyro_is_not_free_running_and_a_gyro_that_stops_is_an_error() -> None:
    assert measure_sample_rate(ScriptedGyro([]), first_timeout_s=0.01) is None
    with pytest.raises(GyroTimeoutError):
        measure_sample_rate(ScriptedGyro(scripted(2000.0, 50)))
    with pytest.raises(GyroConfigError, match="samples = 3, at least 4"):
        measure_sample_rate(ScriptedGyro([]), samples=3)


def test_the_counter_wraps_without_harm() -> None:
    # 600 samples: the u8 counter wraps twice; the indices come from lost_before, not the counter
    gyro = ScriptedGyro(scripted(500.0, 600))
    m = measure_sample_rate(gyro, samples=600, min_span_s=0.0)
    assert m is not None and math.isclose(m.rate_hz, 500.0, rel_tol=1e-9)
