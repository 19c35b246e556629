"""ATI Net F/T raw data transfer (RDT) over UDP, docs/device-protocols.md.

Request, 8 bytes big-endian: header 0x1234, command (0 stop, 1 or 2 stream, 0x42 bias), sample
count: the sensor sends that many records, 0 = until stopped (ATI's own NetFTSensor.java asks
for one record with command 1, count 1). Each record, 36 bytes: RDT sequence, F/T sequence,
status, then Fx Fy Fz Tx Ty Tz as int32 counts (divide by counts per force / per torque).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

PORT = 49152
HEADER = 0x1234
_REQUEST = struct.Struct(">HHI")
_RECORD = struct.Struct(">III6i")
RECORD_BYTES = _RECORD.size


class RdtCommand(enum.IntEnum):
    STOP = 0x0000
    STREAM_SLOW = 0x0001    # "main-loop-driven" in ATI's Java sample: its single-record read
    STREAM = 0x0002         # high-speed real-time streaming
    BIAS = 0x0042           # software bias (tare); the count is ignored


STREAMING = (RdtCommand.STREAM_SLOW, RdtCommand.STREAM)


@dataclass(frozen=True)
class RdtRecord:
    rdt_sequence: int
    ft_sequence: int
    status: int           # 0 = healthy; any bit set is an error the sensor reports
    counts: tuple[int, int, int, int, int, int]  # Fx Fy Fz Tx Ty Tz


def encode_request(command: RdtCommand, sample_count: int = 0) -> bytes:
    return _REQUEST.pack(HEADER, command, sample_count)


def decode_request(data: bytes) -> tuple[RdtCommand, int]:
    if len(data) != _REQUEST.size:
        raise ValueError(f"RDT request: {len(data)} bytes, expected 8")
    header, command, count = _REQUEST.unpack(data)
    if header != HEADER:
        raise ValueError(f"RDT request: header {header:#06x}, expected 0x1234")
    return RdtCommand(command), count


def encode_record(rdt_sequence: int, ft_sequence: int, status: int,
                  counts: tuple[int, int, int, int, int, int]) -> bytes:
    return _RECORD.pack(rdt_sequence & 0xFFFFFFFF, ft_sequence & 0xFFFFFFFF, status, *counts)


def decode_record(data: bytes) -> RdtRecord:
    if len(data) != RECORD_BYTES:
        raise ValueError(f"RDT record: {len(data)} bytes, expected 36")
    rdt, ft, status, *counts = _RECORD.unpack(data)
    return RdtRecord(rdt, ft, status, tuple(counts))
