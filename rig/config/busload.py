"""The CAN bus load of the configured cycle, with worst-case bit stuffing.

A classic CAN data frame with an 11-bit identifier and ``n`` data bytes has
``47 + 8 n`` bits, of which ``34 + 8 n`` (start of frame to CRC) are subject
to stuffing: at worst one stuff bit per four bits after the first, i.e.
``(34 + 8 n - 1) // 4`` more. So 55 bits for a SYNC, 95 for a 4-byte RPDO1,
115 for a 6-byte TPDO1 and 135 for an 8-byte frame (ISO 11898-1).

Per cycle the master sends SYNC and two RPDO1; the two drives answer with a
TPDO1 every ``tpdo_every_n_sync`` SYNCs; the master's and the drives'
heartbeats (1 byte) add a little.
"""

from __future__ import annotations

__all__ = ["MAX_BUS_LOAD", "bus_load", "frame_bits"]

#: The share of the bus the cyclic traffic may take: the rest is for SDO,
#: EMCY and a retransmission, and keeps the cycle's frames well inside the cycle.
MAX_BUS_LOAD = 0.8

#: The emulated and usual drives' heartbeat producer period (0x1017), s.
_DRIVE_HEARTBEAT_PERIOD_S = 0.1


def frame_bits(data_bytes: int) -> int:
    """Bits of a classic CAN data frame (11-bit id), worst-case stuffing, the 3-bit interframe space included."""
    stuffed = 34 + 8 * data_bytes
    return 47 + 8 * data_bytes + (stuffed - 1) // 4


def bus_load(sample_rate_hz: float, bitrate: int, tpdo_every_n_sync: int, heartbeat_period_s: float) -> float:
    """Fraction of the bus the cyclic traffic takes at worst (SYNC, 2 RPDO1, TPDO1s, heartbeats).

    >>> round(bus_load(2000.0, 1_000_000, 10, 0.05), 3)
    0.539
    """
    per_cycle = frame_bits(0) + 2 * frame_bits(4) + 2 * frame_bits(6) / tpdo_every_n_sync
    heartbeats_per_s = 1.0 / heartbeat_period_s + 2.0 / _DRIVE_HEARTBEAT_PERIOD_S
    return (per_cycle * sample_rate_hz + frame_bits(1) * heartbeats_per_s) / bitrate
