"""STIM300-family rate gyro: CRC, datagram codecs, stream parser and device class.

The wire format is in docs/wire-contract.md. The
emulator uses the codecs (:func:`encode_rate_datagram`) and never the device
class; the control loop uses :class:`Stim300Gyro` through the
:class:`drivers.roles.RateGyro` protocol.
"""

from drivers.stim300.codec import (
    CRLF,
    DATAGRAM_FORMATS,
    RATE_DATAGRAM_ID,
    RATE_DATAGRAM_LENGTH,
    RATE_RAW_MAX,
    RATE_RAW_MIN,
    RAW_PER_DEG_S,
    DatagramFormat,
    GyroStatus,
    RateDatagram,
    decode_datagram,
    decode_rate_datagram,
    encode_datagram,
    encode_rate_datagram,
    encode_rate_datagram_deg_s,
    rate_raw_from_deg_s,
    rate_raw_from_rad_s,
)
from drivers.stim300.crc import crc32, crc32_mpeg2, crc32_mpeg2_table, crc_pad_length
from drivers.stim300.device import (
    DEFAULT_BAUDRATE,
    AxisMapping,
    GyroChannel,
    SerialPortLike,
    Stim300Gyro,
    enable_low_latency,
    open_serial_port,
    open_stim300,
)
from drivers.stim300.parser import ParsedSample, Stim300Parser, Stim300Stats
from drivers.stim300.sample_rate import (
    SampleRateMeasurement,
    estimate_period_s,
    measure_sample_rate,
)

__all__ = [
    "CRLF",
    "DATAGRAM_FORMATS",
    "DEFAULT_BAUDRATE",
    "RATE_DATAGRAM_ID",
    "RATE_DATAGRAM_LENGTH",
    "RATE_RAW_MAX",
    "RATE_RAW_MIN",
    "RAW_PER_DEG_S",
    "AxisMapping",
    "DatagramFormat",
    "GyroChannel",
    "GyroStatus",
    "ParsedSample",
    "RateDatagram",
    "SampleRateMeasurement",
    "SerialPortLike",
    "Stim300Gyro",
    "Stim300Parser",
    "Stim300Stats",
    "crc32",
    "crc32_mpeg2",
    "crc32_mpeg2_table",
    "crc_pad_length",
    "decode_datagram",
    "decode_rate_datagram",
    "enable_low_latency",
    "encode_datagram",
    "encode_rate_datagram",
    "encode_rate_datagram_deg_s",
    "estimate_period_s",
    "measure_sample_rate",
    "open_serial_port",
    "open_stim300",
    "rate_raw_from_deg_s",
    "rate_raw_from_rad_s",
]
