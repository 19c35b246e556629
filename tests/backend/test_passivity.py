"""The passivity observer at the output port (`[safety]` / a bench file's `[limits]`
`passivity_margin_j`): its energy against closed forms and against the analysis' own sum over
the log, and the stop it makes of a run whose gains make the actuator drive the person."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rrsea_bench.analysis.metrics import energy_flow, port_energy_trace
from rrsea_bench.analysis.plots import passivity_margin_j
from rrsea_bench.backend.safety import PassivityWatchdog
from rrsea_bench.errors import RunAborted
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import run_protocol
from rrsea_bench.types import DriveMode, State
from tests.helpers import forked_cli
from tests.helpers.twins import Attempt, run_until_judged

TRANSPARENT = Path(__file__).parents[2] / "protocols" / "phri_transparent.toml"
ASSISTIVE = TRANSPARENT.with_name("phri_assistive.toml")
PROTOTYPE = Path(__file__).parents[2] / "calib" / "rrseans_prototype.toml"


def _state(t_s: float, q_rad: float, beta_rad: float) -> State:
    return State(t_s=t_s, motor_angle_rad=0.0, motor_velocity_rad_s=0.0, motor_current_a=0.0,
                 inner_angle_rad=q_rad + beta_rad, outer_angle_rad=q_rad)


def _observe(watchdog: PassivityWatchdog, t: np.ndarray, q: np.ndarray, tau: np.ndarray,
             beta: np.ndarray) -> tuple[list[float], int | None]:
    """The watchdog's energy after each sample, and the first sample it stops at (None: none)."""
    energy, stop = [], None
    for k in range(len(t)):
        if watchdog.check(_state(float(t[k]), float(q[k]), float(beta[k])), float(tau[k])) and stop is None:
            stop = k
        energy.append(watchdog.energy_j)
    return energy, stop


@pytest.mark.parametrize("damping_nms_per_rad", [0.5, -0.5])
def test_a_damper_at_the_port_takes_in_or_gives_out_pi_b_a2_w_a_period(damping_nms_per_rad: float) -> None:
    """τ = −b·q̇ on q = A·sin ωt: the environment puts π·b·A²·ω into the actuator each period (a
    damper, b > 0, is passive); b < 0 gives that much out, and the stop comes in the period where
    it passes the spring's stored energy and the margin, as the closed form says."""
    model = SpringModel.from_params(load_params("high").spring)
    a, w, b, margin = 0.2, 2 * math.pi * 0.5, damping_nms_per_rad, 0.3
    t = np.arange(0.0, 10.0, 1e-3)
    q, tau = a * np.sin(w * t), -b * a * w * np.cos(w * t)
    beta = np.zeros_like(t)   # no spring energy: all of it is the damper's
    energy, stop = _observe(PassivityWatchdog(model, margin), t, q, tau, beta)
    per_period = math.pi * b * a * a * w
    periods = [2000, 4000, 6000]   # the samples at t = 2, 4 and 6 s
    assert np.asarray(energy)[periods] == pytest.approx(per_period * np.array([1, 2, 3]), rel=1e-4)
    assert energy[-1] == pytest.approx(energy_flow(tau, q, beta, model)["energy_in_j"], abs=1e-12)
    if b > 0:
        assert stop is None
    else:
        # -π·b·A²·ω·(t/T) crosses −margin at t = margin / |π·b·A²·ω| periods (2 s each), to within
        # the half-period's ripple of the sin² work.
        assert stop is not None
        assert t[stop] == pytest.approx(2.0 * margin / -per_period, abs=0.5)


def test_the_spring_giving_back_what_it_stored_is_passive() -> None:
    """A charged spring let go: the output gives out the energy it stored (∫τ dβ), no more,
    and no stop however small the margin."""
    model = SpringModel.from_params(load_params("low").spring)
    beta = np.linspace(0.0, 0.9 * model.deflection_limits_rad()[1], 2001)
    tau = model.torque_nm(beta)
    watchdog = PassivityWatchdog(model, 1e-6)
    # Charged with the output still (no work at the port), then released: q moves as β falls.
    up, _ = _observe(watchdog, np.arange(2001) * 1e-3, np.zeros(2001), tau, beta)
    t = 2.0 + np.arange(2001) * 1e-3
    down, stop = _observe(watchdog, t, beta[-1] - beta[::-1], tau[::-1], beta[::-1])
    assert up[-1] == 0.0 and stop is None
    assert -down[-1] == pytest.approx(watchdog.stored_max_j, rel=1e-3)
    assert watchdog.stored_max_j == pytest.approx(float(np.trapezoid(tau, beta)), rel=1e-4)


def _active(params: ActuatorParams) -> ActuatorParams:
    """The velocity loop's P at 2.5 × Table I's on high: the loop rings against the person's arm."""
    return dataclasses.replace(params, controller=dataclasses.replace(params.controller, kpv=1.5))


def test_an_active_loop_that_passes_every_other_limit_is_stopped_by_the_observer(tmp_path: Path) -> None:
    """Unwatched, the ringing loop passes its verdict while giving the person more than 0.5 J of
    its own; watched with a 50 mJ margin, it stops within seconds, the reason in the log with
    every sample, where the analysis' own sum over those samples says it stops; Table I's gains
    run the whole protocol under the same margin."""
    high = load_params("high")
    unwatched = run_protocol(load_protocol(TRANSPARENT), _active(high), "sim", tmp_path / "free", plots=False,
                             log_in_process=True)
    assert unwatched.outcome == "PASS" and unwatched.metrics["energy_in_min_j"] < -0.5
    margin = dataclasses.replace(high.safety, passivity_margin_j=0.05)
    watched = dataclasses.replace(_active(high), safety=margin)
    with pytest.raises(RunAborted, match=r"passivity: the output gave out .* passivity_margin_j 0.05 J"):
        run_protocol(load_protocol(TRANSPARENT), watched, "sim", tmp_path / "run", plots=False)
    log = load_run(tmp_path / "run" / "run.mcap")
    end = log.event("end")
    assert end is not None and "passivity" in str(end["reason"])
    assert end["last_command"]["mode"] == DriveMode.CURRENT and end["last_command"]["current_a"] == 0.0
    s = log.samples
    assert 1.0 < s.t_s.iloc[-1] < 10.0
    model = SpringModel.from_params(high.spring)
    tau, q, beta = s.tau_model_nm.to_numpy(), s.outer_angle_rad.to_numpy(), s.deflection_rad.to_numpy()
    before, at = energy_flow(tau[:-1], q[:-1], beta[:-1], model), energy_flow(tau, q, beta, model)
    assert before["energy_in_j"] >= -(before["spring_energy_max_j"] + 0.05)
    assert at["energy_in_j"] < -(at["spring_energy_max_j"] + 0.05)
    calm = dataclasses.replace(high, safety=watched.safety)
    result = run_protocol(load_protocol(TRANSPARENT), calm, "sim", tmp_path / "calm", log_in_process=True)
    assert result.outcome == "PASS"
    # Its figure draws the observer's trace: the same sum as the metrics, sample by sample.
    assert (tmp_path / "calm" / "energy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert passivity_margin_j(load_run(result.mcap_path), calm) == 0.05   # the stop line drawn
    s = load_run(result.mcap_path).samples
    energy, stored = port_energy_trace(s.tau_model_nm, s.outer_angle_rad, s.deflection_rad, model)
    assert energy[-1] == pytest.approx(result.metrics["energy_in_j"], abs=1e-12)
    assert energy.min() == pytest.approx(result.metrics["energy_in_min_j"], abs=1e-12)
    assert stored[-1] == pytest.approx(result.metrics["spring_energy_max_j"], rel=1e-3, abs=1e-7)


def test_the_margin_from_a_parameter_file_stops_the_cli_run_with_exit_3(tmp_path: Path) -> None:
    """The prototype's own file, its velocity P raised as above and the margin set."""
    config = tmp_path / "ringing.toml"
    config.write_text(PROTOTYPE.read_text().replace("kpv = 0.6   ", "kpv = 1.5   ", 1)
                      .replace("\n[safety]\n", "\n[safety]\npassivity_margin_j = 0.05\n", 1))
    argv = ["run", "phri_transparent", "--config", str(config), "--out", "R", "--catalog", "none"]
    done = forked_cli.run(argv, tmp_path)
    assert done.returncode == 3, done.stderr
    assert "passivity" in done.stderr and done.stderr.count("\n") == 1
    assert "passivity" in str(load_run(tmp_path / "R" / "run.mcap").event("end")["reason"])


def test_the_margin_of_a_bench_file_stops_the_run_on_the_hardware_path(tmp_path: Path) -> None:
    """The same observer on the hardware backend (the INNFOS twin), its margin from [limits]: an
    assistive run gives the person energy by design (the spring it charges pushes the handle
    within a tenth of a second), and is stopped; on the real-time path the ringing loop's margin
    of stability is a matter of the machine's timing, the assistance's energy is not."""
    def stopped(a: Attempt) -> bool:
        return "passivity" in str(a.aborted)

    attempt = run_until_judged(tmp_path, ASSISTIVE, "innfos", load_params("high"), judged=stopped,
                               plots=False, **{"limits.passivity_margin_j": 0.05})
    assert stopped(attempt), attempt.aborted or "the run was not stopped"
    log = load_run(attempt.mcap)
    end = log.event("end")
    assert end is not None and end["last_command"]["current_a"] == 0.0
    assert passivity_margin_j(log, load_params("high")) == 0.05   # energy.png's stop line: the bench's
    s = log.samples
    at = energy_flow(s.tau_model_nm.to_numpy(), s.outer_angle_rad.to_numpy(), s.deflection_rad.to_numpy(),
                     SpringModel.from_params(load_params("high").spring))
    assert at["energy_in_j"] < -(at["spring_energy_max_j"] + 0.05)
