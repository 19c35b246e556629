"""The output impedance (protocols/output_impedance.toml): Z(jω) at the tones of a multisine that
moves the handle, on synthetic signals whose impedance is known, against the closed form of a free
plate behind the spring, and on the simulator against the linearised loop with its output moved
(design/port.py's output_impedance), which the simulator without friction and hysteresis (what the
linear model leaves out) matches within 8 % and 5° at every coherent tone on every configuration."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rrsea_bench.analysis.impedance import (
    ToneResponse,
    apparent_inertia_and_damping,
    output_response,
    tone_response,
)
from rrsea_bench.design.port import PortModel
from rrsea_bench.errors import ConfigError, DataError
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import ActuatorParams, load_params, with_controller
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import load_protocol, multisine_tones
from rrsea_bench.runner import run_protocol

DT = 1e-3


def test_the_tones_are_log_spaced_on_the_periods_grid() -> None:
    tones = multisine_tones(0.5, 20.0, 16, 4.0)
    assert tones[0] == 0.5 and tones[-1] == 20.0 and len(tones) == len(set(tones)) >= 14
    assert all(abs(f * 4.0 - round(f * 4.0)) < 1e-12 for f in tones)           # whole cycles a period
    ratios = np.diff(np.log(tones))
    assert ratios.max() < 2.5 * np.median(ratios)                               # log-spaced, not bunched
    assert multisine_tones(1.0, 1.0, 5, 2.0) == [1.0]


def test_a_known_mass_damper_and_spring_is_read_back_tone_by_tone() -> None:
    """τ on the output of J, B, K moved by a multisine with noise on the torque: Z = B + jωJ +
    K/(jω) at each tone within 0.5 %, every tone coherent; the inertia and damping felt below the
    peak are J and B (K/(jω) is small there for these values)."""
    rng = np.random.default_rng(7)
    tones, period = multisine_tones(0.5, 20.0, 16, 4.0), 4.0
    t = np.arange(0.0, 6 * period, DT)
    w = 2 * np.pi * np.asarray(tones)
    phases = rng.uniform(0, 2 * np.pi, len(tones))
    amplitude = 0.02 * tones[0] / np.asarray(tones)
    q = np.sum(amplitude[:, None] * np.sin(np.outer(w, t) + phases[:, None]), axis=0)
    q_dot = np.sum((amplitude * w)[:, None] * np.cos(np.outer(w, t) + phases[:, None]), axis=0)
    q_ddot = -np.sum((amplitude * w**2)[:, None] * np.sin(np.outer(w, t) + phases[:, None]), axis=0)
    j, b, k = 0.004, 0.05, 0.01
    # The torque the actuator applies to the output: minus what the environment must apply.
    tau = -(j * q_ddot + b * q_dot + k * q) + rng.normal(0.0, 1e-4, t.size)
    r = tone_response(t, q, tau, tones, period)
    assert np.allclose(r.impedance, b + 1j * w * j + k / (1j * w), rtol=5e-3)
    assert r.coherent.all()
    inertia, damping, _ = apparent_inertia_and_damping(r)
    assert inertia == pytest.approx(j, rel=0.05) and damping == pytest.approx(b, rel=0.05)
    with pytest.raises(DataError, match="whole period"):
        tone_response(t[: int(1.5 * period / DT)], q[: int(1.5 * period / DT)], tau[: int(1.5 * period / DT)],
                      tones, period)


def test_with_no_control_the_port_is_the_free_plate_behind_the_spring() -> None:
    """The loop's gains all 0: the output drags the plate (J, b) through the spring k, so
    Z = −τ/(jω·q) with τ = k·(θ − q) and θ/q = k / (k + jωb − ω²J), to 0.2 % up to 30 Hz."""
    base = load_params("medium")
    off = dataclasses.replace(base.controller, kpt=0.0, kit=0.0, kpv=0.0, kiv=0.0)
    idle = dataclasses.replace(base, controller=off)
    model = PortModel(idle)
    k, f = 25.0, np.array([0.5, 2.0, 8.0, 30.0])
    w = 2 * np.pi * f
    plate = k / (k + 1j * w * model.damping - w**2 * model.inertia)
    closed_form = -k * (plate - 1.0) / (1j * w)
    assert np.allclose(model.output_impedance(k, f), closed_form, rtol=2e-3)


def frictionless(config: str, controller: str) -> ActuatorParams:
    p = with_controller(load_params(config), controller)
    return dataclasses.replace(p, friction=dataclasses.replace(p.friction, coulomb_nm=0.0, stribeck_nm=0.0),
                               spring=dataclasses.replace(p.spring, hysteresis_nm=0.0))


@pytest.mark.parametrize(("config", "controller"), [("high", "scheduled"), ("medium", "scheduled"),
                                                    ("low", "scheduled"), ("high", "pi")])
def test_the_simulated_output_impedance_is_the_linearised_loops(tmp_path: Path, config: str,
                                                                 controller: str) -> None:
    params = frictionless(config, controller)
    result = run_protocol(load_protocol("output_impedance"), params, "sim", tmp_path / "run",
                          log_in_process=True)
    assert result.outcome == "PASS", result.failures
    assert (tmp_path / "run" / "output_impedance.png").is_file()
    r = output_response(load_run(result.mcap_path))
    assert r.coherent.sum() >= 12
    k = float(SpringModel.from_params(params.spring).stiffness_nm_per_rad(0.0))
    linear = PortModel(params).output_impedance(k, r.frequency_hz[r.coherent])
    measured = r.impedance[r.coherent]
    assert np.max(np.abs(np.abs(measured) / np.abs(linear) - 1.0)) < 0.08
    assert np.max(np.abs(np.degrees(np.angle(measured / linear)))) < 5.0
    m = result.metrics
    assert m["transparency_floor_nms_per_rad"] == pytest.approx(np.abs(measured).min())
    assert m["peak_hz"] == r.frequency_hz[r.coherent][np.argmax(np.abs(measured))]


def test_the_loop_resonates_against_the_spring_the_later_the_stiffer_it_is() -> None:
    """With Table I's gains |Z| peaks where the loop resonates against the spring, above which
    the person feels the spring alone: later on the stiffer element (high < medium)."""
    peaks = {}
    for config in ("high", "medium"):
        params = frictionless(config, "pi")
        k = float(SpringModel.from_params(params.spring).stiffness_nm_per_rad(0.0))
        f = np.geomspace(0.5, 40.0, 400)
        peaks[config] = float(f[np.argmax(np.abs(PortModel(params).output_impedance(k, f)))])
    assert peaks["high"] < peaks["medium"]
    assert math.isfinite(peaks["high"])


def test_a_multisine_with_no_tone_on_its_grid_is_refused_when_the_file_loads(tmp_path: Path) -> None:
    text = (Path(__file__).resolve().parents[2] / "protocols" / "output_impedance.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("min_hz = 0.5, max_hz = 20.0", "min_hz = 30.0, max_hz = 20.0"))
    with pytest.raises(ConfigError, match=r"bad\.toml: 'analysis': a multisine of 16 tones from 30 to 20 Hz"):
        load_protocol(bad)


def test_the_felt_inertia_and_damping_are_read_below_half_the_peak_alone() -> None:
    """By hand: Z = B + jωJ (J = 0.02 kg·m², B = 0.3 N·m·s/rad) at 1-4 Hz, a resonance at 10 Hz
    (|Z| = 40) and 6 and 8 Hz on its flank (Z = 5 + 2j), one incoherent tone at 2.5 Hz that would
    say otherwise: J and B are those of 1-4 Hz exactly, the peak 10 Hz. Planted: the band up to
    the peak (6 and 8 Hz averaged in) passed the suite before this test."""
    f = np.array([1.0, 2.0, 2.5, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0])
    w = 2.0 * np.pi * f
    z = 0.3 + 1j * w * 0.02
    z[2] = 9.0 + 9.0j                 # incoherent: left out
    z[5] = z[6] = 5.0 + 2.0j          # the resonance's flank
    z[7], z[8] = 40.0 + 0.0j, 8.0 + 1.0j
    coherence = np.where(f == 2.5, 0.5, 0.99)
    response = ToneResponse(f, -z * 1j * w, z, coherence)
    j, b, peak = apparent_inertia_and_damping(response)
    assert (j, b, peak) == pytest.approx((0.02, 0.3, 10.0), rel=1e-12)
