"""`run --compensation`: the friction and cogging the datasheet measured, fed forward in the
torque loop's current, lower the tracking error on the paper profile (benchmarks/
compensation_gain.py has every configuration); the feed-forward itself against its formula."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import pytest

from rrsea_bench.control.compensation import FeedForward
from rrsea_bench.model.compensation import CompensationParams
from rrsea_bench.model.params import load_params, with_compensation
from rrsea_bench.protocol import load_protocol
from rrsea_bench.records.datasheet import write_datasheet
from rrsea_bench.result import RunRecord
from rrsea_bench.runner import run_protocol
from rrsea_bench.sweep.plan import load_plan, run_plan
from tests.helpers.readme import CLI


def test_the_feed_forward_is_the_measured_friction_and_cogging_in_amperes() -> None:
    p = CompensationParams(coulomb_nm=0.2, viscous_nms_per_rad=0.02, stribeck_nm=0.1,
                           stribeck_velocity_rad_s=0.5, cogging_nm=0.06, cogging_cycles_per_rev=1512.0,
                           cogging_phase_rad=0.3, coulomb_fraction=1.0)
    ff = FeedForward(p, plate_torque_per_amp=0.88, motor_torque_per_amp=0.44, lead_s=0.0015)
    v, phi, w = 1.0, 0.7, 2.0
    friction = (0.2 + 0.1 * math.exp(-4.0)) * math.tanh(v / 0.05) + 0.02 * v
    cogging = 0.06 * math.sin(1512.0 * (phi + w * 0.0015) + 0.3)
    assert ff.current_a(v, phi, w) == pytest.approx(friction / 0.88 + cogging / 0.44)
    off = FeedForward(CompensationParams(coulomb_nm=0.2), 0.88, 0.44, 0.0)
    assert off.current_a(1.0, 0.0, 0.0) == 0.0   # the Coulomb part is off unless chosen


def test_the_measured_compensation_lowers_the_tracking_error_on_the_paper_profile(tmp_path: Path) -> None:
    """paper-low, measured by the steps of `plan datasheet` that the feed-forward reads (k_t, drag,
    cogging): sine tracking with its calibration.toml, without and with the feed-forward; with it
    the RMS error is lower by at least a tenth (it was 19 %)."""
    base = load_params("paper-low")
    plan = load_plan("datasheet").only("torque_constant", "drag", "cogging")
    assert len(plan.steps) == 3
    result = run_plan(plan, base, "sim", tmp_path / "sn", record=RunRecord("SN-L"))
    write_datasheet(result, base)
    calibrated = load_params(tmp_path / "sn" / "calibration.toml")
    assert calibrated.compensation.measured and not calibrated.compensation.enabled
    errors = [run_protocol(load_protocol("sine_tracking"), params, "sim", tmp_path / name,
                           plots=False).metrics["rms_error_nm"]
              for name, params in (("without", calibrated), ("with", with_compensation(calibrated)))]
    assert errors[1] < 0.9 * errors[0], errors


def test_compensation_without_a_measured_table_is_one_line_and_exit_2(tmp_path: Path) -> None:
    done = subprocess.run([CLI, "run", "sine_tracking", "--compensation", "--out", "x"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "has no [compensation] measured" in done.stderr
    assert done.stderr.count("\n") == 1 and not (tmp_path / "x").exists()
