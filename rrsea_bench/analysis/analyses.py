"""From a recorded run to its metrics and PASS/FAIL outcome, using only what the log holds."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from rrsea_bench.analysis.metrics import (
    DEG,
    TimingLimits,
    bandwidth_hz,
    collision_recovery,
    energy_flow,
    frequency_response,
    interaction,
    loop_timing,
    quasi_static,
    sine_fit,
    step_response,
    tracking,
    trusted,
    whole_periods,
)
from rrsea_bench.config import from_table
from rrsea_bench.errors import DataError
from rrsea_bench.log.reader import RunLog
from rrsea_bench.measurements import declared
from rrsea_bench.model.params import ActuatorParams, recorded_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import Limit, Outcome

Analyzer = Callable[[RunLog, ActuatorParams], dict[str, float]]
# Measured on every bench, every tick (the torque sensor is not: a bench may have none). A
# column without one finite sample makes every comparison in an analysis false, and metrics
# such as an overshoot of 0 % out of nothing.
MEASURED_COLUMNS = ("t_s", "tau_model_nm", "deflection_rad", "inner_angle_rad", "outer_angle_rad",
                    "motor_angle_rad", "motor_current_a")

METRICS_SCHEMA = "rrsea-bench.metrics/3"  # 2: strict JSON, units, failures, not_finite; 3: record


def _quasi_static(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    s = log.samples[log.samples.phase >= 1]
    return quasi_static(s.deflection_rad.to_numpy(), s.tau_sensor_nm.to_numpy(),
                        SpringModel.from_params(params.spring))


def level_names(count: int) -> list[str]:
    """Names of a protocol's excitation levels: low/high for two, else level_1, level_2, ..."""
    return ["low", "high"] if count == 2 else [f"level_{i + 1}" for i in range(count)]


@dataclass
class ChirpLevel:
    """One bias level of a chirp run: whole periods after the lead-in and the first period."""

    name: str
    command: NDArray[np.float64]     # the commanded setpoint (A or N·m)
    torque_nm: NDArray[np.float64]   # the torque sensor
    deflection_rad: float            # mean deflection over the level
    fs_hz: float
    period: int                      # samples per chirp period

    def response(self) -> tuple[NDArray[np.float64], NDArray[np.complex128], NDArray[np.float64]]:
        """f, H1, γ² from the command to the torque sensor."""
        return frequency_response(self.command, self.torque_nm, self.fs_hz, self.period)


Response = tuple[str, NDArray[np.float64], NDArray[np.complex128]]  # level name, f (Hz), H1


def trusted_responses(log: RunLog, params: ActuatorParams) -> list[Response]:
    """Per bias level: (name, f, H1) on the excited, coherent frequencies only."""
    exc = _excitation(log)
    out = []
    for name, f, h, coh in chirp_responses(log, params):
        keep = trusted(f, h, coh, exc["exact_f0_hz"], exc["exact_f1_hz"])
        out.append((name, f[keep], h[keep]))
    return out


def chirp_responses(log: RunLog, params: ActuatorParams
                    ) -> list[tuple[str, NDArray[np.float64], NDArray[np.complex128], NDArray[np.float64]]]:
    """Per bias level: (name, f, H1, γ²)."""
    return [(level.name, *level.response()) for level in chirp_levels(log, params)]


def chirp_levels(log: RunLog, params: ActuatorParams) -> list[ChirpLevel]:
    exc = _excitation(log)
    fs = params.controller.loop_rate_hz
    period = round(exc["period_s"] * fs)
    out = []
    for i, name in enumerate(level_names(len(exc["biases"]))):
        s = log.samples[log.samples.phase == i + 1]
        first = round(exc["lead_s"] * fs) + period
        usable = (len(s) - first) // period * period
        if usable < 2 * period:
            raise DataError(f"{log.path}: level '{name}' holds fewer than two whole chirp periods")
        window = slice(first, first + usable)
        out.append(ChirpLevel(name, s.setpoint.to_numpy()[window], s.tau_sensor_nm.to_numpy()[window],
                              float(s.deflection_rad.to_numpy()[window].mean()), fs, period))
    return out


def _frequency_response(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    return _chirp(log, params)[0]


def _chirp(log: RunLog, params: ActuatorParams) -> tuple[dict[str, float], list[Response]]:
    """The metrics and, for the figures, the trusted responses (trusted_responses'), each level's
    response computed once."""
    metrics: dict[str, float] = {}
    responses: list[Response] = []
    exc = _excitation(log)
    model = SpringModel.from_params(params.spring)
    for level in chirp_levels(log, params):
        f, h, coh = level.response()
        name = level.name
        for key, value in bandwidth_hz(f, h, coh, exc["exact_f0_hz"], exc["exact_f1_hz"]).items():
            metrics[f"{key}_{name}" if key != "bandwidth_hz" else f"bandwidth_{name}_hz"] = value
        stiffness = float(model.stiffness_nm_per_rad(level.deflection_rad))
        metrics[f"stiffness_{name}_nm_per_deg"] = stiffness * DEG
        keep = trusted(f, h, coh, exc["exact_f0_hz"], exc["exact_f1_hz"])
        responses.append((name, f[keep], h[keep]))
    return metrics, responses


def _tracking(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    exc = _excitation(log)
    s = log.samples[log.samples.phase >= 1]
    t, desired = s.t_s.to_numpy(), s.tau_desired_nm.to_numpy()
    args = (exc["frequency_hz"], exc["amplitude"])
    metrics = tracking(t, desired, s.tau_model_nm.to_numpy(), *args)
    sensor = tracking(t, desired, s.tau_sensor_nm.to_numpy(), *args)
    metrics.update({f"sensor_{k}": v for k, v in sensor.items()})
    return metrics


def _steps(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    exc = _excitation(log)
    metrics: dict[str, float] = {}
    for i, level in enumerate(exc["levels"]):
        s = log.samples[log.samples.phase == i + 1]
        if len(s) < 10:
            raise DataError(f"{log.path}: step {level:g} N·m holds {len(s)} samples: the run ended before it")
        up = s[s.t_s < s.t_s.iloc[0] + exc["hold_s"] - 1e-9]
        for key, value in step_response(up.t_s.to_numpy(), up.tau_model_nm.to_numpy(), level).items():
            metrics[f"{key}_{level:g}nm"] = value
        final_sensor = up.tau_sensor_nm.to_numpy()[int(0.8 * len(up)):].mean()
        metrics[f"sensor_steady_state_error_nm_{level:g}nm"] = float(final_sensor - level)
    return metrics


def _collision(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    release = analysis_needs(log, "release_s")
    s = log.samples[log.samples.phase >= 1]
    desired = s.tau_desired_nm.to_numpy()
    error = s.tau_model_nm.to_numpy() - desired
    metrics = collision_recovery(s.t_s.to_numpy(), error, release, float(np.median(desired)))
    metrics.update(_energy(log.samples, params))
    return metrics


def _energy(s: pd.DataFrame, params: ActuatorParams) -> dict[str, float]:
    """The interaction port's energy observer over the whole run, settle included."""
    return energy_flow(s.tau_model_nm.to_numpy(), s.outer_angle_rad.to_numpy(), s.deflection_rad.to_numpy(),
                       SpringModel.from_params(params.spring))


def _interaction(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    """pHRI: torque from the spring estimate at the measured deflection, as the paper measures
    it (the SEA principle); the torque sensor at the hand beside it as sensor_*."""
    frequency = analysis_needs(log, "motion_frequency_hz")
    s = log.samples[log.samples.phase >= 1]
    if len(s) < 2 or not (s := s[whole_periods(s.t_s.to_numpy(), frequency)]).size:
        raise DataError(f"{log.path}: interaction analysis needs two whole periods of the motion "
                        f"at {frequency:g} Hz; the run is shorter")
    desired = float(np.nan_to_num(s.tau_desired_nm.to_numpy(), nan=0.0).mean())
    beta_d = float(SpringModel.from_params(params.spring).deflection_rad(desired))
    beta = s.deflection_rad.to_numpy()
    metrics = interaction(s.tau_model_nm.to_numpy(), beta, desired, beta_d)
    sensor = interaction(s.tau_sensor_nm.to_numpy(), beta, desired, beta_d)
    metrics.update({f"sensor_{k}": v for k, v in sensor.items() if "torque" in k})
    phasor = sine_fit(s.t_s.to_numpy(), s.outer_angle_rad.to_numpy(), frequency)
    metrics["motion_amplitude_deg"] = abs(phasor) / DEG
    metrics["motion_frequency_hz"] = frequency
    metrics.update(_energy(log.samples, params))
    return metrics


def analysis_needs(log: RunLog, key: str) -> float:
    """What the analysis needs to know of the run: the protocol's [analysis] table, or (logs
    recorded before it had one) the simulated fixture's options."""
    protocol = log.config.get("protocol", {})
    for table in (protocol.get("analysis_options", {}), protocol.get("fixture_options", {})):
        if key in table:
            return float(table[key])
    raise DataError(f"{log.path}: the protocol names no 'analysis.{key}', which analysis "
                    f"'{protocol.get('analysis')}' needs")


def _excitation(log: RunLog) -> dict[str, Any]:
    if "excitation" not in log.config:
        raise DataError(f"{log.path}: no excitation recorded on /sea/config")
    return log.config["excitation"]


def _torque_constant(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    """k_t, friction and linearity from the held current steps (analysis/characterisation.py)."""
    from rrsea_bench.analysis.characterisation import fit_torque_constant, hold_means

    s = log.samples
    sensor = s["tau_sensor_nm"].to_numpy(dtype=float) if len(s) else np.empty(0)
    if not np.isfinite(sensor).any():
        raise DataError(f"{log.path}: a torque-constant run is judged by the torque sensor; "
                        "this log has none")
    levels = [float(v) for v in _excitation(log).get("levels", ())]
    current = s["motor_current_a"].to_numpy(dtype=float)
    means, direction = hold_means(s["phase"].to_numpy(), {"current": current, "torque": sensor}, levels)
    fit = fit_torque_constant(means["current"], means["torque"], direction, params.drive.belt_ratio,
                              str(log.path))
    peak = float(np.max(np.abs(means["torque"])))
    return {"torque_constant_nm_per_a": fit.torque_constant_nm_per_a,
            "torque_constant_ci95_nm_per_a": fit.torque_constant_ci95_nm_per_a,
            "torque_constant_ratio": fit.torque_constant_nm_per_a / params.drive.torque_constant_nm_per_a,
            "friction_nm": fit.friction_nm, "friction_ci95_nm": fit.friction_ci95_nm,
            "sensor_offset_nm": fit.sensor_offset_nm, "linearity_rms_nm": fit.residual_rms_nm,
            "linearity_rms_pct_peak": 100.0 * fit.residual_rms_nm / peak if peak > 0 else math.nan,
            "top_over_bottom_ratio": fit.top_over_bottom,
            "peak_current_a": float(np.max(np.abs(means["current"]))), "holds": float(direction.size)}


ANALYSES: dict[str, Analyzer] = {
    "quasi_static": _quasi_static,
    "frequency_response": _frequency_response,
    "tracking": _tracking,
    "steps": _steps,
    "collision": _collision,
    "interaction": _interaction,
    "impedance": lambda log, params: _characterisation("impedance").analyse(log, params),
    "output_impedance": lambda log, params: _characterisation("impedance").analyse_output(log, params),
    "torque_constant": _torque_constant,
    "drag": lambda log, params: _characterisation("drag").analyse(log, params),
    "backlash": lambda log, params: _characterisation("backlash").analyse(log, params),
    "cogging": lambda log, params: _characterisation("cogging").analyse(log, params),
    "thermal": lambda log, params: _characterisation("thermal").analyse(log, params),
}


def _characterisation(name: str) -> Any:
    """The module of a characterisation analysis (analysis/<name>.py), imported when one runs."""
    import importlib

    return importlib.import_module(f"rrsea_bench.analysis.{name}")


@dataclass
class Analysis:
    """A run's metrics, each limit's verdict, and the outcome."""

    protocol: str
    analysis: str
    metrics: dict[str, float]
    checks: dict[str, dict[str, Any]] = field(default_factory=dict)
    end_reason: str | None = None
    timing: dict[str, float] = field(default_factory=dict)  # real-time runs: how the loop kept time
    excitation: dict[str, Any] = field(default_factory=dict)  # as recorded: names the levels
    # A chirp's trusted responses, as trusted_responses gives them: computed with the metrics, so
    # that its figures (the run's, the suite's, the dashboard's) do not compute them again.
    responses: list[Response] | None = None
    # Which unit, who, where, why (the log's "record" metadata): metrics.json is read on its own.
    record: dict[str, str] = field(default_factory=dict)

    def responses_of(self, log: RunLog) -> list[Response]:
        """The trusted responses of this analysis' run (computed from `log` if not kept)."""
        return self.responses if self.responses is not None else trusted_responses(log, params_from_log(log))

    @property
    def outcome(self) -> str:
        if self.end_reason != "completed":
            return Outcome.ABORTED
        return Outcome.PASS if all(c["pass"] for c in self.checks.values()) else Outcome.FAIL

    def failures(self) -> list[str]:
        """Why the run did not PASS, one phrase a reason."""
        out = [] if self.end_reason == "completed" else [f"ended: {self.end_reason}"]
        for name, c in self.checks.items():
            if not c["pass"]:
                bounds = " and ".join(b for b in (f"≥ {c['min']:g}" if c["min"] is not None else "",
                                                  f"≤ {c['max']:g}" if c["max"] is not None else "") if b)
                out.append(f"{name} = {c['value']:.4g}, not {bounds}")
        return out

    def to_dict(self) -> dict[str, Any]:
        """metrics.json: strict JSON (a non-finite value is null, its reason in `not_finite`),
        integers as integers, each metric's unit beside it in `units`."""
        known = declared(self.analysis, self.excitation)
        not_finite: dict[str, str] = {}

        def clean(name: str, value: Any) -> Any:
            m = known.get(name)
            if isinstance(value, float) and not math.isfinite(value):
                not_finite[name] = f"{value} (the data did not define it)"
                return None
            return int(value) if m is not None and m.integer and value == value else value

        metrics = {k: clean(k, v) for k, v in self.metrics.items()}
        timing = {k: clean(f"timing.{k}", v) for k, v in self.timing.items()}
        checks = {k: {**c, "value": clean(k, c["value"])} for k, c in self.checks.items()}
        units = {k: known[k].unit for k in self.metrics if k in known}
        return {"schema": METRICS_SCHEMA, "protocol": self.protocol, "analysis": self.analysis,
                "outcome": self.outcome, "end_reason": self.end_reason, "failures": self.failures(),
                "metrics": metrics, "units": units, "checks": checks, "record": dict(self.record),
                **({"timing": timing} if timing else {}),
                **({"not_finite": not_finite} if not_finite else {})}


def params_from_log(log: RunLog) -> ActuatorParams:
    if "params" not in log.config:
        raise DataError(f"{log.path}: no actuator parameters on /sea/config")
    return recorded_params(log.config["params"], f"{log.path} /sea/config")


def analyze(log: RunLog) -> Analysis:
    """Metrics of a run, recomputed from its samples and the configuration it recorded.

    Raises DataError for a log the analysis cannot run on (no analysis, parameters or finite
    measurements recorded)."""
    protocol = log.config.get("protocol", {})
    name = protocol.get("analysis")
    if name is None and (tool := log.config.get("bench_tool")):
        raise DataError(f"{log.path}: the log of `bench {tool}`, not of a protocol's run: nothing to analyse")
    if name not in ANALYSES:
        raise DataError(f"{log.path}: no analysis named {name!r} (known: {', '.join(ANALYSES)})")
    params = params_from_log(log)
    if len(log.samples):
        empty = [c for c in MEASURED_COLUMNS
                 if c in log.samples and not np.isfinite(log.samples[c].to_numpy(dtype=float)).any()]
        if empty:
            raise DataError(f"{log.path}: no finite sample of {', '.join(empty)} in the log: "
                            "nothing to analyse")
    responses = None
    if name == "frequency_response":
        metrics, responses = _chirp(log, params)
    else:
        metrics = ANALYSES[name](log, params)
    excitation = log.config.get("excitation", {})
    undeclared = set(metrics) - set(declared(name, excitation))
    if undeclared:  # OpenHTF's rule: a measurement nobody declared is a bug, not a result
        raise RuntimeError(f"analysis '{name}' reported undeclared metrics: {', '.join(sorted(undeclared))}")
    source = f"{log.path} /sea/config"
    bands = {metric: from_table(Limit, band, source, f"limits.{metric}")
             for metric, band in protocol.get("limits", {}).items()}
    timing = run_timing(log, params) if log.config.get("realtime") else {}
    judged: dict[str, float] = dict(metrics)
    if timing:
        # A loop the machine held off measured something else than the protocol asked for: the
        # bench's timing bounds are part of the verdict (the protocol's own take precedence).
        judged.update({f"timing.{k}": float(v) for k, v in timing.items()})
        settings = log.config.get("backend_settings", {}).get("timing_limits", {})
        limits = from_table(TimingLimits, settings, source, "backend_settings.timing_limits")
        bands = {**limits.bands(), **bands}
    checks = {}
    for metric, limit in bands.items():
        value = judged.get(metric, math.nan)
        checks[metric] = {"value": value, "min": limit.min, "max": limit.max,
                          "pass": limit.passes(value)}
    return Analysis(protocol.get("name", "?"), name, metrics, checks, log.end_reason, timing, excitation,
                    responses, recorded_record(log))


def recorded_record(log: RunLog) -> dict[str, str]:
    """The log's "record" metadata (unit, operator, station, note); {} for a log from before it."""
    record = log.metadata.get("record")
    if not isinstance(record, dict):
        return {}
    return {str(k): str(v) for k, v in record.items()}


def run_timing(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    """How the loop kept time, from the recorded lateness and work time and the end event."""
    s = log.samples
    if not len(s):
        return {}
    timing = loop_timing(s["lateness_s"], s["busy_s"], 1.0 / params.controller.loop_rate_hz)
    end = [e for e in log.events if e.get("kind") == "end"]
    timing["dropped_samples"] = end[-1].get("dropped_samples", 0) if end else 0
    timing["skipped_ticks"] = end[-1].get("skipped_ticks", 0) if end else 0
    ticks = len(s) + timing["skipped_ticks"] + timing["dropped_samples"]
    timing["overrun_fraction"] = timing["overruns"] / ticks
    timing["skipped_fraction"] = timing["skipped_ticks"] / ticks
    t = s["t_s"].to_numpy()
    timing["gap_max_ms"] = float(np.max(np.diff(t))) * 1e3 if t.size > 1 else 0.0
    return timing
