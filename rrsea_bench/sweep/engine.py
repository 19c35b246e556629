"""Sweeps: many ordinary runs of the simulated bench over parameter-file fields, on an engine.

A sweep file names protocols, a configuration, a [grid] of values (every combination) and
[random] Monte Carlo draws at each grid point, each by the dotted key of a parameter-file field.
Sample s is the same simulated unit at every grid point (common random numbers: its draws and its
simulator seed depend on the sweep's seed, s and the key or protocol, never on the grid point), so
a change across the grid is the grid's doing. Every point is `runner.run_protocol` on `sim`, as
`run` does it; its row goes to DIR/points.jsonl the moment it ends, so an interrupted sweep keeps
what finished and `--resume` runs only the rest. Engines: this machine's cores (one process per
worker, no server) or a Dask distributed cluster, which reruns the points of a worker that dies.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Generator, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from rrsea_bench.config import to_toml
from rrsea_bench.errors import BenchError, ConfigError, OutputError, RunAborted
from rrsea_bench.log.folder import safe_name, write_atomic
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.protocol import RenderedImpedance, load_protocol
from rrsea_bench.result import RunRecord
from rrsea_bench.sweep.spec import KEEP, SweepSpec, Task, load_sweep, tasks
from rrsea_bench.sweep.worker_process import forkserver_context, orphan_exits
from rrsea_bench.types import Outcome

if TYPE_CHECKING:
    from rrsea_bench.sweep.report import SweepResult

ENGINES = ("local", "dask")
MAX_ATTEMPTS = 3         # a point whose worker died this often is recorded as an ERROR


# -- one point, on a worker -------------------------------------------------------------------

@dataclass
class PointResult:
    row: dict[str, Any]
    files: dict[str, bytes] = field(default_factory=dict)  # the kept run folder, by relative name


def run_task(task: Task) -> PointResult:
    """Run one task on the sim backend in a scratch folder; return its row and, if kept, its files.
    A run that ends early is a row too (outcome ABORTED or ERROR, with the reason)."""
    from rrsea_bench.runner import run_protocol  # the worker's import, not the client's

    row: dict[str, Any] = {"point": task.point, "grid_index": task.grid_index, "sample": task.sample,
                           "protocol": task.protocol_name, "seed": task.seed, **task.values,
                           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    t0 = time.perf_counter()
    with orphan_exits(), tempfile.TemporaryDirectory(prefix="rrsea-sweep-") as tmp:
        out = Path(tmp) / "run"
        try:
            # One core per point: the log is written in the point's own process.
            # The folder goes with the point: its figures would be drawn for nobody.
            result = run_protocol(load_protocol(task.protocol), task.params, "sim", out,
                                  settings={"seed": task.seed}, plots=False, log_in_process=True)
            row |= {"outcome": result.outcome, "failures": "; ".join(result.failures), "sim_s": result.sim_s}
            row |= {f"metric.{k}": float(v) for k, v in result.metrics.items()}
        except BenchError as e:
            metrics = out / "metrics.json"
            outcome = (json.loads(metrics.read_text()).get("outcome", Outcome.ERROR) if metrics.exists()
                       else Outcome.ERROR)
            reason = str(e).replace(str(out), "RUN")  # the scratch folder is gone; RUN is run_dir if kept
            row |= {"outcome": outcome, "failures": f"{type(e).__name__}: {reason}", "sim_s": math.nan}
        row["wall_s"] = time.perf_counter() - t0
        keep = task.keep == "all" or (task.keep == "failed" and row["outcome"] != Outcome.PASS)
        files = ({str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}
                 if keep and out.exists() else {})
    return PointResult(row, files)


# What the forkserver imports once: the run's code, and the set-up that ties it to its parent.
WORKER_PRELOAD = ["rrsea_bench.sweep.worker_preload", "rrsea_bench.runner", "rrsea_bench.analysis.plots",
                  "rrsea_bench.sweep.engine"]


def _warm() -> None:
    """Worker start-up: tied to its parent (the forkserver), and the run's code imported once,
    not in the first point's time."""
    from rrsea_bench.sweep.worker_process import die_with_parent

    die_with_parent()
    import rrsea_bench.runner  # noqa: F401


# -- engines ----------------------------------------------------------------------------------

Finished = tuple[Task, PointResult]   # a task and what came of it


class Engine(Protocol):
    workers: int

    def run(self, todo: list[Task]) -> Generator[Finished, None, None]:
        """Run every task, yield each as it ends (in any order); a task whose worker died is rerun."""
        ...

    def close(self) -> None: ...


def _lost(task: Task, why: str) -> PointResult:
    return PointResult({"point": task.point, "grid_index": task.grid_index, "sample": task.sample,
                        "protocol": task.protocol_name, "seed": task.seed, **task.values,
                        "outcome": Outcome.ERROR, "failures": why, "sim_s": math.nan, "wall_s": math.nan})


class LocalEngine:
    """This machine's cores: one single-process pool per worker, so a worker that dies breaks only
    its own pool (rebuilt) and costs only the point it was running."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self._pools: list[ProcessPoolExecutor | None] = [None] * self.workers

    def _pool(self, i: int) -> ProcessPoolExecutor:
        pool = self._pools[i]
        if pool is None:
            # The server imports the run's code once, so a worker (or its replacement) starts in ms.
            pool = ProcessPoolExecutor(1, mp_context=forkserver_context(WORKER_PRELOAD), initializer=_warm)
            self._pools[i] = pool
        return pool

    def pids(self) -> list[int]:
        """The worker processes now alive (for tests and the benchmark)."""
        return [pid for p in self._pools if p is not None for pid in p._processes]

    def run(self, todo: list[Task]) -> Generator[Finished, None, None]:
        queue = list(reversed(todo))
        attempts: dict[str, int] = {}
        running: dict[Future[PointResult], tuple[int, Task]] = {}

        def submit(i: int) -> None:
            if queue:
                task = queue.pop()
                running[self._pool(i).submit(run_task, task)] = (i, task)

        for i in range(self.workers):
            submit(i)
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                i, task = running.pop(fut)
                try:
                    yield task, fut.result()
                except BrokenProcessPool:
                    self._broken(i)
                    attempts[task.key] = attempts.get(task.key, 0) + 1
                    if attempts[task.key] >= MAX_ATTEMPTS:
                        yield task, _lost(task, f"its worker died {MAX_ATTEMPTS} times")
                    else:
                        queue.append(task)  # rerun next
                submit(i)

    def _broken(self, i: int) -> None:
        pool = self._pools[i]
        self._pools[i] = None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        for i, pool in enumerate(self._pools):
            if pool is not None:
                for proc in list(pool._processes.values()):
                    with contextlib.suppress(OSError):
                        proc.terminate()
                pool.shutdown(wait=True, cancel_futures=True)
                self._pools[i] = None


class DaskEngine:
    """A Dask distributed cluster (`tcp://scheduler:8786`). The scheduler itself reruns the tasks
    of a worker that dies; one that killed workers MAX_ATTEMPTS times is recorded as an ERROR."""

    def __init__(self, address: str | Any, timeout_s: float = 10.0) -> None:
        try:
            from distributed import Client
        except ImportError as cause:
            raise ConfigError("--engine dask needs Dask distributed: pip install 'rrsea-bench[cluster]'") \
                from cause
        try:
            self.client = (address if isinstance(address, Client)   # a Client given, or an address
                           else Client(address, timeout=f"{timeout_s}s"))
        except (OSError, TimeoutError, ValueError) as e:
            raise ConfigError(f"--address {address}: cannot reach a Dask scheduler: {e}") from e
        self._own = not hasattr(address, "submit")
        self.workers = max(1, sum(w.get("nthreads", 1)
                                  for w in self.client.scheduler_info()["workers"].values()))

    def run(self, todo: list[Task]) -> Generator[Finished, None, None]:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        token = f"{time.time_ns():x}"
        outstanding: dict[str, tuple[Any, Task]] = {}

        def submit(task: Task, key: str) -> Any:
            f = self.client.submit(run_task, task, key=key, pure=False)
            outstanding[key] = (f, task)  # f.key is key
            return f

        pending = as_completed([submit(t, f"rrsea-{token}-{t.key}") for t in todo])
        attempts: dict[str, int] = {}
        try:
            for fut in pending:
                _, task = outstanding.pop(fut.key)
                try:
                    result = fut.result()
                except KilledWorker:
                    attempts[task.key] = attempts.get(task.key, 0) + 1
                    if attempts[task.key] < MAX_ATTEMPTS:
                        pending.add(submit(task, f"rrsea-{token}-{task.key}-{attempts[task.key]}"))
                        continue
                    result = _lost(task, "its workers kept dying")
                finally:
                    fut.release()
                yield task, result
        finally:  # interrupted: what is still queued is cancelled, not left to run
            self.client.cancel([f for f, _ in outstanding.values()])

    def close(self) -> None:
        if self._own:
            self.client.close()


def make_engine(engine: str, address: str | None = None, workers: int | None = None) -> Engine:
    if engine == "local":
        return LocalEngine(workers)
    if engine == "dask":
        if not address:
            raise ConfigError("--engine dask needs --address tcp://HOST:PORT (the scheduler's)")
        return DaskEngine(address)
    raise ConfigError(f"--engine: '{engine}' is not one of: {', '.join(ENGINES)}")


# -- the sweep, on a folder -------------------------------------------------------------------

JOURNAL = "points.jsonl"
Progress = Callable[[int, int, dict[str, Any]], None]   # (done, total, the row that just ended)




def open_sweep(out_dir: Path, sweep_file: Path | None, resume: bool, *, create: bool = True) -> SweepSpec:
    """A new sweep folder for `sweep_file`, or the sweep already in `out_dir` when resuming
    (then a sweep file, if given, must be the same sweep). `create=False` only checks."""
    stored = out_dir / "sweep.toml"
    if resume:
        if not stored.exists():
            raise ConfigError(f"--resume {out_dir}: no sweep there (no sweep.toml)")
        spec = load_sweep(stored)
        if sweep_file is not None and load_sweep(sweep_file).table() != spec.table():
            raise ConfigError(f"--resume {out_dir}: {sweep_file} is not the sweep this folder holds")
        return spec
    if sweep_file is None:
        raise ConfigError("sweep: give a sweep file, or --resume DIR")
    spec = load_sweep(sweep_file)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise ConfigError(f"--out {out_dir}: not empty; --resume {out_dir} to go on with the sweep there")
    if not create:
        return spec
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(out_dir, e, "--out") from e
    write_atomic(stored, f"# The sweep {sweep_file} as run here (paths resolved).\n" + to_toml(spec.table()),
                 "--out")
    return dataclasses.replace(spec, source=str(stored))


def read_journal(out_dir: Path) -> dict[str, dict[str, Any]]:
    """The rows already done, by task key. A line that is not a row as run_sweep writes it (cut
    short by an interrupt, or edited: not UTF-8, not an object, no outcome) is not done: its
    point runs again."""
    rows = {}
    path = out_dir / JOURNAL
    if path.exists():
        for raw in path.read_bytes().splitlines():
            with contextlib.suppress(ValueError, RecursionError):   # UnicodeDecodeError is one
                row = json.loads(raw.decode("utf-8"))
                if (isinstance(row, dict) and isinstance(row.get("point"), str)
                        and isinstance(row.get("protocol"), str) and isinstance(row.get("outcome"), str)):
                    rows[f"{row['point']}/{row['protocol']}"] = row
    return rows


def run_sweep(spec: SweepSpec, out_dir: Path, engine: Engine, *, keep: str = "failed",
              progress: Progress | None = None) -> SweepResult:
    """Run the points not yet in out_dir's journal, journal each as it ends, then write
    results.parquet, summary.md and the figures (also when interrupted, for what finished)."""
    from rrsea_bench.sweep.report import SweepResult, write_report

    if keep not in KEEP:
        raise ConfigError(f"--keep: '{keep}' is not one of: {', '.join(KEEP)}")
    every = tasks(spec, keep)
    done = read_journal(out_dir)
    todo = [t for t in every if t.key not in done]
    t0 = time.perf_counter()
    ran = 0
    stream = engine.run(todo)
    try:
        with _said_as_output(out_dir / JOURNAL), open(out_dir / JOURNAL, "a") as journal:
            for task, result in stream:
                row = result.row
                if result.files:
                    row["run_dir"] = str(_write_files(out_dir, task, result.files))
                journal.write(json.dumps(row, default=float) + "\n")
                journal.flush()
                done[task.key] = row
                ran += 1
                if progress:
                    progress(len(done), len(every), row)
    finally:
        stream.close()  # a Dask engine cancels what is still queued
        engine.close()
        order = {t.key: n for n, t in enumerate(every)}
        rows = sorted((r for k, r in done.items() if k in order),
                      key=lambda r: order[f"{r['point']}/{r['protocol']}"])
        result_ = SweepResult(out_dir, spec, rows, len(every), ran, time.perf_counter() - t0)
        if ran or not (out_dir / "summary.md").exists():  # a resume with nothing left keeps its report
            with _said_as_output(out_dir):
                write_report(result_)
    return result_


@contextlib.contextmanager
def _said_as_output(path: Path) -> Iterator[None]:
    """A full disk or a read-only place while writing the sweep: one line (OutputError) saying
    what is kept; the journal holds every point written before, `--resume` goes on."""
    try:
        yield
    except OSError as e:
        raise OutputError(path, e, "--out") from e


def _write_files(out_dir: Path, task: Task, files: dict[str, bytes]) -> Path:
    rel = Path("runs") / task.point / safe_name(task.protocol_name)
    target = out_dir / rel
    if target.exists():  # a rerun of a point whose first attempt got this far
        shutil.rmtree(target)
    for name, data in files.items():
        p = target / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return rel




# -- many ordinary runs into their own folders (for `run all`) ---------------------------------

@dataclass(frozen=True)
class RunJob:
    """One `run_protocol` call, as `run all` makes it: the folder is the caller's, on a disk the
    workers share (this machine's, for the local engine)."""

    protocol: str
    params: ActuatorParams
    out_dir: Path
    backend: str = "sim"
    settings: dict[str, Any] = field(default_factory=dict)   # the backend's own options
    # A point of an impedance grid (`run impedance_range`): the protocol rendering only it. Such a
    # run stopped by a limit is a result (an unstable point), not an error that ends the grid.
    impedance: RenderedImpedance | None = None
    record: RunRecord | None = None   # the unit, operator, station and note the log keeps


def _run_job(job: RunJob, side_by_side: bool = False) -> Any:
    """Side by side with other runs, each has one core: its log is written in its own process."""
    from rrsea_bench.runner import run_protocol

    protocol = load_protocol(job.protocol)
    if job.impedance is not None:
        protocol = protocol.at(job.impedance)
    with orphan_exits():
        try:
            return run_protocol(protocol, job.params, job.backend, job.out_dir, settings=job.settings,
                                record=job.record, log_in_process=side_by_side)
        except RunAborted as e:
            if job.impedance is None or e.result is None:
                raise
            return e.result


def run_jobs(jobs: list[RunJob], workers: int | None = None,
             progress: Callable[[str, int, int], None] | None = None,
             address: str | None = None) -> list[Any]:
    """RunResults of `jobs` in their order, run in parallel on this machine's cores (or on the Dask
    scheduler at `address`, whose workers see the same folders); a real-time backend (a bench)
    runs them one after the other. The first run that raises stops the rest and raises here."""
    from rrsea_bench.backend.base import backend_plugin

    labels = [f"{j.protocol} · {j.params.configuration_name or j.params.name}" for j in jobs]
    results: list[Any] = [None] * len(jobs)
    if workers == 1 or any(backend_plugin(j.backend).load().realtime for j in jobs):  # one bench, one run
        for n, job in enumerate(jobs):
            results[n] = _run_job(job)
            if progress:
                progress(labels[n], n + 1, len(jobs))
        return results
    if address is not None:
        from distributed import Client, as_completed

        with Client(address, timeout="10s") as client:
            futures = {client.submit(_run_job, j, True, pure=False): n for n, j in enumerate(jobs)}
            for done, fut in enumerate(as_completed(futures), 1):
                results[futures[fut]] = fut.result()
                if progress:
                    progress(labels[futures[fut]], done, len(jobs))
        return results
    count = max(1, workers or os.cpu_count() or 1)
    with ProcessPoolExecutor(count, mp_context=forkserver_context(WORKER_PRELOAD), initializer=_warm) as pool:
        pending = {pool.submit(_run_job, j, True): n for n, j in enumerate(jobs)}
        try:
            for done, fut in enumerate(_as_done(pending), 1):
                results[pending[fut]] = fut.result()
                if progress:
                    progress(labels[pending[fut]], done, len(jobs))
        finally:
            for fut in pending:
                fut.cancel()
    return results


def _as_done(futures: dict[Future[Any], int]) -> Iterator[Future[Any]]:
    from concurrent.futures import as_completed

    yield from as_completed(futures)
