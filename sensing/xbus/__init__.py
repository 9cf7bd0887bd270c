"""The XSens MTi-G-710's wire format: Xbus messages, MTData2 data items.

The bench's IMU simulator encodes with it, navigation decodes with it;
nothing else reads the bytes (protocol.py has the format).
"""

from sensing.xbus.protocol import (
    MID_MTDATA2,
    SAMPLE_TIME_FINE_HZ,
    SAMPLE_TIME_FINE_WRAP_S,
    MtData2,
    XbusCounters,
    XbusDecoder,
    encode_message,
    encode_mtdata2,
    euler_from_quaternion,
    quaternion_from_euler,
)

__all__ = [
    "MID_MTDATA2",
    "SAMPLE_TIME_FINE_HZ",
    "SAMPLE_TIME_FINE_WRAP_S",
    "MtData2",
    "XbusCounters",
    "XbusDecoder",
    "encode_message",
    "encode_mtdata2",
    "euler_from_quaternion",
    "quaternion_from_euler",
]
