"""Runs of the hardware backend against the device twins, in this process, and how a test judges
them: used by the hw tests and the oracles of the limits (tests/backend/test_oracles.py)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from rrsea_bench.analysis.analyses import run_timing
from rrsea_bench.analysis.metrics import TimingLimits
from rrsea_bench.backend.base import create_backend
from rrsea_bench.devices import innfos
from rrsea_bench.errors import BenchError, RunAborted
from rrsea_bench.hw.backend import HardwareBackend
from rrsea_bench.hw.bench import Bench
from rrsea_bench.log.reader import RunLog, load_run
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.result import RunResult
from rrsea_bench.runner import backend_options, run_protocol
from sim_backend.devices import Faults
from sim_backend.twin import Twin

DATA = Path(__file__).resolve().parents[1] / "data"
HW_SHORT = DATA / "hw_short.toml"
PEER_QUASI_STATIC = DATA / "peer_quasi_static.toml"   # a 4 s sweep: quasi-static metrics quickly
PARAMS = load_params("high")


@dataclasses.dataclass
class TwinRun:
    twin: Twin
    backend: HardwareBackend
    result: RunResult | None
    error: BenchError | None
    mcap: Path


# Tests about the devices and the metrics judge them, not how the shared test machine kept time:
# the timing verdict has tests of its own (test_timing_decides_the_verdict).
LENIENT_TIMING = TimingLimits(max_overrun_fraction=1.0, max_skipped_fraction=1.0, max_lateness_p99_us=1e7,
                              max_gap_ms=1e5)


def run_on_twin(tmp_path: Path, *, motor: str = "innfos", protocol: Path | str = HW_SHORT,
                faults: Faults | None = None, twin_options: dict[str, Any] | None = None,
                **bench_changes: Any) -> TwinRun:
    proto = load_protocol(protocol)
    out = tmp_path / "run"
    bench_changes.setdefault("timing", LENIENT_TIMING)
    with Twin(PARAMS, motor=motor, fixture=proto.spec.fixture, faults=faults, **(twin_options or {})) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench, **bench_changes)
        backend = create_backend("hw", backend_options(proto, PARAMS, bench_path=bench))
        assert isinstance(backend, HardwareBackend)
        try:
            return TwinRun(twin, backend, run_protocol(proto, PARAMS, backend, out), None, out / "run.mcap")
        except BenchError as e:
            return TwinRun(twin, backend, None, e, out / "run.mcap")


def assert_every_tick_recorded(log: RunLog) -> None:
    """Every tick run is in the log: the only gaps are ticks the loop skipped after an overrun."""
    ticks = log.samples["tick"].to_numpy()
    skipped = {int(e["first_skipped_tick"]) + i for e in log.events if e.get("kind") == "overrun"
               for i in range(int(e["skipped"]))}
    assert set(range(int(ticks[-1]) + 1)) - set(ticks.tolist()) <= skipped
    assert (ticks[1:] > ticks[:-1]).all()


def current_setpoints(received: list[bytes], current_max_a: float = 33.0) -> list[float]:
    return [innfos.decode_setpoint(f)[1] * current_max_a for f in received if f[0] == innfos.Cmd.SET_CURRENT]


def held_off(mcap: Path) -> str:
    """Why a real-time run measured the machine rather than the actuator, '' if it did not:
    the default timing bounds of a bench file, judged on the run's own log."""
    timing = run_timing(load_run(mcap), PARAMS)
    if not timing:  # not one tick recorded
        return ""
    failed = [f"{name} = {timing[name.removeprefix('timing.')]:.3g}"
              for name, band in TimingLimits().bands().items()
              if not band.passes(timing[name.removeprefix("timing.")])]
    return ", ".join(failed)


@dataclasses.dataclass
class Attempt:
    """One real-time run of a protocol on a twin: its result, or the abort that ended it."""
    result: RunResult | None
    aborted: RunAborted | None
    mcap: Path

    @property
    def metrics(self) -> dict[str, float]:
        assert self.result is not None, f"the run aborted: {self.aborted}"
        return self.result.metrics

    def within(self, metric: str, interval: str, truth: float, times: float = 2.0) -> bool:
        """The run finished and `metric` is within `times` its 95 % half-interval of `truth`."""
        return self.result is not None and abs(self.metrics[metric] - truth) <= times * self.metrics[interval]


def run_until_judged(tmp_path: Path, protocol: Path, motor: str, unit: ActuatorParams, *,
                     judged: Callable[[Attempt], bool], nominal: ActuatorParams | None = None,
                     plots: bool = True, tries: int = 3, twin_options: dict[str, Any] | None = None,
                     **bench_changes: Any) -> Attempt:
    """Run `protocol` over the hardware path on a twin of `unit` (the bench on `nominal`, the file
    the lab has: `unit` by default) until a run is `judged` good or was not held off.

    A real-time run is one draw from a loaded machine: one that held the loop off may cut a hold
    short, or leave the twin's motor behind so that a watchdog rightly aborts it. Such a run is
    tried again, up to `tries`; a run that fails and was *not* held off is returned for the test
    to fail on. Skips the test when the machine held every try off."""
    proto = load_protocol(protocol)
    bench_changes.setdefault("timing", LENIENT_TIMING)
    for n in range(tries):
        out = tmp_path / f"run{n}"
        # The twin's fixture is the protocol's, with its options: the person moving the handle.
        options = {"fixture_options": dict(proto.spec.fixture_options), **(twin_options or {})}
        with Twin(unit, motor=motor, fixture=proto.spec.fixture, **options) as twin:
            bench = tmp_path / f"bench{n}.toml"
            twin.write_bench(bench, **bench_changes)
            params = nominal or unit
            backend = create_backend("hw", backend_options(proto, params, bench_path=bench))
            try:
                result = run_protocol(proto, params, backend, out, plots=plots)
                attempt = Attempt(result, None, out / "run.mcap")
            except RunAborted as e:
                attempt = Attempt(None, e, out / "run.mcap")
        if judged(attempt) or not held_off(attempt.mcap):
            return attempt
    pytest.skip(f"the machine held the loop off in {tries} tries")


def lenient(bench: Bench) -> Bench:
    """These tests judge framing and metrics, not how the shared 2-core machine kept time:
    every timing bound and device watchdog at the loosest its field allows (the watchdogs and
    the timing verdict have tests of their own)."""
    timing = type(bench.timing)(**{f.name: f.metadata["range"][1] for f in dataclasses.fields(bench.timing)})
    motor = dataclasses.replace(bench.motor, timeout_ms=1000.0)
    encoders = dataclasses.replace(
        bench.encoders, inner=dataclasses.replace(bench.encoders.inner, timeout_ms=1000.0),
        outer=dataclasses.replace(bench.encoders.outer, timeout_ms=1000.0))
    sensor = bench.torque_sensor and dataclasses.replace(bench.torque_sensor, timeout_ms=1000.0)
    return dataclasses.replace(bench, timing=timing, motor=motor, encoders=encoders, torque_sensor=sensor)
