"""Oracles for the device drivers and the plant, written from the wire formats and the physics.

Every expected value here is computed from the devices' published frame layouts
(docs/device-protocols.md: bgkatz/motorcontrol's pack_reply, the INNFOS SCA protocol, ATI's
RDT record) or from the plant's equation of motion solved in closed form, never from what
our own encoders or integrator produce. Each test's docstring names the edit to the source
(a "plant") it was seen to catch: the test failed with it and passed on the clean tree.

The CAN tests are synchronous: python-can's `virtual` bus puts a frame into every other bus's
queue before `send` returns, so every reply a test writes is already waiting when the driver
reads. Where a driver must ignore a frame, its deadline passes with the frame in its queue;
nothing depends on how fast the machine is.
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import struct
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import pytest

from rrsea_bench.hw.bench import EncoderBench, MotorBench, load_bench
from rrsea_bench.hw.encoders import AksimEncoder
from rrsea_bench.hw.innfos_motor import InnfosDriver
from rrsea_bench.hw.mit_motor import MitDriver
from rrsea_bench.hw.motors import MotorDriver
from rrsea_bench.hw.netft import NetFtSensor
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.types import Command, DriveMode
from sim_backend.devices import open_pty
from sim_backend.fixtures import LockedOutput
from sim_backend.plant import Plant

PARAMS = load_params("high")
K_M = PARAMS.drive.torque_constant_nm_per_a
REPLY_WAIT_S = 2.0   # generous: every reply a test expects is already queued when the driver reads
IGNORE_WAIT_S = 0.2  # how long a driver is given to (wrongly) take a frame that is already queued


# -- CAN helpers --------------------------------------------------------------------------------


def _channel(tag: str) -> str:
    """A virtual channel of this test's own: buses on another channel never see its frames."""
    return f"oracle-{tag}-{uuid.uuid4().hex[:10]}"


@contextmanager
def _drivers_and_peer(kind: type[MotorDriver], protocol: str,
                      channel: str) -> Iterator[tuple[MotorDriver, MotorDriver, can.BusABC]]:
    """Drivers for drives 1 and 2 and a peer bus standing for both drives, on one channel."""
    drivers = [kind(MotorBench(protocol=protocol, id=i, interface="virtual", channel=channel), K_M)
               for i in (1, 2)]
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        for d in drivers:
            d.open()
        yield drivers[0], drivers[1], peer
    finally:
        for d in drivers:
            d.close()
        peer.shutdown()


def _send(peer: can.BusABC, arbitration_id: int, data: bytes) -> None:
    peer.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))


def _sent_by_drivers(peer: can.BusABC, count: int) -> list[tuple[int, bytes]]:
    """The next `count` frames on the bus as the drives see them, then nothing more."""
    frames: list[tuple[int, bytes]] = []
    for _ in range(count):
        msg = peer.recv(REPLY_WAIT_S)
        assert msg is not None, f"expected {count} frames, got {frames}"
        frames.append((msg.arbitration_id, bytes(msg.data)))
    extra = peer.recv(0.0)
    assert extra is None, f"an unexpected frame: id {extra.arbitration_id} {bytes(extra.data).hex()}"
    return frames


# -- MIT protocol, from bgkatz/motorcontrol's pack_reply / unpack_cmd ---------------------------
# Default ranges (MitSettings' MitLimits): p ±12.5 rad, v ±50 rad/s, kp 0-500, kd 0-5, t ±18 N·m.
P_MAX, V_MAX, KP_MAX, KD_MAX, T_MAX = 12.5, 50.0, 500.0, 5.0, 18.0


def _mit_field(u: int, lo: float, hi: float, bits: int) -> float:
    """uint_to_float of the firmware's math_ops.c: u over 0 .. 2^bits - 1 spans lo .. hi."""
    return u * (hi - lo) / ((1 << bits) - 1) + lo


def _mit_reply(motor_id: int, p: int, v: int, t: int) -> bytes:
    """The 8-byte (CubeMars) reply as pack_reply lays out its raw fields: id, p 16, v 12, t 12,
    temperature, error code (0: healthy)."""
    return bytes([motor_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF, 30, 0])


def _mit_expected(p: int, v: int, t: int) -> tuple[float, float, float]:
    """(position rad, velocity rad/s, current A) a host reads from those raw fields."""
    return (_mit_field(p, -P_MAX, P_MAX, 16), _mit_field(v, -V_MAX, V_MAX, 12),
            _mit_field(t, -T_MAX, T_MAX, 12) / K_M)


def _mit_command_fields(data: bytes) -> tuple[float, float, float, float, float]:
    """(p, v, kp, kd, t_ff) of a command frame, unpacked as the firmware's unpack_cmd does."""
    assert len(data) == 8
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp = ((data[3] & 0xF) << 8) | data[4]
    kd = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    fields = ((p, -P_MAX, P_MAX, 16), (v, -V_MAX, V_MAX, 12), (kp, 0.0, KP_MAX, 12), (kd, 0.0, KD_MAX, 12),
              (t, -T_MAX, T_MAX, 12))
    p_, v_, kp_, kd_, t_ = (_mit_field(*f) for f in fields)
    return p_, v_, kp_, kd_, t_


MIT_ENTER = bytes([0xFF] * 7 + [0xFC])   # the firmware's "enter motor mode" frame


def _assert_state(driver: MotorDriver, expected: tuple[float, float, float], who: str) -> None:
    position, velocity, current = expected
    got = (driver.position_rad, driver.velocity_rad_s, driver.current_a)
    assert got == pytest.approx((position, velocity, current), abs=1e-9), f"{who} read {got}"


def test_two_mit_drives_on_one_bus_each_take_only_their_own_reply() -> None:
    """Two MIT drives (ids 1 and 2) share a bus and the master id 0: each driver's commands go
    on its own id, and of two replies on the master id, told apart only by byte 0, each driver
    takes its own drive's even when the other drive's arrives first. A mix-up would steer one
    actuator by the other's angle.

    Plant caught: rrsea_bench/hw/motors.py, MitDriver._handle, the byte-0 check dropped:
    `if len(data) not in mit.REPLY_DLCS or data[0] != self.settings.id & 0xFF:` ->
    `if len(data) not in mit.REPLY_DLCS:` (drive 1's driver then reads drive 2's reply)."""
    with _drivers_and_peer(MitDriver, "mit", _channel("mit")) as (d1, d2, peer):
        d1.command(Command(DriveMode.CURRENT, current_a=2.0))
        d2.command(Command(DriveMode.CURRENT, current_a=-3.0))
        frames = _sent_by_drivers(peer, 4)
        assert [(i, f) for i, f in frames if f == MIT_ENTER] == [(1, MIT_ENTER), (2, MIT_ENTER)]
        commands = {i: _mit_command_fields(f) for i, f in frames if f != MIT_ENTER}
        assert set(commands) == {1, 2}  # one torque frame on each drive's own id
        count = 2 * T_MAX / 4095
        for drive_id, current_a in ((1, 2.0), (2, -3.0)):
            _, _, kp, kd, t_ff = commands[drive_id]
            assert (kp, kd) == (0.0, 0.0)  # pure torque: the drive's PD off
            assert t_ff == pytest.approx(current_a * K_M, abs=count)

        # Drive 2 answers first; both answers are on the master id.
        raw2, raw1 = (50000, 1000, 3000), (20000, 3000, 1500)
        _send(peer, 0, _mit_reply(2, *raw2))
        _send(peer, 0, _mit_reply(1, *raw1))
        assert d1.collect(time.perf_counter() + REPLY_WAIT_S)
        assert d2.collect(time.perf_counter() + REPLY_WAIT_S)
        _assert_state(d1, _mit_expected(*raw1), "drive 1's driver")
        _assert_state(d2, _mit_expected(*raw2), "drive 2's driver")
        assert d1.late_replies == 0  # drive 2's answer was not drive 1's, late or not


@pytest.mark.parametrize("reply_on", ["master id 0", "the drive's own id"])
def test_a_mit_reply_from_the_other_drive_is_ignored(reply_on: str) -> None:
    """Drive 1's request is out; only drive 2 answers, on the master id (byte 0 = 2) or, as
    that firmware does with CAN_MASTER set to its own id, on id 2. Drive 1's driver must not
    take it (its deadline passes with the frame in its queue), while drive 2's does.

    Plant caught: rrsea_bench/hw/motors.py, MitDriver._handle, the byte-0 check dropped (as in
    the test above): on the master id, drive 1's driver takes drive 2's reply."""
    with _drivers_and_peer(MitDriver, "mit", _channel("mit-ignore")) as (d1, d2, peer):
        d1.request()
        d2.request()
        assert [i for i, _ in _sent_by_drivers(peer, 2)] == [1, 2]
        raw2 = (40000, 2500, 2500)
        _send(peer, 0 if reply_on == "master id 0" else 2, _mit_reply(2, *raw2))
        assert not d1.collect(time.perf_counter() + IGNORE_WAIT_S)
        assert math.isnan(d1.position_rad) and d1.late_replies == 0
        assert d2.collect(time.perf_counter() + REPLY_WAIT_S)
        _assert_state(d2, _mit_expected(*raw2), "drive 2's driver")


# -- INNFOS SCA, from the vendor's CAN protocol: replies on the actuator's own id -------------


def _iq(x: float, q: int) -> int:
    return round(x * (1 << q))


def _innfos_current_max(amps: float) -> bytes:
    """0x53 reply: Current_Max as an int16 in IQ8 amperes."""
    return bytes([0x53]) + _iq(amps, 8).to_bytes(2, "big", signed=True)


def _innfos_error(code: int) -> bytes:
    """0xFF reply: the error word in IQ8, as the STM32 SDK reads it (`ff 04 00`: locked rotor)."""
    return bytes([0xFF]) + (code << 8).to_bytes(2, "big")


def _innfos_cvp(position: int, velocity: int, current: int) -> bytes:
    """0x94 reply from raw fields: position int24 (IQ16 revolutions), velocity int16 (IQ14 of
    6000 rpm), current int16 (IQ14 of Current_Max)."""
    return (bytes([0x94]) + position.to_bytes(3, "big", signed=True)
            + velocity.to_bytes(2, "big", signed=True) + current.to_bytes(2, "big", signed=True))


def _innfos_expected(raw: tuple[int, int, int], current_max_a: float) -> tuple[float, float, float]:
    position, velocity, current = raw
    return (position / 2**16 * 2.0 * math.pi, velocity / 2**14 * 6000.0 * 2.0 * math.pi / 60.0,
            current / 2**14 * current_max_a)


def test_two_innfos_drives_on_one_bus_each_take_only_their_own_replies() -> None:
    """Two INNFOS SCAs (ids 1 and 2) on one bus: each answers on its own id, so each driver
    must take only frames on its drive's id. Drive 2 answers every read first, with other
    values (Current_Max 20 A, a locked-rotor alarm, power on refused, its own state); drive 1's
    driver starts, powers on and reads its state from drive 1's answers alone, and every frame
    it sends goes on id 1 with the setpoint scaled by drive 1's Current_Max.

    Plant caught: rrsea_bench/hw/motors.py, MotorDriver._recv, the id filter dropped:
    `if msg.arbitration_id in self.reply_ids and not msg.is_error_frame:` ->
    `if not msg.is_error_frame:` (drive 1's driver reads drive 2's Current_Max, alarm and state:
    it fails here on the state, drive 2's angle taken for drive 1's)."""
    raw1, raw2 = (0x012345, -1234, 2000), (-0x00ABCD, 4321, -3000)
    with _drivers_and_peer(InnfosDriver, "innfos", _channel("innfos")) as (d1, d2, peer):
        assert isinstance(d1, InnfosDriver) and isinstance(d2, InnfosDriver)
        for other, own in ((_innfos_current_max(20.0), _innfos_current_max(33.0)),
                           (_innfos_error(0x04), _innfos_error(0x00)),
                           (_innfos_cvp(*raw2), _innfos_cvp(*raw1)),
                           (bytes([0x2A, 0]), bytes([0x2A, 1]))):
            _send(peer, 2, other)
            _send(peer, 1, own)
        d1.start(REPLY_WAIT_S)
        assert d1.current_max_a == 33.0 and d1.error == 0
        _assert_state(d1, _innfos_expected(raw1, 33.0), "drive 1's driver")
        d1.command(Command(DriveMode.CURRENT, current_a=5.0))
        assert d1.powered

        frames = _sent_by_drivers(peer, 7)
        assert {i for i, _ in frames} == {1}
        assert [f for _, f in frames] == [
            bytes([0x53]), bytes([0xFF]), bytes([0x94]),       # Current_Max, error word, state
            bytes([0x2A, 1]), bytes([0x07, 0x01]),             # power on, current mode
            bytes([0x08]) + (0).to_bytes(4, "big"),            # zero current first
            bytes([0x08]) + _iq(5.0 / 33.0, 24).to_bytes(4, "big", signed=True)]

        # Drive 2's driver, started now, finds its own drive's answers still waiting for it.
        d2.start(REPLY_WAIT_S)
        assert d2.current_max_a == 20.0 and d2.error == 0x04
        _assert_state(d2, _innfos_expected(raw2, 20.0), "drive 2's driver")
        assert {i for i, _ in _sent_by_drivers(peer, 3)} == {2}


def test_an_innfos_state_reply_on_the_other_drives_id_is_ignored() -> None:
    """Drive 1's state request is out; only drive 2 answers (on id 2): drive 1's driver must
    let its deadline pass rather than take drive 2's angle as its own.

    Plant caught: rrsea_bench/hw/motors.py, MotorDriver._recv, the id filter dropped (as in
    the test above)."""
    with _drivers_and_peer(InnfosDriver, "innfos", _channel("innfos-ignore")) as (d1, d2, peer):
        assert isinstance(d1, InnfosDriver) and isinstance(d2, InnfosDriver)
        d1.current_max_a = d2.current_max_a = 33.0  # as start() would have read it
        d1.request()
        d2.request()
        assert [i for i, _ in _sent_by_drivers(peer, 2)] == [1, 2]
        raw2 = (0x020000, 500, -700)
        _send(peer, 2, _innfos_cvp(*raw2))
        assert not d1.collect(time.perf_counter() + IGNORE_WAIT_S)
        assert math.isnan(d1.position_rad) and d1.late_replies == 0
        assert d2.collect(time.perf_counter() + REPLY_WAIT_S)
        _assert_state(d2, _innfos_expected(raw2, 33.0), "drive 2's driver")


# -- ATI Net F/T: an RDT peer on 127.0.0.1 ------------------------------------------------------

APPLIED_TORQUE_NM = {"tx": 0.75, "ty": -1.25, "tz": 2.5}   # three different values: the axis shows
APPLIED_FORCE_N = (11.0, -22.0, 33.0)
COUNTS_PER_TORQUE = 250_000.0    # not the default 1e6: the scale must come from the bench file
COUNTS_PER_FORCE = 1_000_000.0

BENCH_WITH_SENSOR = """\
[motor]
protocol = "innfos"
interface = "virtual"
channel = "unused"
[encoders.inner]
port = "/dev/unused-inner"
[encoders.outer]
port = "/dev/unused-outer"
[torque_sensor]
address = "127.0.0.1"
port = {port}
axis = "{axis}"
direction = {direction}
counts_per_torque = {counts_per_torque}
"""


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("axis", ["tx", "ty", "tz"])
def test_the_netft_reading_is_the_chosen_axis_with_the_bench_files_direction(
        tmp_path: Path, axis: str, direction: int) -> None:
    """A UDP peer answers the RDT stream request with one record (36 bytes: RDT sequence, F/T
    sequence, status, Fx Fy Fz Tx Ty Tz as int32 counts, big-endian) of a known wrench. The
    reading is the torque about the bench file's axis, counts / counts_per_torque, its sign
    flipped by direction = -1 (a sensor mounted the other way round). Also seen to catch
    `self._axis = _AXES["tz"]` (axis ignored): the tx and ty cases fail.

    Plant caught: rrsea_bench/hw/netft.py, NetFtSensor.__init__, direction ignored:
    `self._scale = settings.direction / settings.counts_per_torque` ->
    `self._scale = 1.0 / settings.counts_per_torque` (every direction = -1 case fails)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(REPLY_WAIT_S)
        path = tmp_path / "bench.toml"
        path.write_text(BENCH_WITH_SENSOR.format(port=peer.getsockname()[1], axis=axis, direction=direction,
                                                 counts_per_torque=COUNTS_PER_TORQUE))
        settings = load_bench(path).torque_sensor
        assert settings is not None
        sensor = NetFtSensor(settings)
        sensor.open()
        try:
            sensor.start_streaming()
            request, host = peer.recvfrom(64)
            assert struct.unpack(">HHI", request) == (0x1234, 0x0002, 0)  # stream until stopped
            counts = ([round(f * COUNTS_PER_FORCE) for f in APPLIED_FORCE_N]
                      + [round(APPLIED_TORQUE_NM[a] * COUNTS_PER_TORQUE) for a in ("tx", "ty", "tz")])
            peer.sendto(struct.pack(">III6i", 7, 7, 0, *counts), host)
            sensor.wait_for_records(1, REPLY_WAIT_S)
        finally:
            sensor.close()
    assert sensor.status == 0
    assert sensor.torque_nm == pytest.approx(direction * APPLIED_TORQUE_NM[axis], abs=1.0 / COUNTS_PER_TORQUE)


# -- RLS AksIM-2: a reply laid out by hand on a pseudo-terminal ---------------------------------


def _aksim_reply(angle_deg: float) -> bytes:
    """The encoder's 6-byte answer (docs/device-protocols.md): 'd', the 22-bit position
    left-aligned in 24 bits with nE and nW high (valid, no warning), a zero status word."""
    counts = round(angle_deg / 360.0 * 2**22)
    return b"d" + (counts << 2 | 0b11).to_bytes(3, "big") + bytes(2)


@pytest.mark.parametrize(("direction", "offset_deg", "expected_deg"), [
    (1, 10.0, 35.0), (-1, 10.0, -55.0), (-1, -170.0, 125.0), (1, -170.0, -145.0)])
def test_a_plate_encoder_reads_its_direction_first_then_its_offset(direction: int, offset_deg: float,
                                                                   expected_deg: float) -> None:
    """The bench file's rule (EncoderBench.offset_deg: "subtracted after the direction"): the
    angle is direction·raw - offset, wrapped into (-180°, 180°]. The encoder answers 45°
    (2²² / 8 counts, exact); the expected angles are worked out by hand: 45 - 10 = 35,
    -45 - 10 = -55, -45 + 170 = 125, 45 + 170 = 215 → -145. `bench zero` writes the offset
    that makes the plate read 0 by this same rule.

    Planted: rrsea_bench/hw/encoders.py, AksimEncoder.collect,
    `s.direction * reading.angle_rad - math.radians(s.offset_deg)` ->
    `s.direction * (reading.angle_rad - math.radians(s.offset_deg))` (a reversed encoder read
    2·offset off) passed the suite before this test: no test had a reversed encoder."""
    master, slave, path = open_pty()
    encoder = AksimEncoder("inner", EncoderBench(port=path, direction=direction, offset_deg=offset_deg),
                           REPLY_WAIT_S)
    try:
        encoder.open()
        encoder.request()
        assert os.read(master, 1) == b"d"
        os.write(master, _aksim_reply(45.0))   # waiting before collect() looks
        assert encoder.collect(), encoder.problem
    finally:
        encoder.close()
        os.close(master)
        os.close(slave)
    assert math.degrees(encoder.angle_rad) == pytest.approx(expected_deg, abs=1e-9)


# -- the simulated plant with the drive off -----------------------------------------------------
# Inner plate, drive off (no current): J·θ̈ = -τ_s - b·θ̇ - F·sgn(θ̇) while moving, and at rest
# it stays at rest while |τ_s| <= F, with F = coulomb_nm + unpowered_nm, b = n²·b_m + viscous,
# J = J_s + n²·J_m (paper eq. 9-10 and the parameter file's [friction]).

OFF, VELOCITY, POSITION = int(DriveMode.OFF), int(DriveMode.VELOCITY), int(DriveMode.POSITION)


def _plant_params(loop: str, spring_removed: bool = False, motor_damping: float = 0.0) -> ActuatorParams:
    """`high`, its drive-chain effects off ("plain", Plant.run) or only the paper profile's
    1 kHz current-loop lag on ("effects", Plant._run_effects: a lag the drive's open bridge
    zeroes when off, so the unpowered physics is the same). spring_removed: the element's
    springs at the file's least stiffness (1 N/m) and no hitch friction, so that nothing but
    friction acts on a coasting plate (at most 2·m·k·r1·r2, bounded below)."""
    p = dataclasses.replace(PARAMS, drive=dataclasses.replace(PARAMS.drive,
                                                              motor_damping_nms_per_rad=motor_damping))
    if loop == "effects":
        p = dataclasses.replace(p, drive=dataclasses.replace(p.drive, current_loop_bandwidth_hz=1000.0))
    if spring_removed:
        spring = dataclasses.replace(p.spring, stiffness_n_per_m=1.0, hysteresis_nm=0.0)
        p = dataclasses.replace(p, spring=spring)
    return p


def _plant(loop: str, spring_removed: bool = False, motor_damping: float = 0.0
           ) -> tuple[Plant, ActuatorParams, float]:
    p = _plant_params(loop, spring_removed, motor_damping)
    plant = Plant(p, LockedOutput())
    assert (plant.effects is not None) == (loop == "effects")
    return plant, p, 1.0 / p.controller.loop_rate_hz / p.sim.substeps


def _spring_push_bound(p: ActuatorParams) -> float:
    """The most the springs left by `spring_removed` push with, 2·m·k·r1·r2 (N·m), r2 the
    simulated unit's own: the file's pretension plus the unit's error."""
    s = p.spring
    r2 = s.inner_radius_m + s.rest_length_m + s.pretension_m + p.sim.plant.pretension_error_m
    return 2 * s.pairs * s.stiffness_n_per_m * p.sim.plant.stiffness_scale * s.inner_radius_m * r2


def _off_friction(p: ActuatorParams) -> tuple[float, float, float]:
    """(J, b, F) at the inner plate with the drive off, from the parameter file."""
    d, f = p.drive, p.friction
    inertia = d.structure_inertia_kg_m2 + d.belt_ratio**2 * d.motor_inertia_kg_m2
    damping = d.belt_ratio**2 * d.motor_damping_nms_per_rad + f.viscous_nms_per_rad
    return inertia, damping, f.coulomb_nm + f.unpowered_nm


@pytest.mark.parametrize("motor_damping", [0.0, 4e-3])   # b_m: Table I's 0, and a unit's own
@pytest.mark.parametrize("loop", ["plain", "effects"])
def test_a_coasting_plate_with_the_drive_off_stops_as_the_closed_form_says(loop: str,
                                                                            motor_damping: float) -> None:
    """Spun up to 30 rad/s at the plate by the drive's velocity loop, then the drive off: with
    J·ω' = -b·ω - F the velocity is ω(t) = (ω0 + F/b)·e^(-b·t/J) - F/b until it stops at
    t* = (J/b)·ln(1 + b·ω0/F), having turned (J/b)·(ω0 - (F/b)·ln(1 + b·ω0/F)). Tolerances:
    the springs left push with at most 2·m·k·r1·r2 (taken into F both ways), and the plant's
    semi-implicit Euler step (velocity within 1 % of ω0, angle within one step's travel).

    Plant caught: sim_backend/plant.py, Plant.run, `coulomb = self.coulomb + self.unpowered_friction`
    -> `coulomb = self.coulomb` ("plain"); and in Plant._run_effects
    `coulomb = self.coulomb + (self.unpowered_friction if mode == _OFF else 0.0)` -> `coulomb = self.coulomb`
    ("effects"). Either way the plate coasts on 0.12 N·m instead of 1.62 N·m. And
    `self.damping = self.n * d.motor_damping_nms_per_rad` (the motor's damping referred through
    the belt once, not squared): a motor with b_m > 0 coasts too far."""
    plant, p, dt = _plant(loop, spring_removed=True, motor_damping=motor_damping)
    inertia, b, friction = _off_friction(p)
    spring_bound = _spring_push_bound(p)

    plant.run(round(0.4 / dt), dt, VELOCITY, 0.0, 60.0, 0.0)   # 60 rad/s at the motor
    w0, theta0 = plant.theta_dot, plant.theta
    assert w0 == pytest.approx(60.0 / p.drive.belt_ratio, rel=1e-3)

    def closed_form(t: float, f: float) -> float:
        return max(0.0, (w0 + f / b) * math.exp(-b * t / inertia) - f / b)

    t_stop = inertia / b * math.log(1.0 + b * w0 / friction)
    steps = round(2 * t_stop / dt)
    stopped_at = math.nan
    for k in range(1, steps + 1):
        plant.run(1, dt, OFF, 0.0, 0.0, 0.0)
        t = k * dt
        fast, slow = closed_form(t, friction - spring_bound), closed_form(t, friction + spring_bound)
        assert slow - 0.01 * w0 <= plant.theta_dot <= fast + 0.01 * w0, f"t = {t * 1e3:.2f} ms"
        if plant.theta_dot == 0.0 and math.isnan(stopped_at):
            stopped_at = t
    assert stopped_at == pytest.approx(t_stop, abs=2 * dt)
    turned = inertia / b * (w0 - friction / b * math.log(1.0 + b * w0 / friction))
    assert plant.theta - theta0 == pytest.approx(turned, abs=w0 * dt)
    assert plant.theta_dot == 0.0  # and stays stopped: nothing left to move it


@pytest.mark.parametrize("loop", ["plain", "effects"])
def test_a_spring_torque_below_the_unpowered_breakaway_does_not_back_drive_the_plate(loop: str) -> None:
    """The drive holds the plate 6° into the (locked) spring, then goes off: the spring's
    torque (about 1 N·m) is above the powered Coulomb friction but below coulomb + unpowered,
    so the plate stays where it is (stiction: a back-drivable drive only when powered). Held at
    12°, the torque exceeds that breakaway and the plate starts back with the acceleration
    (|τ_s| - F)/J, the first step's velocity within 2 %.

    Plant caught: as the coast-down test (unpowered friction dropped in Plant.run or in
    Plant._run_effects): at 6° the plate then springs back."""
    for hold_deg, moves in ((6.0, False), (12.0, True)):
        plant, p, dt = _plant(loop)
        inertia, b, friction = _off_friction(p)
        plant.run(round(2.0 / dt), dt, POSITION, 0.0, 0.0, p.drive.belt_ratio * math.radians(hold_deg))
        theta, tau_s = plant.theta, plant.spring_torque_nm
        assert theta == pytest.approx(math.radians(hold_deg), abs=1e-6) and abs(plant.theta_dot) < 1e-9
        if not moves:
            assert p.friction.coulomb_nm < tau_s < friction, "the hold must sit between the two frictions"
            plant.run(round(0.5 / dt), dt, OFF, 0.0, 0.0, 0.0)
            assert plant.theta == pytest.approx(theta, abs=1e-12) and plant.theta_dot == 0.0
        else:
            assert tau_s > 1.5 * friction, "the hold must be well past the breakaway"
            plant.run(1, dt, OFF, 0.0, 0.0, 0.0)
            # From rest, a constant net torque τ_s - F against viscous b:
            # ω(t) = -(τ_s - F)/b·(1 - e^(-b·t/J)), the spring's change over one step negligible.
            expected = -(tau_s - friction) / b * (1.0 - math.exp(-b * dt / inertia))
            assert plant.theta_dot == pytest.approx(expected, rel=0.02)


def _with_stribeck(p: ActuatorParams, stribeck_nm: float, velocity_rad_s: float) -> ActuatorParams:
    return dataclasses.replace(p, friction=dataclasses.replace(
        p.friction, stribeck_nm=stribeck_nm, stribeck_velocity_rad_s=velocity_rad_s))


@pytest.mark.parametrize("loop", ["plain", "effects"])
def test_a_coasting_plate_with_stribeck_friction_follows_its_equation_of_motion(loop: str) -> None:
    """Every shipped file has F_s = 0, so the Stribeck term is otherwise dormant. With F_s =
    1 N·m and v_s = 3 rad/s the coasting plate obeys J·ω' = -b·ω - F - F_s·e^(-(ω/v_s)²): no
    closed form, so scipy's RK45 (rtol 1e-9) integrates it, once with the springs' push
    counted for and once against (as the coast-down test above). The plant's velocity stays
    between the two, to 1 % of ω0, and stops when they do, to two steps.

    Plant caught: sim_backend/plant.py `exp(-theta_dot * theta_dot * inv_v2)` ->
    `exp(-theta_dot / theta_dot * inv_v2)` (a ZeroDivisionError at rest); and
    `self.stribeck_inv_v2 = 1.0 / friction.stribeck_velocity_rad_s**2` -> `... ** 3` (the
    breakaway part fades at a third of the speed: the plate coasts on past where it stops)."""
    from scipy.integrate import solve_ivp

    stribeck_nm, v_s = 1.0, 3.0
    p = _with_stribeck(_plant_params(loop, spring_removed=True), stribeck_nm, v_s)
    plant, dt = Plant(p, LockedOutput()), 1.0 / p.controller.loop_rate_hz / p.sim.substeps
    inertia, b, friction = _off_friction(p)
    spring_bound = _spring_push_bound(p)

    plant.run(round(0.4 / dt), dt, VELOCITY, 0.0, 60.0, 0.0)
    w0 = plant.theta_dot
    assert w0 == pytest.approx(60.0 / p.drive.belt_ratio, rel=1e-3)

    def solve(f: float) -> tuple[Callable[[float], float], float]:
        """ω(t) with the friction f, and when it stops."""
        def slowing(_t: float, w: list[float]) -> list[float]:
            return [-(b * w[0] + f + stribeck_nm * math.exp(-((w[0] / v_s) ** 2))) / inertia]

        def stopped(_t: float, w: list[float]) -> float:
            return w[0]

        stopped.terminal = True  # type: ignore[attr-defined]
        out = solve_ivp(slowing, (0.0, 10.0), [w0], events=stopped, dense_output=True, rtol=1e-9, atol=1e-9)
        t_stop = float(out.t_events[0][0])
        return (lambda t: float(out.sol(t)[0]) if t < t_stop else 0.0), t_stop

    (fast, t_fast), (slow, t_slow) = solve(friction - spring_bound), solve(friction + spring_bound)
    stopped_at = math.nan
    for k in range(1, round(1.5 * t_fast / dt) + 1):
        plant.run(1, dt, OFF, 0.0, 0.0, 0.0)
        t = k * dt
        assert slow(t) - 0.01 * w0 <= plant.theta_dot <= fast(t) + 0.01 * w0, f"t = {t * 1e3:.2f} ms"
        if plant.theta_dot == 0.0 and math.isnan(stopped_at):
            stopped_at = t
    assert t_slow - 2 * dt <= stopped_at <= t_fast + 2 * dt
    assert plant.theta_dot == 0.0


@pytest.mark.parametrize("loop", ["plain", "effects"])
def test_the_stribeck_breakaway_holds_a_spring_torque_the_coulomb_friction_alone_would_not(loop: str) -> None:
    """At rest the friction is F + F_s (e^0 = 1). The plate held 12° into the spring, the drive
    off: with F_s 0.2 N·m more than τ_s − F it stays; with 0.2 N·m less it starts back with the
    first step's velocity −(τ_s − F − F_s)/b·(1 − e^(−b·dt/J)), to 2 %.

    Plant caught: sim_backend/plant.py `dv += dv_stribeck * exp(...)` -> `dv -= ...` (the
    breakaway torque helping the spring: the plate leaves at once), and the same in
    Plant._run_effects."""
    plant, p, dt = _plant(loop)
    plant.run(round(2.0 / dt), dt, POSITION, 0.0, 0.0, p.drive.belt_ratio * math.radians(12.0))
    inertia, b, friction = _off_friction(p)
    tau_s = plant.spring_torque_nm
    assert tau_s > friction, "the hold must be past the breakaway without Stribeck"
    for margin_nm, moves in ((0.2, False), (-0.2, True)):
        stribeck = tau_s - friction + margin_nm
        plant = Plant(_with_stribeck(p, stribeck, 3.0), LockedOutput())
        plant.run(round(2.0 / dt), dt, POSITION, 0.0, 0.0, p.drive.belt_ratio * math.radians(12.0))
        theta, held = plant.theta, plant.spring_torque_nm
        assert held == pytest.approx(tau_s, rel=1e-9)
        plant.run(1, dt, OFF, 0.0, 0.0, 0.0)
        if not moves:
            plant.run(round(0.5 / dt), dt, OFF, 0.0, 0.0, 0.0)
            assert plant.theta == pytest.approx(theta, abs=1e-12) and plant.theta_dot == 0.0
        else:
            expected = -(held - friction - stribeck) / b * (1.0 - math.exp(-b * dt / inertia))
            assert plant.theta_dot == pytest.approx(expected, rel=0.02)
