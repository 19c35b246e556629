"""The winding watchdog: the two-node thermal model against its closed forms, and a run that
would overheat the winding stopped at the limit on the simulator and over the hardware path,
the drive at zero current and the log closed with the reason."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params
from rrsea_bench.model.thermal import ThermalParams, WindingTemperature
from rrsea_bench.types import DriveMode
from tests.helpers import forked_cli
from tests.helpers.twins import Attempt, run_until_judged

DATA = Path(__file__).parents[1] / "data"
OVERHEAT = DATA / "overheat.toml"


def test_the_model_meets_its_steady_state_and_its_first_slope() -> None:
    """Held long, the winding sits R·i²·(R_wc + R_ca) above the ambient; at first it rises at
    R·i²/C_w (the case has not moved); the continuous current at a limit reaches that limit."""
    p = ThermalParams()
    model = WindingTemperature(p)
    model.step(10.0, 0.01)
    first_slope = p.winding_resistance_ohm * 100 / p.winding_capacity_j_per_k
    assert (model.winding_c - p.ambient_c) / 0.01 == pytest.approx(first_slope, rel=1e-3)  # 10 ms of 29 s
    for _ in range(20000):   # 20 000 s: many times the case's 640 s
        model.step(10.0, 1.0)
    rise = p.winding_resistance_ohm * 100 * (p.winding_to_case_k_per_w + p.case_to_ambient_k_per_w)
    assert model.winding_c - p.ambient_c == pytest.approx(rise, rel=1e-3)
    held = WindingTemperature(p)
    for _ in range(20000):
        held.step(p.continuous_current_a(120.0), 1.0)
    assert held.winding_c == pytest.approx(120.0, abs=0.2)


def _winding_stop(log_path: Path) -> tuple[int, float]:
    """The log's samples and its last sample's time, once its end says the winding stopped it and
    the drive was left at zero current."""
    log = load_run(log_path)
    end = log.event("end")
    assert end is not None and "winding" in str(end["reason"]) and "winding_limit_c" in str(end["reason"])
    assert end["last_command"]["mode"] == DriveMode.CURRENT and end["last_command"]["current_a"] == 0.0
    return len(log.samples), float(log.samples["t_s"].iloc[-1])


def test_a_run_that_would_overheat_the_winding_stops_at_its_limit_on_sim(tmp_path: Path) -> None:
    """30 A held: the winding reaches 120 °C after about 50 s, and the run stops there, not at the
    end of its 80 s: exit 3, the reason in one line and in the log, every sample up to the stop."""
    done = forked_cli.run(["run", str(OVERHEAT), "--config", "high", "--out", "run", "--catalog", "none",
                           "-q"], tmp_path)
    assert done.returncode == 3, done.stderr
    assert re.search(r"winding 120 °C .* reached winding_limit_c 120 °C", done.stderr), done.stderr
    assert done.stderr.count("\n") == 1
    samples, last_t_s = _winding_stop(tmp_path / "run" / "run.mcap")
    assert 30.0 < last_t_s < 70.0
    assert samples == pytest.approx(last_t_s * 1000.0, abs=2)


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_the_winding_limit_of_a_bench_file_stops_a_run_on_the_hardware_path(tmp_path: Path,
                                                                            motor: str) -> None:
    """The same watchdog on the hardware backend, its limit from the bench file's [limits]
    (30 °C here, so that 12 A trips it within seconds, well inside the spring's working space):
    the run stops with the reason, the drive at zero."""
    params = load_params("high")

    def stopped_hot(a: Attempt) -> bool:
        return "winding_limit_c 30 °C" in str(a.aborted)

    # A loaded machine that held the twin off past its command timeout dropped the current and
    # gave it back as a step, which can swing the plate to its deflection limit first.
    attempt = run_until_judged(tmp_path, DATA / "hw_overheat.toml", motor, params, judged=stopped_hot,
                               plots=False, **{"limits.winding_limit_c": 30.0})
    assert stopped_hot(attempt), attempt.aborted or "the run was not stopped"
    _, last_t_s = _winding_stop(attempt.mcap)
    assert 2.0 < last_t_s < 20.0
