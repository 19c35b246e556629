"""What a protocol's reference means: the protocol states it, the controller acts on it.

A module of its own, without numpy, so that reading a protocol file (`rrsea-bench protocols`, a
bad protocol named on the command line) does not import the controller.
"""

from __future__ import annotations

import enum


class SetpointMode(enum.IntEnum):
    """What a protocol's reference means."""

    OFF = 0         # drive disabled
    TORQUE = 1      # τ_d in N·m, through the cascade PI
    DEFLECTION = 2  # β_d in rad, through the driver's position loop
    CURRENT = 3     # motor current in A, open loop
