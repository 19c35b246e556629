"""The MIT "mini-cheetah" CAN protocol (CubeMars AK and many QDD drives), SPEC.md §5.

Command, 8 bytes big-endian bit fields: p 16, v 12, kp 12, kd 12, t_ff 12.
Reply: B0 motor id, p 16, v 12, i 12, then (CubeMars) B6 temperature °C, B7 error code.
Floats map to unsigned integers linearly over each field's range, clamped first.
"""

from __future__ import annotations

from dataclasses import dataclass

ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
SET_ZERO = bytes([0xFF] * 7 + [0xFE])


@dataclass(frozen=True)
class MitLimits:
    """A model's ranges; the defaults are the common ones (check the drive's manual)."""

    p_max_rad: float = 12.5
    v_max_rad_s: float = 50.0
    kp_max: float = 500.0
    kd_max: float = 5.0
    t_max_nm: float = 18.0


@dataclass(frozen=True)
class MitReply:
    motor_id: int
    position_rad: float
    velocity_rad_s: float
    torque_nm: float   # the drive reports torque (current × its torque constant)
    temperature_c: int | None = None
    error: int | None = None


def float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """Clamp to [x_min, x_max], then scale to 0 .. 2^bits - 1 (truncating, as the firmware)."""
    x = min(max(x, x_min), x_max)
    return int((x - x_min) * ((1 << bits) - 1) / (x_max - x_min))


def uint_to_float(u: int, x_min: float, x_max: float, bits: int) -> float:
    return u * (x_max - x_min) / ((1 << bits) - 1) + x_min


def encode_command(p_rad: float, v_rad_s: float, kp: float, kd: float, t_ff_nm: float,
                   limits: MitLimits = MitLimits()) -> bytes:
    """The 8-byte command frame."""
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
    """(p, v, kp, kd, t_ff) of a command frame: what a drive (or its twin) receives."""
    if len(data) != 8:
        raise ValueError(f"MIT command: {len(data)} bytes, expected 8")
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    k_p = ((data[3] & 0xF) << 8) | data[4]
    k_d = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return (uint_to_float(p, -limits.p_max_rad, limits.p_max_rad, 16),
            uint_to_float(v, -limits.v_max_rad_s, limits.v_max_rad_s, 12),
            uint_to_float(k_p, 0.0, limits.kp_max, 12),
            uint_to_float(k_d, 0.0, limits.kd_max, 12),
            uint_to_float(t, -limits.t_max_nm, limits.t_max_nm, 12))


def encode_reply(motor_id: int, p_rad: float, v_rad_s: float, t_nm: float,
                 temperature_c: int = 0, error: int = 0, limits: MitLimits = MitLimits()) -> bytes:
    p = float_to_uint(p_rad, -limits.p_max_rad, limits.p_max_rad, 16)
    v = float_to_uint(v_rad_s, -limits.v_max_rad_s, limits.v_max_rad_s, 12)
    t = float_to_uint(t_nm, -limits.t_max_nm, limits.t_max_nm, 12)
    return bytes([motor_id & 0xFF, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF,
                  temperature_c & 0xFF, error & 0xFF])


def decode_reply(data: bytes, limits: MitLimits = MitLimits()) -> MitReply:
    """A reply of 6 bytes (original firmware) or 8 (CubeMars: temperature and error code)."""
    if len(data) not in (6, 8):
        raise ValueError(f"MIT reply: {len(data)} bytes, expected 6 or 8")
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return MitReply(
        motor_id=data[0],
        position_rad=uint_to_float(p, -limits.p_max_rad, limits.p_max_rad, 16),
        velocity_rad_s=uint_to_float(v, -limits.v_max_rad_s, limits.v_max_rad_s, 12),
        torque_nm=uint_to_float(t, -limits.t_max_nm, limits.t_max_nm, 12),
        temperature_c=data[6] if len(data) == 8 else None,
        error=data[7] if len(data) == 8 else None,
    )
