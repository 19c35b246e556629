"""RLS AksIM-2 absolute encoder on asynchronous serial, docs/device-protocols.md.

The host sends 'd'; the encoder answers 6 bytes: 'd', a 24-bit big-endian field holding the
position left-aligned in bits 23:2, nE (bit 1, low = position invalid) and nW (bit 0, low =
valid but near a limit), then a 16-bit status word.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

REQUEST = b"d"
REPLY_BYTES = 6
POSITION_BITS = 22


@dataclass(frozen=True)
class AksimReading:
    counts: int           # position in 2^22 counts per revolution
    error: bool           # nE low: the position is not valid
    warning: bool         # nW low: valid, but an operating condition is near its limit
    status: int

    @property
    def angle_rad(self) -> float:
        """Position in [0, 2π)."""
        return self.counts * (2.0 * math.pi / (1 << POSITION_BITS))


def decode_reply(data: bytes) -> AksimReading:
    if len(data) != REPLY_BYTES or data[0:1] != REQUEST:
        raise ValueError(f"AksIM-2 reply: expected 6 bytes starting 'd', got {data.hex()}")
    field = int.from_bytes(data[1:4], "big")
    return AksimReading(counts=field >> 2, error=not field & 0x2, warning=not field & 0x1,
                        status=int.from_bytes(data[4:6], "big"))


def encode_reply(angle_rad: float, resolution_bits: int = POSITION_BITS, *, error: bool = False,
                 warning: bool = False, status: int = 0) -> bytes:
    """What an encoder (or its twin) answers: the angle quantised to `resolution_bits`,
    left-aligned in the 22-bit position field."""
    turns = (angle_rad / (2.0 * math.pi)) % 1.0
    counts = int(turns * (1 << resolution_bits)) << (POSITION_BITS - resolution_bits)
    counts &= (1 << POSITION_BITS) - 1
    field = (counts << 2) | (0 if error else 0x2) | (0 if warning else 0x1)
    return REQUEST + field.to_bytes(3, "big") + (status & 0xFFFF).to_bytes(2, "big")
