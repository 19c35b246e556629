"""Issue 18's effects on closed-form cases: a dead band, a delay's phase, a lag's −3 dB point,
a tremor's spectrum, a cogging period; and the plant's two loops agreeing where they must."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import signal

from rrsea_bench.errors import ConfigError
from rrsea_bench.model.params import BeltParams, load_params
from rrsea_bench.types import DriveMode
from sim_backend.effects import Belt, FirstOrderLag, TransportDelay, dead_band, periodic_torque
from sim_backend.fixtures import FreeOutput, Handle, LockedOutput
from sim_backend.human import SeriesHandle, Tremor, VoluntaryMotion
from sim_backend.plant import Plant

DT = 5e-4  # the plant's step at 1 kHz and 2 substeps


def _amplitude_phase(y: np.ndarray, t: np.ndarray, f_hz: float) -> tuple[float, float]:
    """Amplitude and phase (rad) of y's component at f_hz, over whole periods."""
    w = 2 * math.pi * f_hz
    s, c = 2 * np.mean(y * np.sin(w * t)), 2 * np.mean(y * np.cos(w * t))
    return math.hypot(s, c), math.atan2(c, s)


def test_dead_band_carries_nothing_inside_and_the_stretch_beyond() -> None:
    assert [dead_band(x, 0.5) for x in (-1.0, -0.5, 0.0, 0.3, 0.5, 2.0)] == [-0.5, 0.0, 0.0, 0.0, 0.0, 1.5]


def test_belt_with_backlash_in_series_with_a_linear_spring() -> None:
    k_belt, k_spring, hw = 1000.0, 50.0, math.radians(0.25)
    belt = Belt(k_belt, 2 * hw)
    def spring(b: float) -> float:
        return k_spring * b
    for s in np.linspace(-0.99 * hw, 0.99 * hw, 9):  # inside the dead band the spring is relaxed
        assert belt.deflection(float(s), spring, 0.0, 0.0) == pytest.approx(0.0, abs=1e-12)
    for s in (1.5 * hw, 4 * hw, -3 * hw):  # beyond it the two springs share the stretch
        beta = belt.deflection(s, spring, 0.0, 0.0)
        expected = math.copysign(k_belt * (abs(s) - hw) / (k_belt + k_spring), s)
        assert beta == pytest.approx(expected, rel=1e-9)
        assert k_spring * beta == pytest.approx(k_belt * dead_band(s - beta, hw), rel=1e-9)  # one torque


def test_delay_shifts_the_phase_by_two_pi_f_tau() -> None:
    f, tau = 7.0, 0.004
    delay = TransportDelay(tau, DT, 0.0)
    t = np.arange(0, 10 / f, DT)
    out = np.array([delay.step(math.sin(2 * math.pi * f * x)) for x in t])
    keep = t >= 2 / f
    amp, phase = _amplitude_phase(out[keep], t[keep], f)
    assert amp == pytest.approx(1.0, rel=1e-3)
    assert phase == pytest.approx(-2 * math.pi * f * tau, abs=1e-3)


def test_first_order_lag_is_3_db_down_and_45_degrees_behind_at_its_bandwidth() -> None:
    fc = 30.0
    lag = FirstOrderLag(fc, 1e-5)
    t = np.arange(0, 20 / fc, 1e-5)
    out = np.array([lag.step(math.sin(2 * math.pi * fc * x)) for x in t])
    keep = t >= 10 / fc
    amp, phase = _amplitude_phase(out[keep], t[keep], fc)
    assert 20 * math.log10(amp) == pytest.approx(-3.01, abs=0.03)
    assert math.degrees(phase) == pytest.approx(-45.0, abs=0.5)


def test_tremor_spectrum_peaks_at_its_frequency_with_its_rms() -> None:
    import random
    rms, f0 = math.radians(0.1), 10.0
    tremor = Tremor(rms, f0, random.Random(3))
    x = np.array([tremor.step(DT)[0] for _ in range(int(120 / DT))])[int(5 / DT):]
    freqs, psd = signal.welch(x, fs=1 / DT, nperseg=int(8 / DT))
    assert 8.0 <= freqs[np.argmax(psd)] <= 12.0
    assert np.std(x) == pytest.approx(rms, rel=0.15)
    band = (freqs >= 7) & (freqs <= 13)
    assert psd[band].sum() / psd.sum() > 0.75  # narrow band: most of it between 7 and 13 Hz


def test_voluntary_motion_varies_cycle_to_cycle_by_its_spread() -> None:
    """Each cycle draws its amplitude and period anew, where the angle crosses zero, so the angle
    never jumps: no step is larger than the fastest cycle's (1.5 a at 1.5 ω, the draws' clip)
    plus the fade-in's. Mutant survivor: the cycle wrapped at `2.0 / math.pi`, where sin ≠ 0: a
    new amplitude jumped the hand's angle."""
    a, f, dt = math.radians(15), 0.2, 0.01

    def periods(variability: float) -> np.ndarray:
        m = VoluntaryMotion(a, f, 1.0, variability, 0.0, 10.0, seed=1)
        t = np.arange(0, 400, dt)
        x = np.array([m.step(s, dt)[0] for s in t])
        assert np.max(np.abs(np.diff(x))) <= 1.05 * (2.25 * a * 2 * math.pi * f * dt + a * dt / 1.0)
        up = t[1:][(x[:-1] < 0) & (x[1:] >= 0)]  # each cycle starts rising through zero
        return np.diff(up)
    clean, varied = periods(0.0), periods(0.08)
    assert np.std(clean) < 0.02 and np.mean(clean) == pytest.approx(5.0, abs=0.02)
    assert np.std(varied) / np.mean(varied) == pytest.approx(0.08, rel=0.35)


def test_handle_compliance_in_series_with_the_arm() -> None:
    k_h, k_arm = 200.0, 40.0
    for damping in (0.0, 0.8):
        handle = SeriesHandle(k_h, k_arm, damping)
        for _ in range(20000):  # hold the hand 0.1 rad from the handle: the steady pull
            torque = handle.torque_nm(DT, 0.0, 0.1, 0.0)
        assert torque == pytest.approx(0.1 * k_h * k_arm / (k_h + k_arm), rel=1e-6)
    # The hand moving at v, the handle held: b·ẏ = b·v + k_arm·(v·t − y) − k_h·y settles to
    # y = c·t + d, c = k_arm·v/(k_h + k_arm), d = b·(v − c)/(k_h + k_arm), after its 3 ms lag.
    # Mutant survivor: `self.y - dt_s * x_dot` (the arm's damping pulling against the motion).
    v, b = 0.5, 0.8
    handle = SeriesHandle(k_h, k_arm, b)
    steps = 2000
    for k in range(1, steps + 1):
        torque = handle.torque_nm(DT, 0.0, v * k * DT, v)
    c = k_arm * v / (k_h + k_arm)
    d = b * (v - c) / (k_h + k_arm)
    assert torque == pytest.approx(k_h * (c * steps * DT + d), rel=2e-3)


def test_cogging_repeats_with_its_period_and_reaches_the_locked_sensor() -> None:
    n = 1512.0
    period = 2 * math.pi / n
    for a in (0.0, 0.1, 1.3):
        assert periodic_torque(a + period, 0.05, n) == pytest.approx(periodic_torque(a, 0.05, n), abs=1e-9)
    assert periodic_torque(period / 4, 0.05, n) == pytest.approx(0.05)
    # A plant that holds its motor in position fights the cogging: the current follows its period.
    p = load_params("high")
    p = dataclasses.replace(p, drive=dataclasses.replace(p.drive, cogging_nm=0.05,
                                                         cogging_cycles_per_rev=40.0))
    plant = Plant(p, LockedOutput())
    angles, currents = [], []
    for target in np.linspace(0.0, 4 * 2 * math.pi / 40.0, 400):  # four cogging periods, slowly
        plant.run(200, DT, int(DriveMode.POSITION), 0.0, 0.0, float(target))
        angles.append(plant.n * plant.theta_a)
        currents.append(plant.current_a)
    a, i = np.array(angles), np.array(currents)
    i_ac = i - np.polyval(np.polyfit(a, i, 3), a)  # the spring's slow load removed
    turns = (a - a[0]) / (a[-1] - a[0])
    best = max(range(1, 12), key=lambda c: abs(np.mean(i_ac * np.exp(2j * math.pi * c * turns))))
    assert best == 4  # four cycles over four periods: 40 per motor-output turn


def _step_response(params: object, steps: int, delay_steps: int = 0) -> np.ndarray:
    plant = Plant(params, LockedOutput())  # type: ignore[arg-type]
    out = []
    for k in range(steps):
        plant.run(1, DT, int(DriveMode.CURRENT), 3.0 if k >= delay_steps else 0.0, 0.0, 0.0)
        out.append(plant.spring_torque_nm)
    return np.array(out)


def test_the_effects_loop_is_the_plain_loop_when_only_a_delay_is_on() -> None:
    p = load_params("high")
    plain = _step_response(p, 2000, delay_steps=6)
    delayed = dataclasses.replace(p, drive=dataclasses.replace(p.drive, transport_delay_s=6 * DT))
    np.testing.assert_allclose(_step_response(delayed, 2000), plain, rtol=1e-9, atol=1e-12)


def test_rotor_inertia_lowers_the_locked_resonance_by_the_square_root() -> None:
    p = load_params("low")  # stiff at rest: a clean ring
    p = dataclasses.replace(p, friction=dataclasses.replace(p.friction, coulomb_nm=0.0,
                                                            viscous_nms_per_rad=0.0),
                            spring=dataclasses.replace(p.spring, hysteresis_nm=0.0))
    def ring_hz(params: object) -> float:
        tau = _step_response(params, 8000)
        x = tau - tau[-4000:].mean()
        up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
        return 1.0 / (np.mean(np.diff(up)) * DT)
    j_rotor = 1e-5
    heavy = dataclasses.replace(p, drive=dataclasses.replace(p.drive, rotor_inertia_kg_m2=j_rotor))
    j = p.drive.reflected_inertia_kg_m2
    expected = math.sqrt(j / (j + (p.drive.belt_ratio * p.drive.reducer_ratio) ** 2 * j_rotor))
    assert ring_hz(heavy) / ring_hz(p) == pytest.approx(expected, rel=0.03)


def test_defaults_leave_every_effect_off() -> None:
    p = load_params("high")
    assert Plant(p, LockedOutput()).effects is None
    handle = Handle(p.sim.fixtures, motion_amplitude_deg=15.0)
    assert handle.motion is None and handle.series is None


def test_backlash_without_a_belt_stiffness_is_one_line() -> None:
    with pytest.raises(ConfigError, match=r"belt\.backlash_deg.*belt\.stiffness_nm_per_rad"):
        BeltParams(backlash_deg=0.2)


def test_paper_profile_is_the_prototype_with_the_effects_laid_over() -> None:
    nominal, paper = load_params("low"), load_params("paper-low")
    assert paper.configuration_name == "low" and paper.spring == nominal.spring  # the same element
    assert paper.belt.stiffness_nm_per_rad > 0 and paper.drive.rotor_inertia_kg_m2 > 0
    assert paper.sim.fixtures.tremor_deg > 0 and paper.sim.fixtures.handle_inertia_kg_m2 == \
        nominal.sim.fixtures.handle_inertia_kg_m2  # a key the profile does not name is the prototype's
    assert Plant(paper, LockedOutput()).effects is not None
    with pytest.raises(ConfigError, match=r"unknown configuration 'paper-stiff'.*paper-NAME"):
        load_params("paper-stiff")


@pytest.mark.parametrize("current_a", [2.0, -1.5])
def test_the_motor_encoder_reads_the_belts_motor_end(current_a: float) -> None:
    """With a compliant belt the motor leads the inner plate by the belt's stretch, T/k plus half
    the backlash, and the sim backend's motor encoder says so; with a rigid one it reads n·θ."""
    from rrsea_bench.backend.base import BackendOptions
    from rrsea_bench.types import Command
    from sim_backend.backend import SimBackend

    for config in ("paper-high", "high"):
        backend = SimBackend(BackendOptions(load_params(config)))
        with backend:
            for _ in range(600):   # 0.6 s held: the locked plate settles
                backend.clock().sleep_until(backend.time_s + backend.tick_s)
                backend.write(Command(DriveMode.CURRENT, current_a=current_a))
            state, plant = backend.read(), backend.plant
            lead = state.motor_angle_rad / plant.n - plant.theta
            belt = plant.effects.belt if plant.effects is not None else None
            if belt is None:
                assert lead == pytest.approx(0.0, abs=1e-12)
            else:
                torque = plant.spring_torque_nm
                assert abs(torque) > 0.5
                stretch = torque / belt.k + math.copysign(belt.half_width, torque)
                assert lead == pytest.approx(stretch, abs=1e-9)


def test_a_free_output_under_a_constant_torque_spins_up_to_torque_over_damping() -> None:
    """Oracle: J·q̈ = τ − b·q̇ from rest is q̇ = (τ/b)(1 − e^(−t·b/J)), q its integral; the plate's
    backward step within 1 % of it at 1 kHz after one and three time constants, and at τ/b for
    good. Planted: the damping not multiplied by dt in the step (b/dt felt: 1000× the drag)."""
    fixtures = load_params("high").sim.fixtures
    plate = FreeOutput(fixtures)
    j, b, tau, dt = plate.inertia, plate.damping, 0.05, 1e-3
    assert j > 0.0 and b > 0.0
    time_constant = j / b
    steps = round(5.0 * time_constant / dt)
    speed = []
    for k in range(steps):
        plate.step(k * dt, dt, tau)
        speed.append(plate.q_dot_rad_s)
    for n_tau in (1.0, 3.0):
        k = round(n_tau * time_constant / dt)
        assert speed[k - 1] == pytest.approx(tau / b * (1.0 - math.exp(-n_tau)), rel=0.01)
    t = steps * dt
    angle = tau / b * (t - time_constant * (1.0 - math.exp(-t / time_constant)))
    assert plate.q_rad == pytest.approx(angle, rel=0.01)
    for _ in range(steps):
        plate.step(0.0, dt, tau)
    assert plate.q_dot_rad_s == pytest.approx(tau / b, rel=1e-3)
