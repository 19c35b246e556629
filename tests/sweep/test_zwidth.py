"""`run impedance_range`: the Z-width map measured on the simulator against the linearised
rendering loop (design/port.py), and the command's files.

The oracle: the simulator with what the linearised loop leaves out removed (friction, the
spring's hysteresis; both make their own limit cycles: friction's hunting at low damping) is
the linear model's plant but for the spring's stiffening and the current limit, so at every grid
point whose predicted largest |pole| is clear of the unit circle (by 0.002 per tick: e-folding
within half a second), the run is stable exactly where the poles say so. Where a point lies
closer than that the verdict depends on how far 2 s of still ringing grows from noise: not asked.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import ActuatorParams, load_params, with_controller
from rrsea_bench.protocol import load_protocol
from rrsea_bench.sweep.zwidth import ZWidthMap, ZWidthResult, run_impedance_range
from tests.helpers import forked_cli

# One worker runs this module's tests: the frictionless maps are made once, not once a worker.
pytestmark = pytest.mark.xdist_group("zwidth")

DATA = Path(__file__).resolve().parents[1] / "data"
GRID = DATA / "impedance_grid_small.toml"
CLEAR = 0.002   # |ρ − 1| a point's verdict is asked at


def linear_plant(config: str) -> ActuatorParams:
    p = with_controller(load_params(config), "scheduled")
    return dataclasses.replace(p, friction=dataclasses.replace(p.friction, coulomb_nm=0.0, stribeck_nm=0.0),
                               spring=dataclasses.replace(p.spring, hysteresis_nm=0.0))


@pytest.fixture(scope="module")
def linear_maps(tmp_path_factory: pytest.TempPathFactory) -> ZWidthResult:
    out = tmp_path_factory.mktemp("zwidth") / "grid"
    return run_impedance_range(load_protocol(GRID), [(c, linear_plant(c)) for c in ("high", "medium", "low")],
                               out, workers=2)


def predicted_row_boundary(m: ZWidthMap, damping: float) -> float | None:
    """The largest K_v of the row stable by the poles with every softer one; None where a point
    of the row lies too near the unit circle to ask."""
    row = m.row(damping)
    if any(abs(p.predicted_spectral_radius - 1.0) <= CLEAR for p in row):
        return None
    largest = float("nan")
    for p in row:
        if not p.predicted_stable:
            break
        largest = p.stiffness_nm_per_rad
    return largest


def test_the_simulated_map_is_where_the_linearised_loops_poles_put_it(linear_maps: ZWidthResult) -> None:
    asked = 0
    for m in linear_maps.maps:
        clear = [p for p in m.points if abs(p.predicted_spectral_radius - 1.0) > CLEAR]
        wrong = [(p.stiffness_nm_per_rad, p.damping_nms_per_rad, round(p.predicted_spectral_radius, 4),
                  p.outcome, p.reason) for p in clear if p.stable != p.predicted_stable]
        assert not wrong, (m.configuration, wrong)
        # Both sides of the boundary are asked on every configuration: the test cannot pass
        # on a map of one kind.
        assert any(p.predicted_stable for p in clear) and any(not p.predicted_stable for p in clear)
        for b in m.dampings():
            expected = predicted_row_boundary(m, b)
            if expected is not None:
                asked += 1
                measured = m.boundary()[b]
                assert measured == expected or (measured != measured and expected != expected), (
                    m.configuration, b, measured, expected)
    assert asked >= 5
    # The three springs' maps are not one map: the rows' boundaries differ between configurations.
    assert len({tuple(m.boundary().values()) for m in linear_maps.maps}) >= 2


def test_what_the_person_feels_at_a_stable_point_is_the_rendered_stiffness(linear_maps: ZWidthResult) -> None:
    """K_v within 8 % at every stable point, and an unstable point's run says why in its log."""
    for m in linear_maps.maps:
        for p in m.points:
            if p.stable:
                assert p.metrics["rendered_stiffness_nm_per_rad"] == pytest.approx(p.stiffness_nm_per_rad,
                                                                                   rel=0.08)
            else:
                assert p.reason
                log = load_run(linear_maps.out_dir / p.folder / "run.mcap")
                if p.outcome == "ABORTED":   # a safety limit stopped it: the log ends saying so
                    assert "safety limit" in str(log.end_reason), log.end_reason
                else:                        # it rang on once the person held still
                    assert p.outcome == "FAIL" and "oscillation_rms_nm" in p.reason


def test_run_impedance_range_writes_the_maps_and_overwrites_nothing(tmp_path: Path,
                                                                   linear_maps: ZWidthResult) -> None:
    """The README's command on the small grid: high, medium and low with friction. "Friction
    moves the maps: without virtual damping the stiffer springs' torque loops hunt on the drive's
    friction […] (medium and low render less than without friction), while the soft `high`'s
    weakly unstable points are held by it (it renders more)" (README): at B_v = 0, against the
    frictionless maps (the small grid's row of B_v = 0 alone: what the claim is about)."""
    row = tmp_path / "impedance_row.toml"
    row.write_text(GRID.read_text().replace("damping_nms_per_rad = [-0.2, 0.0, 0.5]",
                                            "damping_nms_per_rad = 0.0"))
    out = tmp_path / "zw"
    argv = ["run", str(row), "--controller", "scheduled", "--out", str(out), "-q"]
    done = forked_cli.run(argv, tmp_path, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "medium" in done.stdout and "zwidth.png" in done.stdout
    payload = json.loads((out / "zwidth.json").read_text())
    assert set(payload["maps"]) == {"high", "medium", "low"} and payload["protocol"] == "impedance_small"
    for m in payload["maps"].values():
        assert len(m["grid"]) == 5
        for point in m["grid"]:
            metrics = json.loads((out / point["folder"] / "metrics.json").read_text())
            assert metrics["outcome"] == point["outcome"]
            assert point["stable"] == (point["outcome"] == "PASS")
            if point["outcome"] == "PASS":
                assert metrics["metrics"]["oscillation_rms_nm"] == point["metrics"]["oscillation_rms_nm"]

    def at_zero(config: str) -> tuple[float, float]:
        """(with friction, without) at B_v = 0; 0 where not even the softest point is stable."""
        row = next(r for r in payload["maps"][config]["boundary"] if r["damping_nms_per_rad"] == 0.0)
        frictionless = next(f for f in linear_maps.maps if f.configuration == config).boundary()[0.0]
        return row["stiffness_nm_per_rad"] or 0.0, 0.0 if frictionless != frictionless else frictionless

    (high, high_0), (medium, medium_0), (low, low_0) = at_zero("high"), at_zero("medium"), at_zero("low")
    assert medium < medium_0 and low < low_0 and high > high_0, (high, high_0, medium, medium_0, low, low_0)
    assert low < high
    assert (out / "zwidth.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| medium | scheduled |" in (out / "summary.md").read_text()
    before = (out / "zwidth.json").read_bytes()
    again = forked_cli.run(argv, tmp_path, timeout=600)
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1, again.stderr
    assert (out / "zwidth.json").read_bytes() == before
    one_run = forked_cli.run(["run", str(row), "--unit", "SN-1", "--out", str(tmp_path / "other")], tmp_path)
    assert one_run.returncode == 2 and "--unit does not apply" in one_run.stderr
    assert not (tmp_path / "other").exists()
