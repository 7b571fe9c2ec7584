"""The rate at which a free-running gyro sends, measured from its datagrams' arrival.

A STIM300 sends at the sample rate it is configured for (125, 250, 500, 1000
or 2000 Hz), whatever the master expects; nothing in a datagram says which.
The arrival times say it: datagram ``k`` (its counter unwrapped, lost ones
included) is sent at ``t0 + k T``, and arrives some non-negative delay later
(the line, a USB adapter's latency timer, a reader that was not scheduled).

The estimator is robust to those delays: the period is the median of the
slopes between samples half a window apart, ``(t[i+h] - t[i]) / (k[i+h] -
k[i])`` with ``h = n // 2``. A block of samples delayed together (a burst
after a stall of the reader, or a latency timer's batch) spoils only the
slopes with an end inside it, fewer than half of them as long as the block
is shorter than half the window, so the median does not see it; the median
of single intervals would (a batch's intervals are all near zero).
"""

from __future__ import annotations

import itertools
import statistics
from dataclasses import dataclass

from drivers.errors import GyroConfigError, GyroTimeoutError
from drivers.roles import RateGyro

__all__ = ["STIM300_RATES_HZ", "SampleRateMeasurement", "estimate_period_s", "measure_sample_rate"]

#: The rates a STIM300 can be set to, Hz.
STIM300_RATES_HZ = (125.0, 250.0, 500.0, 1000.0, 2000.0)


@dataclass(frozen=True, slots=True)
class SampleRateMeasurement:
    """What :func:`measure_sample_rate` saw.

    Attributes
    ----------
    rate_hz : the estimated sample rate
    samples : datagrams read
    span_s : time from the first to the last one's arrival
    lost : datagrams lost in between (counter gaps)
    """

    rate_hz: float
    samples: int
    span_s: float
    lost: int


def estimate_period_s(times_s: list[float], indices: list[int]) -> float:
    """The sample period from arrival times and unwrapped datagram indices.

    Parameters
    ----------
    times_s : arrival time of each sample, non-decreasing
    indices : each sample's index on the sender's clock (the counter
        unwrapped, lost samples counted), strictly increasing

    Returns
    -------
    float : the median of the half-window slopes, s per sample

    Raises
    ------
    GyroConfigError
        fewer than 4 samples, lists of different lengths, or indices not
        increasing
    """
    n = len(times_s)
    if n < 4 or len(indices) != n:
        raise GyroConfigError(
            f"sample period: {n} times and {len(indices)} indices given, at least 4 of each (as many) expected"
        )
    if any(b <= a for a, b in itertools.pairwise(indices)):
        raise GyroConfigError("sample period: datagram indices must increase strictly")
    h = n // 2
    return statistics.median((times_s[i + h] - times_s[i]) / (indices[i + h] - indices[i]) for i in range(n - h))


def measure_sample_rate(
    gyro: RateGyro,
    *,
    samples: int = 200,
    min_span_s: float = 0.2,
    first_timeout_s: float = 0.1,
    timeout_s: float = 0.1,
) -> SampleRateMeasurement | None:
    """Read a free-running gyro for a while and estimate the rate it sends at.

    Reads until at least ``samples`` datagrams have arrived over at least
    ``min_span_s`` (whichever takes longer), then estimates with
    :func:`estimate_period_s`. The caller drops what was waiting before (and
    what arrives after) as it needs: this only reads.

    Parameters
    ----------
    gyro : the gyro (``time_s`` of its samples is their arrival)
    samples : at least this many datagrams (>= 4)
    min_span_s : over at least this long, s
    first_timeout_s : a gyro that sends nothing for this long is not free
        running (an emulator that answers each SYNC): None is returned
    timeout_s : longest wait for each later datagram

    Returns
    -------
    SampleRateMeasurement, or None if no datagram came within ``first_timeout_s``

    Raises
    ------
    GyroTimeoutError
        the gyro stopped sending after its first datagram
    GyroPortError
        the port cannot be read
    GyroConfigError
        ``samples`` < 4
    """
    if samples < 4:
        raise GyroConfigError(f"sample rate measurement: samples = {samples}, at least 4 expected")
    try:
        first = gyro.read(first_timeout_s)
    except GyroTimeoutError:
        return None
    times, indices = [first.time_s], [0]
    k, lost = 0, 0
    while len(times) < samples or times[-1] - times[0] < min_span_s:
        s = gyro.read(timeout_s)
        k += 1 + s.lost_before
        lost += s.lost_before
        times.append(s.time_s)
        indices.append(k)
    period_s = estimate_period_s(times, indices)
    span_s = times[-1] - times[0]
    rate_hz = 1.0 / period_s if period_s > 0.0 else float("inf")
    return SampleRateMeasurement(rate_hz, len(times), span_s, lost)
