"""The motor winding's two-node thermal model: the winding heated by its copper loss, through
R_wc to the case, through R_ca to the ambient.

    C_w·dT_w/dt = R·i² − (T_w − T_c)/R_wc
    C_c·dT_c/dt = (T_w − T_c)/R_wc − (T_c − T_a)/R_ca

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
    winding_capacity_j_per_k: float = field(40.0, range=(0.1, 1e5))
    winding_to_case_k_per_w: float = field(0.8, range=(1e-3, 100.0))
    case_capacity_j_per_k: float = field(400.0, range=(1.0, 1e6))
    case_to_ambient_k_per_w: float = field(1.6, range=(1e-3, 100.0))
    ambient_c: float = field(25.0, range=(-40.0, 80.0), doc="and where the model starts: a cold motor")

    def continuous_current_a(self, winding_limit_c: float) -> float:
        """The current the winding holds for ever at `winding_limit_c` (steady state)."""
        rise = winding_limit_c - self.ambient_c
        loss = rise / (self.winding_to_case_k_per_w + self.case_to_ambient_k_per_w)
        return math.sqrt(max(loss, 0.0) / self.winding_resistance_ohm)


class WindingTemperature:
    """The model integrated sample by sample (forward Euler: steps of a tick against time
    constants of tens of seconds)."""

    def __init__(self, params: ThermalParams) -> None:
        self.p = params
        self.winding_c = self.case_c = params.ambient_c

    def step(self, current_a: float, dt_s: float) -> float:
        """Advance dt_s at this current; the winding's temperature in °C."""
        p = self.p
        into_case = (self.winding_c - self.case_c) / p.winding_to_case_k_per_w
        to_ambient = (self.case_c - p.ambient_c) / p.case_to_ambient_k_per_w
        loss = p.winding_resistance_ohm * current_a * current_a
        self.winding_c += (loss - into_case) * dt_s / p.winding_capacity_j_per_k
        self.case_c += (into_case - to_ambient) * dt_s / p.case_capacity_j_per_k
        return self.winding_c
