"""The passivity controller (`[controller] passivity_damping_nms_per_rad`): a damping that the
observer switches on where the actuator has given out more energy than its spring stored."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import run_protocol


def _transparent(params: ActuatorParams, out: Path, *, kpv: float, damping: float) -> dict[str, float]:
    controller = dataclasses.replace(params.controller, kpv=kpv, passivity_damping_nms_per_rad=damping)
    return run_protocol(load_protocol("phri_transparent"), dataclasses.replace(params, controller=controller),
                        "sim", out, plots=False, log_in_process=True).metrics


def test_the_damping_takes_back_what_a_ringing_loop_gives_the_person_and_leaves_a_passive_one(
        tmp_path: Path) -> None:
    """The velocity loop's P at 2.5 × Table I's on high rings and gives the person 0.8 J over the
    30 s; with 0.5 N·m·s/rad of passivity damping it gives a tenth of that. On Table I's own
    gains it costs the transparency next to nothing (the RMS torque within 15 %)."""
    high = load_params("high")
    ringing = _transparent(high, tmp_path / "ringing", kpv=1.5, damping=0.0)
    damped = _transparent(high, tmp_path / "damped", kpv=1.5, damping=0.5)
    assert ringing["energy_in_min_j"] < -0.5
    assert damped["energy_in_min_j"] > 0.25 * ringing["energy_in_min_j"]
    calm = _transparent(high, tmp_path / "calm", kpv=0.6, damping=0.0)
    calm_damped = _transparent(high, tmp_path / "calm-damped", kpv=0.6, damping=0.5)
    assert calm_damped["rms_torque_error_nm"] < 1.15 * calm["rms_torque_error_nm"]
    assert calm_damped["energy_in_min_j"] >= -(calm_damped["spring_energy_max_j"] + 1e-3)
