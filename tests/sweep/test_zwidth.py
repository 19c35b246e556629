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
import subprocess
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


@pytest.fixture(scope="module")
def row_grid(tmp_path_factory: pytest.TempPathFactory
             ) -> tuple[Path, list[str], subprocess.CompletedProcess[str]]:
    """The README's command on the small grid's row of B_v = 0, on high, medium and low, for unit
    SN-1 by ana: its folder's parent (where the catalogue goes), its arguments, what it did."""
    root = tmp_path_factory.mktemp("row")
    row = root / "impedance_row.toml"
    row.write_text(GRID.read_text().replace("damping_nms_per_rad = [-0.2, 0.0, 0.5]",
                                            "damping_nms_per_rad = 0.0"))
    argv = ["run", str(row), "--controller", "scheduled", "--unit", "SN-1", "--operator", "ana",
            "--out", str(root / "SN-1"), "-q"]
    return root, argv, forked_cli.run(argv, root, timeout=600)


def test_run_impedance_range_writes_the_maps_and_overwrites_nothing(
        tmp_path: Path, linear_maps: ZWidthResult,
        row_grid: tuple[Path, list[str], subprocess.CompletedProcess[str]]) -> None:
    """The README's command on the small grid: high, medium and low with friction. "Friction
    moves the maps: without virtual damping the stiffer springs' torque loops hunt on the drive's
    friction […] (medium and low render less than without friction), while the soft `high`'s
    weakly unstable points are held by it (it renders more)" (README): at B_v = 0, against the
    frictionless maps (the small grid's row of B_v = 0 alone: what the claim is about)."""
    root, argv, done = row_grid
    out = root / "SN-1"
    row = Path(argv[1])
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
    page = (out / "report.html").read_text()   # the summary's page: the maps inline, no file beside
    assert "data:image/png;base64," in page and 'src="zwidth.png"' not in page
    before = (out / "zwidth.json").read_bytes()
    again = forked_cli.run(argv, root, timeout=600)
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1, again.stderr
    assert (out / "zwidth.json").read_bytes() == before
    one_run = forked_cli.run(["run", str(row), "--junit", str(tmp_path / "j.xml"), "--out",
                              str(tmp_path / "other")], tmp_path)
    assert one_run.returncode == 2 and "--junit does not apply" in one_run.stderr
    assert not (tmp_path / "other").exists() and not (tmp_path / "j.xml").exists()


def test_a_maps_figures_are_catalogued_and_trend_across_units(
        tmp_path: Path, row_grid: tuple[Path, list[str], subprocess.CompletedProcess[str]]) -> None:
    """"each map's figures go into the catalogue beside its runs […]: `runs trend
    largest_stable_stiffness_nm_per_rad --config high` follows a map across units" (README).
    Unit SN-1's three maps (row_grid) and SN-2's one-point map on low (a list of one value is a
    grid: its run recorded that point alone, which analysed), each into the catalogue by
    `run` and again by `runs import` of the folders alone (the files are the truth): the same
    figures; a map's file gone, its entry goes with it. Planted: the map indexed from the combined
    zwidth.json's first map (every configuration the same figures), or the record not passed to
    the points' runs."""
    root, argv, done = row_grid
    assert done.returncode == 0, done.stderr
    one_point = tmp_path / "one_point.toml"
    one_point.write_text(Path(argv[1]).read_text().replace("[20.0, 60.0, 110.0, 160.0, 240.0]", "[20.0]"))
    second = forked_cli.run(["run", str(one_point), "--config", "low", "--controller", "scheduled",
                             "--unit", "SN-2", "--operator", "bo", "--out", str(root / "SN-2"), "-q"],
                            root, timeout=300)
    assert second.returncode == 0, second.stderr
    catalog = root / "catalog.sqlite"   # beside the grids' folders: the default
    sn2 = json.loads((root / "SN-2" / "zwidth-low.json").read_text())
    assert sn2["record"]["unit"] == "SN-2" and sn2["configuration"] == "low"

    def trend(*args: str, at: Path = catalog) -> list[dict[str, object]]:
        done = forked_cli.run(["runs", "trend", "largest_stable_stiffness_nm_per_rad", "-o",
                               str(tmp_path / "t.png"), "--catalog", str(at), "--json", *args], tmp_path)
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    points = trend()
    assert [(p["unit_serial"], p["configuration"]) for p in points] == [
        ("SN-1", "high"), ("SN-1", "medium"), ("SN-1", "low"), ("SN-2", "low")]
    for p in points:
        combined = json.loads((root / str(p["unit_serial"]) / "zwidth.json").read_text())
        assert p["value"] == combined["maps"][p["configuration"]]["largest_stable_stiffness_nm_per_rad"]
        assert p["unit"] == "N·m/rad"
    assert [p["unit_serial"] for p in trend("--config", "high")] == ["SN-1"]
    listed = json.loads(forked_cli.run(["runs", "list", "--catalog", str(catalog), "--unit", "SN-2",
                                        "--json"], tmp_path).stdout)
    assert sorted(r["analysis"] for r in listed) == ["impedance", "zwidth"]
    assert all(r["operator"] == "bo" for r in listed)   # the record reached the point's log too
    mapped, point = sorted(listed, key=lambda r: r["analysis"] == "impedance")
    refused = forked_cli.run(["runs", "compare", str(mapped["id"]), str(point["id"]), "-o",
                              str(tmp_path / "c.png"), "--catalog", str(catalog)], tmp_path)
    assert refused.returncode == 2 and "Z-width map" in refused.stderr and not (tmp_path / "c.png").exists()
    rebuilt = tmp_path / "rebuilt.sqlite"
    for unit in ("SN-1", "SN-2"):
        done = forked_cli.run(["runs", "import", str(root / unit), "--catalog", str(rebuilt)], tmp_path)
        assert done.returncode == 0, done.stderr
    assert sorted((p["unit_serial"], p["configuration"], p["value"]) for p in trend(at=rebuilt)) == \
        sorted((p["unit_serial"], p["configuration"], p["value"]) for p in points)
    (root / "SN-2" / "zwidth-low.json").unlink()
    forked_cli.run(["runs", "import", str(root / "SN-2"), "--catalog", str(rebuilt)], tmp_path)
    assert [p["unit_serial"] for p in trend(at=rebuilt)] == ["SN-1"] * 3
