"""Impedance mode: the virtual stiffness and damping the person feels at the handle, whether the
actuator rendered them without an oscillation of its own, and the port's energy.

The person moves the handle, then holds still (the protocol's still_from_s). The rendered
impedance is the spring torque's phasor over the output angle's at the motion frequency
(τ = −K·q − B·q̇ ⇒ τ/q = −K − jωB), over the whole periods of the motion after the first (the
fixture fades the motion in over it). Stability is judged once the person holds still: a stable
rendering's response to the motion dies away within STILL_SETTLE_S, an unstable one rings on
(it needs no motion to drive it); what is left above OSCILLATION_HARMONIC × the motion frequency
is the verdict's figure. Judged during the motion, a lightly damped but stable rendering's
forced response would count as an oscillation of its own.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from rrsea_bench.analysis.metrics import energy_flow, rms, sine_fit, whole_periods
from rrsea_bench.errors import DataError
from rrsea_bench.log.reader import RunLog
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.spring import SpringModel

DEG = math.pi / 180.0
# Above the motion's 5th harmonic: the spring's and friction's distortion of a slow motion puts
# its 3rd and 4th harmonics there (measured: 3 % of the motion's torque on `high`), no ringing.
OSCILLATION_HARMONIC = 5.0
STILL_SETTLE_S = 0.5       # 500 ticks: a pole at |z| = 0.99 has decayed to 0.7 % of its start


def rendered_impedance(t_s: NDArray[np.float64], torque_nm: NDArray[np.float64],
                       output_angle_rad: NDArray[np.float64], frequency_hz: float) -> tuple[float, float]:
    """(K, B): the stiffness (N·m/rad) and damping (N·m·s/rad) whose torque −K·q − B·q̇ matches
    `torque_nm` at frequency_hz. Raises DataError where the output did not move at that frequency."""
    q = sine_fit(t_s, output_angle_rad, frequency_hz)
    if abs(q) < 1e-6:
        raise DataError(f"impedance analysis: the output moved {abs(q) / DEG:.2g}° at {frequency_hz:g} Hz; "
                        "a rendered impedance needs the person's motion")
    ratio = sine_fit(t_s, torque_nm, frequency_hz) / q
    return -ratio.real, -ratio.imag / (2.0 * math.pi * frequency_hz)


def oscillation_rms(torque_nm: NDArray[np.float64], dt_s: float, above_hz: float) -> float:
    """RMS of the torque's content above `above_hz` (its spectrum cut there)."""
    x = np.asarray(torque_nm, dtype=float)
    spectrum = np.fft.rfft(x - x.mean())
    spectrum[np.fft.rfftfreq(x.size, dt_s) < above_hz] = 0.0
    return rms(np.fft.irfft(spectrum, x.size))


def rendered_stiffness(log: RunLog) -> float:
    """The K_v the run rendered (N·m/rad), from the protocol recorded with it. Raises DataError
    for a log that rendered none, or a whole grid's table (each point is a run of its own)."""
    value = log.config.get("protocol", {}).get("impedance", {}).get("stiffness_nm_per_rad")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DataError(f"{log.path}: the protocol recorded with the run renders no one stiffness "
                        f"('impedance.stiffness_nm_per_rad' = {value!r})")
    return float(value)


def analyse(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    """The impedance metrics (measurements.py) of an impedance-mode run. Raises DataError for a
    run with less than two periods of motion before the person holds still, or too little still
    after it, or no motion at its frequency."""
    from rrsea_bench.analysis.analyses import analysis_needs

    frequency = analysis_needs(log, "motion_frequency_hz")
    still = analysis_needs(log, "still_from_s")
    k_v = rendered_stiffness(log)
    s = log.samples[log.samples.phase >= 1]
    moving = s[s.t_s < still]
    if len(moving) < 2 or not (w := moving[whole_periods(moving.t_s.to_numpy(), frequency)]).size:
        raise DataError(f"{log.path}: impedance analysis needs two whole periods of the motion at "
                        f"{frequency:g} Hz before the person holds still (still_from_s = {still:g} s)")
    quiet = s[s.t_s >= still + STILL_SETTLE_S]
    if len(quiet) < 2 or quiet.t_s.iloc[-1] - quiet.t_s.iloc[0] < 4.0 / (OSCILLATION_HARMONIC * frequency):
        raise DataError(f"{log.path}: impedance analysis judges stability once the person holds still, from "
                        f"{still + STILL_SETTLE_S:g} s; the run ends at {s.t_s.iloc[-1]:.3g} s")
    t, tau, q = w.t_s.to_numpy(), w.tau_model_nm.to_numpy(), w.outer_angle_rad.to_numpy()
    stiffness, damping = rendered_impedance(t, tau, q, frequency)
    dt = float(np.median(np.diff(t)))
    rest = np.nan_to_num(log.samples.setpoint.to_numpy(), nan=0.0)
    virtual = 0.5 * max(k_v, 0.0) * (log.samples.outer_angle_rad.to_numpy() - rest) ** 2
    metrics = {
        "rendered_stiffness_nm_per_rad": stiffness,
        "rendered_damping_nms_per_rad": damping,
        "rms_rendering_error_nm": rms(tau - w.tau_desired_nm.to_numpy()),
        "oscillation_rms_nm": oscillation_rms(quiet.tau_model_nm.to_numpy(), dt,
                                              OSCILLATION_HARMONIC * frequency),
        "motion_amplitude_deg": abs(sine_fit(t, q, frequency)) / DEG,
        "motion_frequency_hz": frequency,
    }
    s = log.samples
    metrics.update(energy_flow(s.tau_model_nm.to_numpy(), s.outer_angle_rad.to_numpy(),
                               s.deflection_rad.to_numpy(), SpringModel.from_params(params.spring),
                               held_j=virtual))
    return metrics
