"""Sweep throughput: points per minute with 1 and 2 workers, and the engine's overhead per point.

    python benchmarks/sweep_throughput.py [--points 8] [--protocol quasi_static] [--dask]
        [--example]   # also: the issue's 24-run sweep locally and on a 2-worker Dask cluster, compared
        [--suite]     # also: `run all`'s 42 runs through sweep.run_jobs with 1 and 2 workers

A point is one ordinary simulated run (run_protocol: loop, MCAP log, analysis, plots), so the
figures are those of `rrsea-bench sweep`. Overhead per point = the sweep's wall time beyond its
runs' own (Σ run wall / workers), per point, after the workers are up; its start-up is shown apart.
The machine may be shared: quote the ratios, not the absolute times.
"""

from __future__ import annotations

import argparse
import logging
import math
import statistics
import tempfile
import time
from pathlib import Path

import pandas as pd

from rrsea_bench.sweep import engine as sw

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"


def sweep_file(folder: Path, points: int, protocol: str) -> Path:
    offsets = [round(20.0 * i / max(points - 1, 1), 3) for i in range(points)]
    path = folder / "bench_sweep.toml"
    path.write_text(f'name = "throughput"\nprotocols = ["{protocol}"]\nconfig = "high"\n'
                    f'[grid]\n"spring.offset_deg" = {offsets}\n')
    return path


def measure(engine: sw.Engine, path: Path, out: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    stamps: list[float] = []
    spec = sw.open_sweep(out, path, resume=False)
    result = sw.run_sweep(spec, out, engine, keep="none",
                          progress=lambda d, n, row: stamps.append(time.perf_counter()))
    total = time.perf_counter() - t0
    walls = [r["wall_s"] for r in result.rows]
    n, w = len(walls), engine.workers
    first_start = stamps[0] - walls[0] - t0  # workers up, first point begun
    busy = stamps[-1] - t0 - first_start
    return {"workers": w, "points": n, "total_s": total, "startup_s": first_start,
            "points_per_min": 60.0 * n / busy, "run_wall_s": statistics.median(walls),
            "overhead_per_point_s": max(0.0, busy - sum(walls) / w) / n}


def noop(x: int) -> int:
    return x


def round_trip_ms(client: object | None, count: int = 200) -> float:
    """Per-task scheduling cost of the engine: a trivial task submitted and gathered, one at a time."""
    if client is None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(1, mp_context=mp.get_context("forkserver")) as pool:
            pool.submit(noop, 0).result()
            t0 = time.perf_counter()
            for i in range(count):
                pool.submit(noop, i).result()
            return 1e3 * (time.perf_counter() - t0) / count
    client.submit(noop, -1, pure=False).result()  # type: ignore[attr-defined]
    t0 = time.perf_counter()
    for i in range(count):
        client.submit(noop, i, pure=False).result()  # type: ignore[attr-defined]
    return 1e3 * (time.perf_counter() - t0) / count


def show(label: str, m: dict[str, float]) -> None:
    share = 100 * m["overhead_per_point_s"] / m["run_wall_s"]
    print(f"{label:<6} {m['workers']:>2} workers  {m['points']:>3} points  "
          f"{m['points_per_min']:6.1f} points/min  "
          f"run {m['run_wall_s']:.2f} s  overhead {1e3 * m['overhead_per_point_s']:6.1f} ms/point "
          f"({share:.1f} %)  start-up {m['startup_s']:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--protocol", default="quasi_static")
    ap.add_argument("--dask", action="store_true", help="also on a 2-worker Dask LocalCluster")
    ap.add_argument("--example", action="store_true", help="the issue's 24-run sweep, local vs Dask")
    ap.add_argument("--suite", action="store_true", help="run all's runs through run_jobs, 1 and 2 workers")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path = sweep_file(folder, args.points, args.protocol)
        local = {w: measure(sw.LocalEngine(w), path, folder / f"local{w}") for w in (1, 2)}
        for m in local.values():
            show("local", m)
        print(f"speed-up with 2 workers: {local[2]['points_per_min'] / local[1]['points_per_min']:.2f}x")
        print(f"local engine round trip: {round_trip_ms(None):.2f} ms/task")
        per_point_s = local[1]["run_wall_s"] + local[1]["overhead_per_point_s"]
        hours = 100_000 * per_point_s / 64 / 3600
        print(f"100 000 points of {args.protocol} on 64 cores at this machine's per-core speed: "
              f"{hours:.1f} h ({per_point_s:.2f} s a point)")
        if args.dask or args.example:
            from distributed import Client, LocalCluster

            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address=None, silence_logs=logging.ERROR) as cluster, \
                    Client(cluster) as client:
                if args.dask:
                    show("dask", measure(sw.DaskEngine(client), path, folder / "dask"))
                    print(f"dask round trip: {round_trip_ms(client):.2f} ms/task")
                if args.example:
                    example(client, folder)
        if args.suite:
            suite(folder)


def example(client: object, folder: Path) -> None:
    """The issue's example sweep locally and on the cluster: the same metrics, bit for bit."""
    frames = {}
    for label, engine in (("local", sw.LocalEngine(2)), ("dask", sw.DaskEngine(client))):
        t0 = time.perf_counter()
        out = folder / f"example-{label}"
        spec = sw.open_sweep(out, DATA / "sweep_offset_tolerance.toml", resume=False)
        result = sw.run_sweep(spec, out, engine, keep="none")
        frames[label] = pd.read_parquet(out / "results.parquet").sort_values(["point", "protocol"])
        passed = sum(r["outcome"] == "PASS" for r in result.rows)
        print(f"example on {label}: {len(result.rows)} runs in {time.perf_counter() - t0:.0f} s, "
              f"{passed} PASS")
    keys = ("point", "protocol", "seed", "outcome")
    cols = [c for c in frames["local"].columns if c.startswith("metric.") or c in keys]
    a, b = (frames[k][cols].reset_index(drop=True) for k in ("local", "dask"))
    same = a.equals(b)
    print(f"example: local and Dask results identical: {same}")


def _same(a: dict[str, float], b: dict[str, float]) -> bool:
    """Equal metrics, NaN (a figure a run could not give) equal to NaN."""
    return a.keys() == b.keys() and all(a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k])) for k in a)


def suite(folder: Path) -> None:
    """`run all`'s 27 + 15 runs as RunJobs: wall time with 1 and with 2 workers."""
    from rrsea_bench.model.params import load_params, with_controller
    from rrsea_bench.protocol import builtin_protocols
    from rrsea_bench.sweep.suite import CONFIGS, CONTROLLER_ROWS

    again = sorted({p for p, _, _ in CONTROLLER_ROWS})
    walls = {}
    first: list = []
    for w in (1, 2):
        out = folder / f"suite{w}"
        jobs = [sw.RunJob(p, load_params(c), out / f"{p}-{c}") for p in builtin_protocols() for c in CONFIGS]
        jobs += [sw.RunJob(p, with_controller(load_params(c), "scheduled"), out / f"{p}-{c}-scheduled")
                 for p in again for c in CONFIGS]
        t0 = time.perf_counter()
        results = sw.run_jobs(jobs, workers=w)
        walls[w] = time.perf_counter() - t0
        print(f"run all's {len(jobs)} runs with {w} worker{'s' if w > 1 else ''}: {walls[w]:.0f} s")
        if w == 2:
            pairs = zip(first, results, strict=True)
            same = all(_same(a.analysis.metrics, b.analysis.metrics) for a, b in pairs)
            print(f"identical metrics with 1 and 2 workers: {same}")
        first = results
    print(f"2 workers take {100 * walls[2] / walls[1]:.0f} % of the 1-worker wall time")


if __name__ == "__main__":
    main()
