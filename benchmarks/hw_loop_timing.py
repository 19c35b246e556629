"""The real-time loop at 1 kHz against the device twins: how well it holds its rate.

    python benchmarks/hw_loop_timing.py [--seconds 60] [--motor innfos|mit] [--transport slcan|virtual]
        [--without-shim]   # python-can's own slcan read, one byte a system call: the "before"

slcan: the twins run in another process (`rrsea-bench twin`), reached over a pseudo-terminal,
as real devices would be reached over a USB adapter. virtual: the twins run in this process.
The loop runs a torque sine on the hardware backend, recording to MCAP as any run does; the
figures are computed from the recorded per-tick lateness and work time.
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rrsea_bench.analysis import run_timing
from rrsea_bench.errors import RunAborted
from rrsea_bench.hw import slcan
from rrsea_bench.params import ActuatorParams, load_params
from rrsea_bench.protocol import Protocol, load_protocol
from rrsea_bench.runlog import load_run
from rrsea_bench.runner import run_protocol

PROTOCOL = """
name = "hw_timing"
fixture = "locked"
mode = "torque"
settle_s = 0.5
analysis = "tracking"
[excitation]
kind = "sine"
amplitude = 4.0
frequency_hz = 0.5
cycles = {cycles}
"""


def timed_run(protocol: Protocol, params: ActuatorParams, out: Path,
              bench: Path) -> tuple[dict[str, float], str]:
    """Loop timing from the run's log, and how the run ended (an abort still leaves the log)."""
    with contextlib.suppress(RunAborted):
        run_protocol(protocol, params, "hw", out, bench_path=bench)
    log = load_run(out / "run.mcap")
    return {**run_timing(log, params), "ticks": len(log.samples)}, log.end_reason or "?"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--motor", choices=("innfos", "mit"), default="innfos")
    parser.add_argument("--transport", choices=("slcan", "virtual"), default="slcan")
    parser.add_argument("--out", type=Path, help="keep the run folder here")
    parser.add_argument("--without-shim", action="store_true",
                        help="read slcan with python-can's own code (rrsea_bench/hw/slcan.py says why not)")
    args = parser.parse_args()
    if args.without_shim:
        slcan.shim_needed = lambda version="": False  # type: ignore[assignment]
    params = load_params("high")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        protocol_file = folder / "hw_timing.toml"
        protocol_file.write_text(PROTOCOL.format(cycles=max(3, round(args.seconds * 0.5))))
        protocol = load_protocol(protocol_file)
        bench = folder / "bench.toml"
        if args.transport == "slcan":
            cli = str(Path(sys.executable).with_name("rrsea-bench"))
            twin = subprocess.Popen([cli, "twin", "--motor", args.motor, "--write-bench", str(bench)],
                                    stdout=subprocess.DEVNULL)
            while not bench.exists():
                if twin.poll() is not None:
                    sys.exit("the twin did not start")
                time.sleep(0.05)
            try:
                t, ended = timed_run(protocol, params, args.out or folder / "run", bench)
            finally:
                twin.terminate()
                twin.wait()
        else:
            from sim_backend.twin import Twin

            with Twin(params, motor=args.motor) as twin:
                twin.write_bench(bench)
                t, ended = timed_run(protocol, params, args.out or folder / "run", bench)
    ticks = int(t["ticks"])
    shim = "python-can's slcan read" if args.without_shim else "slcan read shim"
    print(f"{args.motor} over {args.transport} ({shim}), {ticks} ticks at "
          f"{params.controller.loop_rate_hz:.0f} Hz ({ended})")
    print(f"  tick lateness  median {t['lateness_median_us']:7.1f} µs   p99 {t['lateness_p99_us']:7.1f} µs"
          f"   max {t['lateness_max_us']:8.1f} µs")
    print(f"  tick work      median {t['busy_median_us']:7.1f} µs   p99 {t['busy_p99_us']:7.1f} µs")
    print(f"  overruns {t['overruns']} of {ticks} ticks, {t['skipped_ticks']} ticks skipped; "
          f"{t['dropped_samples']} samples dropped")


if __name__ == "__main__":
    main()
