"""Protocol files: the shipped ones, bad ones, outcomes, and re-analysis from the log alone."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.optimize import brentq

from rrsea_bench.errors import AnalysisError, ConfigError, RunAborted
from rrsea_bench.model.params import load_params
from rrsea_bench.protocol import Excitation, builtin_protocols, load_protocol
from rrsea_bench.result import RunResult
from rrsea_bench.runner import reference_signal, run_protocol
from rrsea_bench.types import SetpointMode
from tests.helpers.spec_spring import spec_torque_nm
from tests.helpers.suite import PAPER_SUITE

CLI = str(Path(sys.executable).with_name("rrsea-bench"))


def test_every_experiment_of_the_paper_is_a_protocol() -> None:
    assert set(builtin_protocols()) >= PAPER_SUITE
    for name in builtin_protocols():
        p = load_protocol(name)
        assert p.duration_s() > 1.0 and p.spec.description


def test_reference_signals_are_what_the_files_say() -> None:
    params = load_params("high")
    sine = reference_signal(load_protocol("sine_tracking"), params)
    assert sine.value.max() == pytest.approx(10.0, abs=1e-3)
    steps = reference_signal(load_protocol("step"), params)
    assert set(np.unique(steps.value)) == {0.0, 2.0, 6.0}
    assert steps.phase_names == ("settle", "step 2", "step 6")
    qs = load_protocol("quasi_static")
    assert qs.mode == SetpointMode.DEFLECTION
    deflection = reference_signal(qs, params).value  # torques turned into β by the model
    # 10 N·m peak (0.9 of the working space is not reached): β where SPEC's τ_e(β) = 10 N·m,
    # solved here by bisection on the equations written out, not by the model's inverse table.
    peak = brentq(lambda b: spec_torque_nm(params.spring, b) - 10.0, 0.0, 0.5, xtol=1e-14)
    assert deflection.max() == pytest.approx(peak, abs=1e-9)
    assert deflection.min() == pytest.approx(-peak, abs=1e-9)   # the φ = 0 element is odd


@pytest.mark.parametrize(("text", "message"), [
    ('name = "x"\nanalysis = "tracking"\n[excitation]\nkind = "sine"\namplitude = 1.0\nfrequency_hz = 1.0',
     "missing field 'mode'"),
    ('name = "x"\nmode = "torque"\nanalysis = "tracking"\n[excitation]\nkind = "sine"\namplitude = 1.0',
     "missing field 'excitation.frequency_hz'"),
    ('name = "x"\nmode = "torq"\nanalysis = "tracking"\n[excitation]\nkind = "sine"',
     "'mode' = 'torq' is not one of"),
    ('name = "x"\nmode = "torque"\nanalysis = "tracking"\n[excitation]\nkind = "square"',
     "'excitation.kind' = 'square' is not one of"),
    ('name = "x"\nmode = "torque"\nanalysis = "tracking"\nsettle_s = "soon"\n[excitation]\nkind = "sine"',
     "'settle_s' must be a number"),
    ('name = "x"\nmode = "torque"\nanalysis = "tracking"\n[limits]\nrms = { maximum = 1 }\n'
     '[excitation]\nkind = "sine"\namplitude = 1.0\nfrequency_hz = 1.0',
     "unknown key 'limits.rms.maximum'"),
])
def test_a_wrong_or_missing_field_is_one_line_naming_file_and_field(tmp_path: Path, text: str,
                                                                    message: str) -> None:
    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_protocol(path)
    assert str(e.value).startswith(str(path)) and message in str(e.value)
    assert "\n" not in str(e.value)


def test_outcome_and_exit_code_follow_the_limits(tmp_path: Path, short_protocol: Path) -> None:
    strict = tmp_path / "strict.toml"
    strict.write_text(short_protocol.read_text().replace("max = 5.0", "max = 0.01"))
    result = subprocess.run([CLI, "run", str(strict), "--out", str(tmp_path / "r"), "-q"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert "FAIL" in result.stdout
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["outcome"] == "FAIL" and not metrics["checks"]["rms_error_pct_peak"]["pass"]


def test_analyze_recomputes_the_same_numbers_from_the_log_alone(quasi_static_run: RunResult,
                                                                tmp_path: Path) -> None:
    result = subprocess.run([CLI, "analyze", str(quasi_static_run.mcap_path), "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    again = json.loads((tmp_path / "metrics.json").read_text())
    written = json.loads((quasi_static_run.out_dir / "metrics.json").read_text())
    assert again == written
    assert (tmp_path / "torque_deflection.png").exists()


@dataclass(frozen=True)
class FirstSeconds(Excitation):
    """A shipped excitation's first `seconds`: where its start would throw the plate."""

    kind: ClassVar[str] = "first seconds"
    whole: Excitation
    seconds: float

    @property
    def phase_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return self.whole.phase_names

    def duration_s(self) -> float:
        return min(self.whole.duration_s(), self.seconds)

    def initial(self) -> float:
        return self.whole.initial()

    def samples(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        return self.whole.samples(t)

    def describe(self) -> dict[str, Any]:
        return self.whole.describe()


@pytest.mark.parametrize("config", ["high", "medium", "low"])
def test_every_shipped_protocol_starts_on_every_configuration_within_its_limits(tmp_path: Path,
                                                                                config: str) -> None:
    """The first seconds of each, where a step of the reference rings the plate furthest (a 10 A
    step of `thermal` overshot the soft element's deflection limit at 0.5 s): no safety stop."""
    params = load_params(config)
    for name in builtin_protocols():
        whole = load_protocol(name)
        if (grid := whole.impedance_grid()) is not None and whole.is_grid:
            # A grid's points are runs of their own, its stiffest meant to go unstable: its softest
            # rendering, at the damping nearest none, must start within the limits.
            whole = whole.at(min(grid.points(),
                                 key=lambda p: (p.stiffness_nm_per_rad, abs(p.damping_nms_per_rad))))
        start = dataclasses.replace(whole, excitation=FirstSeconds(whole.excitation, 3.0))
        try:
            run_protocol(start, params, "sim", tmp_path / name, plots=False, log_in_process=True)
        except AnalysisError:
            pass   # three seconds are not the whole run its analysis needs
        except RunAborted as e:
            pytest.fail(f"{name} on {config}: {e}")
