"""The simulated unit: how [sim.plant] moves the parameter file's unit as a real unit differs from
its drawing (and wears), and the variants of a file that keep the simulated unit the same one.
The only place besides model/params.py that reads [sim] (tests/model/test_boundary.py).
"""

from __future__ import annotations

import dataclasses

from rrsea_bench.model.params import ActuatorParams, SpringParams


def simulated_spring(params: ActuatorParams) -> SpringParams:
    """The simulated unit's own spring: the file's, moved by [sim.plant] as a real unit is."""
    dev = params.sim.plant
    s = params.spring
    stiffness_wear, hysteresis_wear = dev.worn()
    return dataclasses.replace(
        s,
        stiffness_n_per_m=s.stiffness_n_per_m * dev.stiffness_scale * stiffness_wear,
        hysteresis_nm=s.hysteresis_nm * hysteresis_wear,
        pretension_m=s.pretension_m + dev.pretension_error_m,
        offset_deg=s.offset_deg + dev.offset_error_deg,
        zero_offset_deg=0.0,  # the spring itself has none: the encoders' zeros do
    )


def simulated_person(params: ActuatorParams) -> tuple[float, float, float, float]:
    """The simulated person at the handle ([sim.fixtures]): the handle's inertia (kg·m²), the
    arm's stiffness (N·m/rad) and damping (N·m·s/rad), the grip's stiffness (0: rigid), for a
    linearised model of the output port (design/port.py)."""
    f = params.sim.fixtures
    return (f.handle_inertia_kg_m2, f.arm_stiffness_nm_per_rad, f.arm_damping_nms_per_rad,
            f.handle_stiffness_nm_per_rad or 0.0)


def same_unit(params: ActuatorParams, believed: SpringParams) -> ActuatorParams:
    """`params` with `believed` as its spring and [sim.plant] re-expressed against it, so that
    the simulated unit stays the one `params` describes (its wear so far folded in: the unit as
    it is now, 0 cycles old, else a calibration of a worn unit would wear it twice)."""
    truth = simulated_spring(params)
    plant = dataclasses.replace(
        params.sim.plant,
        wear_cycles=0.0,
        stiffness_scale=truth.stiffness_n_per_m / believed.stiffness_n_per_m,
        pretension_error_m=truth.pretension_m - believed.pretension_m,
        offset_error_deg=truth.offset_deg - believed.offset_deg,
    )
    return dataclasses.replace(params, spring=believed,
                               sim=dataclasses.replace(params.sim, plant=plant))


def with_measured_torque_constant(params: ActuatorParams, torque_constant_nm_per_a: float) -> ActuatorParams:
    """`params` with a measured k_t as the drive's, and [sim.plant] re-expressed against it (as
    `same_unit` does for a spring), so that the simulated unit stays the one `params` describes."""
    d = params.drive
    scale = params.sim.plant.torque_constant_scale * d.torque_constant_nm_per_a / torque_constant_nm_per_a
    plant = dataclasses.replace(params.sim.plant, torque_constant_scale=scale)
    drive = dataclasses.replace(d, torque_constant_nm_per_a=torque_constant_nm_per_a)
    return dataclasses.replace(params, drive=drive, sim=dataclasses.replace(params.sim, plant=plant))


def aged(params: ActuatorParams, cycles: float) -> ActuatorParams:
    """`params` with the simulated unit `cycles` load cycles old (its [sim.plant] wear applied to
    them; a bench's unit ages by itself and reads none of it)."""
    plant = dataclasses.replace(params.sim.plant, wear_cycles=float(cycles))
    return dataclasses.replace(params, sim=dataclasses.replace(params.sim, plant=plant))
