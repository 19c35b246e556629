"""The bench file: which devices the bench has, where they are, its limits and loop timing.

TOML, validated like a parameter file: a wrong key, type or range is one line naming the
file and the dotted key. `rrsea-bench twin --write-bench FILE` writes one for its twins.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rrsea_bench.analysis.metrics import TimingLimits
from rrsea_bench.config import field, from_table, read_toml, to_toml
from rrsea_bench.devices.mit import MitLimits
from rrsea_bench.errors import ConfigError
from rrsea_bench.hw.realtime import RealtimeBench


@dataclass(frozen=True, kw_only=True)
class MitSettings:
    """The MIT drive's ranges (from its manual), where and how it replies, and the gains its
    own PD uses in position mode."""

    limits: MitLimits = field(MitLimits())
    master_id: int = field(0, range=(0, 0x7FF),
                           doc="the id the drive replies on: the firmware's CAN_MASTER (setup menu 'm'), "
                               "0 unless changed; replies on the drive's own id are taken too")
    reply_dlc: int = field(0, choices=(0, 6, 7, 8),
                           doc="reply length: 6 bgkatz firmware before 2023-07, 7 since (bus voltage), "
                               "8 CubeMars (temperature, error code); 0: the length of the drive's "
                               "first reply, held from then on")
    # The drive's PD holds only what the spring feed-forward (t_ff, hw/backend.py) leaves over,
    # but must still hold the whole spring should the model be off: 200 N·m/rad keeps the
    # prototype's peak (30.4 N·m at the plate on `high`, 15.2 N·m at the drive through the 2:1
    # belt) within 4.4° of its setpoint, inside the default following_error_deg of 5 (a kp below
    # peak / following error is the line `bench check` prints). kd 0.5 damps it near critically
    # (ζ ≈ 1 on the 3.1e-4 kg·m² the drive's output carries, the spring's reflected K_eq/n² added).
    position_kp_nm_per_rad: float = field(200.0, range=(0.0, 500.0),
                                          doc="the drive's PD in position mode, N·m per rad at its output")
    position_kd_nms_per_rad: float = field(0.5, range=(0.0, 5.0))
    velocity_kd_nms_per_rad: float = field(0.5, range=(0.0, 5.0))
    # The firmware's speed law (kp = 0) is a damper: against friction F it runs slow by F/kd and
    # at a slow speed stands still. The host adds the integral, as t_ff: ki × how far the motor is
    # behind the commanded motion; friction is taken up in kd/ki = 0.1 s.
    velocity_ki_nm_per_rad: float = field(5.0, range=(0.0, 500.0),
                                          doc="speed mode's integral, on the host: N·m per rad behind")

    def __post_init__(self) -> None:
        # A gain beyond the drive's range is sent as the range's end: not the gain asked for.
        for key, gain, top, name in (("position_kp_nm_per_rad", self.position_kp_nm_per_rad,
                                      self.limits.kp_max, "kp_max"),
                                     ("position_kd_nms_per_rad", self.position_kd_nms_per_rad,
                                      self.limits.kd_max, "kd_max"),
                                     ("velocity_kd_nms_per_rad", self.velocity_kd_nms_per_rad,
                                      self.limits.kd_max, "kd_max")):
            if gain > top:
                raise ConfigError(f"'motor.mit.{key}' = {gain:g} is beyond the drive's "
                                  f"'motor.mit.limits.{name}' = {top:g}")


@dataclass(frozen=True, kw_only=True)
class MotorBench:
    """The motor driver on CAN, opened with `can.Bus(interface=..., channel=..., **options)`."""

    protocol: str = field(choices=("innfos", "mit"))
    id: int = field(1, range=(1, 255), doc="the drive's CAN id")
    interface: str = field(doc="any python-can interface: socketcan, pcan, slcan, gs_usb, virtual, ...")
    channel: str = field(doc="the interface's channel: can0, PCAN_USBBUS1, /dev/ttyACM0, ...")
    bitrate: int = field(1_000_000, range=(10_000, 8_000_000))
    options: dict[str, Any] = field({}, doc="more keyword arguments for can.Bus")
    timeout_ms: float = field(5.0, range=(0.5, 1000.0), doc="watchdog: no reply for this long → safe stop")
    angle_offset_rad: float = field(0.0, doc="motor angle at the drive output when the inner encoder reads 0")
    angle_tolerance_deg: float = field(2.0, range=(0.01, 90.0),
                                       doc="start-up check: motor/belt ratio vs inner plate, at the plate")
    ramp_s: float = field(0.1, range=(0.0, 5.0), doc="current ramp to zero on Ctrl-C or SIGTERM")
    error_poll_ticks: int = field(5, range=(1, 10_000), doc="INNFOS: read the error word every N ticks")
    mit: MitSettings = field(MitSettings())


@dataclass(frozen=True, kw_only=True)
class EncoderBench:
    """An RLS AksIM-2 on asynchronous serial."""

    port: str = field(doc="serial port, e.g. /dev/ttyUSB0")
    baudrate: int = field(1_000_000, range=(9600, 12_000_000))
    timeout_ms: float = field(5.0, range=(0.5, 1000.0), doc="watchdog: no valid reply this long → safe stop")
    direction: int = field(1, choices=(1, -1))
    offset_deg: float = field(0.0, range=(-360.0, 360.0), doc="subtracted after the direction")


@dataclass(frozen=True, kw_only=True)
class EncodersBench:
    inner: EncoderBench
    outer: EncoderBench
    ask_ahead: bool = field(False, doc="ask for the next reading right after the command, as for the drive: "
                                       "no wait in the tick, angles sampled up to a tick earlier; for "
                                       "links with a slow round trip (USB serial adapters, a pty)")


@dataclass(frozen=True, kw_only=True)
class TorqueSensorBench:
    """An ATI Net F/T streaming RDT over UDP; the actuator's axis is one of its torques."""

    address: str = field(doc="the sensor's IP address")
    port: int = field(49152, range=(1, 65535))
    axis: str = field("tz", choices=("tx", "ty", "tz"))
    direction: int = field(1, choices=(1, -1))
    counts_per_torque: float = field(1_000_000.0, range=(1.0, 1e9), doc="counts per N·m (its calibration)")
    timeout_ms: float = field(10.0, range=(0.5, 1000.0), doc="watchdog: no record for this long → safe stop")
    bias_tolerance_nm: float = field(0.05, range=(0.0, 10.0), doc="start-up: |torque| after the bias")


@dataclass(frozen=True, kw_only=True)
class LimitsBench:
    """Safety limits; exceeding one is a safe stop. The current command is clamped to current_a."""

    # The defaults are the prototype's own [safety] (calib/rrseans_prototype.toml), which `sim`
    # enforces: a bench file without [limits] stops where the simulated bench stops. The current
    # is never above the parameter file's drive.current_limit_a whatever this says.
    current_a: float = field(35.0, range=(0.01, 200.0), doc="motor current, commanded (clamped) and measured")
    torque_nm: float = field(32.0, range=(0.01, 500.0), doc="spring torque at the measured deflection")
    deflection_fraction: float = field(0.95, range=(0.1, 1.0), doc="of the spring's working space")
    velocity_rad_s: float = field(120.0, range=(0.01, 1000.0), doc="motor side")
    rest_deflection_deg: float = field(1.0, range=(0.0, 45.0), doc="start-up: |β| with the drive off")
    following_error_deg: float = field(5.0, range=(0.01, 360.0),
                                       doc="position mode: |setpoint - motor angle|, motor side; velocity "
                                           "mode: how far the motor is behind the commanded motion")
    following_time_ms: float = field(300.0, range=(1.0, 60_000.0),
                                     doc="a drive off its setpoint by more than following_error this long "
                                         "is not following: safe stop")
    winding_limit_c: float = field(120.0, range=(30.0, 250.0),
                                   doc="the winding's temperature, modelled from the measured current by the "
                                       "parameter file's [thermal], at which a run stops")
    passivity_margin_j: float | None = field(None, range=(0.0, 1e4),
                                            doc="a run stops where its output has given out this much more "
                                                "energy than it took in, beyond what its spring stored (the "
                                                "passivity observer); unset: not watched")


@dataclass(frozen=True, kw_only=True)
class Bench:
    name: str = "bench"
    reply_wait_ms: float = field(0.6, range=(0.05, 100.0),
                                 doc="how long a tick waits for the devices' replies")
    start_timeout_s: float = field(2.0, range=(0.01, 60.0), doc="start-up: how long devices have to answer")
    motor: MotorBench
    encoders: EncodersBench
    torque_sensor: TorqueSensorBench | None = None
    limits: LimitsBench = field(LimitsBench())
    timing: TimingLimits = field(TimingLimits(), doc="how well the loop must keep time to PASS")
    realtime: RealtimeBench = field(RealtimeBench(), doc="how the loop's thread is scheduled")
    source: str = ""


def load_bench(path: Path) -> Bench:
    table = read_toml(path)
    table.pop("source", None)
    return dataclasses.replace(from_table(Bench, table, str(path)), source=str(path))


def write_bench(bench: Bench, path: Path, header: str = "") -> None:
    table = dataclasses.asdict(bench)
    table.pop("source")
    if table["torque_sensor"] is None:
        table.pop("torque_sensor")
    text = "".join(f"# {line}\n" for line in header.splitlines()) + to_toml(table)
    path.write_text(text)
