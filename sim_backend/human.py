"""The simulated person at the handle: voluntary motion that varies cycle to cycle,
physiological tremor, and the handle's compliance in series with the arm.

Published values the defaults and the paper profile draw on:
- arm impedance: elbow stiffness 10-50 N·m/rad and damping 0.2-2 N·m·s/rad during slow cyclic
  movement (Bennett, Hollerbach, Xu & Hunter 1992, Exp. Brain Res. 88); a relaxed wrist 1-5 N·m/rad;
- physiological tremor: 8-12 Hz, hand displacement of tens of µm to ~0.5 mm, i.e. 0.005-0.3 °
  at a handle 8 cm out (Elble & Koller 1990, "Tremor"; Elble 1996);
- voluntary rhythmic motion: cycle-to-cycle amplitude and period spread of 3-10 % (σ)
  in self-paced movement (e.g. Wing & Kristofferson 1973 on timing variability);
- handle compliance: a hand's grip soft tissue and a handle on a bracket, 10²-10⁴ N·m/rad.
"""

from __future__ import annotations

import math
import random


class Tremor:
    """Narrow-band noise: white noise through a resonator at frequency_hz (damping ratio 0.1:
    half its power within ±1 Hz, most within 8-12 Hz at 10 Hz), scaled so that its RMS is rms_rad."""

    ZETA = 0.1

    def __init__(self, rms_rad: float, frequency_hz: float, rng: random.Random) -> None:
        self.omega = 2.0 * math.pi * frequency_hz
        # The resonator's stationary variance is S/(4·ζ·ω³) for a white-noise intensity S.
        self.intensity = rms_rad * rms_rad * 4.0 * self.ZETA * self.omega**3
        self.rng = rng
        self.x = 0.0
        self.v = 0.0

    def step(self, dt_s: float) -> tuple[float, float]:
        """Advance dt_s: the tremor's angle and rate (semi-implicit Euler)."""
        w = self.rng.gauss(0.0, math.sqrt(self.intensity / dt_s))
        self.v += (w - 2.0 * self.ZETA * self.omega * self.v - self.omega**2 * self.x) * dt_s
        self.x += self.v * dt_s
        return self.x, self.v


def envelope(t_s: float, fade_s: float, still_from_s: float = math.inf) -> tuple[float, float]:
    """The motion's amplitude factor and its rate: up from 0 over fade_s, and, where the person
    stops (still_from_s), down to 0 over the fade_s before it, then held still."""
    up, up_dot = (t_s / fade_s, 1.0 / fade_s) if t_s < fade_s else (1.0, 0.0)
    to_still = still_from_s - t_s
    if to_still >= fade_s:
        return up, up_dot
    if to_still <= 0.0:
        return 0.0, 0.0
    down = to_still / fade_s
    return up * down, up_dot * down - up / fade_s


class VoluntaryMotion:
    """A sine whose amplitude and period each cycle draws anew (σ = variability, a fraction),
    faded in over fade_in_s (and out before still_from_s, see envelope), plus tremor; advanced
    step by step."""

    def __init__(self, amplitude_rad: float, frequency_hz: float, fade_in_s: float, variability: float,
                 tremor_rms_rad: float, tremor_hz: float, seed: int, still_from_s: float = math.inf) -> None:
        self.rng = random.Random(seed)
        self.amplitude_rad, self.fade_in_s, self.still_from_s = amplitude_rad, fade_in_s, still_from_s
        self.omega = 2.0 * math.pi * frequency_hz
        self.variability = variability
        self.tremor = Tremor(tremor_rms_rad, tremor_hz, self.rng) if tremor_rms_rad > 0.0 else None
        self.phase = 0.0
        self._draw()

    def _draw(self) -> None:
        def spread() -> float:
            return min(1.5, max(0.5, 1.0 + self.variability * self.rng.gauss(0.0, 1.0)))
        self.cycle_amplitude = self.amplitude_rad * spread() if self.variability else self.amplitude_rad
        self.cycle_omega = self.omega * spread() if self.variability else self.omega

    def step(self, t_s: float, dt_s: float) -> tuple[float, float]:
        """The intended angle and rate at t_s, then advance the phase by dt_s."""
        ramp, ramp_dot = envelope(t_s, self.fade_in_s, self.still_from_s)
        s, c = math.sin(self.phase), math.cos(self.phase)
        a = self.cycle_amplitude
        x, x_dot = a * ramp * s, a * (ramp_dot * s + ramp * self.cycle_omega * c)
        self.phase += self.cycle_omega * dt_s
        if self.phase >= 2.0 * math.pi:  # a new cycle starts where sin = 0: the angle stays continuous
            self.phase -= 2.0 * math.pi
            self._draw()
        if self.tremor is not None:
            tx, tv = self.tremor.step(dt_s)
            x, x_dot = x + tx, x_dot + tv
        return x, x_dot


class Multisine:
    """The person's intended motion as a sum of sines at `tones_hz`, Schroeder's phases (a low
    crest factor), each tone of the same speed amplitude: the lowest tone's angle amplitude is
    amplitude_rad; faded in over fade_in_s (and out before still_from_s, see envelope). A bench's
    second drive moving the handle, or a person told to: the output impedance's excitation."""

    def __init__(self, amplitude_rad: float, tones_hz: list[float], fade_in_s: float,
                 still_from_s: float = math.inf) -> None:
        n = len(tones_hz)
        self.omega = [2.0 * math.pi * f for f in tones_hz]
        self.amplitude = [amplitude_rad * tones_hz[0] / f for f in tones_hz]
        self.phase = [-math.pi * k * (k - 1) / n for k in range(1, n + 1)]
        self.fade_in_s, self.still_from_s = fade_in_s, still_from_s

    def step(self, t_s: float, dt_s: float) -> tuple[float, float]:
        """The intended angle and rate at t_s."""
        ramp, ramp_dot = envelope(t_s, self.fade_in_s, self.still_from_s)
        x = x_dot = 0.0
        for w, a, p in zip(self.omega, self.amplitude, self.phase, strict=True):
            x += a * math.sin(w * t_s + p)
            x_dot += a * w * math.cos(w * t_s + p)
        return ramp * x, ramp_dot * x + ramp * x_dot


class SeriesHandle:
    """The handle's compliance k_h in series with the arm (k_arm, b_arm): the massless point
    where they meet moves so that both carry the same torque (implicit Euler, stable at any dt)."""

    def __init__(self, stiffness_nm_per_rad: float, arm_stiffness: float, arm_damping: float) -> None:
        self.k_h, self.k_arm, self.b_arm = stiffness_nm_per_rad, arm_stiffness, arm_damping
        self.y = 0.0  # the hand's side of the compliance, rad

    def torque_nm(self, dt_s: float, q_rad: float, x_rad: float, x_dot: float) -> float:
        """The torque the hand applies to the handle after dt_s."""
        k_h, k_arm, b = self.k_h, self.k_arm, self.b_arm
        if b > 0.0:
            self.y = ((self.y + dt_s * x_dot + dt_s * (k_h * q_rad + k_arm * x_rad) / b)
                      / (1.0 + dt_s * (k_h + k_arm) / b))
        else:
            self.y = (k_h * q_rad + k_arm * x_rad) / (k_h + k_arm)
        return k_h * (self.y - q_rad)
