"""The MIT "mini-cheetah" CAN protocol (bgkatz/motorcontrol, CubeMars AK, many QDD drives);
docs/device-protocols.md has the sources.

Command, 8 bytes big-endian bit fields: p 16, v 12, kp 12, kd 12, t_ff 12, sent on the drive's id.
Reply, sent on the *master's* id (the firmware's CAN_MASTER, 0 unless set), told apart by
byte 0, the motor id: p 16, v 12, torque 12, then by firmware
  DLC 6: nothing more (bgkatz/motorcontrol before 2023-07, and its mbed predecessor),
  DLC 7: bus voltage, 8 bits over 0-40 V (bgkatz/motorcontrol since 08bfade, 2023-07),
  DLC 8: temperature °C and error code (CubeMars AK; as neurobionics/TMotorCANControl reads them).
Floats map to unsigned integers linearly over each field's range. The drive side (the
firmware's pack_reply / unpack_cmd, Core/Src/can.c, math_ops.c) computes in float32 and does
not clamp: beyond ±p_max the position field wraps, with a period of 2·p_max·65536/65535.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
SET_ZERO = bytes([0xFF] * 7 + [0xFE])   # the firmware honours it only out of motor mode
REPLY_DLCS = (6, 7, 8)
BUS_VOLTAGE_MAX_V = 40.0                # VB_MAX of the firmware's can.h

# The DLC-8 error byte of CubeMars drives, as neurobionics/TMotorCANControl names it.
CUBEMARS_ERRORS = {1: "over temperature", 2: "over current", 3: "over voltage", 4: "under voltage",
                   5: "encoder fault", 6: "phase current unbalance"}

_F32 = np.float32


def _range(default: float, lo: float, hi: float) -> float:
    # The bench file's loader (config.from_table) checks a field's "range"; a range of zero
    # width would divide by zero in every conversion, a negative one swap every sign.
    return field(default=default, metadata={"range": (lo, hi)})


@dataclass(frozen=True)
class MitLimits:
    """A model's ranges; the defaults are the common ones (check the drive's manual)."""

    p_max_rad: float = _range(12.5, 0.1, 1e4)
    v_max_rad_s: float = _range(50.0, 0.1, 1e4)
    kp_max: float = _range(500.0, 0.1, 1e5)
    kd_max: float = _range(5.0, 0.01, 1e4)
    t_max_nm: float = _range(18.0, 0.01, 1e4)


@dataclass(frozen=True)
class MitReply:
    motor_id: int
    position_counts: int      # the raw 16-bit field: the host unwraps it (see position_period_rad)
    position_rad: float
    velocity_rad_s: float
    torque_nm: float          # the drive reports torque (current × its torque constant)
    bus_voltage_v: float | None = None   # DLC 7
    temperature_c: int | None = None     # DLC 8
    error: int | None = None             # DLC 8, 0 = healthy


def position_period_rad(limits: MitLimits = MitLimits()) -> float:
    """How far the drive turns between two identical position fields: 65536 counts of
    2·p_max/65535 each (the firmware's 16-bit field, not clamped, wraps modulo 2^16)."""
    return 2.0 * limits.p_max_rad * 65536.0 / 65535.0


def counts_to_position_rad(counts: int, limits: MitLimits = MitLimits()) -> float:
    """The position of an unwrapped count (any integer), as the host reads the field."""
    return counts * (2.0 * limits.p_max_rad) / 65535.0 - limits.p_max_rad


def float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """Host side: clamp to [x_min, x_max], then scale to 0 .. 2^bits - 1, truncating as the
    firmware does. A non-finite value raises ValueError: it has no place on the bus."""
    if not math.isfinite(x):
        raise ValueError(f"MIT command: {x} is not a finite number")
    x = min(max(x, x_min), x_max)
    return int((x - x_min) * ((1 << bits) - 1) / (x_max - x_min))


def uint_to_float(u: int, x_min: float, x_max: float, bits: int) -> float:
    return u * (x_max - x_min) / ((1 << bits) - 1) + x_min


def drive_float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """Drive side, as math_ops.c: (int)((x - x_min) * (float)(2^bits - 1) / span) in float32,
    not clamped (the caller masks the fields, as the C assignment to uint8_t does)."""
    span = _F32(x_max) - _F32(x_min)
    return int((_F32(x) - _F32(x_min)) * _F32((1 << bits) - 1) / span)   # int() truncates, as (int)


def drive_uint_to_float(u: int, x_min: float, x_max: float, bits: int) -> float:
    """Drive side, as math_ops.c: ((float)u) * span / (float)(2^bits - 1) + x_min in float32."""
    span = _F32(x_max) - _F32(x_min)
    return float(_F32(u) * span / _F32((1 << bits) - 1) + _F32(x_min))


def encode_command(p_rad: float, v_rad_s: float, kp: float, kd: float, t_ff_nm: float,
                   limits: MitLimits = MitLimits()) -> bytes:
    """The 8-byte command frame (host side: every value clamped to its field's range)."""
    p = float_to_uint(p_rad, -limits.p_max_rad, limits.p_max_rad, 16)
    v = float_to_uint(v_rad_s, -limits.v_max_rad_s, limits.v_max_rad_s, 12)
    k_p = float_to_uint(kp, 0.0, limits.kp_max, 12)
    k_d = float_to_uint(kd, 0.0, limits.kd_max, 12)
    t = float_to_uint(t_ff_nm, -limits.t_max_nm, limits.t_max_nm, 12)
    return bytes([p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (k_p >> 8), k_p & 0xFF,
                  k_d >> 4, ((k_d & 0xF) << 4) | (t >> 8), t & 0xFF])


def torque_command(t_ff_nm: float, limits: MitLimits = MitLimits()) -> bytes:
    """Pure torque: kp = kd = 0, so position and velocity are ignored."""
    return encode_command(0.0, 0.0, 0.0, 0.0, t_ff_nm, limits)


def decode_command(data: bytes, limits: MitLimits = MitLimits()) -> tuple[float, float, float, float, float]:
    """(p, v, kp, kd, t_ff) of a command frame, as the drive's unpack_cmd computes them."""
    if len(data) != 8:
        raise ValueError(f"MIT command: {len(data)} bytes, expected 8")
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    k_p = ((data[3] & 0xF) << 8) | data[4]
    k_d = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return (drive_uint_to_float(p, -limits.p_max_rad, limits.p_max_rad, 16),
            drive_uint_to_float(v, -limits.v_max_rad_s, limits.v_max_rad_s, 12),
            drive_uint_to_float(k_p, 0.0, limits.kp_max, 12),
            drive_uint_to_float(k_d, 0.0, limits.kd_max, 12),
            drive_uint_to_float(t, -limits.t_max_nm, limits.t_max_nm, 12))


def encode_reply(motor_id: int, p_rad: float, v_rad_s: float, t_nm: float, *, dlc: int = 8,
                 bus_voltage_v: float = 24.0, temperature_c: int = 0, error: int = 0,
                 limits: MitLimits = MitLimits()) -> bytes:
    """What the drive answers, as its pack_reply builds it: float32, no clamping, so the
    position field wraps; a velocity or torque beyond its range garbles the frame as on the
    drive (whose own limits keep them in range)."""
    if dlc not in REPLY_DLCS:
        raise ValueError(f"MIT reply: DLC {dlc}, expected one of {REPLY_DLCS}")
    p = drive_float_to_uint(p_rad, -limits.p_max_rad, limits.p_max_rad, 16)
    v = drive_float_to_uint(v_rad_s, -limits.v_max_rad_s, limits.v_max_rad_s, 12)
    t = drive_float_to_uint(t_nm, -limits.t_max_nm, limits.t_max_nm, 12)
    frame = [motor_id, p >> 8, p, v >> 4, ((v & 0xF) << 4) + (t >> 8), t]
    if dlc == 7:
        frame.append(drive_float_to_uint(bus_voltage_v, 0.0, BUS_VOLTAGE_MAX_V, 8))
    elif dlc == 8:
        frame += [temperature_c, error]
    return bytes(b & 0xFF for b in frame)


def decode_reply(data: bytes, limits: MitLimits = MitLimits()) -> MitReply:
    """A reply of 6, 7 or 8 bytes (see the module's docstring), as the host reads it."""
    if len(data) not in REPLY_DLCS:
        raise ValueError(f"MIT reply: {len(data)} bytes, expected 6, 7 or 8")
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return MitReply(
        motor_id=data[0],
        position_counts=p,
        position_rad=uint_to_float(p, -limits.p_max_rad, limits.p_max_rad, 16),
        velocity_rad_s=uint_to_float(v, -limits.v_max_rad_s, limits.v_max_rad_s, 12),
        torque_nm=uint_to_float(t, -limits.t_max_nm, limits.t_max_nm, 12),
        bus_voltage_v=uint_to_float(data[6], 0.0, BUS_VOLTAGE_MAX_V, 8) if len(data) == 7 else None,
        temperature_c=data[6] if len(data) == 8 else None,
        error=data[7] if len(data) == 8 else None,
    )
