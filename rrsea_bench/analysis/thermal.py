"""`thermal` (output locked): a current held, then none, while the drive reports its winding's
temperature; the two-node model of model/thermal.py fitted to what it reported:

    C_w·dT_w/dt = R·i² − (T_w − T_c)/R_wc
    C_c·dT_c/dt = (T_w − T_c)/R_wc − (T_c − T_a)/R_ca

R is the parameter file's winding resistance: with only the winding's temperature and the
current, a loss twice as large through resistances half as large heats the same, so one of them
must be known. Fitted: R_wc, R_ca, C_w, C_c, the ambient T_a and the winding's temperature at the
start (a datasheet's earlier steps leave it warm); the case is taken at ambient when the run
starts (those steps are short against its time constant). The model is integrated exactly for the
loss held over each tick (its two modes as first-order filters), and its mean over each block of
reported temperatures fitted to theirs by least squares in the logarithms of the parameters; 95 %
intervals from the covariance scaled by the residual variance (Student's t), and through the
delta method for the time constants and the continuous current and torque at the winding limit.

A drive that reports whole degrees (the MIT DLC-8 reply) leaves an error that is not white: its
intervals are then narrower than the truth's scatter.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rrsea_bench.errors import DataError
from rrsea_bench.log.reader import RunLog
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.thermal import ThermalParams, network_matrix, time_constants_s

BLOCKS = 2000          # the reported temperatures averaged into this many blocks
MEDIAN_TICKS = 25      # the running median of the current readings (held_current_a)
_NAMES = ("winding_to_case_k_per_w", "case_to_ambient_k_per_w", "winding_capacity_j_per_k",
          "case_capacity_j_per_k")


@dataclass(frozen=True)
class ThermalFit:
    """The fitted network; `ci95` holds each figure's 95 % half-interval by name."""

    winding_to_case_k_per_w: float
    case_to_ambient_k_per_w: float
    winding_capacity_j_per_k: float
    case_capacity_j_per_k: float
    ambient_c: float
    start_c: float
    tau_winding_s: float      # the fast mode's time constant
    tau_case_s: float         # the slow one's
    continuous_current_a: float
    residual_rms_c: float
    ci95: dict[str, float]


@dataclass(frozen=True)
class Record:
    """A run on the loop's grid of ticks: the loss R·i² over each tick (the current the tick ends
    with; a tick the loop skipped keeps the one before), and the reported temperatures in blocks of
    equal count. The fit compares each block's mean with the model's mean over the same ticks:
    exact, however short the time constants against a block."""

    dt_s: float                          # a tick
    power_w: NDArray[np.float64]         # each tick's loss
    at: NDArray[np.int64]                # the tick of each reported temperature
    block: NDArray[np.int64]             # and its block
    t_s: NDArray[np.float64]             # each block's mean time
    temperature_c: NDArray[np.float64]   # each block's mean reported temperature

    def modelled(self, r_wc: float, r_ca: float, c_w: float, c_c: float, ambient_c: float,
                 start_c: float) -> NDArray[np.float64]:
        """The network's winding temperature, block by block as the report is."""
        ticks = winding_response(self.power_w, self.dt_s, r_wc, r_ca, c_w, c_c, ambient_c, start_c)
        return self._means(ticks[self.at])

    def _means(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.bincount(self.block, values) / np.bincount(self.block)


def _record(t_s: NDArray[np.float64], current_a: NDArray[np.float64], temperature_c: NDArray[np.float64],
            winding_resistance_ohm: float) -> Record:
    t, i, temp = (np.asarray(a, dtype=float) for a in (t_s, current_a, temperature_c))
    ok = np.isfinite(t) & np.isfinite(i)
    t, i, temp = t[ok], i[ok], temp[ok]
    reported = np.isfinite(temp)
    if t.size < 2 or not reported.any():
        none = np.zeros(0, np.int64)
        return Record(1.0, np.zeros(0), none, none, np.zeros(0), np.zeros(0))
    dt = float(np.median(np.diff(t)))
    at = np.rint((t - t[0]) / dt).astype(np.int64)
    sample = np.zeros(int(at[-1]) + 1, dtype=np.int64)
    sample[at] = np.arange(at.size)
    sample = np.maximum.accumulate(sample)   # each tick's sample: the last at or before it
    power = winding_resistance_ohm * (i * i)[sample]
    at, t, temp = at[reported], t[reported], temp[reported]
    block = np.arange(at.size) // max(at.size // BLOCKS, 1)
    counts = np.bincount(block)
    return Record(dt, power, at, block, np.bincount(block, t) / counts, np.bincount(block, temp) / counts)


def winding_response(power_w: NDArray[np.float64], dt_s: float, r_wc: float, r_ca: float, c_w: float,
                     c_c: float, ambient_c: float, start_c: float) -> NDArray[np.float64]:
    """The winding's temperature at the end of each interval dt_s over which `power_w` is held,
    from a winding at start_c and a case at ambient_c (exact for piecewise-constant power)."""
    from scipy.signal import lfilter

    a = np.array(network_matrix(r_wc, r_ca, c_w, c_c)).reshape(2, 2)
    rates, modes = np.linalg.eig(a)        # real and negative: an RC network
    rates, modes = rates.real, modes.real
    inverse = np.linalg.inv(modes)
    gain = inverse @ np.array([1.0 / c_w, 0.0])     # the loss enters the winding's node
    start = inverse @ np.array([start_c - ambient_c, 0.0])
    rise = np.zeros(power_w.size)
    for j in range(2):
        decay = math.exp(rates[j] * dt_s)
        g = gain[j] * (decay - 1.0) / rates[j]
        z, _ = lfilter([g], [1.0, -decay], power_w, zi=[decay * start[j]])
        rise += modes[0, j] * z
    return ambient_c + rise


def fit_thermal(t_s: NDArray[np.float64], current_a: NDArray[np.float64], temperature_c: NDArray[np.float64],
                winding_resistance_ohm: float, winding_limit_c: float, guess: ThermalParams,
                source: str = "the log") -> ThermalFit:
    """The fit above, from samples of time, measured current and reported temperature.

    Raises DataError for too few temperature readings, a winding that did not warm (nothing to
    fit), or a fit that does not converge."""
    from scipy import optimize, stats

    record = _record(t_s, current_a, temperature_c, winding_resistance_ohm)
    if record.at.size < 200:
        raise DataError(f"{source}: a thermal fit needs the drive's temperature through the run; "
                        f"the log holds {record.at.size} readings")
    measured, count = record.temperature_c, record.temperature_c.size
    rise = float(np.max(measured) - measured[0])
    if rise < 2.0:
        raise DataError(f"{source}: the winding warmed {rise:.2g} °C: no heating to fit a thermal model to")

    def model(x: NDArray[np.float64]) -> NDArray[np.float64]:
        r_wc, r_ca, c_w, c_c = np.exp(x[:4])
        return record.modelled(r_wc, r_ca, c_w, c_c, x[4], x[5])

    # The file's network may be a guess far off (an assumed motor): started from the best of it
    # with its capacities and resistances scaled, the search within 10⁵ of it either way.
    nominal = np.log([guess.winding_to_case_k_per_w, guess.case_to_ambient_k_per_w,
                      guess.winding_capacity_j_per_k, guess.case_capacity_j_per_k])
    first = float(measured[0])
    starts = [np.concatenate((nominal + np.log([r, r, c, c]), [first, first]))
              for r in (0.3, 1.0, 3.0) for c in np.geomspace(1e-3, 1e3, 13)]
    x0 = min(starts, key=lambda x: float(np.sum((model(x) - measured) ** 2)))
    span = math.log(1e5)
    lower = np.concatenate((nominal - span, [first - 200.0, first - 200.0]))
    upper = np.concatenate((nominal + span, [first + 200.0, first + 200.0]))
    try:
        solved = optimize.least_squares(lambda x: model(x) - measured, x0, bounds=(lower, upper),
                                        method="trf", x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12)
    except (ValueError, np.linalg.LinAlgError) as e:
        raise DataError(f"{source}: the thermal fit failed ({e})") from e
    # Out of evaluations along a direction the run does not determine (a case far slower than the
    # run): the figures stand, their intervals say how little is known.
    if not np.all(np.isfinite(solved.x)) or not math.isfinite(float(solved.cost)):
        raise DataError(f"{source}: the thermal fit did not converge ({solved.message})")
    x = solved.x
    residual = solved.fun
    dof = max(count - x.size, 1)
    variance = float(residual @ residual) / dof
    jac = solved.jac
    try:
        covariance = variance * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        covariance = np.full((x.size, x.size), math.inf)
    t95 = float(stats.t.ppf(0.975, dof))

    def derived(x: NDArray[np.float64]) -> NDArray[np.float64]:
        r_wc, r_ca, c_w, c_c = np.exp(x[:4])
        fast, slow = time_constants_s(r_wc, r_ca, c_w, c_c)
        cont = math.sqrt(max(winding_limit_c - x[4], 0.0) / (r_wc + r_ca) / winding_resistance_ohm)
        return np.array([r_wc, r_ca, c_w, c_c, x[4], fast, slow, cont])

    values = derived(x)
    half = t95 * np.sqrt(np.maximum(np.diag(_propagated(derived, x, covariance)), 0.0))
    names = (*_NAMES, "ambient_c", "tau_winding_s", "tau_case_s", "continuous_current_a")
    ci = {name: float(h) for name, h in zip(names, half, strict=True)}
    r_wc, r_ca, c_w, c_c, ambient, fast, slow, cont = (float(v) for v in values)
    return ThermalFit(r_wc, r_ca, c_w, c_c, ambient, float(x[5]), fast, slow, cont,
                      residual_rms_c=float(np.sqrt(np.mean(residual**2))), ci95=ci)


def _propagated(f: Callable[[NDArray[np.float64]], NDArray[np.float64]], x: NDArray[np.float64],
                covariance: NDArray[np.float64]) -> NDArray[np.float64]:
    """J·Σ·Jᵀ of f at x (the delta method), J by central differences."""
    base = f(x)
    jac = np.empty((base.size, x.size))
    for k in range(x.size):
        h = 1e-6 * max(abs(x[k]), 1.0)
        up, down = x.copy(), x.copy()
        up[k] += h
        down[k] -= h
        jac[:, k] = (f(up) - f(down)) / (2.0 * h)
    return jac @ covariance @ jac.T


def held_current_a(log: RunLog) -> NDArray[np.float64]:
    """The current each tick heats the winding with: the readings' running median over
    MEDIAN_TICKS. Each reading's noise in the loss would be an error in the variables that
    leaves the intervals too narrow (by a third, for a drive's 0.03 A); a median keeps a step a
    step at the tick it came (a mean over the protocol's phases would not: the drive answers a few
    ticks after the phase starts) and its noise a quarter of the readings'."""
    from scipy.ndimage import median_filter

    current = log.samples["motor_current_a"].to_numpy(dtype=float)
    return median_filter(np.nan_to_num(current), size=MEDIAN_TICKS, mode="nearest")


def _ci_name(metric: str) -> str:
    """Where a figure's 95 % half-interval is kept: `_ci95` before its unit (ambient_c →
    ambient_ci95_c, winding_to_case_k_per_w → winding_to_case_ci95_k_per_w)."""
    head = metric.split("_per_")[0]
    unit_at = head.rfind("_")
    return f"{metric[:unit_at]}_ci95{metric[unit_at:]}"


def analyse(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    """The thermal metrics (measurements.py) of a `thermal` run. Raises DataError as fit_thermal
    does, and for a log without the drive's temperature."""
    s = log.samples
    # A log from before the drive's temperature was recorded reads NaN there (log/schema.py).
    if not np.isfinite(s["drive_temperature_c"].to_numpy(dtype=float)).any():
        raise DataError(f"{log.path}: a thermal run is judged by the drive's temperature; this log has "
                        "none (a drive that does not report it: an MIT drive replying in 6 or 7 bytes)")
    thermal, limit_c = params.thermal, params.safety.winding_limit_c
    fit = fit_thermal(s["t_s"].to_numpy(dtype=float), held_current_a(log),
                      s["drive_temperature_c"].to_numpy(dtype=float), thermal.winding_resistance_ohm,
                      limit_c, thermal, str(log.path))
    per_amp = params.drive.plate_torque_per_amp
    metrics = {name: getattr(fit, name) for name in (*_NAMES, "ambient_c", "tau_winding_s", "tau_case_s",
                                                      "continuous_current_a")}
    out: dict[str, float] = {}
    for name, value in metrics.items():
        out[name] = value
        out[_ci_name(name)] = fit.ci95[name]
    out["continuous_torque_nm"] = per_amp * fit.continuous_current_a
    out["continuous_torque_ci95_nm"] = per_amp * fit.ci95["continuous_current_a"]
    out["winding_limit_c"] = limit_c
    out["start_c"] = fit.start_c
    out["peak_winding_c"] = float(np.nanmax(s["drive_temperature_c"].to_numpy(dtype=float)))
    out["fit_rms_c"] = fit.residual_rms_c
    return out


def modelled_temperature(log: RunLog, params: ActuatorParams) -> Record:
    """The run as the fit saw it, block by block, and (`.modelled`) the network's winding."""
    s = log.samples
    return _record(s["t_s"].to_numpy(dtype=float), held_current_a(log),
                   s["drive_temperature_c"].to_numpy(dtype=float), params.thermal.winding_resistance_ohm)
