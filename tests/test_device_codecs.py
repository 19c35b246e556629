"""Motor-driver frame codecs on their documented layouts: known frames, round trips, clamping."""

from __future__ import annotations

import math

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
        assert want - count - 1e-9 <= got <= want + 1e-9  # the firmware truncates


def test_mit_reply_of_6_and_8_bytes() -> None:
    frame = mit.encode_reply(7, 1.0, -2.0, 3.0, temperature_c=41, error=2)
    r = mit.decode_reply(frame)
    assert (r.motor_id, r.temperature_c, r.error) == (7, 41, 2)
    assert r.position_rad == pytest.approx(1.0, abs=25 / 65535)
    assert r.velocity_rad_s == pytest.approx(-2.0, abs=100 / 4095)
    assert r.torque_nm == pytest.approx(3.0, abs=36 / 4095)
    short = mit.decode_reply(frame[:6])
    assert short.temperature_c is None and short.position_rad == r.position_rad
    with pytest.raises(ValueError, match="expected 6 or 8"):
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


def test_innfos_error_word_and_bad_frames() -> None:
    bits = innfos.decode_error(bytes([0xFF, 0x04, 0x04]))
    assert bits == innfos.ErrorBit.DRIVER_PROTECTION | innfos.ErrorBit.LOCKED_ROTOR
    with pytest.raises(ValueError, match="CVP"):
        innfos.decode_cvp(bytes(8), 33.0)
    assert innfos.decode_current_max(bytes([0x53, 0x21, 0x00])) == pytest.approx(33.0)  # IQ8
    # "If the return data is 0x05, the error is 0x01 overvoltage and 0x04 blocked" (Appendix C).
    assert innfos.decode_error(bytes([0xFF, 0x00, 0x05])) == (innfos.ErrorBit.OVER_VOLTAGE
                                                             | innfos.ErrorBit.LOCKED_ROTOR)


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
