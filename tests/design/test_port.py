"""The linearised rendering loop with the output free (design/port.py), against the locked-output
loop model of design/linear.py, derived apart (transfer-function polynomials, not a tick run on
unit states): with a handle too heavy to move and no arm, the two are one loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rrsea_bench.control.filters import differentiator_coefficients
from rrsea_bench.design.linear import LoopModel
from rrsea_bench.design.port import Arm, PortModel, loop_gains
from rrsea_bench.model.params import load_params, with_controller
from rrsea_bench.model.spring import SpringModel

HELD = Arm(handle_inertia_kg_m2=1e12, stiffness_nm_per_rad=0.0, damping_nms_per_rad=0.0)


@pytest.mark.parametrize("motor_damping", [0.0, 4e-3])   # b_m: Table I's 0, and a unit's own
@pytest.mark.parametrize("controller", ["pi", "scheduled"])
@pytest.mark.parametrize("config", ["high", "medium", "low"])
def test_with_the_output_held_the_poles_are_the_locked_loops(config: str, controller: str,
                                                             motor_damping: float) -> None:
    """Every pole of LoopModel's characteristic polynomial is a pole of the port model's tick
    (to 1e-6); what the port model adds is the held output's own (at z = 1) and its filter's.
    With a motor damping of its own, both refer it to the plate through the belt ratio squared.
    Planted: design/port.py, `d.belt_ratio * d.motor_damping_nms_per_rad` (passed with Table I's
    b_m = 0 in every shipped file)."""
    params = with_controller(load_params(config), controller)
    params = dataclasses.replace(params, drive=dataclasses.replace(params.drive,
                                                                   motor_damping_nms_per_rad=motor_damping))
    k = float(SpringModel.from_params(params.spring).stiffness_nm_per_rad(0.0))
    locked = LoopModel(params, loop_gains(params, k)).poles(k)
    port = np.linalg.eigvals(PortModel(params, HELD).transition(k, 0.0, 0.0))
    for pole in locked:
        assert np.min(np.abs(port - pole)) < 1e-6, (pole, port)
    extra = [p for p in port if np.min(np.abs(locked - p)) > 1e-6]
    # q and q̇ of the held handle (z = 1, twice), q's previous sample (0) and its filter (a).
    a, _ = differentiator_coefficients(loop_gains(params, k).velocity_filter_hz,
                                       1.0 / params.controller.loop_rate_hz)
    assert len(extra) >= 4 and all(min(abs(p - 1.0), abs(p), abs(p - a)) < 1e-6 for p in extra), extra


def test_the_largest_stable_stiffness_is_where_a_pole_reaches_the_unit_circle() -> None:
    params = with_controller(load_params("medium"), "scheduled")
    k = float(SpringModel.from_params(params.spring).stiffness_nm_per_rad(0.0))
    model = PortModel(params)
    for damping in (-0.2, 0.0, 0.5):
        edge = model.largest_stable_stiffness(k, damping)
        assert 20.0 < edge < 1000.0
        assert model.spectral_radius(k, 0.998 * edge, damping) < 1.0 < model.spectral_radius(k, 1.002 * edge,
                                                                                              damping)
    # Damping the arm's motion widens the range, as Colgate's virtual wall: more B_v, more K_v.
    assert model.largest_stable_stiffness(k, 0.5) > model.largest_stable_stiffness(k, 0.0) > \
        model.largest_stable_stiffness(k, -0.2)
    # A virtual damping well past the arm's own (0.8 N·m·s/rad) leaves nothing stable.
    assert math.isnan(model.largest_stable_stiffness(k, -1.5))


def test_a_grip_of_finite_stiffness_is_the_arm_through_a_spring() -> None:
    """The paper profile's person holds the handle through a 1000 N·m/rad grip: a stiffer grip
    tends to the rigid one; with no arm damping the grip and arm are springs in series."""
    params = with_controller(load_params("medium"), "scheduled")
    k = float(SpringModel.from_params(params.spring).stiffness_nm_per_rad(0.0))
    rigid = Arm(0.004, 40.0, 0.8)
    stiff_grip = Arm(0.004, 40.0, 0.8, grip_stiffness_nm_per_rad=1e7)
    edge = PortModel(params, rigid).largest_stable_stiffness(k, 0.0)
    assert PortModel(params, stiff_grip).largest_stable_stiffness(k, 0.0) == pytest.approx(edge, rel=2e-3)
    undamped = PortModel(params, Arm(0.004, 40.0, 0.0, grip_stiffness_nm_per_rad=40.0))
    series = PortModel(params, Arm(0.004, 20.0, 0.0))
    assert undamped.spectral_radius(k, 50.0, 0.2) == pytest.approx(series.spectral_radius(k, 50.0, 0.2),
                                                                   abs=1e-12)
