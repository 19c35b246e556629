"""Declared metrics: limits checked against what the analysis reports when a protocol loads;
metrics.json strict JSON with units, integers and the reasons for every missing value."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from rrsea_bench.analysis import METRICS_SCHEMA, Analysis, analyze
from rrsea_bench.errors import ConfigError
from rrsea_bench.measurements import declared
from rrsea_bench.params import load_params
from rrsea_bench.protocol import builtin_protocols, load_protocol
from rrsea_bench.runlog import load_run
from rrsea_bench.runner import RunResult, run_protocol

TRACKING = """
name = "typo"
mode = "torque"
analysis = "tracking"
[excitation]
kind = "sine"
amplitude = 2.0
frequency_hz = 1.0
[limits]
{limits}
"""


def _strict(text: str) -> object:
    def refuse(constant: str) -> None:
        raise ValueError(f"not strict JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize(("limits", "message"), [
    ("rms_eror_nm = { max = 0.2 }", "'limits.rms_eror_nm' is not a metric of analysis 'tracking' "
                                    "(did you mean 'rms_error_nm'"),
    ("bandwidth_hz = { min = 5.0 }", "'limits.bandwidth_hz' is not a metric of analysis 'tracking'"),
    ('"timing.lateness_p99_us" = { max = nan }', "'limits.timing.lateness_p99_us.max' = nan"),
    ('"timing.lateness_p99" = { max = 1.0 }', "did you mean 'timing.lateness_p99_us'"),
])
def test_a_limit_on_a_metric_the_analysis_does_not_report_is_refused_at_load(
        tmp_path: Path, limits: str, message: str) -> None:
    path = tmp_path / "typo.toml"
    path.write_text(TRACKING.format(limits=limits))
    with pytest.raises(ConfigError) as e:
        load_protocol(path)
    assert str(e.value).startswith(f"{path}: ") and message in str(e.value), str(e.value)


def test_a_limit_on_what_describes_the_run_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "qs.toml"
    path.write_text(Path(load_protocol("quasi_static").path).read_text() + "samples = { min = 10 }\n")
    with pytest.raises(ConfigError, match=r"'limits.samples' describes the run"):
        load_protocol(path)


def test_level_metrics_are_declared_per_level_of_the_excitation() -> None:
    names = declared("steps", {"levels": [2.0, 6.0]})
    assert {"rise_time_s_2nm", "overshoot_pct_6nm", "sensor_steady_state_error_nm_6nm"} <= set(names)
    assert "rise_time_s_4nm" not in names and names["overshoot_pct_2nm"].unit == "%"
    chirp = declared("frequency_response", {"biases": [1.0, 8.0]})
    assert chirp["bandwidth_low_hz"].unit == "Hz" and "phase_90_hz_high" in chirp
    assert set(declared("frequency_response", {"biases": [1.0, 2.0, 3.0]})) >= {"peak_db_level_3"}


def test_every_builtin_protocol_limit_is_a_declared_metric() -> None:
    for name in builtin_protocols():
        protocol = load_protocol(name)  # would raise on an undeclared limit
        known = declared(protocol.spec.analysis, protocol.excitation.describe())
        assert set(protocol.spec.limits) <= set(known)


def test_metrics_json_is_strict_json_with_units_and_integers(quasi_static_run: RunResult) -> None:
    payload = _strict((quasi_static_run.out_dir / "metrics.json").read_text())
    assert isinstance(payload, dict) and payload["schema"] == METRICS_SCHEMA
    assert isinstance(payload["metrics"]["samples"], int) and payload["metrics"]["samples"] > 30_000
    assert set(payload["units"]) == set(payload["metrics"])
    units = payload["units"]
    assert units["rms_error_nm"] == "N·m" and units["stiffness_min_nm_per_deg"] == "N·m/°"
    assert payload["outcome"] == "PASS" and payload["failures"] == []


def test_a_metric_the_data_cannot_define_is_null_with_its_reason() -> None:
    analysis = Analysis("chirp", "frequency_response",
                        {"bandwidth_high_hz": 40.9, "phase_90_hz_high": math.nan},
                        checks={"bandwidth_high_hz": {"value": math.inf, "min": 5.0, "max": None,
                                                      "pass": False}},
                        end_reason="completed", excitation={"biases": [1.0, 8.0]})
    payload = _strict(json.dumps(analysis.to_dict()))
    assert isinstance(payload, dict)
    assert payload["metrics"]["phase_90_hz_high"] is None
    assert "nan" in payload["not_finite"]["phase_90_hz_high"]
    assert payload["checks"]["bandwidth_high_hz"]["value"] is None
    assert payload["outcome"] == "FAIL" and payload["failures"] == ["bandwidth_high_hz = inf, not ≥ 5"]



COLLISION = """
name = "collision_case"
fixture = "collision"
fixture_options = {{ release_s = 1.0 }}
mode = "torque"
analysis = {analysis}
[excitation]
kind = "constant"
value = 2.0
hold_s = 2.0
"""


@pytest.mark.parametrize(("analysis", "message"), [
    ('{ kind = "collision", release = 1.0 }', "unknown key 'analysis.release' (analysis 'collision' takes: "
                                              "release_s)"),
    ('{ kind = "collision", release_s = "soon" }', "'analysis.release_s' = 'soon' must be a number"),
    ('{ release_s = 1.0 }', "'analysis.kind' must name the analysis"),
])
def test_the_analysis_table_is_checked_like_every_other(tmp_path: Path, analysis: str, message: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(COLLISION.format(analysis=analysis))
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_protocol(path)


def test_an_analysis_that_needs_a_release_time_says_so_at_load(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    text = COLLISION.format(analysis='"collision"')
    locked = text.replace('fixture = "collision"\nfixture_options = { release_s = 1.0 }',
                          'fixture = "locked"')
    path.write_text(locked)
    with pytest.raises(ConfigError, match=r"analysis 'collision' needs 'analysis.release_s'"):
        load_protocol(path)


def test_the_collision_analysis_reads_its_release_time_from_the_analysis_table(tmp_path: Path) -> None:
    """The release the analysis is told of, not the simulator's: a hardware log has no fixture options."""
    path = tmp_path / "c.toml"
    path.write_text(COLLISION.format(analysis='{ kind = "collision", release_s = 1.0 }'))
    result = run_protocol(load_protocol(path), load_params("high"), "sim", tmp_path / "run")
    log = load_run(result.mcap_path)
    assert log.config["protocol"]["analysis_options"] == {"release_s": 1.0}
    impact = result.analysis.metrics["impact_time_s"]
    assert 1.0 < impact < 1.6
    log.config["protocol"]["fixture_options"] = {}   # as on a hardware log
    assert analyze(log).metrics["impact_time_s"] == impact
