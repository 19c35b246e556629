"""Motor-driver frame codecs on their documented layouts: known frames, round trips, clamping;
and against the makers' own code (the MIT firmware's packing, the INNFOS SDK's decoding, ATI's
RDT requests), transcribed from their sources. The INNFOS drive's parameters:
tests/devices/test_innfos_parameters.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rrsea_bench.devices import aksim2, innfos, mit, netft

LIMITS = mit.MitLimits()


def test_mit_zero_torque_command_is_the_well_known_frame() -> None:
    # p = v = t = 0 sit mid-range, kp = kd = 0: 7F FF 7F F0 00 00 07 FF.
    assert mit.torque_command(0.0) == bytes.fromhex("7fff7ff0000007ff")


def test_mit_fields_sit_where_the_layout_says() -> None:
    frame = mit.encode_command(12.5, -50.0, 500.0, 0.0, 18.0)
    assert frame[0:2] == b"\xff\xff"                 # p: 16 bits, top of range
    assert frame[2] == 0x00 and frame[3] >> 4 == 0x0  # v: 12 bits, bottom of range
    assert ((frame[3] & 0xF) << 8 | frame[4]) == 0xFFF  # kp: 12 bits, top
    assert (frame[5] << 4 | frame[6] >> 4) == 0x000     # kd: 12 bits, bottom
    assert ((frame[6] & 0xF) << 8 | frame[7]) == 0xFFF  # t: 12 bits, top


def test_mit_clamps_at_the_range_ends() -> None:
    assert mit.torque_command(1e3) == mit.torque_command(LIMITS.t_max_nm)
    assert mit.torque_command(-1e3) == mit.torque_command(-LIMITS.t_max_nm)
    assert mit.decode_command(mit.torque_command(-1e3))[4] == pytest.approx(-LIMITS.t_max_nm)


@given(st.floats(-12.5, 12.5), st.floats(-50, 50), st.floats(0, 500), st.floats(0, 5), st.floats(-18, 18))
def test_mit_command_round_trips_within_one_count(p: float, v: float, kp: float, kd: float, t: float) -> None:
    decoded = mit.decode_command(mit.encode_command(p, v, kp, kd, t))
    counts = (25 / 65535, 100 / 4095, 500 / 4095, 5 / 4095, 36 / 4095)
    for got, want, count in zip(decoded, (p, v, kp, kd, t), counts, strict=True):
        slack = 1e-6 * max(1.0, abs(want))   # the drive decodes in float32
        assert want - count - slack <= got <= want + slack  # the host truncates, as the firmware


def test_mit_reply_of_6_7_and_8_bytes() -> None:
    frame = mit.encode_reply(7, 1.0, -2.0, 3.0, temperature_c=41, error=2)
    r = mit.decode_reply(frame)
    assert (r.motor_id, r.temperature_c, r.error, r.bus_voltage_v) == (7, 41, 2, None)
    assert r.position_rad == pytest.approx(1.0, abs=25 / 65535)
    assert r.velocity_rad_s == pytest.approx(-2.0, abs=100 / 4095)
    assert r.torque_nm == pytest.approx(3.0, abs=36 / 4095)
    short = mit.decode_reply(frame[:6])
    assert short.temperature_c is None and short.position_rad == r.position_rad
    seven = mit.decode_reply(mit.encode_reply(7, 1.0, -2.0, 3.0, dlc=7, bus_voltage_v=24.0))
    assert seven.bus_voltage_v == pytest.approx(24.0, abs=40 / 255) and seven.error is None
    with pytest.raises(ValueError, match="expected 6, 7 or 8"):
        mit.decode_reply(frame[:5])


def test_mit_special_frames() -> None:
    assert mit.ENTER_MOTOR_MODE.hex() == "fffffffffffffffc"
    assert mit.EXIT_MOTOR_MODE.hex() == "fffffffffffffffd"
    assert mit.SET_ZERO.hex() == "fffffffffffffffe"


def test_innfos_writes_are_command_byte_then_big_endian_iq24() -> None:
    assert innfos.set_power(True).hex() == "2a01"
    assert innfos.set_power(False).hex() == "2a00"
    assert innfos.set_mode(innfos.Mode.CURRENT).hex() == "0701"
    assert innfos.set_current(5.0, current_max_a=10.0).hex() == "0800800000"   # 0.5 in IQ24
    assert innfos.set_current(-5.0, current_max_a=10.0).hex() == "08ff800000"
    assert innfos.set_position(2 * math.pi).hex() == "0a01000000"              # 1 revolution
    # The maker's own examples (INNFOS wiki, CAN protocol): 5 R and, in Appendix D, 60 R.
    assert innfos.set_position(5 * 2 * math.pi).hex() == "0a05000000"
    assert innfos.set_position(60 * 2 * math.pi).hex() == "0a3c000000"
    assert innfos.set_velocity(6000 * 2 * math.pi / 60).hex() == "0901000000"  # full scale
    assert innfos.read(innfos.Cmd.READ_CVP).hex() == "94"
    assert innfos.decode_setpoint(innfos.set_current(2.5, 10.0)) == (innfos.Cmd.SET_CURRENT, 0.25)


@given(st.floats(-100, 100), st.floats(-300, 300), st.floats(-30, 30))
def test_innfos_cvp_round_trips(position: float, velocity: float, current: float) -> None:
    cvp = innfos.decode_cvp(innfos.encode_cvp(position, velocity, current, 33.0), 33.0)
    assert cvp.position_rad == pytest.approx(position, abs=2 * math.pi / 65536)
    assert cvp.velocity_rad_s == pytest.approx(velocity, abs=6000 * 2 * math.pi / 60 / 16384)
    assert cvp.current_a == pytest.approx(current, abs=33.0 / 16384)


def test_innfos_saturates_instead_of_wrapping() -> None:
    huge = innfos.decode_cvp(innfos.encode_cvp(1e9, 0.0, 0.0, 33.0), 33.0)
    assert huge.position_rad == pytest.approx((2**23 - 1) / 65536 * 2 * math.pi)
    assert innfos.to_iq(1e9, 24) == 2**31 - 1 and innfos.to_iq(-1e9, 24) == -(2**31)


def test_innfos_temperature_below_zero_is_below_zero() -> None:
    """0x5F then IQ8 °C, a signed int16: -5 °C is 0xFB00 (a cold lab, or a sensor's fault reading),
    never 251 °C (which the winding limit would stop a run for). Planted: decoded unsigned."""
    assert innfos.decode_temperature(bytes([0x5F, 0xFB, 0x00])) == -5.0
    assert innfos.decode_temperature(bytes([0x5F, 0x7F, 0xFF])) == 32767 / 256
    for celsius in (-40.0, -0.5, 0.0, 24.75, 110.0):
        assert innfos.decode_temperature(innfos.encode_temperature(celsius)) == celsius
    # IQ8 in 16 bits ends below 128 °C: a hotter twin saturates there, it does not wrap to cold.
    assert innfos.decode_temperature(innfos.encode_temperature(150.0)) == 32767 / 256


def test_innfos_bad_frames() -> None:
    with pytest.raises(ValueError, match="CVP"):
        innfos.decode_cvp(bytes(8), 33.0)
    with pytest.raises(ValueError, match="error reply"):
        innfos.decode_error(bytes([0xFF, 0x04]))
    assert innfos.decode_current_max(bytes([0x53, 0x21, 0x00])) == pytest.approx(33.0)  # IQ8


def test_aksim2_reply_layout() -> None:
    # A quarter turn, nE and nW high (healthy): field = 0x100000 << 2 | 0b11.
    frame = aksim2.encode_reply(math.pi / 2)
    assert frame == b"d" + (0x100000 << 2 | 0b11).to_bytes(3, "big") + b"\x00\x00"
    reading = aksim2.decode_reply(frame)
    assert reading.counts == 0x100000 and not reading.error and not reading.warning
    assert reading.angle_rad == pytest.approx(math.pi / 2)


def test_aksim2_error_and_warning_bits_are_active_low() -> None:
    field = int.from_bytes(aksim2.encode_reply(0.1, error=True)[1:4], "big")
    assert field & 0b11 == 0b01
    assert aksim2.decode_reply(aksim2.encode_reply(0.1, error=True)).error
    reading = aksim2.decode_reply(aksim2.encode_reply(0.1, warning=True, status=0xBEEF))
    assert reading.warning and not reading.error and reading.status == 0xBEEF


@given(st.floats(min_value=-3.0, max_value=3.0), st.integers(min_value=12, max_value=22))
def test_aksim2_round_trip_within_one_count(angle: float, bits: int) -> None:
    decoded = aksim2.decode_reply(aksim2.encode_reply(angle, bits)).angle_rad
    wrapped = (decoded - angle + math.pi) % (2 * math.pi) - math.pi
    assert -1e-12 <= -wrapped < 2 * math.pi / 2**bits + 1e-12   # truncation: never above


def test_aksim2_rejects_a_frame_without_the_echo() -> None:
    with pytest.raises(ValueError, match="AksIM-2"):
        aksim2.decode_reply(b"x\x00\x00\x03\x00\x00")
    with pytest.raises(ValueError, match="AksIM-2"):
        aksim2.decode_reply(b"d\x00\x00")


def test_netft_request_is_the_documented_8_bytes() -> None:
    assert netft.encode_request(netft.RdtCommand.STREAM) == bytes.fromhex("1234000200000000")
    assert netft.encode_request(netft.RdtCommand.BIAS) == bytes.fromhex("1234004200000000")
    assert netft.decode_request(bytes.fromhex("1234000000000005")) == (netft.RdtCommand.STOP, 5)
    with pytest.raises(ValueError, match="header"):
        netft.decode_request(bytes.fromhex("4321000200000000"))


def test_netft_record_round_trip_with_negative_counts() -> None:
    counts = (1, -2, 3, -4_000_000, 5, -2_147_483_648)
    frame = netft.encode_record(7, 9, 0, counts)
    assert len(frame) == 36 and frame[:4] == b"\x00\x00\x00\x07"
    record = netft.decode_record(frame)
    assert (record.rdt_sequence, record.ft_sequence, record.status, record.counts) == (7, 9, 0, counts)


F32 = np.float32


def fw_float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    # float span = x_max - x_min; float offset = x_min;
    # return (int) ((x-offset)*((float)((1<<bits)-1))/span);
    span = F32(x_max) - F32(x_min)
    offset = F32(x_min)
    return int((F32(x) - offset) * F32((1 << bits) - 1) / span)


def fw_uint_to_float(x_int: int, x_min: float, x_max: float, bits: int) -> float:
    # return ((float)x_int)*span/((float)((1<<bits)-1)) + offset;
    span = F32(x_max) - F32(x_min)
    return float(F32(x_int) * span / F32((1 << bits) - 1) + F32(x_min))


def u8(n: int) -> int:
    return n & 0xFF


def fw_pack_reply(id_: int, p: float, v: float, t: float, vb: float | None, lim: mit.MitLimits) -> bytes:
    """pack_reply; vb None is the version before 08bfade (DLC 6), else DLC 7."""
    p_int = fw_float_to_uint(p, -lim.p_max_rad, lim.p_max_rad, 16)
    v_int = fw_float_to_uint(v, -lim.v_max_rad_s, lim.v_max_rad_s, 12)
    t_int = fw_float_to_uint(t, -lim.t_max_nm, lim.t_max_nm, 12)
    data = [u8(id_), u8(p_int >> 8), u8(p_int & 0xFF), u8(v_int >> 4),
            u8(((v_int & 0xF) << 4) + (t_int >> 8)), u8(t_int & 0xFF)]
    if vb is not None:
        data.append(u8(fw_float_to_uint(vb, 0.0, 40.0, 8)))   # VB_MIN 0, VB_MAX 40
    return bytes(data)


def fw_unpack_cmd(data: bytes, lim: mit.MitLimits) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """unpack_cmd: the five integers, then commands[0..4] = p_des, v_des, kp, kd, t_ff."""
    p_int = (data[0] << 8) | data[1]
    v_int = (data[2] << 4) | (data[3] >> 4)
    kp_int = ((data[3] & 0xF) << 8) | data[4]
    kd_int = (data[5] << 4) | (data[6] >> 4)
    t_int = ((data[6] & 0xF) << 8) | data[7]
    return (p_int, v_int, kp_int, kd_int, t_int), (
        fw_uint_to_float(p_int, -lim.p_max_rad, lim.p_max_rad, 16),
        fw_uint_to_float(v_int, -lim.v_max_rad_s, lim.v_max_rad_s, 12),
        fw_uint_to_float(kp_int, 0.0, lim.kp_max, 12),
        fw_uint_to_float(kd_int, 0.0, lim.kd_max, 12),
        fw_uint_to_float(t_int, -lim.t_max_nm, lim.t_max_nm, 12))


@given(st.floats(-200.0, 200.0), st.floats(-50.0, 50.0), st.floats(-18.0, 18.0), st.floats(0.0, 40.0),
       st.sampled_from([None, 7]))
def test_mit_twin_replies_bit_for_bit_as_the_firmware_packs(p: float, v: float, t: float, vb: float,
                                                           dlc: int | None) -> None:
    """Positions far beyond ±p_max included: the firmware does not clamp, the field wraps."""
    want = fw_pack_reply(3, p, v, t, vb if dlc else None, LIMITS)
    assert mit.encode_reply(3, p, v, t, dlc=dlc or 6, bus_voltage_v=vb) == want


@given(st.binary(min_size=8, max_size=8))
def test_mit_twin_reads_a_command_bit_for_bit_as_the_firmware_unpacks(data: bytes) -> None:
    assert mit.decode_command(data) == fw_unpack_cmd(data, LIMITS)[1]


@given(st.floats(-12.5, 12.5), st.floats(-50, 50), st.floats(0, 500), st.floats(0, 5), st.floats(-18, 18))
def test_the_firmware_reads_our_command_fields_where_we_put_them(p: float, v: float, kp: float, kd: float,
                                                                 t: float) -> None:
    """Velocity, kp, kd and torque swapped on both sides would pass a round trip, not this."""
    _, got = fw_unpack_cmd(mit.encode_command(p, v, kp, kd, t), LIMITS)
    steps = (25 / 65535, 100 / 4095, 500 / 4095, 5 / 4095, 36 / 4095)
    for value, want, step in zip(got, (p, v, kp, kd, t), steps, strict=True):
        assert want - step - 1e-5 <= value <= want + 1e-5


def test_the_position_field_wraps_with_the_firmwares_period() -> None:
    """2·p_max·65536/65535, not 2·p_max: a host unwrapping by 2·p_max drifts 0.38 mrad a turn."""
    period = mit.position_period_rad(LIMITS)
    assert period == pytest.approx(2 * 12.5 * 65536 / 65535, rel=1e-12)
    for p in (0.3, 5.0, -7.0):
        for k in (1, 2, -3):
            # float32 rounds p + k·period: at most one count apart, never a whole period
            a = int.from_bytes(fw_pack_reply(1, p, 0, 0, None, LIMITS)[1:3], "big")
            b = int.from_bytes(fw_pack_reply(1, p + k * period, 0, 0, None, LIMITS)[1:3], "big")
            assert abs(a - b) <= 1, (p, k)
    # Just past p_max the field starts again at 0; just below -p_max it is at the top.
    assert fw_pack_reply(1, 12.5 + 30 / 65535 * 25, 0, 0, None, LIMITS)[1:3] == b"\x00\x1d"
    assert fw_pack_reply(1, -12.5 - 30 / 65535 * 25, 0, 0, None, LIMITS)[1:3] == b"\xff\xe3"


def test_mit_known_frames_catch_swapped_fields() -> None:
    # Reply, DLC 6: p 0x8000 (just above 0), v 0xFFF (+v_max), torque 0x000 (-t_max).
    r = mit.decode_reply(bytes.fromhex("018000fff000"))
    assert r.motor_id == 1 and r.position_counts == 0x8000
    assert r.position_rad == pytest.approx(25 / 65535 / 2, abs=1e-9)
    assert (r.velocity_rad_s, r.torque_nm) == (pytest.approx(50.0), pytest.approx(-18.0))
    # p = v = t = 0 as the firmware packs it, 24 V in the DLC-7 byte.
    assert fw_pack_reply(1, 0.0, 0.0, 0.0, 24.0, LIMITS).hex() == "017fff7ff7ff99"
    zero = mit.decode_reply(bytes.fromhex("017fff7ff7ff99"))
    assert abs(zero.position_rad) < 25 / 65535 and abs(zero.torque_nm) < 36 / 4095
    assert zero.bus_voltage_v == pytest.approx(24.0, abs=0.1)
    # Command: p top, v bottom, kp top, kd bottom, t top.
    assert mit.encode_command(12.5, -50.0, 500.0, 0.0, 18.0).hex() == "ffff000fff000fff"
    assert fw_unpack_cmd(bytes.fromhex("ffff000fff000fff"), LIMITS)[0] == (0xFFFF, 0, 0xFFF, 0, 0xFFF)


def test_a_non_finite_mit_command_is_refused_by_the_codec() -> None:
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="not a finite number"):
            mit.torque_command(bad)


def sdk_error_code(data: bytes) -> int:
    # temp = ((int16_t)Data[1])<<8 | Data[2]; RxData = (float)temp / IQ8; Error_Code = (uint16_t)RxData;
    temp = int.from_bytes(data[1:3], "big", signed=True)
    rx = F32(temp) / F32(256.0)
    assert rx >= 0, "a negative float to uint16_t is undefined in C"
    return int(rx)


def sdk_cvp(data: bytes, current_max_a: float) -> tuple[float, float, float]:
    """(revolutions, rpm, amperes): temp = (int32)(D1<<24 | D2<<16 | D3<<8) / IQ24, then
    (int32)(D4<<24 | D5<<16) / IQ30 * Velocity_Max, (D6<<24 | D7<<16) / IQ30 * Current_Max."""
    def int32(n: int) -> int:
        return n - (1 << 32) if n & 0x80000000 else n
    pos = F32(int32(data[1] << 24 | data[2] << 16 | data[3] << 8)) / F32(16777216.0)
    vel = F32(int32(data[4] << 24 | data[5] << 16)) / F32(1073741824.0) * F32(6000.0)
    cur = F32(int32(data[6] << 24 | data[7] << 16)) / F32(1073741824.0) * F32(current_max_a)
    return float(pos), float(vel), float(cur)


def test_innfos_error_word_as_the_sdk_decodes_it() -> None:
    # The SDK reads IQ8: our earlier locked-rotor reply `ff 00 04` is "no error" to it.
    assert sdk_error_code(bytes.fromhex("ff0004")) == 0 == innfos.decode_error(bytes.fromhex("ff0004"))
    assert innfos.decode_error(bytes.fromhex("ff0400")) == innfos.ErrorBit.LOCKED_ROTOR
    assert innfos.decode_error(bytes.fromhex("ff0500")) == (innfos.ErrorBit.OVER_VOLTAGE
                                                            | innfos.ErrorBit.LOCKED_ROTOR)
    for raw in range(0x8000):   # every non-negative word, against the SDK's own arithmetic
        frame = b"\xff" + raw.to_bytes(2, "big")
        assert innfos.decode_error(frame) == sdk_error_code(frame), hex(raw)
    # The C leaves negative words undefined: we never read one as healthy, whatever its low byte
    # (`ff ff 01`, int16 −255, truncated to 0 read as healthy).
    assert all(innfos.decode_error(b"\xff" + bytes([hi, lo])) for hi in range(0x80, 0x100)
               for lo in range(0x100))


def test_innfos_error_bits_are_the_sdks() -> None:
    E = innfos.ErrorBit
    # actuatordefine.h ErrorsDefine; warnBitAnaly's WARN_* in the same order
    assert (E.OVER_VOLTAGE, E.UNDER_VOLTAGE, E.LOCKED_ROTOR, E.OVER_TEMPERATURE) == (0x1, 0x2, 0x4, 0x8)
    assert (E.PARAMETER_READ_WRITE, E.MULTI_TURN_COUNT, E.INVERTER_TEMPERATURE_SENSOR) == (0x10, 0x20, 0x40)
    assert (E.CAN_COMMUNICATION, E.MOTOR_TEMPERATURE_SENSOR, E.POSITION_STEP_OVER_ONE_TURN) == (0x80, 0x100,
                                                                                                0x200)
    assert (E.DRV_PROTECTION, E.ENCODER_FAILURE) == (0x400, 0x800)
    assert innfos.describe_error(0x0105) == "OVER_VOLTAGE|LOCKED_ROTOR|MOTOR_TEMPERATURE_SENSOR"
    assert innfos.describe_error(0x1000) == "0x1000" and innfos.describe_error(0) == "none"


@given(st.integers(0, 0x7F))
def test_the_twins_error_reply_reads_back_in_the_sdk(code: int) -> None:
    assert sdk_error_code(innfos.encode_error(code)) == code


def test_an_error_word_iq8_cannot_carry_is_refused() -> None:
    with pytest.raises(ValueError, match="0x0100"):
        innfos.encode_error(innfos.ErrorBit.MOTOR_TEMPERATURE_SENSOR)


def test_innfos_cvp_known_frame_and_the_sdks_reading_of_ours() -> None:
    # 1 revolution, +0.5 of 6000 rpm, -1.0 of Current_Max: big-endian, as the SDK shifts it.
    frame = bytes.fromhex("9401000020 00c000".replace(" ", ""))
    assert sdk_cvp(frame, 33.0) == (1.0, 3000.0, -33.0)
    cvp = innfos.decode_cvp(frame, 33.0)
    assert cvp.position_rad == pytest.approx(2 * math.pi)
    assert cvp.velocity_rad_s == pytest.approx(3000 * 2 * math.pi / 60)
    assert cvp.current_a == pytest.approx(-33.0)
    revs, rpm, amps = sdk_cvp(innfos.encode_cvp(-3.0, 40.0, 7.5, 33.0), 33.0)
    assert revs == pytest.approx(-3.0 / (2 * math.pi), abs=1 / 65536)
    assert rpm == pytest.approx(40.0 * 60 / (2 * math.pi), abs=6000 / 16384)
    assert amps == pytest.approx(7.5, abs=33.0 / 16384)


def ati_command(command: int, count: int) -> bytes:
    header = 0x1234
    return bytes([(header >> 8) & 0xFF, header & 0xFF, (command >> 8) & 0xFF, command & 0xFF,
                  (count >> 24) & 0xFF, (count >> 16) & 0xFF, (count >> 8) & 0xFF, count & 0xFF])


def ati_fields(data: bytes) -> list[int]:
    """RDTSequence, FTSequence, Status, Fx, Fy, Fz, Tx, Ty, Tz (Java ints: signed)."""
    fields = []
    for i in range(9):
        n = data[i * 4]
        for j in range(i * 4 + 1, i * 4 + 4):
            n = (n << 8) | data[j]
        fields.append(n - (1 << 32) if n & 0x80000000 else n)
    return fields


def test_netft_requests_as_atis_code_builds_them() -> None:
    assert netft.decode_request(ati_command(1, 1)) == (netft.RdtCommand.STREAM_SLOW, 1)   # readLowSpeedData
    assert netft.decode_request(ati_command(0x42, 1)) == (netft.RdtCommand.BIAS, 1)        # tare
    assert netft.encode_request(netft.RdtCommand.STREAM, 0) == ati_command(2, 0)  # startHighSpeed...(0)
    assert netft.encode_request(netft.RdtCommand.STOP) == ati_command(0, 0)        # stopDataCollection
    assert ati_command(2, 1000).hex() == "12340002000003e8"


def test_netft_record_known_frame_and_atis_reading_of_ours() -> None:
    frame = bytes.fromhex("00000007" "00000009" "00000000" "00000001" "fffffffe" "00000003"
                          "ffc2f700" "00000005" "80000000")
    record = netft.decode_record(frame)
    assert (record.rdt_sequence, record.ft_sequence, record.status) == (7, 9, 0)
    assert record.counts == (1, -2, 3, -4_000_000, 5, -2_147_483_648)
    assert ati_fields(netft.encode_record(7, 9, 0x80000000, record.counts))[2:] == [
        -2_147_483_648, 1, -2, 3, -4_000_000, 5, -2_147_483_648]


def test_innfos_negative_setpoints_and_saturated_cvp_fields() -> None:
    """Signed fields throughout: an unsigned pack would refuse (or misread) every negative value."""
    assert innfos.set_position(-2 * math.pi).hex() == "0aff000000"              # -1 revolution
    assert innfos.set_velocity(-3000 * 2 * math.pi / 60).hex() == "09ff800000"  # -0.5 of 6000 rpm
    assert innfos.decode_setpoint(bytes.fromhex("0aff000000")) == (innfos.Cmd.SET_POSITION, -1.0)
    # IQ14 in 16 bits carries ±2 of full scale: beyond it the field stops at its ends.
    frame = innfos.encode_cvp(0.0, 1e6, -1e6, 33.0)
    assert frame[4:].hex() == "7fff" "8000"
    assert sdk_cvp(frame, 33.0)[1:] == pytest.approx((6000.0 * 32767 / 16384, -33.0 * 2))


def test_innfos_short_long_and_foreign_frames_are_refused_by_name() -> None:
    def cvp(data: bytes) -> innfos.Cvp:
        return innfos.decode_cvp(data, 33.0)

    setpoint = "^INNFOS setpoint: expected 5 bytes starting 0x08/0x09/0x0A"
    cases = [(innfos.decode_setpoint, "08008000", setpoint),
             (innfos.decode_setpoint, "0b00800000", "^INNFOS setpoint: .* got 0b00800000$"),
             (innfos.decode_current_max, "5321", "^INNFOS Current_Max reply: got 5321$"),
             (innfos.decode_current_max, "542100", "^INNFOS Current_Max reply: got 542100$"),
             (innfos.decode_error, "fe0400", "^INNFOS error reply: expected 3 bytes starting 0xFF, got fe04"),
             (cvp, "940100002000c0", "^INNFOS CVP reply: expected 8 bytes starting 0x94")]
    for decode, frame, message in cases:
        with pytest.raises(ValueError, match=message):
            decode(bytes.fromhex(frame))


def test_a_negative_error_word_reads_as_its_16_bit_wrap() -> None:
    """What decode_error promises for the words the C leaves undefined: trunc(int16 / 256) & 0xFFFF,
    never 0."""
    assert innfos.decode_error(bytes.fromhex("ff8000")) == 0xFF80       # -32768 / 256 = -128
    assert innfos.decode_error(bytes.fromhex("ffff00")) == 0xFFFF       # -256 / 256 = -1
    assert innfos.decode_error(bytes.fromhex("fffe80")) == 0xFFFF       # -1.5 truncates to -1
    assert innfos.decode_error(bytes.fromhex("ffff01")) == 0xFFFF       # -255 / 256 truncates to 0: as -1


def test_the_error_words_iq8_cannot_carry_start_at_0x80() -> None:
    assert innfos.encode_error(0x7F).hex() == "ff7f00"
    for code in (0x80, -1):
        with pytest.raises(ValueError, match="carries 0x0000-0x007F only"):
            innfos.encode_error(code)


def test_the_other_codecs_name_what_was_wrong() -> None:
    cases = [(mit.decode_command, bytes(7), "^MIT command: 7 bytes, expected 8$"),
             (netft.decode_record, bytes(35), "^RDT record: 35 bytes, expected 36$"),
             (netft.decode_request, bytes(9), "^RDT request: 9 bytes, expected 8$")]
    for decode, data, message in cases:
        with pytest.raises(ValueError, match=message):
            decode(data)
    with pytest.raises(ValueError, match=r"^MIT reply: DLC 5, expected one of"):
        mit.encode_reply(1, 0.0, 0.0, 0.0, dlc=5)


def test_mit_reply_defaults_and_limits_as_the_firmware_packs_them() -> None:
    """24 V, 0 °C and no error unless told; a drive's own limits scale the torque-only command."""
    assert mit.encode_reply(1, 0.0, 0.0, 0.0, dlc=7) == fw_pack_reply(1, 0.0, 0.0, 0.0, 24.0, LIMITS)
    assert mit.encode_reply(1, 0.0, 0.0, 0.0)[6:] == b"\x00\x00"
    small = mit.MitLimits(t_max_nm=9.0)
    assert mit.torque_command(9.0, small) == mit.encode_command(0.0, 0.0, 0.0, 0.0, 9.0, small)
    assert fw_unpack_cmd(mit.torque_command(9.0, small), small)[0][4] == 0xFFF   # top of ±9 N·m


def test_mit_unwrapped_counts_read_as_the_host_reads_the_field() -> None:
    assert mit.counts_to_position_rad(0) == -12.5
    assert mit.counts_to_position_rad(65535) == pytest.approx(12.5, abs=1e-12)
    one_turn_on = mit.counts_to_position_rad(65536 + 65535)
    assert one_turn_on == pytest.approx(12.5 + mit.position_period_rad(), abs=1e-9)


def test_aksim2_error_and_warning_together_clear_both_bits() -> None:
    frame = aksim2.encode_reply(0.1, error=True, warning=True)
    assert int.from_bytes(frame[1:4], "big") & 0b11 == 0b00
    reading = aksim2.decode_reply(frame)
    assert reading.error and reading.warning
