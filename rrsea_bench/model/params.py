"""Actuator parameters: the spring element, drive chain, friction, sensors, controller gains,
and apart from them in [sim] what exists only in the simulator.

A parameter file is TOML (see calib/rrseans_prototype.toml). A named configuration
(`high`, `medium`, `low`) is the prototype file with one [configurations.NAME] table applied.
A file in the older layout (friction, hysteresis, sensors, delay and the drive's
loops in [sim]) loads as the same actuator, with one warning naming the moved keys.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rrsea_bench.config import data_dir, field, from_table, read_toml
from rrsea_bench.errors import ConfigError
from rrsea_bench.model.compensation import CompensationParams

# The [sim] table's types, named here too: a parameter file is one thing to who reads it.
from rrsea_bench.model.sim_params import FixtureParams as FixtureParams
from rrsea_bench.model.sim_params import PlantDeviation as PlantDeviation
from rrsea_bench.model.sim_params import SimParams
from rrsea_bench.model.thermal import ThermalParams

if TYPE_CHECKING:  # numpy on use: reading a parameter file (a bad one named at start-up) needs none
    import numpy as np
    from numpy.typing import ArrayLike, NDArray

PROTOTYPE = "rrseans_prototype"
log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SpringParams:
    """The rotary series elastic element, paper eq. 1-6 (lengths in m, angles in degrees)."""

    configuration: int = field(range=(1, 3), doc="1: pre-tension, 2: φ1=-φ2, 3: φ1=φ2")
    pairs: int = field(range=(1, 6), doc="number of spring pairs m")
    stiffness_n_per_m: float = field(range=(1.0, 1e6), doc="k_s")
    rest_length_m: float = field(range=(1e-3, 0.2), doc="l0")
    inner_radius_m: float = field(range=(1e-3, 0.2), doc="r1")
    pretension_m: float = field(range=(1e-5, 0.05), doc="Δl; r2 = r1 + l0 + Δl")
    offset_deg: float = field(0.0, range=(0.0, 60.0), doc="φ of configurations 2 and 3")
    max_extension_m: float = field(range=(1e-4, 0.1), doc="largest spring extension l - l0")
    zero_offset_deg: float = field(0.0, range=(-10.0, 10.0),
                                   doc="measured β at which the element is relaxed (encoder zeros)")
    hysteresis_nm: float = field(range=(0.0, 5.0), doc="half-width of the loading/unloading loop")
    hysteresis_stiffness_nm_per_rad: float = field(range=(1.0, 1e6), doc="Dahl σ: how fast it closes")

    @property
    def outer_radius_m(self) -> float:
        """r2, paper eq. 1."""
        return self.inner_radius_m + self.rest_length_m + self.pretension_m

    @property
    def offsets_rad(self) -> tuple[float, ...]:
        """The offset angle of every spring, 2·m entries."""
        phi = math.radians(self.offset_deg)
        if self.configuration == 1:
            return (0.0, 0.0) * self.pairs
        # Configuration 3 hitches both springs of a pair at +φ; the pairs alternate in
        # direction so the element stays odd-symmetric (the paper's 1.5x ratio to conf. 2).
        return (phi, -phi) * self.pairs


@dataclass(frozen=True, kw_only=True)
class DriveLoopParams:
    """The motor driver's own position and velocity loops (motor side), used in those modes."""

    position_kp_per_s: float = field(range=(0.0, 1e4))
    velocity_kp_a_s_per_rad: float = field(range=(0.0, 100.0))
    velocity_ki_a_per_rad: float = field(range=(0.0, 1e5))
    max_velocity_rad_s: float = field(range=(0.1, 1000.0))


@dataclass(frozen=True, kw_only=True)
class DriveParams:
    """Motor and belt, paper eq. 9-10 (referred as stated in each field)."""

    structure_inertia_kg_m2: float = field(range=(0.0, 1.0), doc="J_s at the inner plate")
    motor_inertia_kg_m2: float = field(range=(0.0, 1.0), doc="J_m at the motor output")
    motor_damping_nms_per_rad: float = field(range=(0.0, 10.0), doc="b_m")
    torque_constant_nm_per_a: float = field(range=(1e-3, 10.0), doc="k_m at the motor output")
    belt_ratio: float = field(range=(0.1, 20.0), doc="motor angle / inner plate angle")
    current_limit_a: float = field(range=(0.1, 200.0), doc="drive current saturation")
    loop_delay_ticks: int = field(range=(0, 10), doc="control ticks from reading the sensors to the "
                                                     "current acting")
    loops: DriveLoopParams = field(doc="the drive's own position and velocity loops")
    # Each 0 (off) by default: what Table I leaves out (sim_backend/effects.py cites ranges).
    current_loop_bandwidth_hz: float = field(0.0, range=(0.0, 1e5),
                                             doc="the drive's current loop as a first-order lag; 0: ideal")
    transport_delay_s: float = field(0.0, range=(0.0, 0.05),
                                     doc="a command's way into the drive (bus, firmware) beyond the ticks")
    rotor_inertia_kg_m2: float = field(0.0, range=(0.0, 1e-2),
                                       doc="the QDD's rotor, seen through reducer_ratio², beyond J_m")
    reducer_ratio: float = field(6.0, range=(1.0, 100.0), doc="the QDD's embedded gear (INNFOS: 6:1)")
    cogging_nm: float = field(0.0, range=(0.0, 5.0), doc="cogging amplitude at the motor output")
    cogging_cycles_per_rev: float = field(1512.0, range=(1.0, 1e5),
                                          doc="per motor-output turn: LCM(slots, poles) × reducer_ratio")
    torque_ripple_fraction: float = field(0.0, range=(0.0, 0.5), doc="of the motor's torque, peak")
    ripple_cycles_per_rev: float = field(756.0, range=(1.0, 1e5),
                                         doc="per motor-output turn: 6 × pole pairs × reducer_ratio")

    @property
    def reflected_inertia_kg_m2(self) -> float:
        """J_s + n²·J_m, the inertia seen at the inner plate."""
        return self.structure_inertia_kg_m2 + self.belt_ratio**2 * self.motor_inertia_kg_m2

    @property
    def drive_inertia_kg_m2(self) -> float:
        """All the drive chain's inertia at the inner plate: J_s + n²·J_m and the QDD's rotor
        through its gear and the belt."""
        rotor = self.belt_ratio**2 * self.reducer_ratio**2 * self.rotor_inertia_kg_m2
        return self.reflected_inertia_kg_m2 + rotor

    @property
    def plate_torque_per_amp(self) -> float:
        """n·k_m: N·m at the inner plate per ampere."""
        return self.belt_ratio * self.torque_constant_nm_per_a


@dataclass(frozen=True, kw_only=True)
class BeltParams:
    """The 2:1 synchronous belt between motor and inner plate, referred to the inner plate."""

    stiffness_nm_per_rad: float = field(0.0, range=(0.0, 1e6), doc="torsional, at the inner plate; 0: rigid")
    backlash_deg: float = field(0.0, range=(0.0, 5.0),
                                doc="dead band's full width at the inner plate (teeth, the QDD's gear)")

    def __post_init__(self) -> None:
        if self.backlash_deg and not self.stiffness_nm_per_rad:
            raise ConfigError("'belt.backlash_deg' needs 'belt.stiffness_nm_per_rad' (> 0): a dead band "
                              "ends where the belt takes up the load")


@dataclass(frozen=True, kw_only=True)
class FrictionParams:
    """The drive chain's friction at the inner plate (belt, gear, bearings): `calib fit-dynamics`
    fits the powered part from an open-loop chirp."""

    coulomb_nm: float = field(range=(0.0, 10.0), doc="Coulomb friction, drive on")
    unpowered_nm: float = field(range=(0.0, 20.0), doc="extra drag with the drive off")
    viscous_nms_per_rad: float = field(range=(0.0, 10.0), doc="beyond the motor's own b_m")
    # Stribeck: friction falls from breakaway to Coulomb as the speed rises (off by default;
    # `drag` measures it): F(v) = coulomb + stribeck·exp(−(v/v_s)²).
    stribeck_nm: float = field(0.0, range=(0.0, 10.0), doc="breakaway torque beyond the Coulomb friction")
    stribeck_velocity_rad_s: float = field(0.1, range=(1e-3, 100.0), doc="v_s, where the Stribeck part "
                                           "has fallen to 1/e")


@dataclass(frozen=True, kw_only=True)
class SensorParams:
    """What the actuator's own sensors resolve."""

    encoder_bits: int = field(range=(8, 32), doc="plate encoders, counts per turn = 2^bits")
    torque_sensor_resolution_nm: float = field(range=(0.0, 1.0), doc="one count of the torque sensor")


@dataclass(frozen=True, kw_only=True)
class CascadeGains:
    """The four gains of the cascade PI (paper §III.B) and the velocity estimate's cut-off."""

    kpt: float = field(range=(0.0, 1e3), doc="outer P: (rad/s) per N·m")
    kit: float = field(range=(0.0, 1e5), doc="outer I: (rad/s²) per N·m")
    kpv: float = field(range=(0.0, 1e3), doc="inner P: N·m per (rad/s)")
    kiv: float = field(range=(0.0, 1e5), doc="inner I: N·m per rad")
    velocity_filter_hz: float = field(range=(1.0, 5000.0), doc="ω_c of the differentiator")


@dataclass(frozen=True, kw_only=True)
class ScheduleParams:
    """The scheduled controller: its own inner loop, and the outer PI's gains tabulated over
    K_eq, each pair designed at its stiffness for one closed-loop bandwidth (`rrsea-bench tune`)."""

    kpv: float = field(range=(0.0, 1e3), doc="inner P: N·m per (rad/s)")
    kiv: float = field(range=(0.0, 1e5), doc="inner I: N·m per rad")
    velocity_filter_hz: float = field(range=(1.0, 5000.0), doc="ω_c of the differentiator")
    stiffness_nm_per_deg: tuple[float, ...] = field(range=(1e-4, 1e3), doc="the table's K_eq, ascending")
    kpt: tuple[float, ...] = field(range=(1e-6, 1e3), doc="outer P at each stiffness")
    kit: tuple[float, ...] = field(range=(1e-6, 1e5), doc="outer I at each stiffness")
    gain_rate_per_s: float = field(20.0, range=(0.01, 1e4),
                                   doc="the gains rise by at most this factor of e a second")
    schedule_on: str = field("demand", choices=("demand", "deflection"),
                             doc="K_eq at g⁻¹(τ_d), or at the measured deflection")

    def __post_init__(self) -> None:
        n = len(self.stiffness_nm_per_deg)
        if n == 0 or len(self.kpt) != n or len(self.kit) != n:
            raise ConfigError("[controller.scheduled]: stiffness_nm_per_deg, kpt and kit must be "
                              "lists of the same, non-zero length")
        if any(b <= a for a, b in itertools.pairwise(self.stiffness_nm_per_deg)):
            raise ConfigError("[controller.scheduled]: stiffness_nm_per_deg must be ascending")

    def outer_gains(self, stiffness_nm_per_rad: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(kpt, kit) at each stiffness: log-log interpolation, held at the table's ends."""
        import numpy as np

        x = np.log(np.asarray(stiffness_nm_per_rad, dtype=float) * math.pi / 180.0)
        nodes = np.log(self.stiffness_nm_per_deg)
        return (np.exp(np.interp(x, nodes, np.log(self.kpt))),
                np.exp(np.interp(x, nodes, np.log(self.kit))))

    def gains_at(self, stiffness_nm_per_rad: float) -> CascadeGains:
        """The whole cascade this controller runs at one stiffness."""
        kpt, kit = (float(v) for v in self.outer_gains(stiffness_nm_per_rad))
        return CascadeGains(kpt=kpt, kit=kit, kpv=self.kpv, kiv=self.kiv,
                            velocity_filter_hz=self.velocity_filter_hz)


@dataclass(frozen=True, kw_only=True)
class ControllerParams(CascadeGains):
    """Cascade PI torque controller, paper §III.B, plus what a discrete implementation needs."""

    loop_rate_hz: float = field(range=(10.0, 20000.0), doc="control tick rate")
    kind: str = field("pi", choices=("pi", "scheduled"), doc="these gains, or [controller.scheduled]")
    scheduled: ScheduleParams = field(doc="the scheduled controller's gains and schedule")
    tuning: dict[str, Any] = field({}, doc="how `rrsea-bench tune` found the gains, if it did")
    passivity_damping_nms_per_rad: float = field(0.0, range=(0.0, 100.0),
                                                 doc="the passivity controller's damping on the output's "
                                                     "speed, off the torque demand while the actuator has "
                                                     "given out more energy than its spring stored; 0: off")


@dataclass(frozen=True, kw_only=True)
class SafetyParams:
    """The simulated bench's safety limits, as a bench file's [limits] sets them for hardware:
    a protocol that would abort on the bench aborts on `sim` too, with the same reason."""

    current_a: float = field(35.0, range=(0.01, 200.0), doc="motor current, commanded (clamped) and measured")
    torque_nm: float = field(32.0, range=(0.01, 500.0), doc="spring torque at the measured deflection")
    deflection_fraction: float = field(1.0, range=(0.1, 1.0),
                                       doc="of the working space: 1 = no spring past its extension limit")
    velocity_rad_s: float = field(120.0, range=(0.01, 1000.0), doc="motor side")
    following_error_deg: float = field(5.0, range=(0.01, 360.0),
                                       doc="position / velocity modes: how far off the setpoint, motor side")
    following_time_ms: float = field(300.0, range=(1.0, 60_000.0), doc="... for how long: a safe stop")
    winding_limit_c: float = field(120.0, range=(30.0, 250.0),
                                   doc="the winding's modelled temperature ([thermal]) at which a run stops")
    passivity_margin_j: float | None = field(None, range=(0.0, 1e4),
                                            doc="a run stops where its output has given out this much more "
                                                "energy than it took in, beyond what its spring stored (the "
                                                "passivity observer); unset: not watched")


@dataclass(frozen=True, kw_only=True)
class ConfigurationOverride:
    """A named configuration: the spring fields it changes."""

    description: str = field("")
    configuration: int | None = field(None, range=(1, 3))
    pairs: int | None = field(None, range=(1, 6))
    pretension_m: float | None = field(None, range=(1e-5, 0.05))
    offset_deg: float | None = field(None, range=(0.0, 60.0))


@dataclass(frozen=True, kw_only=True)
class ActuatorParams:
    """Everything known about one actuator: one parameter file, one configuration applied."""

    name: str = field()
    description: str = field("")
    spring: SpringParams = field()
    drive: DriveParams = field()
    friction: FrictionParams = field()
    sensors: SensorParams = field()
    controller: ControllerParams = field()
    sim: SimParams = field(doc="the simulator's own: what a hardware backend ignores")
    belt: BeltParams = field(BeltParams(), doc="the belt stage's compliance; rigid by default")
    safety: SafetyParams = field(SafetyParams())
    thermal: ThermalParams = field(ThermalParams(), doc="the motor winding's two-node thermal model")
    compensation: CompensationParams = field(CompensationParams(),
                                             doc="friction and cogging feed-forward, as a datasheet measured")
    configurations: dict[str, ConfigurationOverride] = field({})
    calibration: dict[str, Any] = field({}, doc="how a fitted file was fitted (written by calib fit)")
    source: str = field("", doc="the file these came from, set by the loader")
    configuration_name: str = field("", doc="the named configuration applied, if any")

    def __post_init__(self) -> None:
        d, c = self.drive, self.controller
        if d.reflected_inertia_kg_m2 <= 1e-9:
            raise ConfigError("drive.structure_inertia_kg_m2 + belt_ratio² · drive.motor_inertia_kg_m2 = "
                              f"{d.reflected_inertia_kg_m2:g} kg·m²: an actuator has inertia")
        nyquist = 0.5 * c.loop_rate_hz
        for key, hz in (("controller.velocity_filter_hz", c.velocity_filter_hz),
                        ("controller.scheduled.velocity_filter_hz", c.scheduled.velocity_filter_hz)):
            if hz >= nyquist:
                raise ConfigError(f"'{key}' = {hz:g} Hz is not below the loop's Nyquist frequency "
                                  f"({nyquist:g} Hz at controller.loop_rate_hz = {c.loop_rate_hz:g})")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def file_table(params: ActuatorParams, name: str, description: str) -> dict[str, Any]:
    """`params` as the table of a parameter file of its own: its configuration already applied."""
    table = params.to_dict()
    for key in ("source", "configuration_name", "configurations"):
        table.pop(key)
    if not table.get("calibration"):   # a nominal file has none: no empty table that reads as one
        table.pop("calibration", None)
    table["name"] = name
    table["description"] = description
    return table


def with_compensation(params: ActuatorParams) -> ActuatorParams:
    """`params` with its [compensation] feed-forward on. Raises ConfigError where the file has
    none measured."""
    if not params.compensation.measured:
        raise ConfigError(f"--compensation: {params.source or params.name} has no [compensation] measured "
                          "(`rrsea-bench plan datasheet` writes a calibration.toml with one)")
    return dataclasses.replace(params, compensation=dataclasses.replace(params.compensation, enabled=True))


def with_controller(params: ActuatorParams, kind: str | None) -> ActuatorParams:
    """`params` with the torque controller `kind` (pi | scheduled); None keeps the file's.
    Raises ConfigError for another kind."""
    if kind is None:
        return params
    if kind not in ("pi", "scheduled"):
        raise ConfigError(f"--controller: '{kind}' is not one of: pi, scheduled")
    return dataclasses.replace(params, controller=dataclasses.replace(params.controller, kind=kind))


def builtin_calib_dir() -> Path:
    return data_dir("calib")


def builtin_configurations() -> list[str]:
    return sorted(_load_file(builtin_calib_dir() / f"{PROTOTYPE}.toml").configurations)


def load_params(config: str | Path | None = None) -> ActuatorParams:
    """Load `high`/`medium`/`low` (named configurations of the prototype; `paper-high` and the
    like with a profile laid over it) or a parameter file.

    Raises ConfigError naming the file and field: an unknown configuration, a file that cannot
    be read or is not strict TOML, an unknown key, a value of the wrong type or out of range."""
    if config is None:
        return _load_file(builtin_calib_dir() / f"{PROTOTYPE}.toml")
    path = Path(config)
    if path.suffix == ".toml" or path.exists():
        return _load_file(path)
    base = _load_file(builtin_calib_dir() / f"{PROTOTYPE}.toml")
    if str(config) not in base.configurations:
        profile, _, name = str(config).partition("-")
        if profile in PROFILES and name in base.configurations:
            return apply_configuration(load_profile(profile), name)
        names = ", ".join(sorted(base.configurations))
        raise ConfigError(f"--config: unknown configuration '{config}' (named: {names}, each also as "
                          f"{'|'.join(PROFILES)}-NAME, or a .toml file)")
    return apply_configuration(base, str(config))


# Profiles: calib/<profile>.toml laid over the prototype, its configurations named <profile>-<name>.
PROFILES = ("paper",)


def load_profile(profile: str) -> ActuatorParams:
    """The prototype with calib/<profile>.toml's tables laid over it, key by key. Raises
    ConfigError as load_params does."""
    path = builtin_calib_dir() / f"{profile}.toml"
    table = _laid_over(read_toml(builtin_calib_dir() / f"{PROTOTYPE}.toml"), read_toml(path))
    params = from_table(ActuatorParams, moved_to_new_layout(table, str(path))[0], str(path))
    return dataclasses.replace(params, source=str(path))


def _laid_over(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        both = isinstance(value, dict) and isinstance(out.get(key), dict)
        out[key] = _laid_over(out[key], value) if both else value
    return out


def apply_configuration(params: ActuatorParams, name: str) -> ActuatorParams:
    """`params` in its named configuration `name` (its spring's pin placement). Raises KeyError
    for a name the file does not hold (load_params checks it first, with a ConfigError)."""
    override = params.configurations[name]
    changes = {k: v for k, v in dataclasses.asdict(override).items()
               if v is not None and k != "description"}
    spring = dataclasses.replace(params.spring, **changes)
    return dataclasses.replace(params, spring=spring, configuration_name=name)


# Controller keys of logs recorded before [controller.scheduled] held the scheduled gains.
_RETIRED_CONTROLLER_KEYS = ("reference_stiffness_nm_per_deg", "min_gain_scale", "max_gain_scale",
                            "gain_scale_rate_per_s")


# Keys that [sim] held in the older layout, where the actuator's plant knowledge now lives: the
# hardware has friction, hysteresis, sensors, a delay and drive loops too.
MOVED_KEYS = {
    "sim.coulomb_friction_nm": "friction.coulomb_nm",
    "sim.unpowered_friction_nm": "friction.unpowered_nm",
    "sim.viscous_friction_nms_per_rad": "friction.viscous_nms_per_rad",
    "sim.hysteresis_nm": "spring.hysteresis_nm",
    "sim.hysteresis_stiffness_nm_per_rad": "spring.hysteresis_stiffness_nm_per_rad",
    "sim.encoder_bits": "sensors.encoder_bits",
    "sim.torque_sensor_resolution_nm": "sensors.torque_sensor_resolution_nm",
    "sim.loop_delay_samples": "drive.loop_delay_ticks",
    "sim.drive": "drive.loops",
}


def moved_to_new_layout(table: dict[str, Any], source: str, where: str = ""
                        ) -> tuple[dict[str, Any], list[str]]:
    """`table` (not changed) with the old layout's keys where they live now, and those it moved.
    A value given in both places is a one-line error naming the file and both keys."""
    out = dict(table)
    moved = []
    for old, new in MOVED_KEYS.items():
        (old_table, old_key), (new_table, new_key) = old.split("."), new.split(".")
        src, dst = out.get(old_table), out.get(new_table, {})
        if not isinstance(src, dict) or old_key not in src or not isinstance(dst, dict):
            continue  # nothing to move, or a table that is not one: from_table says so
        if new_key in dst:
            prefix = f"{where}." if where else ""
            raise ConfigError(f"{source}: '{prefix}{old}' and '{prefix}{new}' are one value given twice; "
                              f"keep '{prefix}{new}'")
        out[old_table] = {k: v for k, v in src.items() if k != old_key}
        out[new_table] = {**dst, new_key: src[old_key]}
        moved.append(old)
    return out, moved


def recorded_params(table: dict[str, Any], source: str) -> ActuatorParams:
    """The parameters a run recorded, as strictly checked as a file; a log from an older
    version gets the built-in scheduled controller it could not have recorded, and its [sim]
    keys read where they now live (a record is not edited, so no warning)."""
    table, _ = moved_to_new_layout(table, source, "params")
    controller = dict(table.get("controller", {}))
    if "scheduled" not in controller:
        for key in _RETIRED_CONTROLLER_KEYS:
            controller.pop(key, None)
        builtin = _load_file(builtin_calib_dir() / f"{PROTOTYPE}.toml")
        controller["scheduled"] = dataclasses.asdict(builtin.controller.scheduled)
    return from_table(ActuatorParams, {**table, "controller": controller}, source, "params")


def _load_file(path: Path) -> ActuatorParams:
    table, moved = moved_to_new_layout(read_toml(path), str(path))
    if moved:
        log.warning("%s: keys of the old [sim] layout, read as the same values where they now live: %s "
                    "(move them to silence this)", path, ", ".join(f"{k} → {MOVED_KEYS[k]}" for k in moved))
    params = from_table(ActuatorParams, table, str(path))
    return dataclasses.replace(params, source=str(path))
