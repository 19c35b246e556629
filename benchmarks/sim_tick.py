"""The simulated bench's tick without the recorder, and its stages, in µs (best of --repeat).

    python benchmarks/sim_tick.py [--ticks 20000] [--repeat 5] [--config high]

A tick is what the loop asks of the backend and the controller: advance the plant one tick
(its substeps), read (with the safety supervision), the deflection-mode command, write. The
stages are timed alone on a held state; "loop, no recorder" is quasi_static's whole ControlLoop
with a list for a recorder (the loop's own bookkeeping and the row it hands over included).
Thread CPU time, so a busy machine inflates it less.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

from rrsea_bench.control.cascade import Commander, make_controller
from rrsea_bench.control.loop import ControlLoop
from rrsea_bench.model.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import backend_options, reference_signal
from rrsea_bench.types import DriveMode, SetpointMode
from sim_backend.backend import SimBackend

DEFLECTION = int(SetpointMode.DEFLECTION)  # as quasi_static commands it: the drive's position loop
POSITION = int(DriveMode.POSITION)


def setup(config: str) -> tuple[SimBackend, Commander]:
    params, protocol = load_params(config), load_protocol("quasi_static")
    backend = SimBackend(backend_options(protocol, params))
    backend.configure()
    backend.activate()
    return backend, Commander(make_controller(params), params.drive.belt_ratio)


def per_call_us(action: Callable[[int], object], n: int) -> float:
    t0 = time.thread_time()
    for k in range(n):
        action(k)
    return (time.thread_time() - t0) / n * 1e6


class ListRecorder:
    """Keeps the rows: what the loop hands over, without a writer."""

    def __init__(self) -> None:
        self.rows: list[tuple[object, ...]] = []

    def state(self, row: tuple[object, ...]) -> None:
        self.rows.append(row)

    def event(self, t_s: float, kind: str, **data: object) -> None:
        pass


def whole_loop_us(config: str) -> float:
    """µs a tick of quasi_static's loop, the recorder a list."""
    params, protocol = load_params(config), load_protocol("quasi_static")
    backend, commander = setup(config)
    recorder = ListRecorder()
    loop = ControlLoop(backend, backend.clock(), commander, reference_signal(protocol, params), protocol.mode,
                       recorder, 1.0 / params.controller.loop_rate_hz)  # type: ignore[arg-type]
    t0 = time.thread_time()
    loop.run()
    return (time.thread_time() - t0) / len(recorder.rows) * 1e6


def one_round(config: str, ticks: int) -> dict[str, float]:
    """µs a call of each stage, on a fresh bench."""
    backend, commander = setup(config)
    clock, dt = backend.clock(), backend.tick_s

    def tick(k: int) -> None:
        clock.sleep_until(k * dt)
        state = backend.read()
        backend.write(commander.command(DEFLECTION, 0.001 * (k % 100), state))

    stages = {"loop, no recorder": whole_loop_us(config), "tick": per_call_us(tick, ticks)}
    state = backend.read()
    return stages | {
        "read (with supervision)": per_call_us(lambda k: backend.read(), ticks),
        "supervision": per_call_us(lambda k: backend._supervise(state), ticks),
        "command": per_call_us(lambda k: commander.command(DEFLECTION, 0.001, state), ticks),
        "write": per_call_us(lambda k: backend._write(commander.command(DEFLECTION, 0.001, state)), ticks),
        "plant, one tick": per_call_us(lambda k: backend.plant.run(
            backend.sim.substeps, backend.dt_s, POSITION, 0.0, 0.0, 0.01), ticks),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--config", default="high")
    args = parser.parse_args()
    best: dict[str, float] = {}
    for _ in range(args.repeat):
        for name, us in one_round(args.config, args.ticks).items():
            best[name] = min(best.get(name, us), us)
    for name, us in best.items():
        print(f"  {name:28s} {us:6.2f} µs")


if __name__ == "__main__":
    main()
