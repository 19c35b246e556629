"""The `hw` backend as the registry sees it before importing it: its options, and its class."""

from __future__ import annotations

from pathlib import Path

from rrsea_bench.backend.base import BackendOption, BackendPlugin

OPTIONS = (BackendOption("bench_path", Path, "bench file: the devices and their settings "
                         "(`rrsea-bench twin --write-bench FILE` writes one for the twins)", flag="--bench"),)

HW = BackendPlugin("rrsea_bench.hw.backend:HardwareBackend", OPTIONS,
                   "a real bench, as its bench file describes it")
