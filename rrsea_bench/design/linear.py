"""The cascade torque loop linearised at one stiffness, in discrete time as it runs.

Output locked, so β = θ: J·θ̈ + b·θ̇ + K·θ = n·k_m·i behind a zero-order hold and the
loop's delay of whole ticks; the controller is control/cascade.py's term for term (integrators that
use the previous ticks' sum, the backward-Euler ω_c differentiator). Friction, hysteresis
and saturation are left out: the simulator and the bench have them, this model does not.

Margins are taken at the motor input, where both loops act: L = P·C_v·(D + σ·C_t·K).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from rrsea_bench.analysis.metrics import log_crossing
from rrsea_bench.control.filters import differentiator_coefficients
from rrsea_bench.model.params import ActuatorParams, CascadeGains

F_MIN_HZ = 0.1       # the low end of every grid: there |T| is the loop's DC gain
GRID_POINTS = 2000   # dense enough to find a lightly damped resonance's peak
FRICTION_HZ = 1.0    # friction's reversals put most of their tracking error near the motion's rate


@dataclass(frozen=True)
class LoopFigures:
    """What the linearised loop predicts at one stiffness."""

    stiffness_nm_per_rad: float
    stable: bool
    bandwidth_hz: float         # −3 dB of τ_e / τ_d (NaN: not below −3 dB before Nyquist)
    peak_db: float              # resonant peak of τ_e / τ_d
    gain_margin_db: float       # every gain ×10^(GM/20) before the loop goes unstable; NaN if it is
    phase_margin_deg: float     # lag at the motor input before it does (worst crossover)
    friction_gain: float        # torque error per N·m of friction at the inner plate, at FRICTION_HZ
    overshoot_pct: float        # of τ_e after a step of τ_d


@dataclass(frozen=True)
class Responses:
    """The loop at e^{jωT}: at the motor input L, the outer loop with the inner closed L_t,
    τ_e / τ_d, and τ_e per N·m of disturbance (friction) at the inner plate."""

    loop: NDArray[np.complex128]
    outer: NDArray[np.complex128]
    closed: NDArray[np.complex128]
    friction: NDArray[np.complex128]


class LoopModel:
    """The torque loop of one actuator's drive and controller, at any stiffness K (N·m/rad)."""

    def __init__(self, params: ActuatorParams, gains: CascadeGains | None = None) -> None:
        d = params.drive
        self.gains = gains or params.controller
        self.dt_s = 1.0 / params.controller.loop_rate_hz
        self.delay_ticks = params.drive.loop_delay_ticks
        self.inertia = d.reflected_inertia_kg_m2
        self.damping = params.friction.viscous_nms_per_rad + d.belt_ratio**2 * d.motor_damping_nms_per_rad
        self._diff_pole, self._diff_gain = differentiator_coefficients(self.gains.velocity_filter_hz,
                                                                       self.dt_s)

    def grid_hz(self, points: int = GRID_POINTS) -> NDArray[np.float64]:
        """Log-spaced frequencies up to just below Nyquist."""
        return np.logspace(math.log10(F_MIN_HZ), math.log10(0.499 / self.dt_s), points)

    def _plant(self, k: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """θ per plate torque through the zero-order hold, N(z) / D(z), without the delay."""
        return _held_plant(self.inertia, self.damping, k, self.dt_s)

    def _polys(self, k: float, scale: float
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """1 + L = 0 as A(z) + B(z) = 0 (A the open loop's poles, B its gain), and R(z) with
        τ_e / τ_d = R / (A + B)."""
        g, t, mul = self.gains, self.dt_s, np.convolve
        num, den = self._plant(k)
        zm1, zma = np.array([1.0, -1.0]), np.array([1.0, -self._diff_pole])
        zm1_2 = mul(zm1, zm1)
        delayed_den = np.concatenate([den, np.zeros(self.delay_ticks)])
        velocity_pi = mul(num, np.array([g.kpv, g.kiv * t - g.kpv]))
        torque_pi = scale * np.array([g.kpt, g.kit * t - g.kpt])
        # The velocity PI's integrator cancels against the differentiator's zero at z = 1.
        poles = mul(mul(delayed_den, zm1_2), zma)
        reference = k * mul(velocity_pi, mul(torque_pi, zma))
        return poles, mul(velocity_pi, self._diff_gain * zm1_2) + reference, reference

    def _characteristic(self, k: float, scale: float, loop_gain: float = 1.0
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """A + γ·B, the closed loop's denominator, and R padded to its length."""
        poles, gain, reference = self._polys(k, scale)
        char = poles.copy()
        char[-gain.size:] += loop_gain * gain
        numerator = np.zeros(char.size)
        numerator[-reference.size:] = reference
        return char, numerator

    def poles(self, k: float, scale: float = 1.0, loop_gain: float = 1.0) -> NDArray[np.complex128]:
        """The closed loop's poles in z, with every gain × loop_gain."""
        return np.roots(self._characteristic(k, scale, loop_gain)[0]).astype(complex)

    def stable(self, k: float, scale: float = 1.0, loop_gain: float = 1.0) -> bool:
        """All closed-loop poles inside the unit circle, with every gain × loop_gain."""
        return _stable(self._characteristic(k, scale, loop_gain)[0])

    def responses(self, k: float, f_hz: ArrayLike, scale: float = 1.0) -> Responses:
        """The loop's transfer functions at e^{jωT} for the frequencies f_hz."""
        g, t = self.gains, self.dt_s
        z = np.exp(2j * math.pi * np.asarray(f_hz, dtype=float) * t)
        num, den = self._plant(k)
        plant = np.polyval(num, z) / np.polyval(den, z) * z ** (-self.delay_ticks)
        integrator = t / (z - 1.0)
        velocity = plant * (g.kpv + g.kiv * integrator)
        torque_pi = scale * (g.kpt + g.kit * integrator) * k
        differentiator = self._diff_gain * (z - 1.0) / (z - self._diff_pole)
        loop = velocity * (differentiator + torque_pi)
        return Responses(loop=loop, outer=velocity * torque_pi / (1.0 + velocity * differentiator),
                         closed=velocity * torque_pi / (1.0 + loop), friction=k * plant / (1.0 + loop))

    def figures(self, k: float, scale: float = 1.0) -> LoopFigures:
        f = self.grid_hz()
        r = self.responses(k, np.append(f, FRICTION_HZ), scale)
        loop, closed = r.loop[:-1], r.closed[:-1]
        db = 20.0 * np.log10(np.abs(closed) / np.abs(closed[0]))
        char, numerator = self._characteristic(k, scale)
        stable = _stable(char)
        return LoopFigures(
            stiffness_nm_per_rad=k, stable=stable,
            bandwidth_hz=log_crossing(f, db, -3.0), peak_db=float(np.max(db)),
            gain_margin_db=_gain_margin_db(loop) if stable else math.nan,
            phase_margin_deg=_phase_margin_deg(loop), friction_gain=float(np.abs(r.friction[-1])),
            overshoot_pct=(_step_overshoot_pct(char, numerator, round(1.0 / self.dt_s)) if stable
                           else math.nan))

    def bandwidth_scale(self, k: float, bandwidth_hz: float, lo: float, hi: float) -> float:
        """The least outer-loop scale in [lo, hi] at which τ_e / τ_d stays within 3 dB of its
        DC gain up to bandwidth_hz (hi if none does)."""
        f = np.geomspace(F_MIN_HZ, bandwidth_hz, 200)
        outer = self.responses(k, f, 1.0).outer

        def reaches(scale: NDArray[np.float64]) -> NDArray[np.bool_]:
            closed = np.abs(scale[:, None] * outer / (1.0 + scale[:, None] * outer))
            return np.min(closed / closed[:, :1], axis=1) >= 10.0 ** (-3.0 / 20.0)

        scales = np.geomspace(lo, hi, 48)
        ok = np.flatnonzero(reaches(scales))
        if not ok.size:
            return hi
        if ok[0] == 0:
            return lo
        a, b = scales[ok[0] - 1], scales[ok[0]]  # refine between the last miss and first hit
        for _ in range(12):
            mid = math.sqrt(a * b)
            a, b = (a, mid) if reaches(np.array([mid]))[0] else (mid, b)
        return float(b)


@functools.lru_cache(maxsize=4096)
def _held_plant(j: float, b: float, k: float, dt_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """1/(J·s² + b·s + k) through the zero-order hold. Cached: the tuner asks for the figures of
    hundreds of gains at each of a few stiffnesses, and half its time went into discretising the
    same plant again (the arrays are never written to)."""
    num, den, _ = signal.cont2discrete(([1.0 / j], [1.0, b / j, k / j]), dt_s, method="zoh")
    plant = np.trim_zeros(np.ravel(num), "f").copy(), np.array(den, dtype=float)
    for a in plant:
        a.flags.writeable = False
    return plant


def _stable(char: NDArray[np.float64]) -> bool:
    return bool(np.max(np.abs(np.roots(char))) < 1.0 - 1e-9)


def _step_overshoot_pct(char: NDArray[np.float64], numerator: NDArray[np.float64], ticks: int) -> float:
    """Overshoot of τ_e after a step of τ_d, in % of the step (the loop being stable)."""
    y = signal.lfilter(numerator, char, np.ones(ticks))
    return float(max(0.0, np.max(y) / y[-1] - 1.0) * 100.0)


def _gain_margin_db(loop: NDArray[np.complex128]) -> float:
    """How far every gain may grow, the loop being stable as it is: a pole reaches the unit
    circle only where L is real and negative, at gain 1/|L| (so the nearest such place > 1).
    Each crossing is placed between its grid points, on the phase, with log |L| interpolated
    there; none: no limit (inf)."""
    log_mag, phase = np.log(np.abs(loop)), np.unwrap(np.angle(loop))
    lo, hi = np.minimum(phase[:-1], phase[1:]), np.maximum(phase[:-1], phase[1:])
    odd_pi = (2.0 * np.ceil((lo / math.pi - 1.0) / 2.0) + 1.0) * math.pi  # the first (2n+1)π ≥ lo
    i = np.flatnonzero((odd_pi <= hi) & (hi > lo))
    frac = (odd_pi[i] - phase[i]) / (phase[i + 1] - phase[i])
    magnitude = np.exp(log_mag[i] + frac * (log_mag[i + 1] - log_mag[i]))
    gains = 1.0 / magnitude[magnitude < 1.0]
    return 20.0 * math.log10(float(np.min(gains))) if gains.size else math.inf


def _phase_margin_deg(loop: NDArray[np.complex128]) -> float:
    """The least phase left at any crossing of |L| = 1 (a resonance can cross several times),
    each placed between its grid points on log |L|; no crossing: 180°."""
    log_mag, phase = np.log(np.abs(loop)), np.unwrap(np.angle(loop))
    i = np.flatnonzero(np.diff(np.sign(log_mag)) != 0)
    lag = phase[i] + log_mag[i] / (log_mag[i] - log_mag[i + 1]) * (phase[i + 1] - phase[i])
    wrapped = np.remainder(lag + math.pi, 2.0 * math.pi) - math.pi  # to (-180°, 180°]
    return float(np.min(180.0 - np.abs(np.degrees(wrapped)))) if i.size else 180.0
