"""`drag` (output free): the drive holds a ladder of speeds each way; at each hold the torque the
motor makes is all friction (nothing on the output, no acceleration):

    n·k_t·i = F_c·sgn(v) + b·v + F_s·exp(−(v/v_s)²)·sgn(v) + τ_0

Coulomb F_c, viscous b, Stribeck F_s and its speed v_s, and an offset τ_0 (the current sensor's,
a direction-independent load), all referred to the output. Linear in everything but v_s: v_s by
a search over the ladder's speeds, the rest by least squares, with 95 % intervals by the
jackknife over the holds. The breakaway torque is F_c + F_s, the friction at a standstill.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rrsea_bench.analysis.holds import settled_holds
from rrsea_bench.errors import DataError
from rrsea_bench.log.reader import RunLog
from rrsea_bench.model.params import ActuatorParams

_V_S_GRID = 60   # candidate Stribeck speeds, log-spaced over the ladder's
# A motor below this fraction of its commanded speed stands still; a hold that stood still in more
# than STICK_FRACTION of its samples stuck and slipped (friction at rest above the sliding friction).
STUCK_SPEED_FRACTION = 0.2
STICK_FRACTION = 0.02


@dataclass(frozen=True)
class DragFit:
    """The friction law at the output, each term with its 95 % half-interval."""

    coulomb_nm: float
    coulomb_ci95_nm: float
    viscous_nms_per_rad: float
    viscous_ci95_nms_per_rad: float
    stribeck_nm: float
    stribeck_ci95_nm: float
    stribeck_velocity_rad_s: float
    breakaway_nm: float
    breakaway_ci95_nm: float
    offset_nm: float
    residual_rms_nm: float

    def torque_nm(self, speed_rad_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fitted drag at these speeds (without the offset)."""
        return friction_law(speed_rad_s, self.coulomb_nm, self.viscous_nms_per_rad, self.stribeck_nm,
                            self.stribeck_velocity_rad_s)


def friction_law(speed_rad_s: NDArray[np.float64], coulomb_nm: float, viscous_nms_per_rad: float,
                 stribeck_nm: float, stribeck_velocity_rad_s: float) -> NDArray[np.float64]:
    """F_c·sgn(v) + b·v + F_s·exp(−(v/v_s)²)·sgn(v); no Stribeck part where v_s is NaN."""
    v = np.asarray(speed_rad_s, dtype=float)
    s = np.sign(v)
    law = coulomb_nm * s + viscous_nms_per_rad * v
    if math.isfinite(stribeck_velocity_rad_s):
        law = law + stribeck_nm * s * np.exp(-((v / stribeck_velocity_rad_s) ** 2))
    return law


def _fit_law(v: NDArray[np.float64], tau: NDArray[np.float64], v_s_grid: NDArray[np.float64]
             ) -> tuple[NDArray[np.float64], float, float]:
    """(F_c, b, F_s, τ_0), v_s and the residual sum of squares: least squares at each v_s of the
    grid, then v_s refined between the best node's neighbours; the best fit whose Stribeck part is
    not below zero, or (friction that does not rise towards rest) the law with F_s = 0, v_s NaN.

    Only the Stribeck column depends on v_s: F_s is the fit of what the other three columns leave
    of the torque to what they leave of that column (Frisch-Waugh-Lovell), for every v_s at once."""
    from scipy.optimize import minimize_scalar

    s = np.sign(v)
    q, r = np.linalg.qr(np.column_stack([s, v, np.ones_like(v)]))   # F_c, b, τ_0

    def left(x: NDArray[np.float64]) -> NDArray[np.float64]:   # what the three columns leave of x
        return x - q @ (q.T @ x)

    tau_left = left(tau)
    plain_ssr = float(tau_left @ tau_left)

    def stribeck(v_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        g = left(s[:, None] * np.exp(-(v[:, None] / v_s) ** 2))
        with np.errstate(divide="ignore", invalid="ignore"):   # a column the others explain: no fit
            f_s = (g.T @ tau_left) / np.einsum("ij,ij->j", g, g)
        rest = tau_left[:, None] - g * f_s
        # A Stribeck part below zero (or none to fit): the law without it, so that the cost is
        # continuous (a part that falls to zero is that law), which the refinement needs.
        return f_s, np.where(f_s >= 0.0, np.einsum("ij,ij->j", rest, rest), plain_ssr)

    def cost(log_v_s: float) -> float:
        return float(stribeck(np.array([math.exp(log_v_s)]))[1][0])

    costs = stribeck(v_s_grid)[1]
    k = int(np.argmin(costs))
    lo, hi = math.log(v_s_grid[max(k - 1, 0)]), math.log(v_s_grid[min(k + 1, len(v_s_grid) - 1)])
    refined = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    v_s = math.exp(float(refined.x)) if refined.fun <= costs[k] else float(v_s_grid[k])
    f_s, ssr = (float(x[0]) for x in stribeck(np.array([v_s])))
    if not f_s >= 0.0 or not ssr < plain_ssr:
        f_s, v_s, ssr = 0.0, math.nan, plain_ssr
    g = s * np.exp(-(v / v_s) ** 2) if f_s else np.zeros_like(v)
    c_f, b, tau_0 = np.linalg.solve(r, q.T @ (tau - f_s * g))
    return np.array([c_f, b, f_s, tau_0]), v_s, ssr


def fit_drag(speed_rad_s: NDArray[np.float64], torque_nm: NDArray[np.float64],
             source: str = "the log") -> DragFit:
    """The law above from each hold's mean speed and torque, the 95 % intervals by the jackknife
    over holds (each hold left out in turn, v_s searched for again): it carries v_s's uncertainty
    and a law that fits some speeds worse than others, which a residual variance would not.

    Raises DataError for fewer than six holds, speeds of one sign only, or speeds that span no
    range (no slope to fit a viscous term to)."""
    from scipy import stats

    v, tau = (np.asarray(a, dtype=float) for a in (speed_rad_s, torque_nm))
    if v.size < 6 or not (np.any(v > 0) and np.any(v < 0)):
        raise DataError(f"{source}: a drag fit needs at least six held speeds, both ways ({v.size} holds)")
    speeds = np.abs(v)
    if speeds.max() < 2.0 * speeds.min() or speeds.min() <= 0.0:
        raise DataError(f"{source}: the held speeds span {speeds.min():.3g} - {speeds.max():.3g} rad/s: "
                        "no range to tell Coulomb from viscous friction")
    # v_s within the ladder, and below a quarter of its top: the speeds above v_s tell viscous
    # friction from Stribeck's.
    v_s_grid = np.geomspace(speeds.min(), max(0.25 * speeds.max(), 2.0 * speeds.min()), _V_S_GRID)
    coef, v_s, ssr = _fit_law(v, tau, v_s_grid)
    estimate = np.append(coef, coef[0] + coef[2])          # F_c, b, F_s, τ_0, breakaway
    keep = np.ones(v.size, dtype=bool)
    leave_one_out = []
    for k in range(v.size):
        keep[k] = False
        c = _fit_law(v[keep], tau[keep], v_s_grid)[0]
        leave_one_out.append(np.append(c, c[0] + c[2]))
        keep[k] = True
    jack = np.asarray(leave_one_out)
    n = v.size
    se = np.sqrt((n - 1) / n * np.sum((jack - jack.mean(axis=0)) ** 2, axis=0))
    half = float(stats.t.ppf(0.975, n - 5)) * se
    return DragFit(float(estimate[0]), float(half[0]), float(estimate[1]), float(half[1]), float(estimate[2]),
                   float(half[2]), v_s, float(estimate[4]), float(half[4]), float(estimate[3]),
                   math.sqrt(ssr / n))


@dataclass(frozen=True)
class HeldSpeeds:
    """Each hold's measured speed and the torque the motor made, and whether it slid steadily."""

    speed_rad_s: NDArray[np.float64]
    torque_nm: NDArray[np.float64]
    steady: NDArray[np.bool_]


def held_speeds(log: RunLog, params: ActuatorParams) -> HeldSpeeds:
    """Each hold's speed (the slope of the inner plate's angle over its settled part) and the
    torque the motor made meanwhile, at the output: n·k_t of the parameter file × the mean
    measured current (a calibration with the unit's measured k_t makes it the unit's). A hold
    whose motor stood still in more than STICK_FRACTION of its samples stuck and slipped: its
    mean torque is below the sliding friction at its speed, and it is not steady."""
    s = log.samples
    levels = [float(x) for x in log.config.get("excitation", {}).get("levels", ())]
    t, angle = s["t_s"].to_numpy(dtype=float), s["inner_angle_rad"].to_numpy(dtype=float)
    current = s["motor_current_a"].to_numpy(dtype=float)
    motor_speed = np.abs(s["motor_velocity_rad_s"].to_numpy(dtype=float))
    n = params.drive.belt_ratio
    speeds, torques, steady = [], [], []
    for hold in settled_holds(s["phase"].to_numpy(), levels):
        if hold.level == 0.0:
            continue
        rows = hold.rows
        speeds.append(float(np.polyfit(t[rows], angle[rows], 1)[0]))
        torques.append(params.drive.plate_torque_per_amp * float(np.mean(current[rows])))
        stuck = np.mean(motor_speed[rows] < STUCK_SPEED_FRACTION * n * abs(hold.level))
        steady.append(bool(stuck <= STICK_FRACTION))
    return HeldSpeeds(np.asarray(speeds), np.asarray(torques), np.asarray(steady, dtype=bool))


def analyse(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    """The drag metrics (measurements.py) of a `drag` run, fitted to the holds that slid steadily.
    Raises DataError as fit_drag does."""
    held = held_speeds(log, params)
    speed = held.speed_rad_s[held.steady]
    fit = fit_drag(speed, held.torque_nm[held.steady], str(log.path))
    stuck = np.abs(held.speed_rad_s[~held.steady])
    return {"coulomb_nm": fit.coulomb_nm, "coulomb_ci95_nm": fit.coulomb_ci95_nm,
            "viscous_nms_per_rad": fit.viscous_nms_per_rad,
            "viscous_ci95_nms_per_rad": fit.viscous_ci95_nms_per_rad,
            "stribeck_nm": fit.stribeck_nm, "stribeck_ci95_nm": fit.stribeck_ci95_nm,
            "stribeck_velocity_rad_s": fit.stribeck_velocity_rad_s,
            "breakaway_nm": fit.breakaway_nm, "breakaway_ci95_nm": fit.breakaway_ci95_nm,
            "drag_offset_nm": fit.offset_nm, "fit_rms_nm": fit.residual_rms_nm,
            "stick_slip_below_rad_s": float(stuck.max()) if stuck.size else 0.0,
            "top_speed_rad_s": float(np.max(np.abs(speed))), "holds": float(speed.size),
            "stick_slip_holds": float(stuck.size)}
