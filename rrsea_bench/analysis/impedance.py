"""What the person at the handle feels: in impedance mode, the virtual stiffness and damping, whether
the actuator rendered them without an oscillation of its own, and the port's energy; and the
output impedance Z(jω) at the tones of a multisine that moves the handle (analysis
`output_impedance`, analyse_output: in transparent mode, the transparency floor).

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
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rrsea_bench.analysis.metrics import DEG, energy_flow, rms, sine_fit, whole_periods
from rrsea_bench.errors import ConfigError, DataError
from rrsea_bench.log.reader import RunLog
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.spring import SpringModel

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


# -- the output impedance: Z(jω) at the tones of a multisine that moves the handle ---------------

COHERENT = 0.9   # γ² a tone's impedance is trusted at


@dataclass(frozen=True)
class ToneResponse:
    """Per tone of the multisine: frequency (Hz), the torque per radian of output motion H = τ/q,
    the output impedance Z = −H/(jω) (N·m·s/rad: the torque the person must apply per rad/s) and
    the coherence γ² over the periods averaged."""

    frequency_hz: NDArray[np.float64]
    torque_per_rad: NDArray[np.complex128]
    impedance: NDArray[np.complex128]
    coherence: NDArray[np.float64]

    @property
    def coherent(self) -> NDArray[np.bool_]:
        return self.coherence >= COHERENT


def tone_response(t_s: NDArray[np.float64], output_angle_rad: NDArray[np.float64],
                  torque_nm: NDArray[np.float64], tones_hz: list[float], period_s: float) -> ToneResponse:
    """H at each tone from the whole periods after the first (the motion fades in over it): each
    period's DFT at the tones, H = Σ T·Q* / Σ |Q|², γ² = |Σ T·Q*|² / (Σ|Q|² · Σ|T|²). Raises
    DataError for fewer than two whole periods."""
    t = np.asarray(t_s, dtype=float)
    keep = whole_periods(t, 1.0 / period_s)
    periods = round((t[keep][-1] - t[keep][0]) / period_s) if keep.any() else 0
    if periods < 2:
        raise DataError(f"output impedance analysis: {periods} whole period(s) of {period_s:g} s after the "
                        "first; it averages two or more")
    f = np.asarray(tones_hz, dtype=float)
    tt = t[keep]
    q, tau = np.asarray(output_angle_rad, dtype=float)[keep], np.asarray(torque_nm, dtype=float)[keep]
    period = np.minimum(((tt - tt[0]) // period_s).astype(int), periods - 1)
    basis = np.exp(-2j * np.pi * np.outer(tt, f))           # samples × tones

    def dft(x: NDArray[np.float64]) -> NDArray[np.complex128]:
        """Period by period (rows), at the tones (columns)."""
        rows = [basis[period == p].T @ (x[period == p] - x[period == p].mean()) for p in range(periods)]
        return np.stack(rows)

    q_hat, tau_hat = dft(q), dft(tau)
    cross = np.sum(tau_hat * np.conj(q_hat), axis=0)
    q_power, tau_power = np.sum(np.abs(q_hat) ** 2, axis=0), np.sum(np.abs(tau_hat) ** 2, axis=0)
    h = cross / q_power
    coherence = np.abs(cross) ** 2 / np.maximum(q_power * tau_power, np.finfo(float).tiny)
    return ToneResponse(f, h, -h / (2j * np.pi * f), coherence)


def apparent_inertia_and_damping(response: ToneResponse) -> tuple[float, float, float]:
    """(J, B, the peak's frequency): the inertia Im(Z)/ω (kg·m²) and damping Re(Z) (N·m·s/rad)
    the person feels, averaged over the coherent tones below half the frequency where |Z| peaks.
    There the loop renders its demand and what is left of the actuator is inertia-like; at the
    peak the loop resonates against the spring, above it the person feels the spring alone (|Z|
    falls as K/ω). NaN for J and B where no coherent tone lies that low. Raises DataError with
    no coherent tone at all."""
    coherent = response.coherent
    if not coherent.any():
        raise DataError(f"output impedance analysis: no tone is coherent (γ² ≥ {COHERENT})")
    magnitude = np.where(coherent, np.abs(response.impedance), -np.inf)
    peak_hz = float(response.frequency_hz[int(np.argmax(magnitude))])
    low = coherent & (response.frequency_hz < 0.5 * peak_hz)
    if not low.any():
        return math.nan, math.nan, peak_hz
    z, w = response.impedance[low], 2.0 * np.pi * response.frequency_hz[low]
    return float(np.mean(z.imag / w)), float(np.mean(z.real)), peak_hz


def multisine_of(log: RunLog) -> tuple[list[float], float]:
    """The tones (Hz) and period (s) of the multisine the protocol recorded with the run moved
    the handle with. Raises DataError as analysis_needs does."""
    from rrsea_bench.analysis.analyses import analysis_needs
    from rrsea_bench.protocol import multisine_tones

    period = analysis_needs(log, "period_s")
    try:
        tones = multisine_tones(analysis_needs(log, "min_hz"), analysis_needs(log, "max_hz"),
                                int(analysis_needs(log, "tones")), period)
    except ConfigError as e:   # a log's recorded protocol, not a file the user gave: its data
        raise DataError(f"{log.path}: {e}") from e
    return tones, period


def output_response(log: RunLog) -> ToneResponse:
    """The run's output impedance from the spring torque at the measured deflection (what the
    actuator applies at its output plate, as the paper measures torque). Raises DataError."""
    tones, period = multisine_of(log)
    s = log.samples[log.samples.phase >= 1]
    if len(s) < 2:
        raise DataError(f"{log.path}: output impedance analysis: no samples after the settle phase")
    return tone_response(s.t_s.to_numpy(), s.outer_angle_rad.to_numpy(), s.tau_model_nm.to_numpy(), tones,
                         period)


def analyse_output(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    """The output impedance metrics (measurements.py). Raises DataError (too few periods or
    coherent tones)."""
    response = output_response(log)
    inertia, damping, peak_hz = apparent_inertia_and_damping(response)
    coherent = response.coherent
    magnitude = np.abs(response.impedance[coherent])
    s = log.samples[log.samples.phase >= 1]
    return {"transparency_floor_nms_per_rad": float(magnitude.min()),
            "impedance_max_nms_per_rad": float(magnitude.max()),
            "apparent_inertia_kg_m2": inertia, "apparent_damping_nms_per_rad": damping, "peak_hz": peak_hz,
            "coherent_tones": float(coherent.sum()),
            "max_coherent_hz": float(response.frequency_hz[coherent].max()),
            "motion_rms_deg": rms(s.outer_angle_rad.to_numpy() - s.outer_angle_rad.mean()) / DEG}
