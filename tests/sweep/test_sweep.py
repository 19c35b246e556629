"""Sweeps: the file's validation, deterministic points and seeds, real runs on the local engine
and on a real two-worker Dask cluster (same seeds → same metrics), a worker killed mid-sweep,
an interrupted sweep and --resume."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rrsea_bench.cli.design import app
from rrsea_bench.errors import ConfigError
from rrsea_bench.sweep import engine as sw
from rrsea_bench.sweep import report as sweep_report
from rrsea_bench.sweep import spec as sweep_spec
from rrsea_bench.sweep.report import pareto_front

DATA = Path(__file__).parents[1] / "data"
TINY = DATA / "sweep_tiny.toml"
METRIC_COLUMNS = ["point", "protocol", "seed", "spring.offset_deg", "sim.plant.stiffness_scale",
                  "outcome", "metric.rms_error_nm", "metric.stiffness_min_nm_per_deg",
                  "metric.hysteresis_nm", "metric.peak_torque_nm"]


def _frame(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "results.parquet").sort_values(["point", "protocol"]).reset_index(drop=True)


def _same_metrics(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """Same points, seeds, draws, outcomes and metrics, to the last bit."""
    pd.testing.assert_frame_equal(a[METRIC_COLUMNS], b[METRIC_COLUMNS], check_exact=True)


def _sweep(out: Path, engine: sw.Engine, keep: str = "failed", progress: sw.Progress | None = None,
           sweep_file: Path = TINY) -> sweep_report.SweepResult:
    spec = sw.open_sweep(out, sweep_file, resume=False)
    return sw.run_sweep(spec, out, engine, keep=keep, progress=progress)


@pytest.fixture(scope="module")
def local_reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny sweep on the local engine (2 processes), keeping every run's folder."""
    out = tmp_path_factory.mktemp("sweep") / "local"
    result = _sweep(out, sw.LocalEngine(2), keep="all")
    assert result.complete
    return out


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=logging.ERROR) as c:
        yield c


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad_sweep.toml"
    path.write_text('name = "bad"\nprotocols = ["quasi_static"]\nconfig = "high"\n' + text)
    return path


@pytest.mark.parametrize(("text", "message"), [
    ('[grid]\n"spring.offset_dgr" = [1.0]\n', "[grid] 'spring.offset_dgr' is not a field"),
    ('[grid]\n"sim.coulomb_friction_nm" = [0.1]\n', "[grid] 'sim.coulomb_friction_nm' is not a field of the "
                                                    "parameter file (it is 'friction.coulomb_nm' now"),
    ('[grid]\n"sim.drive.max_velocity_rad_s" = [9.0]\n', "(it is 'drive.loops.max_velocity_rad_s' now"),
    ('[grid]\n"spring.offset_deg" = [10.0, 70.0]\n', "'spring.offset_deg' = 70.0 is out of range"),
    ('[grid]\n"spring.pairs" = [2.5]\n', "'spring.pairs' must be an integer"),
    ('[grid]\n"spring" = [1.0]\n', "[grid] 'spring' is a table or list"),
    ('[grid]\n"spring.offset_deg" = []\n', "'spring.offset_deg' must be a non-empty list"),
    ('[random]\n"sim.plant.stiffness_scale" = { gauss = [1.0, 0.1] }\n', "must be one of { normal"),
    ('[random]\n"sim.plant.stiffness_scale" = { normal = [1.0, 0.2] }\n',
     "'sim.plant.stiffness_scale' = 0.2 is out of range"),
    ('[random]\n"spring.pairs" = { uniform = [1, 6] }\n', "'spring.pairs' is not a real-valued field"),
    ('[random]\nsamples = 0\n', "'random.samples' must be an integer ≥ 1"),
    ('[random]\n"sim.plant.stiffness_scale" = { uniform = [1.1, 0.9] }\n', "low above high"),
    ('colour = "red"\n', "unknown key 'colour'"),
])
def test_a_bad_sweep_file_is_one_line_naming_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        sweep_spec.load_sweep(path)
    assert str(path) in str(e.value) and message in str(e.value)
    result = CliRunner().invoke(app, ["sweep", str(path), "--out", str(tmp_path / "out"), "-q"])
    assert result.exit_code == 2
    assert message.split("'")[0] in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written


def test_bad_protocols_config_and_engine_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "s.toml"
    bad.write_text('name = "x"\nprotocols = ["no_such_protocol"]\nconfig = "high"\n')
    with pytest.raises(ConfigError, match=r"'protocols\[0\]'.*unknown protocol"):
        sweep_spec.load_sweep(bad)
    bad.write_text('name = "x"\nprotocols = ["quasi_static"]\nconfig = "extreme"\n')
    with pytest.raises(ConfigError, match=r"'config'.*unknown configuration 'extreme'"):
        sweep_spec.load_sweep(bad)
    with pytest.raises(ConfigError, match="--engine dask needs --address"):
        sw.make_engine("dask")
    with pytest.raises(ConfigError, match="--engine: 'ray'"):
        sw.make_engine("ray")
    with pytest.raises(ConfigError, match=r"--address tcp://127.0.0.1:9: cannot reach a Dask scheduler"):
        sw.DaskEngine("tcp://127.0.0.1:9", timeout_s=0.5)
    out = tmp_path / "never"
    result = CliRunner().invoke(app, ["sweep", str(TINY), "--out", str(out), "--engine", "dask", "-q"])
    assert result.exit_code == 2 and "--engine dask needs --address" in result.output
    assert not out.exists()  # nothing made for a sweep that cannot run


def test_points_and_seeds_are_deterministic_and_each_sample_is_one_unit() -> None:
    spec = sweep_spec.load_sweep(DATA / "sweep_offset_tolerance.toml")
    points = sweep_spec.point_values(spec)
    assert len(points) == 12
    assert points == sweep_spec.point_values(sweep_spec.load_sweep(DATA / "sweep_offset_tolerance.toml"))
    by_sample: dict[int, set[tuple[float, float]]] = {}
    for _, _, s, values in points:
        by_sample.setdefault(s, set()).add((values["sim.plant.stiffness_scale"],
                                            values["sim.plant.pretension_error_m"]))
    assert all(len(draws) == 1 for draws in by_sample.values())  # the same unit at every grid point
    assert len({next(iter(d)) for d in by_sample.values()}) == 4  # four different units
    scale = [next(iter(d))[0] for d in by_sample.values()]
    assert all(0.88 <= v <= 1.12 for v in scale)
    seeds = {(s, p): sweep_spec.run_seed(spec, s, p)
             for s in range(4) for p in ("quasi_static", "sine_tracking")}
    assert len(set(seeds.values())) == 8
    tasks = sweep_spec.tasks(spec)
    assert len(tasks) == 24 and len({t.key for t in tasks}) == 24
    assert tasks[0].params.spring.offset_deg == 0.0 and tasks[-1].params.spring.offset_deg == 20.0
    other = sweep_spec.load_sweep(DATA / "sweep_offset_tolerance.toml")
    other = sweep_spec.SweepSpec(**{**other.__dict__, "seed": 2})
    assert sweep_spec.point_values(other)[0][3] != points[0][3]


def test_pareto_front_keeps_the_points_nothing_beats_on_both() -> None:
    x = np.array([1.0, 2.0, 3.0, 2.5, np.nan, 1.0])
    y = np.array([3.0, 2.0, 1.0, 2.5, 0.0, 3.5])
    assert sorted(pareto_front(x, y).tolist()) == [0, 1, 2]
    assert sorted(pareto_front(x, y, 1.0, -1.0).tolist()) == [5]  # small x, large y


def test_local_sweep_writes_results_summary_figures_and_kept_runs(local_reference: Path) -> None:
    df = _frame(local_reference)
    # Sample 0 is a unit with springs 10 % soft (a 3.5σ draw): the nominal model misses its torque
    # by more than 5 % of peak, at every grid point; sample 1 passes at every one.
    assert df.outcome.tolist() == ["FAIL", "PASS", "FAIL", "PASS"]
    assert df["sim.plant.stiffness_scale"][0] < 0.9 < df["sim.plant.stiffness_scale"][1]
    assert df["spring.offset_deg"].tolist() == [0.0, 0.0, 20.0, 20.0]
    # The stiffer element at φ = 20° shows in the measured stiffness at rest.
    k0 = df.groupby("spring.offset_deg")["metric.stiffness_min_nm_per_deg"].mean()
    assert k0[20.0] > 5 * k0[0.0]
    for run_dir in df.run_dir:
        assert (local_reference / run_dir / "run.mcap").stat().st_size > 0
    for run_dir, outcome in zip(df.run_dir, df.outcome, strict=True):
        assert json.loads((local_reference / run_dir / "metrics.json").read_text())["outcome"] == outcome
    summary = (local_reference / "summary.md").read_text()
    assert "complete" in summary and "| 0 | 50 % | 50 % |" in summary
    assert "g0000-s000 sweep_quasi_static: FAIL: rms_error_pct_peak" in summary
    for name in ("metrics_sweep_quasi_static.png", "yield.png", "pareto.png"):
        assert (local_reference / name).stat().st_size > 5_000
    page = (local_reference / "report.html").read_text()   # the yield a point, the figures inline
    assert 'id="verdict">FAIL<' in page and "<td>50 %</td>" in page
    assert page.count('class="figure"') == 3 and page.count("data:image/png;base64,") == 3


def test_dask_cluster_goes_on_with_a_local_sweep_to_the_same_metrics(cluster, local_reference: Path,
                                                                    tmp_path: Path) -> None:
    """`sweep --resume DIR --engine dask --address ...`: half the points were run here, the rest
    on the cluster; every row is what the local engine got, and the cluster's are kept as asked."""
    out = tmp_path / "dask"
    shutil.copytree(local_reference, out, ignore=shutil.ignore_patterns("runs", "*.png", "results.parquet"))
    lines = [line for line in (out / sw.JOURNAL).read_text().splitlines()
             if json.loads(line)["sample"] == 0]  # g0000-s000 and g0001-s000 done here
    (out / sw.JOURNAL).write_text("\n".join(lines) + "\n")
    result = CliRunner().invoke(app, ["sweep", "--resume", str(out), "--engine", "dask",
                                      "--address", cluster.scheduler_address, "--keep", "failed", "-q"])
    assert result.exit_code == 1, result.output  # complete; sample 0's unit fails
    assert "2 run now" in result.output
    dask = _frame(out)
    _same_metrics(dask, _frame(local_reference))
    ran_there = dask[dask.point.isin(["g0000-s001", "g0001-s001"])]
    assert set(ran_there.outcome) == {"PASS"} and ran_there.run_dir.isna().all()  # --keep failed
    assert not (out / "runs").exists()


def test_a_dask_worker_killed_mid_sweep_costs_only_its_points(cluster, local_reference: Path,
                                                               tmp_path: Path) -> None:
    killed: list[int] = []

    def kill_after_first(done: int, total: int, row: dict) -> None:
        if not killed:  # the worker that just finished has started its next point: kill it there
            pid = int(row["worker"].split(":")[1])
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    from distributed import Client

    with Client(cluster.scheduler_address) as client:
        result = _sweep(tmp_path / "killed", sw.DaskEngine(client), keep="none", progress=kill_after_first)
    assert result.complete
    df = _frame(tmp_path / "killed")
    _same_metrics(df, _frame(local_reference))
    lines = (tmp_path / "killed" / sw.JOURNAL).read_text().splitlines()
    assert len(lines) == 4  # nothing finished was run twice
    pids = [int(w.split(":")[1]) for w in df.worker]
    assert pids.count(killed[0]) == 1  # only the point it had finished carries the dead worker


def test_a_local_worker_killed_mid_sweep_costs_only_its_points(local_reference: Path, tmp_path: Path) -> None:
    engine = sw.LocalEngine(2)
    killed: list[int] = []

    def kill_after_first(done: int, total: int, row: dict) -> None:
        if not killed:
            pid = int(row["worker"].split(":")[1])
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    result = _sweep(tmp_path / "killed", engine, keep="none", progress=kill_after_first)
    assert result.complete
    df = _frame(tmp_path / "killed")
    _same_metrics(df, _frame(local_reference))
    pids = [int(w.split(":")[1]) for w in df.worker]
    assert pids.count(killed[0]) == 1
    assert len(set(pids)) == 3  # the other worker lived on; the dead one's slot got a new process


def test_an_interrupted_sweep_keeps_what_finished_and_resume_runs_the_rest(local_reference: Path,
                                                                          tmp_path: Path) -> None:
    out = tmp_path / "interrupted"

    def interrupt_after_two(done: int, total: int, row: dict) -> None:
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _sweep(out, sw.LocalEngine(2), keep="none", progress=interrupt_after_two)
    first = _frame(out)
    assert len(first) == 2
    assert "**incomplete**: 2 of 4 runs" in (out / "summary.md").read_text()
    assert 'id="verdict">unjudged<' in (out / "report.html").read_text()
    assert not (out / "yield.png").exists()  # figures come with the complete sweep
    # A new sweep into the same folder is refused; --resume goes on.
    refused = CliRunner().invoke(app, ["sweep", str(TINY), "--out", str(out), "-q"])
    assert refused.exit_code == 2 and "--resume" in refused.output
    result = CliRunner().invoke(app, ["sweep", "--resume", str(out), "--workers", "2", "-q",
                                      "--keep", "none"])
    assert result.exit_code == 1, result.output  # complete, and sample 0 fails
    assert "2 run now" in result.output
    df = _frame(out)
    _same_metrics(df, _frame(local_reference))
    before = first.set_index("point").worker
    assert (df.set_index("point").worker.reindex(before.index) == before).all()  # kept, not rerun
    # Resuming a finished sweep runs nothing; another sweep file is refused.
    again = CliRunner().invoke(app, ["sweep", "--resume", str(out), "-q"])
    assert again.exit_code == 1 and "0 run now" in again.output
    other = tmp_path / "other.toml"
    shutil.copy(TINY, other)
    other.write_text(other.read_text().replace("seed = 3", "seed = 4")
                     .replace('"sweep_quasi_static.toml"', f'"{DATA / "sweep_quasi_static.toml"}"'))
    wrong = CliRunner().invoke(app, ["sweep", str(other), "--resume", str(out), "-q"])
    assert wrong.exit_code == 2 and "is not the sweep this folder holds" in wrong.output


def test_run_jobs_runs_in_parallel_with_the_sequential_results(local_reference: Path, tmp_path: Path) -> None:
    """`run all`'s path: RunJobs into their own folders, the same figures as the sweep's runs."""
    tasks = sweep_spec.tasks(sweep_spec.load_sweep(TINY))[:2]
    jobs = [sw.RunJob(t.protocol, t.params, tmp_path / t.point, settings={"seed": t.seed}) for t in tasks]
    seen: list[int] = []
    results = sw.run_jobs(jobs, workers=2, progress=lambda label, done, total: seen.append(done))
    assert seen == [1, 2]
    assert [r.out_dir for r in results] == [tmp_path / t.point for t in tasks]
    reference = _frame(local_reference).set_index("point")
    for task, result in zip(tasks, results, strict=True):
        assert (tmp_path / task.point / "run.mcap").stat().st_size > 0
        for name, value in result.analysis.metrics.items():
            assert reference.loc[task.point, f"metric.{name}"] == value
