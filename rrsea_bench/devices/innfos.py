"""The INNFOS SCA CAN protocol (QDD-NU80-6, the paper's motor), docs/device-protocols.md.

CAN 2.0A at 1 Mbit/s; the 11-bit id is the actuator id (1-255) and replies come back on it.
Byte 0 is the command, parameters are big-endian. Values are fixed point: IQ24 for the
current/velocity/position reads and writes (normalised: current by Current_Max, velocity
by 6000 rpm, position in revolutions), IQ8 for Current_Max and temperatures.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

FULL_SCALE_RPM = 6000.0


class Cmd(enum.IntEnum):
    HEARTBEAT = 0x00
    READ_CURRENT = 0x04
    READ_VELOCITY = 0x05
    READ_POSITION = 0x06
    SET_MODE = 0x07
    SET_CURRENT = 0x08
    SET_VELOCITY = 0x09
    SET_POSITION = 0x0A
    SET_POWER = 0x2A
    READ_POWER = 0x2B
    READ_CURRENT_MAX = 0x53
    READ_MODE = 0x55
    READ_MOTOR_TEMPERATURE = 0x5F
    READ_INVERTER_TEMPERATURE = 0x60
    READ_CVP = 0x94
    CLEAR_ERROR = 0xFE
    READ_ERROR = 0xFF


class Mode(enum.IntEnum):
    CURRENT = 0x01
    VELOCITY = 0x02
    POSITION = 0x03


class ErrorBit(enum.IntFlag):
    """The alarm bits, named and valued as the vendor's SDKs define them (mintasca
    innfos-cpp-sdk actuatordefine.h ErrorsDefine; INNFOS_CAN_SDK_STM32 SCA_Protocol.c
    warnBitAnaly, which also flags any of 0xF800 as a device error)."""

    OVER_VOLTAGE = 0x0001
    UNDER_VOLTAGE = 0x0002
    LOCKED_ROTOR = 0x0004
    OVER_TEMPERATURE = 0x0008
    PARAMETER_READ_WRITE = 0x0010
    MULTI_TURN_COUNT = 0x0020
    INVERTER_TEMPERATURE_SENSOR = 0x0040
    CAN_COMMUNICATION = 0x0080
    MOTOR_TEMPERATURE_SENSOR = 0x0100
    POSITION_STEP_OVER_ONE_TURN = 0x0200  # position mode ignores a step of more than 1 revolution
    DRV_PROTECTION = 0x0400
    ENCODER_FAILURE = 0x0800


def to_iq(x: float, q: int, bits: int = 32) -> int:
    """Fixed point with q fractional bits, saturated to a signed `bits`-bit integer."""
    top = (1 << (bits - 1)) - 1
    return max(-top - 1, min(top, round(x * (1 << q))))


def from_iq(n: int, q: int) -> float:
    return n / (1 << q)


def read(command: Cmd) -> bytes:
    """A one-byte read request."""
    return bytes([command])


def set_power(on: bool) -> bytes:
    return bytes([Cmd.SET_POWER, 1 if on else 0])


def set_mode(mode: Mode) -> bytes:
    return bytes([Cmd.SET_MODE, mode])


def set_current(current_a: float, current_max_a: float) -> bytes:
    """IQ24 of the current normalised by Current_Max (no reply)."""
    return bytes([Cmd.SET_CURRENT]) + struct.pack(">i", to_iq(current_a / current_max_a, 24))


def set_velocity(velocity_rad_s: float) -> bytes:
    rpm = velocity_rad_s * 60.0 / (2.0 * math.pi)
    return bytes([Cmd.SET_VELOCITY]) + struct.pack(">i", to_iq(rpm / FULL_SCALE_RPM, 24))


def set_position(position_rad: float) -> bytes:
    return bytes([Cmd.SET_POSITION]) + struct.pack(">i", to_iq(position_rad / (2.0 * math.pi), 24))


def clear_error() -> bytes:
    return bytes([Cmd.CLEAR_ERROR])


@dataclass(frozen=True)
class Cvp:
    """The combined current-velocity-position reply (command 0x94)."""

    position_rad: float
    velocity_rad_s: float
    current_a: float


def decode_cvp(data: bytes, current_max_a: float) -> Cvp:
    """8 bytes: 0x94, position 24-bit IQ16 revolutions, velocity IQ14 of 6000 rpm, current IQ14
    of Current_Max (all signed, big-endian)."""
    if len(data) != 8 or data[0] != Cmd.READ_CVP:
        raise ValueError(f"INNFOS CVP reply: expected 8 bytes starting 0x94, got {data.hex()}")
    position = int.from_bytes(data[1:4], "big", signed=True)
    velocity = int.from_bytes(data[4:6], "big", signed=True)
    current = int.from_bytes(data[6:8], "big", signed=True)
    return Cvp(position_rad=from_iq(position, 16) * 2.0 * math.pi,
               velocity_rad_s=from_iq(velocity, 14) * FULL_SCALE_RPM * 2.0 * math.pi / 60.0,
               current_a=from_iq(current, 14) * current_max_a)


def encode_cvp(position_rad: float, velocity_rad_s: float, current_a: float, current_max_a: float) -> bytes:
    """What a drive (or its twin) answers to 0x94."""
    rpm = velocity_rad_s * 60.0 / (2.0 * math.pi)
    return (bytes([Cmd.READ_CVP])
            + to_iq(position_rad / (2.0 * math.pi), 16, 24).to_bytes(3, "big", signed=True)
            + to_iq(rpm / FULL_SCALE_RPM, 14, 16).to_bytes(2, "big", signed=True)
            + to_iq(current_a / current_max_a, 14, 16).to_bytes(2, "big", signed=True))


def decode_setpoint(data: bytes) -> tuple[Cmd, float]:
    """(command, normalised value) of a current/velocity/position write."""
    if len(data) != 5 or data[0] not in (Cmd.SET_CURRENT, Cmd.SET_VELOCITY, Cmd.SET_POSITION):
        raise ValueError(f"INNFOS setpoint: expected 5 bytes starting 0x08/0x09/0x0A, got {data.hex()}")
    return Cmd(data[0]), from_iq(struct.unpack(">i", data[1:5])[0], 24)


def decode_error(data: bytes) -> ErrorBit:
    """The error reply, as the STM32 SDK decodes it (R2dataProcess): 0xFF, then an int16 in
    IQ8, Error_Code = (uint16_t)((float)int16 / 256). So `ff 04 00` is LOCKED_ROTOR and
    `ff 00 04` no error. A negative value (first byte >= 0x80) is undefined in C; we take the
    16-bit wrap, which never reads as healthy: one that truncates to 0 (int16 −255 … −1,
    `ff ff 01`) reads as −1's, 0xFFFF."""
    if len(data) != 3 or data[0] != Cmd.READ_ERROR:
        raise ValueError(f"INNFOS error reply: expected 3 bytes starting 0xFF, got {data.hex()}")
    raw = int.from_bytes(data[1:3], "big", signed=True)
    code = math.trunc(raw / 256)
    return ErrorBit((code if code or raw >= 0 else -1) & 0xFFFF)


def encode_error(code: int) -> bytes:
    """The error reply a drive (or its twin) sends, as the SDK's IQ8 reads it. IQ8 in an
    int16 carries 0..0x7F only: the SDKs' own bits 0x0080-0x0800 cannot travel this way."""
    if not 0 <= code <= 0x7F:
        raise ValueError(f"INNFOS error word {code:#06x}: IQ8 in 16 bits carries 0x0000-0x007F only")
    return bytes([Cmd.READ_ERROR]) + (code << 8).to_bytes(2, "big")


def describe_error(code: int) -> str:
    """The names of the bits set, e.g. 'LOCKED_ROTOR|OVER_VOLTAGE'; unnamed bits in hex."""
    names = [bit.name for bit in ErrorBit if code & bit and bit.name]
    rest = code & ~sum(ErrorBit)
    return "|".join(names + ([f"{rest:#06x}"] if rest else [])) or "none"


def encode_temperature(temperature_c: float) -> bytes:
    """The motor-temperature reply (0x5F) a drive (or its twin) sends: IQ8 °C in an int16."""
    return bytes([Cmd.READ_MOTOR_TEMPERATURE]) + to_iq(temperature_c, 8, 16).to_bytes(2, "big", signed=True)


def decode_temperature(data: bytes) -> float:
    """Motor-temperature reply: 0x5F then IQ8 °C (an int16), as the vendor's SDK reads it."""
    if len(data) < 3 or data[0] != Cmd.READ_MOTOR_TEMPERATURE:
        raise ValueError(f"INNFOS motor-temperature reply: got {data.hex()}")
    return from_iq(int.from_bytes(data[1:3], "big", signed=True), 8)


def decode_current_max(data: bytes) -> float:
    """Current_Max reply: 0x53 then IQ8 amperes (an int16 in the wiki's 3-byte read replies)."""
    if len(data) < 3 or data[0] != Cmd.READ_CURRENT_MAX:
        raise ValueError(f"INNFOS Current_Max reply: got {data.hex()}")
    return from_iq(int.from_bytes(data[1:], "big", signed=True), 8)


# -- parameters and identity (bench dump-config / restore-config / check) ----------------------
# Command bytes and scalings from the vendor's STM32 SDK (mintasca INNFOS_CAN_SDK_STM32,
# SCA/SCA_Protocol.h and .c): "class 2" values travel as an int16 in IQ8 (3-byte frames, the bus
# voltage in IQ10), "class 3" as an int32 in IQ24 (5-byte frames), current and velocity values
# normalised by Current_Max and 6000 rpm. A write is answered [command, 1] on success.

READ_SERIAL = 0x02      # R5_ShakeHands: the reply carries the 4-byte serial number
READ_VOLTAGE = 0x45     # R2_Voltage, IQ10 volts
SAVE_PARAMETERS = 0x0D  # W4_Save: the parameters written so far survive a power cycle


@dataclass(frozen=True)
class Param:
    """One drive parameter: its read and write commands and how its value travels."""

    read: int
    write: int
    scale: str   # "iq8" (int16), "iq24" (int32), "current" / "velocity" (IQ24 normalised), "state" (1 byte)


# Names carry the vendor's units: A, rpm, revolutions (rev), °C; gains are the drive's own.
PARAMS: dict[str, Param] = {
    "current_loop_p": Param(0x15, 0x0E, "iq24"),
    "current_loop_i": Param(0x16, 0x0F, "iq24"),
    "velocity_loop_p": Param(0x17, 0x10, "iq24"),
    "velocity_loop_i": Param(0x18, 0x11, "iq24"),
    "position_loop_p": Param(0x19, 0x12, "iq24"),
    "position_loop_i": Param(0x1A, 0x13, "iq24"),
    "velocity_loop_output_low": Param(0x36, 0x30, "iq24"),
    "velocity_loop_output_high": Param(0x37, 0x31, "iq24"),
    "position_loop_output_low": Param(0x38, 0x32, "iq24"),
    "position_loop_output_high": Param(0x39, 0x33, "iq24"),
    "current_limit_a": Param(0x59, 0x58, "current"),
    "velocity_limit_rpm": Param(0x5B, 0x5A, "velocity"),
    "position_limit_high_rev": Param(0x85, 0x83, "iq24"),
    "position_limit_low_rev": Param(0x86, 0x84, "iq24"),
    "position_limit_enabled": Param(0x8B, 0x8C, "state"),
    "current_filter_bandwidth": Param(0x73, 0x72, "iq8"),
    "velocity_filter_bandwidth": Param(0x77, 0x76, "iq8"),
    "position_filter_bandwidth": Param(0x7B, 0x7A, "iq8"),
    "inverter_protect_temperature_c": Param(0x62, 0x61, "iq8"),
    "inverter_recover_temperature_c": Param(0x64, 0x63, "iq8"),
    "motor_protect_temperature_c": Param(0x6C, 0x6B, "iq8"),
    "motor_recover_temperature_c": Param(0x6E, 0x6D, "iq8"),
}


def _raw_from_value(param: Param, value: float, current_max_a: float) -> int:
    if not math.isfinite(value):
        raise ValueError(f"INNFOS parameter value {value} is not finite")
    if param.scale == "current":
        return to_iq(value / current_max_a, 24)
    if param.scale == "velocity":
        return to_iq(value / FULL_SCALE_RPM, 24)
    if param.scale == "iq8":
        return to_iq(value, 8, 16)
    if param.scale == "state":
        return 1 if value else 0
    return to_iq(value, 24)


def _value_from_raw(param: Param, raw: int, current_max_a: float) -> float:
    if param.scale == "current":
        return from_iq(raw, 24) * current_max_a
    if param.scale == "velocity":
        return from_iq(raw, 24) * FULL_SCALE_RPM
    if param.scale == "iq8":
        return from_iq(raw, 8)
    if param.scale == "state":
        return float(raw)
    return from_iq(raw, 24)


def _payload(param: Param, raw: int) -> bytes:
    if param.scale == "state":
        return bytes([raw & 0xFF])
    size = 2 if param.scale == "iq8" else 4
    return raw.to_bytes(size, "big", signed=True)


def encode_param_write(param: Param, value: float, current_max_a: float) -> bytes:
    """The write frame, as SCA_Write_1/2/3 build it. A non-finite value raises ValueError."""
    return bytes([param.write]) + _payload(param, _raw_from_value(param, value, current_max_a))


def encode_param_reply(param: Param, value: float, current_max_a: float) -> bytes:
    """What a drive (or its twin) answers to the parameter's read command."""
    return bytes([param.read]) + _payload(param, _raw_from_value(param, value, current_max_a))


def decode_param_value(param: Param, data: bytes, current_max_a: float) -> float:
    """The value of a read reply (or of a write frame's payload), in the parameter's unit."""
    size = {"state": 1, "iq8": 2}.get(param.scale, 4)
    if len(data) != 1 + size or data[0] not in (param.read, param.write):
        raise ValueError(f"INNFOS parameter reply: expected {1 + size} bytes starting "
                         f"0x{param.read:02X}, got {data.hex()}")
    raw = data[1] if param.scale == "state" else int.from_bytes(data[1:], "big", signed=True)
    return _value_from_raw(param, raw, current_max_a)


def value_range(param: Param, current_max_a: float) -> tuple[float, float]:
    """The values the parameter's encoding carries; beyond them a frame would saturate."""
    if param.scale == "state":
        return 0.0, 1.0
    top = (1 << (15 if param.scale == "iq8" else 31)) - 1
    ends = (_value_from_raw(param, -top - 1, current_max_a), _value_from_raw(param, top, current_max_a))
    return min(ends), max(ends)


def quantum(param: Param, current_max_a: float) -> float:
    """The smallest step the parameter's encoding carries: what a read-back may differ by."""
    return abs(_value_from_raw(param, 1, current_max_a)) if param.scale != "state" else 0.0


def decode_serial(data: bytes) -> str:
    """The serial number of the 0x02 reply (5 bytes), as hex."""
    if len(data) != 5 or data[0] != READ_SERIAL:
        raise ValueError(f"INNFOS serial reply: expected 5 bytes starting 0x02, got {data.hex()}")
    return data[1:].hex().upper()


def decode_voltage(data: bytes) -> float:
    """The bus voltage reply (0x45): an int16 in IQ10 volts."""
    if len(data) != 3 or data[0] != READ_VOLTAGE:
        raise ValueError(f"INNFOS voltage reply: expected 3 bytes starting 0x45, got {data.hex()}")
    return from_iq(int.from_bytes(data[1:], "big", signed=True), 10)
