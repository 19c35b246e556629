"""From a recorded run to its metrics and PASS/FAIL outcome, using only what the log holds."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rrsea_bench.config import from_table
from rrsea_bench.errors import DataError
from rrsea_bench.metrics import Limit, quasi_static
from rrsea_bench.model import SpringModel
from rrsea_bench.params import ActuatorParams
from rrsea_bench.runlog import RunLog

Analyzer = Callable[[RunLog, ActuatorParams], dict[str, float]]


def _quasi_static(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    s = log.samples[log.samples.phase >= 1]
    return quasi_static(s.deflection_rad.to_numpy(), s.tau_sensor_nm.to_numpy(),
                        SpringModel.from_params(params.spring))


ANALYSES: dict[str, Analyzer] = {"quasi_static": _quasi_static}


@dataclass
class Analysis:
    """A run's metrics, each limit's verdict, and the outcome."""

    protocol: str
    analysis: str
    metrics: dict[str, float]
    checks: dict[str, dict[str, Any]] = field(default_factory=dict)
    end_reason: str | None = None

    @property
    def outcome(self) -> str:
        if self.end_reason != "completed":
            return "ABORTED"
        return "PASS" if all(c["pass"] for c in self.checks.values()) else "FAIL"

    def to_dict(self) -> dict[str, Any]:
        return {"protocol": self.protocol, "analysis": self.analysis, "outcome": self.outcome,
                "end_reason": self.end_reason, "metrics": self.metrics, "checks": self.checks}


def params_from_log(log: RunLog) -> ActuatorParams:
    if "params" not in log.config:
        raise DataError(f"{log.path}: no actuator parameters on /sea/config")
    return from_table(ActuatorParams, log.config["params"], f"{log.path} /sea/config", "params")


def analyze(log: RunLog) -> Analysis:
    """Metrics of a run, recomputed from its samples and the configuration it recorded."""
    protocol = log.config.get("protocol", {})
    name = protocol.get("analysis")
    if name not in ANALYSES:
        raise DataError(f"{log.path}: no analysis named {name!r} (known: {', '.join(ANALYSES)})")
    params = params_from_log(log)
    metrics = ANALYSES[name](log, params)
    checks = {}
    for metric, band in protocol.get("limits", {}).items():
        limit = from_table(Limit, band, f"{log.path} /sea/config", f"limits.{metric}")
        value = metrics.get(metric, math.nan)
        checks[metric] = {"value": value, "min": limit.min, "max": limit.max,
                          "pass": limit.passes(value)}
    return Analysis(protocol.get("name", "?"), name, metrics, checks, log.end_reason)
