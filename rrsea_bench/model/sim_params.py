"""What exists only in the simulator, the [sim] table of a parameter file: its integration, noise
models, the simulated unit's deviations from the drawing and the simulated bench's fixtures."""

from __future__ import annotations

from dataclasses import dataclass

from rrsea_bench.config import field


@dataclass(frozen=True, kw_only=True)
class PlantDeviation:
    """How the simulated unit differs from its drawing, as a real unit does."""

    stiffness_scale: float = field(range=(0.5, 2.0))
    # As wide as the spring's own Δl and φ: a calibration fitted to a unit far from the nominal
    # (a bench CSV fitted from another configuration's file) re-expresses the simulated unit
    # against the fitted spring, and its file must load again.
    pretension_error_m: float = field(range=(-0.05, 0.05))
    offset_error_deg: float = field(range=(-60.0, 60.0))
    encoder_zero_offset_deg: float = field(range=(-5.0, 5.0))
    torque_sensor_bias_nm: float = field(range=(-5.0, 5.0))
    # A unit's torque per ampere is not the datasheet's: one arm's measured 1/1.3-1.5 of it
    # (i2rt-robotics/i2rt#16), and it varies unit to unit. `torque_constant` measures it.
    torque_constant_scale: float = field(1.0, range=(0.3, 2.0),
                                         doc="the unit's k_t over drive.torque_constant")
    # Wear (off by default): the spring softening and its hysteresis growing with the load cycles
    # the unit has done, as an endurance run measures them (sweep/endurance.py sets wear_cycles).
    wear_cycles: float = field(0.0, range=(0.0, 1e9), doc="load cycles the simulated unit has done")
    stiffness_wear_per_kcycle: float = field(0.0, range=(0.0, 0.5),
                                             doc="fraction of the spring's stiffness lost per 1000 cycles")
    hysteresis_wear_per_kcycle: float = field(0.0, range=(0.0, 10.0),
                                              doc="fractional growth of its hysteresis per 1000 cycles")

    def worn(self) -> tuple[float, float]:
        """(stiffness, hysteresis) factors after wear_cycles: the stiffness never below half."""
        kcycles = self.wear_cycles / 1000.0
        return (max(0.5, 1.0 - self.stiffness_wear_per_kcycle * kcycles),
                1.0 + self.hysteresis_wear_per_kcycle * kcycles)


@dataclass(frozen=True, kw_only=True)
class FixtureParams:
    """The simulated bench's output side: handle, person, hard stop. One set for every protocol."""

    handle_inertia_kg_m2: float = field(range=(1e-5, 1.0), doc="handle, output plate and sensor")
    arm_stiffness_nm_per_rad: float = field(range=(0.0, 1e4), doc="the person's grip and arm")
    arm_damping_nms_per_rad: float = field(range=(0.0, 1e3))
    stop_offset_deg: float = field(range=(0.5, 90.0), doc="hard stop, from where the handle is let go")
    contact_stiffness_nm_per_rad: float = field(range=(1.0, 1e6))
    contact_damping_nms_per_rad: float = field(range=(0.0, 1e3))
    # Each off by default (sim_backend/human.py cites ranges).
    handle_stiffness_nm_per_rad: float = field(0.0, range=(0.0, 1e5),
                                               doc="handle mount and grip, in series with the arm; 0: rigid")
    tremor_deg: float = field(0.0, range=(0.0, 5.0), doc="RMS of the person's physiological tremor; 0: none")
    tremor_frequency_hz: float = field(10.0, range=(4.0, 20.0), doc="its centre, 8-12 Hz physiologically")
    motion_variability: float = field(0.0, range=(0.0, 0.5),
                                      doc="σ of each cycle's amplitude and period, a fraction; 0: one sine")
    person_seed: int = field(0, range=(0, 2**31 - 1), doc="the simulated person's random stream")
    # The output left free (`drag`, `cogging`): the outer plate alone, on its bearings.
    free_output_inertia_kg_m2: float = field(0.002, range=(1e-5, 1.0), doc="the outer plate, nothing on it")
    free_output_damping_nms_per_rad: float = field(0.002, range=(0.0, 10.0), doc="its bearings")


@dataclass(frozen=True, kw_only=True)
class SimParams:
    """What exists only in the simulator: its integration, noise models, the simulated unit's
    deviations from the drawing and the simulated bench's fixtures."""

    substeps: int = field(range=(1, 100), doc="plant integration steps per control tick")
    torque_sensor_noise_nm: float = field(range=(0.0, 1.0))
    current_noise_a: float = field(range=(0.0, 10.0))
    temperature_noise_c: float = field(0.1, range=(0.0, 10.0),
                                       doc="the drive's report of its winding's temperature")
    plant: PlantDeviation = field()
    fixtures: FixtureParams = field()
