"""`run all`: the paper's whole suite on the simulator, and its summary beside the paper."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from test_protocols import PAPER_SUITE

from rrsea_bench.paper import FIGURES
from rrsea_bench.suite import SuiteResult, run_all


@pytest.fixture(scope="module")
def suite(tmp_path_factory: pytest.TempPathFactory) -> SuiteResult:
    return run_all(tmp_path_factory.mktemp("suite"))


def test_every_protocol_runs_and_passes_on_every_configuration(suite: SuiteResult) -> None:
    """The paper's controller meets every protocol's own limits on every configuration; the
    suite's verdict is every run's, the scheduled controller's too, each read from its own
    metrics.json."""
    assert set(suite.outcomes) >= PAPER_SUITE
    constant_gain = {"high", "medium", "low"}
    failed = [f"{p}-{c}: {o}" for p, by_config in suite.outcomes.items() for c, o in by_config.items()
              if o != "PASS" and c in constant_gain]
    assert not failed
    for protocol, by_config in suite.outcomes.items():
        assert constant_gain <= set(by_config) <= constant_gain | {f"{c}-scheduled" for c in constant_gain}
        for config, outcome in by_config.items():
            folder = suite.out_dir / f"{protocol}-{config}"
            assert (folder / "run.mcap").exists() and list(folder.glob("*.png"))
            assert json.loads((folder / "metrics.json").read_text())["outcome"] == outcome
    everything = [o for by_config in suite.outcomes.values() for o in by_config.values()]
    assert suite.passed == all(o == "PASS" for o in everything)
    assert set(suite.not_passed()) == {f"{p}-{c}: {o}" for p, by_config in suite.outcomes.items()
                                       for c, o in by_config.items() if o != "PASS"}
    summary = (suite.out_dir / "summary.md").read_text()
    for run in suite.not_passed():   # a failing run is never hidden
        assert run in summary


def test_summary_sets_every_paper_figure_beside_ours(suite: SuiteResult) -> None:
    summary = json.loads((suite.out_dir / "summary.json").read_text())
    assert len(summary["comparison"]) == len(FIGURES)
    for row, figure in zip(summary["comparison"], FIGURES, strict=True):
        # Ours is read from each run's own metrics.json, not from the suite's table.
        by_config = {c: json.loads((suite.out_dir / f"{figure.protocol}-{c}" / "metrics.json").read_text())
                     ["metrics"][figure.metric] for c in ("high", "medium", "low")}
        finite = [v for v in by_config.values() if math.isfinite(v)]
        ours = (min(finite) if finite else math.nan) if figure.config == "min" else by_config[figure.config]
        assert (row["protocol"], row["metric"], row["config"]) == (
            figure.protocol, figure.metric, figure.config)
        assert row["paper"] == figure.value
        assert row["ours"] == pytest.approx(ours, rel=1e-12, nan_ok=True)
        assert row["ratio"] == pytest.approx(ours / figure.value, rel=1e-12, nan_ok=True)
        assert row["beyond_factor_2"] == (not 0.5 <= row["ratio"] <= 2.0)
    markdown = (suite.out_dir / "summary.md").read_text()
    assert "beyond 2×" in markdown and "## The paper's trends" in markdown
    for name in summary["figures"]:
        assert (suite.out_dir / name).read_bytes()[:4] == b"\x89PNG"
    assert {"torque_deflection.png", "bode.png", "steps.png", "collision.png",
            "phri.png"} <= set(summary["figures"])


def test_the_simulated_bench_shows_the_papers_physical_trends(suite: SuiteResult) -> None:
    trends = {t["claim"]: t["holds"] for t in suite.trends}
    assert trends["open-loop bandwidth grows with √K_eq at the operating point (correlation ≥ 0.9)"]
    assert trends["passive: high nonlinearity gives the lower interaction torque"]
    assert trends["passive: high nonlinearity gives the larger deflection"]
    assert trends["transparent: high nonlinearity gives the lower interaction torque"]
    assert trends["transparent: high nonlinearity gives the larger deflection"]


def test_summary_files_are_in_the_out_dir(suite: SuiteResult) -> None:
    assert {p.name for p in Path(suite.out_dir).glob("summary.*")} == {"summary.json", "summary.md"}


def test_summary_sets_the_two_controllers_side_by_side(suite: SuiteResult) -> None:
    summary = json.loads((suite.out_dir / "summary.json").read_text())
    rows = {(r["what"], r["config"]): r for r in summary["controllers"]}
    for config in ("high", "medium", "low"):
        row = rows[("sine tracking RMS (N·m)", config)]
        assert row["pi"] == suite.metrics["sine_tracking"][config]["rms_error_nm"]
        assert row["scheduled"] == suite.scheduled["sine_tracking"][config]["rms_error_nm"]
        assert (suite.out_dir / f"collision-{config}-scheduled" / "run.mcap").is_file()
    lowest = rows[("lowest closed-loop bandwidth (Hz)", "all")]
    assert lowest["pi"] == min(suite.metrics["chirp_closed_loop"][c][f"bandwidth_{lv}_hz"]
                               for c in ("high", "medium", "low") for lv in ("low", "high"))
    # Issue 7's goal, as the suite measures it: half as much bandwidth again where it is least,
    # sine tracking no worse, and a collision that recovers without chatter.
    assert lowest["scheduled"] >= 1.5 * lowest["pi"]
    for config in ("high", "medium", "low"):
        assert rows[("sine tracking RMS (N·m)", config)]["scheduled"] <= rows[
            ("sine tracking RMS (N·m)", config)]["pi"]
        assert rows[("collision band exits after recovery", config)]["scheduled"] == 0
    assert "Constant-gain (the paper's) vs scheduled" in (suite.out_dir / "summary.md").read_text()
