"""An MIT drive on the bench file's defaults (issue 25, part 4): position commands carry the
spring torque the model expects as t_ff, the default gains hold the paper's protocols within
the default following limits, `bench check` says when a bench file's gains cannot hold the
spring, and the twins test the bench a user gets.

The peer is the MIT twin: the firmware's PD law, τ = kp·(p_des − p) + kd·(v_des − v) + t_ff,
run at the plant rate (sim_backend/twin_plant.py), replies framed as bgkatz/motorcontrol
frames them (master id 0, DLC 7, the position field wrapping).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from rrsea_bench.backend.base import BackendOptions, create_backend
from rrsea_bench.devices import mit
from rrsea_bench.errors import RunAborted
from rrsea_bench.hw.backend import HardwareBackend
from rrsea_bench.hw.bench import (
    Bench,
    EncoderBench,
    EncodersBench,
    MitSettings,
    MotorBench,
    load_bench,
    write_bench,
)
from rrsea_bench.hw.check import peak_spring_torque_nm, position_gain_warning
from rrsea_bench.hw.mit_motor import MitDriver
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import backend_options, run_protocol
from rrsea_bench.types import Command, DriveMode
from sim_backend.twin import Twin
from sim_backend.twin_plant import COMMAND_TIMEOUT_S
from tests.helpers.cli import bench_cli
from tests.helpers.processes import start_until_bench_file
from tests.helpers.twins import PEER_QUASI_STATIC, held_off, lenient, run_on_twin

PARAMS = load_params("high")
# The shipped quasi_static's 10 N·m in one 10 s triangle (its two 20 s ones took 43 s of the suite).
QUASI_STATIC_10NM = Path(__file__).parents[1] / "data" / "mit_quasi_static_high.toml"


def minimal_bench_text(twin_bench: Bench) -> str:
    """A bench file as a user with an MIT drive writes one: the protocol and ids, the CAN
    interface and channel, the encoders' ports and the F/T's address (its port with it: the
    twin listens on a free one, not 49152). Every gain, limit and framing setting is the default."""
    m, e, s = twin_bench.motor, twin_bench.encoders, twin_bench.torque_sensor
    assert s is not None
    return (f'[motor]\nprotocol = "mit"\nid = {m.id}\ninterface = "{m.interface}"\nchannel = "{m.channel}"\n'
            f'[encoders.inner]\nport = "{e.inner.port}"\n[encoders.outer]\nport = "{e.outer.port}"\n'
            f'[torque_sensor]\naddress = "{s.address}"\nport = {s.port}\n')


# The twin in a process of its own over slcan (as `rrsea-bench twin`), its drive zeroed where
# the inner encoder reads zero, as the firmware's setup menu ('z') leaves a drive: a bench file
# that sets no angle_offset_rad is right for it.
PEER = """
import sys
from pathlib import Path
import sim_backend.twin as twin
from rrsea_bench.model.params import load_params
twin.MOTOR_OFFSET_RAD = 0.0
twin.serve(load_params("high"), Path(sys.argv[1]), motor="mit", fixture="locked", fixture_options={},
           seed=0, faults=twin.Faults(), torque_sensor=True, on_ready=lambda bench: None)
"""


def _peer_process(bench: Path) -> subprocess.Popen[str]:
    return start_until_bench_file([sys.executable, "-c", PEER, str(bench)], bench, "peer")


DROPPED_TICKS = round(COMMAND_TIMEOUT_S * 1e3)   # a command not renewed this long: zero torque
RECOVERY_TICKS = 30                               # for the PD to pull the motor back after that


def following_error_deg(mcap: Path) -> np.ndarray:
    """|position sent − motor angle read the tick after|, motor side, over ticks that ran back
    to back and not within RECOVERY_TICKS of a gap that dropped the drive's torque: a command
    not renewed for 10 ms falls to zero (the firmware's CAN timeout, the twin's
    COMMAND_TIMEOUT_S), and how the drive comes back measures the machine, not the gains."""
    log = load_run(mcap).samples
    tick, mode = log["tick"].to_numpy(), log["command_mode"].to_numpy()
    sent, motor = log["position_command_rad"].to_numpy(), log["motor_angle_rad"].to_numpy()
    steady = (mode[:-1] == 3) & (np.diff(tick) == 1)
    for resumed in tick[1:][np.diff(tick) >= DROPPED_TICKS]:
        steady &= ~((tick[:-1] >= resumed) & (tick[:-1] < resumed + RECOVERY_TICKS))
    return np.abs(np.degrees(sent[:-1] - motor[1:]))[steady]


def test_an_mit_peer_runs_quasi_static_on_high_from_a_bench_file_of_ids_ports_and_addresses(
        tmp_path: Path) -> None:
    """The Done-when of issue 25 part 4: the shipped quasi_static's sweep on `high` (10 N·m, 5 N·m at
    the drive, which kp 20 without feed-forward held only 8.7° off) against the firmware's PD
    law completes, the drive within a fraction of a degree of its setpoint. Only the watchdogs
    and timing bounds are loosened (`lenient`): they judge this shared machine, not the gains."""
    twin_bench = tmp_path / "twin-bench.toml"
    peer = _peer_process(twin_bench)
    try:
        user_bench = tmp_path / "bench.toml"
        user_bench.write_text(minimal_bench_text(load_bench(twin_bench)))
        bench = load_bench(user_bench)
        assert bench.motor.mit == MitSettings() and bench.limits == type(bench.limits)()
        run_bench = tmp_path / "run.bench.toml"
        write_bench(dataclasses.replace(lenient(bench), source=""), run_bench)
        proto = load_protocol(QUASI_STATIC_10NM)
        backend = create_backend("hw", backend_options(proto, PARAMS, bench_path=run_bench))
        try:
            result = run_protocol(proto, PARAMS, backend, tmp_path / "run")
        except RunAborted as e:
            assert "not following" not in str(e)
            if busy := held_off(tmp_path / "run" / "run.mcap"):
                pytest.skip(f"the machine held the loop off ({busy}); the run aborted: {e}")
            raise
    finally:
        peer.send_signal(signal.SIGINT)
        peer.wait(timeout=10)
    assert result.analysis.metrics["peak_torque_nm"] > 9.0
    errors = following_error_deg(tmp_path / "run" / "run.mcap")
    followed = errors.size > 1000 and np.percentile(errors, 99) < 1.0
    if not followed and (busy := held_off(tmp_path / "run" / "run.mcap")):
        pytest.skip(f"completed, but the machine held the loop off ({busy}): {errors.size} steady ticks")
    assert followed, np.percentile(errors, [50, 99, 100]) if errors.size else "no steady ticks"


def test_position_commands_carry_the_springs_torque_at_the_commanded_angle(tmp_path: Path) -> None:
    """Every position frame's t_ff is τ_e(β)/n for the β its p_des implies: the inner plate
    where p_des puts it (the motor/plate relation as at the first position tick) minus the outer
    plate, within a count of the t_ff field (and of p_des, through the spring's stiffness)."""
    run = run_on_twin(tmp_path, motor="mit", protocol=PEER_QUASI_STATIC)
    if run.error is not None:
        if busy := held_off(run.mcap):
            pytest.skip(f"the machine held the loop off ({busy}); the run ended: {run.error}")
        raise run.error
    log = load_run(run.mcap).samples
    position = log[log["command_mode"] == 3]
    first = position.iloc[0]
    n = PARAMS.drive.belt_ratio
    relation = first["motor_angle_rad"] - n * first["inner_angle_rad"]
    outer = float(np.median(position["outer_angle_rad"]))
    offset = run.twin.bench().motor.angle_offset_rad
    frames = [mit.decode_command(f) for f in run.twin.drive.received
              if len(f) == 8 and f[:7] != b"\xff" * 7 and mit.decode_command(f)[2] > 0.0]
    assert len(frames) > 1000
    model = SpringModel.from_params(PARAMS.spring)
    p_des = np.array([f[0] for f in frames])
    t_ff = np.array([f[4] for f in frames])
    expected = model.torque_nm((p_des - offset - relation) / n - outer) / n
    count = 2 * mit.MitLimits().t_max_nm / 4095
    stiffness = float(np.max(model.stiffness_nm_per_rad(np.linspace(-0.35, 0.35, 71)))) / n**2
    tolerance = count + stiffness * 2 * mit.MitLimits().p_max_rad / 65535 + 0.005
    assert np.max(np.abs(t_ff - expected)) < tolerance
    # The protocol's 8 N·m peak is 4 N·m at the drive, both ways.
    assert max(t_ff) == pytest.approx(4.0, abs=0.1) and min(t_ff) == pytest.approx(-4.0, abs=0.1)


@pytest.mark.parametrize(("config", "by_deg"), [("high", 25.0), ("medium", 17.0), ("low", 9.0)])
def test_a_long_jog_on_the_default_gains_follows_on_every_configuration(tmp_path: Path, config: str,
                                                                        by_deg: float) -> None:
    """`bench jog --by` most of the working space (8/10 of 31.4°, 21.4°, 11.4°) against the
    locked output, on the twin's bench file (the default gains): the drive within a degree of
    its setpoint throughout (5° is the default limit), and the plate where it was sent."""
    params = load_params(config)
    for attempt in range(3):
        with Twin(params, motor="mit") as twin:
            bench = tmp_path / f"bench{attempt}.toml"
            twin.write_bench(bench)
            mcap = tmp_path / f"jog{attempt}.mcap"
            result = bench_cli("jog", "--bench", str(bench), "--config", config, "--by", str(by_deg),
                               "-o", str(mcap))
        errors = following_error_deg(mcap) if mcap.exists() else np.empty(0)
        followed = errors.size > 500 and np.percentile(errors, 99) < 1.0
        reached = _reached_deg(mcap) if result.exit_code == 0 else math.nan
        # A loaded machine that holds the loop (or the twin's plant thread) off may leave the
        # plate short of where it was sent: tried again, and judged only on a run it did not.
        good = result.exit_code == 0 and followed and abs(reached - by_deg) <= 0.3
        if good or not (busy := held_off(mcap)):
            break
    else:
        pytest.skip(f"the machine held the loop off in three tries ({busy})")
    assert result.exit_code == 0, result.output
    assert followed, np.percentile(errors, [50, 99, 100]) if errors.size else "no steady ticks"
    assert reached == pytest.approx(by_deg, abs=0.3)


def _reached_deg(mcap: Path) -> float:
    """How far the inner plate went from where the jog started to the end of its hold, degrees."""
    s = load_run(mcap).samples
    hold = s[s["phase"] == 1]
    return math.degrees(hold["inner_angle_rad"].iloc[-1] - s["inner_angle_rad"].iloc[0])


def test_the_mit_driver_sends_t_ff_within_the_fields_range() -> None:
    """The feed-forward reaches the frame on the bus, with the default gains; beyond ±t_max
    it is held at the field's end."""
    channel = f"ff-{uuid.uuid4().hex[:8]}"
    tap = can.Bus(interface="virtual", channel=channel)
    driver = MitDriver(MotorBench(protocol="mit", interface="virtual", channel=channel), 0.44)
    driver.open()
    try:
        for t in (3.0, -7.5, 40.0, -40.0):
            driver.command(Command(DriveMode.POSITION, position_rad=0.5), torque_ff_nm=t)
        frames = [bytes(msg.data) for msg in iter(lambda: tap.recv(0.5), None)]
    finally:
        driver.close()
        tap.shutdown()
    assert frames[0] == mit.ENTER_MOTOR_MODE
    decoded = [mit.decode_command(f) for f in frames[1:]]
    count = 2 * 18.0 / 4095
    assert [d[4] for d in decoded] == pytest.approx([3.0, -7.5, 18.0, -18.0], abs=count)
    assert {(round(d[2]), round(d[3], 2)) for d in decoded} == {(200, 0.5)}


def test_a_reply_length_left_to_the_default_is_the_drives_first() -> None:
    """motor.mit.reply_dlc = 0 (the default): bgkatz firmware's 7 bytes are read; a reply of
    another length later is not (a drive does not change its framing mid-run)."""
    driver = MitDriver(MotorBench(protocol="mit", interface="virtual", channel="x"), 0.44)
    driver.pending = True
    assert driver._handle(mit.encode_reply(1, 1.0, 0.0, 0.5, dlc=7))
    assert driver.reply_dlc == 7 and driver.position_rad == pytest.approx(1.0, abs=1e-3)
    driver.pending = True
    assert not driver._handle(mit.encode_reply(1, 1.0, 0.0, 0.5, dlc=8)) and driver.wrong_dlc == 8


# -- bench check: gains that cannot hold the spring ----------------------------------------


def _hw(tmp_path: Path, config: str, **mit_changes: Any) -> HardwareBackend:
    path = tmp_path / f"{config}.toml"
    motor = MotorBench(protocol="mit", interface="virtual", channel="x",
                       mit=dataclasses.replace(MitSettings(), **mit_changes))
    encoders = EncodersBench(inner=EncoderBench(port="/dev/null"), outer=EncoderBench(port="/dev/null"))
    write_bench(Bench(motor=motor, encoders=encoders), path)
    return HardwareBackend(BackendOptions(params=load_params(config), bench_path=path))   # nothing opened


@pytest.mark.parametrize("config", ["high", "medium", "low"])
def test_the_default_gains_hold_the_springs_peak_within_the_default_following_limit(
        tmp_path: Path, config: str) -> None:
    hw = _hw(tmp_path, config)
    assert position_gain_warning(hw) == ""
    peak = peak_spring_torque_nm(hw.model, hw.bench.limits) / hw.belt_ratio
    held_off_deg = math.degrees(peak / hw.bench.motor.mit.position_kp_nm_per_rad)
    assert held_off_deg < hw.bench.limits.following_error_deg


def test_a_kp_that_cannot_hold_the_spring_is_one_line(tmp_path: Path) -> None:
    line = position_gain_warning(_hw(tmp_path, "high", position_kp_nm_per_rad=1.0))
    assert "\n" not in line
    assert "motor.mit.position_kp_nm_per_rad = 1 cannot hold the spring's peak torque" in line
    assert "27.1 N·m at the plate (13.56 N·m at the drive)" in line and "at least 155 N·m/rad" in line


@pytest.mark.parametrize(("kp", "warned"), [(1.0, True), (None, False)])
def test_bench_check_says_when_the_gains_cannot_hold_the_spring(tmp_path: Path, kp: float | None,
                                                                warned: bool) -> None:
    changes = {} if kp is None else {"motor.mit.position_kp_nm_per_rad": kp}
    with Twin(PARAMS, motor="mit") as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench, start_timeout_s=0.5, **changes)
        result = bench_cli("check", "--bench", str(bench), "--window", "0.3")
    lines = [line for line in result.stderr.splitlines() if "position_kp_nm_per_rad" in line]
    if warned:
        assert len(lines) == 1 and lines[0].startswith("warning: "), result.stderr
        assert "= 1 cannot hold the spring's peak torque within limits.following_error_deg = 5" in lines[0]
    else:
        assert lines == [], result.stderr


# -- the twins' bench file: the product's defaults ------------------------------------------

# Gains the twins' bench file may set otherwise than the defaults, each with the reason a user
# would need it too. None today.
DOCUMENTED_GAINS: dict[str, str] = {}


def _gains(obj: Any, where: str = "") -> dict[str, Any]:
    """Every gain in a bench (a field named kp / kd / ki / gain), by dotted key."""
    found: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value, key = getattr(obj, f.name), f"{where}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            found |= _gains(value, key + ".")
        elif any(word in f.name for word in ("kp", "kd", "ki", "gain")):
            found[key] = value
    return found


@pytest.mark.parametrize("motor", ["mit", "innfos"])
def test_the_twins_bench_file_holds_the_default_gains(tmp_path: Path, motor: str) -> None:
    with Twin(PARAMS, motor=motor) as twin:
        twin.write_bench(tmp_path / "bench.toml")
    written = load_bench(tmp_path / "bench.toml")
    defaults = _gains(MotorBench(protocol=motor, interface="virtual", channel="x"), "motor.")
    gains = _gains(written.motor, "motor.")
    assert gains.keys() == defaults.keys() and gains, gains
    differ = {k for k in gains if gains[k] != defaults[k]}
    assert differ <= DOCUMENTED_GAINS.keys(), {k: (gains[k], defaults[k]) for k in differ}
