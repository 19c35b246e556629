"""Real-time factor of simulated runs: simulated seconds per wall second.

    python benchmarks/realtime_factor.py [--repeat 3] [--protocols quasi_static ...] [--configs high ...]

`run` is the control loop with the MCAP log written and finished (what a run costs);
`end-to-end` adds reading the log back, the metrics and the plots. Medians of --repeat.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from rrsea_bench.params import load_params
from rrsea_bench.protocol import builtin_protocols, load_protocol
from rrsea_bench.runner import run_protocol


def measure(protocol: str, config: str, repeat: int) -> tuple[float, float, float]:
    loop_rtf, whole_rtf, sim_s = [], [], 0.0
    for i in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            result = run_protocol(load_protocol(protocol), load_params(config), "sim", Path(tmp), seed=i)
            whole = time.perf_counter() - t0
        sim_s = result.sim_s
        loop_rtf.append(result.real_time_factor)
        whole_rtf.append(result.sim_s / whole)
    return sim_s, statistics.median(loop_rtf), statistics.median(whole_rtf)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--protocols", nargs="+", default=builtin_protocols(),
                        help="default: every built-in protocol")
    parser.add_argument("--configs", nargs="+", default=["high", "medium", "low"])
    args = parser.parse_args()
    print(f"{'protocol':<20} {'config':<8} {'sim s':>7} {'run RTF':>9} {'end-to-end RTF':>15}")
    for protocol in args.protocols:
        for config in args.configs:
            sim_s, loop, whole = measure(protocol, config, args.repeat)
            print(f"{protocol:<20} {config:<8} {sim_s:7.1f} {loop:8.1f}x {whole:14.1f}x")


if __name__ == "__main__":
    main()
