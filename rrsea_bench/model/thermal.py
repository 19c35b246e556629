"""The motor winding's two-node thermal model: the winding heated by its copper loss, through
R_wc to the case, through R_ca to the ambient.

    C_w·dT_w/dt = R·i² − (T_w − T_c)/R_wc
    C_c·dT_c/dt = (T_w − T_c)/R_wc − (T_c − T_a)/R_ca

Integrated exactly over each step for the current held through it (WindingTemperature).
The defaults are those of an 80 mm QDD class motor (assumed, not measured: the INNFOS and MIT
datasheets give no thermal figures): they put the continuous current at a 120 °C winding at
14 A, about the QDD-NU80-6's rated 6.6 N·m, and heat the winding from cold to that limit at
30 A in about half a minute. The safety supervisor runs the model on the measured current
(backend/safety.py), on every backend: a run that would overheat the winding stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rrsea_bench.config import field


@dataclass(frozen=True, kw_only=True)
class ThermalParams:
    """The winding's thermal model (see the module's docstring)."""

    winding_resistance_ohm: float = field(0.2, range=(1e-3, 100.0),
                                          doc="copper loss R·i² at the drive's current i")
    winding_capacity_j_per_k: float = field(40.0, range=(0.01, 1e5))
    winding_to_case_k_per_w: float = field(0.8, range=(1e-3, 100.0))
    case_capacity_j_per_k: float = field(400.0, range=(0.01, 1e6))
    case_to_ambient_k_per_w: float = field(1.6, range=(1e-3, 100.0))
    ambient_c: float = field(25.0, range=(-40.0, 80.0), doc="and where the model starts: a cold motor")

    def continuous_current_a(self, winding_limit_c: float) -> float:
        """The current the winding holds for ever at `winding_limit_c` (steady state)."""
        rise = winding_limit_c - self.ambient_c
        loss = rise / (self.winding_to_case_k_per_w + self.case_to_ambient_k_per_w)
        return math.sqrt(max(loss, 0.0) / self.winding_resistance_ohm)


def time_constants_s(r_wc: float, r_ca: float, c_w: float, c_c: float) -> tuple[float, float]:
    """The network's two time constants, fast then slow (−1 over the eigenvalues of its matrix)."""
    rates = _rates(network_matrix(r_wc, r_ca, c_w, c_c))
    return -1.0 / rates[0], -1.0 / rates[1]


def network_matrix(r_wc: float, r_ca: float, c_w: float, c_c: float) -> tuple[float, float, float, float]:
    """d/dt (T_w − T_a, T_c − T_a) = A·(…) + (loss/C_w, 0): A row by row."""
    return -1.0 / (c_w * r_wc), 1.0 / (c_w * r_wc), 1.0 / (c_c * r_wc), -(1.0 / r_wc + 1.0 / r_ca) / c_c


def _rates(a: tuple[float, float, float, float]) -> tuple[float, float]:
    """A's eigenvalues, the fast (most negative) first: real and distinct for an RC network
    (the discriminant is ((a11 − a22)/2)² + a12·a21 > 0)."""
    half_trace, det = (a[0] + a[3]) / 2.0, a[0] * a[3] - a[1] * a[2]
    root = math.sqrt(half_trace * half_trace - det)
    return half_trace - root, half_trace + root


class WindingTemperature:
    """The model integrated sample by sample, exactly for a current held over each step (the
    step's matrix exponential, made once for each step length): no error however short the time
    constants against the step."""

    def __init__(self, params: ThermalParams) -> None:
        self.p = params
        self.winding_c = self.case_c = params.ambient_c
        # By length: the simulator's plant steps one or two lengths, alternating where a command
        # takes effect within a tick; a real-time watchdog's measured ticks all differ, so the
        # table is kept to a few (a matrix exponential a tick there, as before).
        self._steps: dict[float, tuple[float, ...]] = {}

    def step(self, current_a: float, dt_s: float) -> float:
        """Advance dt_s at this current; the winding's temperature in °C."""
        step = self._steps.get(dt_s)
        if step is None:
            if len(self._steps) >= 4:
                self._steps.clear()
            step = self._steps[dt_s] = self._discretised(dt_s)
        p00, p01, p10, p11, g0, g1 = step
        ambient = self.p.ambient_c
        loss = self.p.winding_resistance_ohm * current_a * current_a
        w, c = self.winding_c - ambient, self.case_c - ambient
        self.winding_c = ambient + p00 * w + p01 * c + g0 * loss
        self.case_c = ambient + p10 * w + p11 * c + g1 * loss
        return self.winding_c

    def _discretised(self, dt_s: float) -> tuple[float, ...]:
        """Φ = exp(A·dt) (Sylvester's formula for two distinct eigenvalues) and Γ = A⁻¹(Φ − I)·B."""
        p = self.p
        a = network_matrix(p.winding_to_case_k_per_w, p.case_to_ambient_k_per_w, p.winding_capacity_j_per_k,
                    p.case_capacity_j_per_k)
        l1, l2 = _rates(a)
        e1, e2 = math.exp(l1 * dt_s), math.exp(l2 * dt_s)
        # Φ = (e1·(A − λ2·I) − e2·(A − λ1·I)) / (λ1 − λ2)
        k = 1.0 / (l1 - l2)
        p00 = k * (e1 * (a[0] - l2) - e2 * (a[0] - l1))
        p01 = k * (e1 - e2) * a[1]
        p10 = k * (e1 - e2) * a[2]
        p11 = k * (e1 * (a[3] - l2) - e2 * (a[3] - l1))
        v0, v1 = (p00 - 1.0) / p.winding_capacity_j_per_k, p10 / p.winding_capacity_j_per_k
        det = a[0] * a[3] - a[1] * a[2]
        return p00, p01, p10, p11, (a[3] * v0 - a[1] * v1) / det, (-a[2] * v0 + a[0] * v1) / det
