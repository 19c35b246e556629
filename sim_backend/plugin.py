"""The `sim` backend as the registry sees it before importing it: its options, and its class."""

from __future__ import annotations

from rrsea_bench.backend.base import BackendOption, BackendPlugin

OPTIONS = (BackendOption("seed", int, "simulator seed: the sensors' noise", default=0, minimum=0),)

SIM = BackendPlugin("sim_backend.backend:SimBackend", OPTIONS,
                    "the simulated bench: plant, fixtures and sensors on simulated time")
