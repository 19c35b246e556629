"""What the feed-forward of `run --compensation` cancels (control/compensation.py): the friction
and the cogging the datasheet measured, as `plan datasheet` writes them into [compensation]."""

from __future__ import annotations

from dataclasses import dataclass

from rrsea_bench.config import field


@dataclass(frozen=True, kw_only=True)
class CompensationParams:
    """What the feed-forward cancels, as the datasheet measured it (all 0: nothing)."""

    enabled: bool = field(False, doc="`run --compensation` turns it on")
    coulomb_nm: float = field(0.0, range=(0.0, 10.0), doc="at the inner plate")
    viscous_nms_per_rad: float = field(0.0, range=(0.0, 10.0))
    stribeck_nm: float = field(0.0, range=(0.0, 10.0))
    stribeck_velocity_rad_s: float = field(0.1, range=(1e-3, 100.0))
    cogging_nm: float = field(0.0, range=(0.0, 10.0), doc="at the motor's output")
    cogging_cycles_per_rev: float = field(0.0, range=(0.0, 1e5))
    cogging_phase_rad: float = field(0.0, range=(-10.0, 10.0))
    sign_width_rad_s: float = field(0.05, range=(1e-4, 10.0), doc="v_ε: below it the friction fades in")
    # Coulomb and Stribeck feed-forward switch with the sign of a speed the loop reads a tick or two
    # late: at each reversal it pushes the wrong way for that long, and the torque loop's own
    # integrators already take up a steady friction. On the paper profile it raised the transparent
    # RMS torque by 20 % at full measure (benchmarks/compensation_gain.py): off unless chosen.
    coulomb_fraction: float = field(0.0, range=(0.0, 1.0),
                                    doc="how much of the Coulomb and Stribeck friction is fed forward")

    @property
    def measured(self) -> bool:
        return bool(self.coulomb_nm or self.viscous_nms_per_rad or self.stribeck_nm or self.cogging_nm)
