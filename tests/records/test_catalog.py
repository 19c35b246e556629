"""The run catalogue: real runs on the simulator, indexed into SQLite and into a real PostgreSQL
server the tests start; found, compared, trended and exported through the `runs` commands."""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import os
import pwd
import re
import shutil
import socket
import sqlite3
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from typer.testing import CliRunner

from rrsea_bench.calibration.spring import fit
from rrsea_bench.calibration.spring_data import data_from_log
from rrsea_bench.calibration.spring_report import write_calibration
from rrsea_bench.cli.runs import app, plot_compare, plot_trend
from rrsea_bench.errors import BenchError
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.records.catalog import Catalog
from rrsea_bench.records.junit import write_junit
from rrsea_bench.records.outputs import to_catalog
from rrsea_bench.result import RunRecord, RunResult
from rrsea_bench.runner import run_protocol

DATA = Path(__file__).parents[1] / "data"
SHORT_STEP = """
name = "step_short"
fixture = "locked"
mode = "torque"
settle_s = 0.1
analysis = "steps"
[excitation]
kind = "steps"
levels = [2.0]
hold_s = 0.6
[limits]
overshoot_pct_2nm = { max = 40.0 }
"""
# Two units (their springs differ: high and medium), one operator and station each.
UNITS = {"SN-A": ("high", "ana", "bench-1"), "SN-B": ("medium", "bo", "bench-2")}
PROTOCOLS = ("sweep_quasi_static", "sweep_sine_tracking", "step_short")


def add_record(log: Path, record: dict[str, str]) -> None:
    """Rewrite a log with the "record" metadata (unit, operator, station, note), as the runner
    writes it for `--unit/--operator/--station/--note`: every other record kept as it was."""
    with open(log, "rb") as f:
        reader = make_reader(f)
        messages = list(reader.iter_messages(log_time_order=False))
        attachments = list(reader.iter_attachments())
        metadata = [m for m in reader.iter_metadata() if m.name != "record"]
    tmp = log.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="rrsea-bench tests")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in messages:
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0), channel.metadata)
            w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                          message.sequence)
        for a in attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for m in metadata:
            w.add_metadata(m.name, m.metadata)
        w.add_metadata("record", record)
        w.finish()
    os.replace(tmp, log)


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """runs/: three protocols on each of two units, the logs carrying unit, operator and
    station; unit SN-A's tracking run uses the spring calibration fitted from its own sweep."""
    root = tmp_path_factory.mktemp("lab")
    step = root / "step_short.toml"
    step.write_text(SHORT_STEP)
    files = {"sweep_quasi_static": DATA / "sweep_quasi_static.toml",
             "sweep_sine_tracking": DATA / "sweep_sine_tracking.toml", "step_short": step}
    for serial, (config, operator, station) in UNITS.items():
        params = load_params(config)
        for name in PROTOCOLS:
            if name == "sweep_sine_tracking" and serial == "SN-A":
                sweep = load_run(root / "runs" / serial / "sweep_quasi_static" / "run.mcap")
                data = data_from_log(sweep)
                calibration = root / "calib" / "sn-a.toml"
                write_calibration(fit(data, params.spring), params, data, calibration)
                params = load_params(str(calibration))
            out = root / "runs" / serial / name
            run_protocol(load_protocol(str(files[name])), params, "sim", out, settings={"seed": 7})
            add_record(out / "run.mcap", {"unit": serial, "operator": operator, "station": station,
                                          "note": f"{name} on {serial}"})
    return root


def invoke(*args: str) -> Any:
    result = CliRunner().invoke(app, list(args))
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    return result


def as_json(*args: str) -> Any:
    result = invoke(*args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def metrics_json(log_path: str) -> dict[str, Any]:
    return json.loads(Path(log_path).with_name("metrics.json").read_text())


def lab_workflow(lab: Path, catalog: str, tmp: Path) -> None:
    """What the lab does: rebuild the catalogue from the logs, find a unit's runs, compare two,
    trend a metric across units, export Parquet and read it back with pandas, JUnit for CI."""
    c = ("--catalog", catalog)
    report = as_json("import", str(lab / "runs"), *c)
    assert len(report["runs"]) == 6 and report["skipped"] == []
    again = as_json("import", str(lab / "runs"), *c)
    assert sorted(again["runs"]) == sorted(report["runs"])   # idempotent: the same ids, no new rows

    mine = as_json("list", "--unit", "SN-A", *c)
    assert sorted(e["protocol"] for e in mine) == sorted(PROTOCOLS)
    assert {(e["unit_serial"], e["operator"], e["station"]) for e in mine} == {("SN-A", "ana", "bench-1")}
    assert {e["note"] for e in mine} == {f"{p} on SN-A" for p in PROTOCOLS}
    for e in mine:  # the catalogue says what metrics.json says, units beside the values
        truth = metrics_json(e["path"])
        assert e["outcome"] == truth["outcome"]
        assert {k: m["value"] for k, m in e["metrics"].items() if k in truth["metrics"]} == pytest.approx(
            {k: v for k, v in truth["metrics"].items() if v is not None})
        assert {k: m["unit"] for k, m in e["metrics"].items() if k in truth["units"]} == truth["units"]
    assert len(as_json("list", *c)) == 6
    failed = as_json("list", "--outcome", "FAIL", *c)
    assert failed and all(metrics_json(e["path"])["outcome"] == "FAIL" for e in failed)
    assert {e["id"] for e in as_json("list", "--protocol", "step_short", *c)} == {
        e["id"] for e in as_json("list", *c) if e["protocol"] == "step_short"}
    assert as_json("list", "--since", "2100-01-01", *c) == []
    assert len(as_json("list", "--since", "2000-01-01", "--unit", "SN-B", *c)) == 3
    tracking_a = next(e for e in mine if e["protocol"] == "sweep_sine_tracking")
    assert tracking_a["parameters_file"].endswith("sn-a.toml") and tracking_a["parameters_sha256"]

    sweeps = as_json("list", "--protocol", "sweep_quasi_static", *c)
    ids = [str(e["id"]) for e in sweeps]
    figure = tmp / "compare.png"
    shown = invoke("compare", *ids, "-o", str(figure), *c)
    assert shown.exit_code == 0, shown.output
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "stiffness_max_nm" in shown.stdout and "SN-A" in shown.stdout and "SN-B" in shown.stdout
    side = as_json("compare", *ids, *c)
    assert [str(e["id"]) for e in side] == ids and all(e["metrics"] for e in side)

    points = as_json("trend", "stiffness_max_nm_per_deg", "-o", str(tmp / "trend.png"), *c)
    assert {p["unit_serial"] for p in points} == {"SN-A", "SN-B"}
    for p in points:
        truth = metrics_json(next(e["path"] for e in sweeps if e["id"] == p["id"]))
        assert p["value"] == pytest.approx(truth["metrics"]["stiffness_max_nm_per_deg"])
    only_b = as_json("trend", "stiffness_max_nm_per_deg", "--unit", "SN-B", "-o", str(tmp / "b.png"), *c)
    assert [p["unit_serial"] for p in only_b] == ["SN-B"]

    # The same site from either database: a row a run (with its outcome), a page a unit.
    site = invoke("site", "--out", str(tmp / "site"), *c)
    assert site.exit_code == 0, site.output
    index = (tmp / "site" / "index.html").read_text()
    rows = re.findall(r'<tr data-unit="([^"]*)"[^>]*data-outcome="([^"]*)"[^>]*data-id="(\d+)"', index)
    assert sorted((int(i), u, o) for u, o, i in rows) == sorted(
        (e["id"], e["unit_serial"], e["outcome"]) for e in as_json("list", *c))
    assert sorted(p.name for p in (tmp / "site" / "units").iterdir()) == ["SN-A.html", "SN-B.html"]

    exported = invoke("export", "--parquet", str(tmp / "parquet"), *c)
    assert exported.exit_code == 0, exported.output
    runs = pd.read_parquet(tmp / "parquet" / "runs.parquet")
    metrics = pd.read_parquet(tmp / "parquet" / "metrics.parquet")
    assert len(runs) == 6 and set(runs.unit_serial) == {"SN-A", "SN-B"}
    assert str(runs.started_utc.dtype).startswith("datetime64") and runs.samples.dtype.kind == "i"
    joined = metrics.merge(runs, left_on="run_id", right_on="id")
    rms = joined[(joined.name == "rms_error_nm") & (joined.protocol == "sweep_sine_tracking")]
    for _, row in rms.iterrows():
        assert row.value == pytest.approx(metrics_json(row.path)["metrics"]["rms_error_nm"])
        assert row.unit == "N·m" and row.limit_max == 0.6
    calibrations = pd.read_parquet(tmp / "parquet" / "calibrations.parquet")  # the one SN-A's run used
    assert len(calibrations) == 1 and calibrations.path[0] == tracking_a["parameters_file"]
    assert json.loads(calibrations.fitted[0])["stiffness_n_per_m"] > 0

    junit = tmp / "runs.xml"
    listed = invoke("list", "--junit", str(junit), *c)
    assert listed.exit_code == 0, listed.output
    root = ET.parse(junit).getroot()
    check_junit_schema(root)
    failing = sum(1 for e in as_json("list", *c) for m in e["metrics"].values() if m["passed"] is False)
    fails = sum(1 for e in as_json("list", *c) if e["outcome"] == "FAIL")
    assert int(root.get("failures")) == failing + fails and len(root) == 6


def test_lab_workflow_on_sqlite(lab: Path, tmp_path: Path) -> None:
    catalog = lab / "runs" / "catalog.sqlite"
    lab_workflow(lab, str(catalog), tmp_path)
    with contextlib.closing(sqlite3.connect(catalog)) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_default_catalog_is_beside_the_runs(lab: Path, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    shutil.copytree(lab / "runs" / "SN-B", tmp_path / "runs" / "SN-B")
    assert invoke("import", "runs").exit_code == 0
    assert (tmp_path / "runs" / "catalog.sqlite").is_file()
    assert {e["protocol"] for e in as_json("list", "--unit", "SN-B")} == set(PROTOCOLS)


def test_reindexing_replaces_the_entry_and_overrides_fill_gaps(lab: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(lab / "runs" / "SN-A" / "step_short", run)
    with Catalog(tmp_path / "c.sqlite") as cat:
        first = cat.index_run(run)
        assert cat.get(first).unit_serial == "SN-A"   # from the log's record
        again = cat.index_run(run / "run.mcap", operator="someone else")
        assert again == first and cat.count() == 1
        entry = cat.get(first)
        assert entry.operator == "someone else" and entry.station == "bench-1"
        assert set(entry.metrics) == set(metrics_json(entry.path)["metrics"]) | {
            f"timing.{k}" for k in metrics_json(entry.path).get("timing", {})}
        assert entry.metrics["overshoot_pct_2nm"].limit_max == 40.0
        cal = cat.index_calibration(lab / "calib" / "sn-a.toml", unit="SN-A")
        assert cal == cat.index_calibration(lab / "calib" / "sn-a.toml")   # same file, same entry
        units = {u["serial"]: u for u in cat.tables()["units"]}
        assert set(units) == {"SN-A"} and units["SN-A"]["first_seen_utc"] <= units["SN-A"]["last_seen_utc"]
    with Catalog(tmp_path / "c.sqlite") as cat:
        cat.index_run(run, station="bench-9")
    with Catalog(tmp_path / "c.sqlite") as cat:
        assert cat.count() == 1 and cat.get(first).station == "bench-9"
    # A folder, not a catalogue: the output says so, and how to add the run later (the runner
    # makes it a warning of the run: tests/test_api.py).
    with pytest.raises(BenchError, match=r"is a folder.*runs import"):
        to_catalog(tmp_path)(RunResult.from_metrics(metrics_json(run / "run.mcap"), run))


def test_a_run_is_indexed_from_its_read_back_as_from_its_file(tmp_path: Path) -> None:
    """The runner's read-back (its verdict and metrics.json added once appended) makes the entry
    that reading the finished file makes: `run` need not read its log a second time."""
    from rrsea_bench.records.ingest import read_run

    step = tmp_path / "step_short.toml"
    step.write_text(SHORT_STEP)
    result = run_protocol(load_protocol(str(step)), load_params("high"), "sim", tmp_path / "run",
                          settings={"seed": 3})
    assert result.log is not None and result.log.verdict is not None and result.log.damage is None
    from_memory, found_memory = read_run(result.out_dir, result.log)
    from_file, found_file = read_run(result.out_dir)
    for entry in (from_memory, from_file):
        entry.pop("indexed_utc")
    assert from_memory == from_file and from_file["outcome"] == result.analysis.outcome
    assert found_memory == found_file and found_file["metrics"]
    again = load_run(result.mcap_path)
    assert result.log.attachments == again.attachments and result.log.metadata == again.metadata
    assert result.log.samples.equals(again.samples) and result.log.events == again.events
    to_catalog(tmp_path / "c.sqlite")(result)
    with Catalog(tmp_path / "c.sqlite") as cat:
        indexed = cat.get(result.catalogue_id)
        assert indexed.samples == len(result.log.samples) and indexed.outcome == result.analysis.outcome


def index_together(catalog: Path, folders: list[Path], barrier: Any) -> None:
    """One writer process: read its runs, wait for the others, then all index at once."""
    from rrsea_bench.records.ingest import read_run

    for f in folders:
        read_run(f)   # the first read of each (imports, file cache) out of the race
    barrier.wait()
    with Catalog(catalog) as cat:   # a new file: the first ones create the tables, together
        for f in folders:
            cat.index_run(f, note=f.name)


def test_concurrent_writers_lose_no_entry(lab: Path, tmp_path: Path) -> None:
    """8 processes index 5 runs each into one new SQLite file at once: all 40 are there."""
    source = lab / "runs" / "SN-A" / "step_short"
    folders = []
    for i in range(40):
        folders.append(tmp_path / "runs" / f"copy-{i:02d}")
        folders[-1].mkdir(parents=True)
        for name in ("run.mcap", "metrics.json"):
            shutil.copy(source / name, folders[-1] / name)
    catalog = tmp_path / "runs" / "catalog.sqlite"
    # Forked: separate processes with separate connections, as separate runs are, without
    # each importing the libraries again (seconds on a busy machine).
    ctx = multiprocessing.get_context("fork")
    barrier = ctx.Barrier(8, timeout=300)
    procs = [ctx.Process(target=index_together, args=(catalog, folders[i::8], barrier)) for i in range(8)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=300)
    assert [p.exitcode for p in procs] == [0] * 8
    with Catalog(catalog, create=False) as cat:
        found = cat.find(with_metrics=True)
    assert sorted(e.note for e in found) == sorted(f.name for f in folders)
    expected = len(metrics_json(str(source / "run.mcap"))["metrics"])
    assert expected > 5 and all(len(e.metrics) >= expected for e in found)
    assert len({len(e.metrics) for e in found}) == 1


def test_figures_hold_every_run(lab: Path, tmp_path: Path) -> None:
    with Catalog(tmp_path / "c.sqlite") as cat:
        cat.import_tree(lab / "runs")
        sweeps = cat.find(protocol=["sweep_quasi_static"], with_metrics=True)
        points = cat.trend("stiffness_max_nm_per_deg")
    fig = plot_compare(sweeps)
    ax_tau, ax_beta = fig.axes
    assert len(ax_tau.lines) == len(ax_beta.lines) == 2
    for line, e in zip(ax_beta.lines, sweeps, strict=True):
        samples = load_run(e.path).samples
        assert list(line.get_ydata()) == pytest.approx(list(samples.deflection_rad * 180 / math.pi))
    trend_ax = plot_trend("stiffness_max_nm_per_deg", points).axes[0]
    assert sorted(line.get_label() for line in trend_ax.lines if not line.get_label().startswith("_")) == [
        "SN-A", "SN-B"]


# -- PostgreSQL ------------------------------------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def postgres() -> Iterator[str]:
    """A PostgreSQL server of Debian's package in a temporary folder, on 127.0.0.1 (trust auth)."""
    found = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"), key=lambda p: int(p.parts[-3]))
    if not found:
        message = "PostgreSQL's binaries are not installed (apt-get install -y postgresql)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    bindir = found[-1].parent
    as_postgres: list[str] = []
    base = Path(tempfile.mkdtemp(prefix="rrsea-pg-"))
    if os.geteuid() == 0:   # initdb refuses root: the server runs as the postgres user
        as_postgres = ["runuser", "-u", "postgres", "--"]
        user = pwd.getpwnam("postgres")
        os.chown(base, user.pw_uid, user.pw_gid)
    data, port = base / "data", free_port()

    def run(*cmd: str) -> None:
        done = subprocess.run([*as_postgres, *cmd], capture_output=True, text=True, timeout=120, check=False)
        assert done.returncode == 0, f"{cmd[0]}: {done.stdout}{done.stderr}"

    try:
        run(str(bindir / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8",
            "--no-sync")
        run(str(bindir / "pg_ctl"), "-D", str(data), "-l", str(base / "log"), "-w", "-t", "60", "-o",
            f"-p {port} -k {base} -c listen_addresses=127.0.0.1 -c fsync=off", "start")
        yield f"postgresql://postgres@127.0.0.1:{port}/postgres"
    finally:
        if (data / "postmaster.pid").exists():
            run(str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop")
        shutil.rmtree(base, ignore_errors=True)


def test_lab_workflow_on_postgresql(lab: Path, postgres: str, tmp_path: Path) -> None:
    lab_workflow(lab, postgres, tmp_path)
    with Catalog(postgres, create=False) as cat:
        assert cat.engine.dialect.name == "postgresql" and cat.count() == 6


def test_an_unreachable_server_is_one_line() -> None:
    result = invoke("list", "--catalog", f"postgresql://nobody@127.0.0.1:{free_port()}/lab")
    assert result.exit_code == 2
    assert re.fullmatch(r"error: --catalog postgresql\+psycopg://nobody@127\.0\.0\.1:\d+/lab: cannot "
                        r"connect \(.+\)", result.stderr.strip().replace("\n", " ")), result.stderr


# -- bad input -------------------------------------------------------------------------------------

def test_errors_name_the_file_or_field(lab: Path, tmp_path: Path) -> None:
    catalog = tmp_path / "c.sqlite"
    c = ("--catalog", str(catalog))

    def error(*args: str) -> str:
        result = invoke(*args)
        assert result.exit_code == 2, result.output
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
        return lines[0]

    assert str(catalog) in error("list", *c) and "runs import" in error("list", *c)
    assert "no such folder" in error("import", str(tmp_path / "nowhere"), *c)
    runs = tmp_path / "runs"
    shutil.copytree(lab / "runs" / "SN-B" / "step_short", runs / "good")
    (runs / "junk").mkdir()
    (runs / "junk" / "run.mcap").write_bytes(b"not a log at all")
    imported = invoke("import", str(runs), *c)
    assert imported.exit_code == 2 and "indexed 1 runs" in imported.stdout   # 2: a log was skipped
    assert "junk/run.mcap" in imported.stderr and "not a readable MCAP" in imported.stderr
    assert "run 99: not in the catalogue" in error("show", "99", *c)
    assert "--since: 'last week'" in error("list", "--since", "last week", *c)
    assert "--outcome: 'MAYBE'" in error("list", "--outcome", "MAYBE", *c)
    unknown = error("trend", "stifness", "-o", str(tmp_path / "t.png"), *c)
    assert "metric 'stifness'" in unknown and "overshoot_pct_2nm" in unknown
    assert "two or more" in error("compare", "1", *c)
    shutil.rmtree(runs / "good")   # a log that moved away: compare names the run and its file
    entry_id = as_json("list", *c)[0]["id"]
    gone = error("compare", str(entry_id), str(entry_id), "-o", str(tmp_path / "c.png"), *c)
    assert f"run {entry_id}" in gone and "good/run.mcap" in gone and "is gone" in gone
    pruned = invoke("import", str(runs), *c, "--json")   # the junk log still there: skipped, exit 2
    assert pruned.exit_code == 2 and json.loads(pruned.stdout)["pruned"] == 1 and as_json("list", *c) == []
    assert "is a folder" in error("list", "--catalog", str(tmp_path))
    (tmp_path / "notes.sqlite").write_bytes(b"these are notes, not a database" * 100)
    assert "not an SQLite catalogue" in error("list", "--catalog", str(tmp_path / "notes.sqlite"))
    assert "only SQLite files and postgresql" in error("list", "--catalog", "mysql://x@y/z")
    assert "a figure is .png" in error("trend", "x", "-o", str(tmp_path / "t.txt"), *c)
    (tmp_path / "fig.png").mkdir()
    assert "is a folder" in error("trend", "x", "-o", str(tmp_path / "fig.png"), *c)


def test_a_crafted_map_file_is_skipped_with_its_name(tmp_path: Path) -> None:
    """A zwidth-*.json that says it is a map but is not of a map's shape, or is no map at all:
    `runs import` names it and indexes the rest (exit 2); one that is not a map is not read."""
    runs = tmp_path / "runs"
    runs.mkdir()
    kind = '"kind": "rrsea-bench Z-width map"'
    (runs / "zwidth-high.json").write_text("{" + kind + ', "metrics": [1, 2]}')
    (runs / "zwidth-low.json").write_text("{" + kind + ', "metrics": {"points": 3}, "started_utc": "soon"}')
    (runs / "zwidth-medium.json").write_text('{"kind": "my own notes"}')   # not a map: not read
    good = {"kind": "rrsea-bench Z-width map", "protocol": "impedance_range", "configuration": "x",
            "started_utc": "2026-01-02T03:04:05+00:00", "record": {"unit": "SN-Z"},
            "metrics": {"largest_stable_stiffness_nm_per_rad": 42.0, "points": 3}}
    (runs / "zwidth-x.json").write_text(json.dumps(good))
    catalog = ("--catalog", str(tmp_path / "c.sqlite"))
    imported = invoke("import", str(runs), *catalog)
    assert imported.exit_code == 2, imported.output
    assert "zwidth-high.json: not of the shape" in imported.stderr
    assert "zwidth-low.json: started_utc: 'soon' is not an ISO 8601 time" in imported.stderr
    assert "zwidth-medium.json" not in imported.stderr
    entries = as_json("list", *catalog)
    assert [(e["unit_serial"], e["configuration"], e["analysis"]) for e in entries] == [
        ("SN-Z", "x", "zwidth")]
    shown = as_json("show", str(entries[0]["id"]), *catalog)
    assert shown["metrics"]["largest_stable_stiffness_nm_per_rad"]["value"] == 42.0
    assert shown["metrics"]["largest_stable_stiffness_nm_per_rad"]["unit"] == "N·m/rad"


# -- JUnit -----------------------------------------------------------------------------------------

# junit-10.xsd (Jenkins xUnit, the schema CI servers read), as rules: element -> (required
# attributes, optional attributes, allowed children).
JUNIT_RULES: dict[str, tuple[set[str], set[str], set[str]]] = {
    "testsuites": (set(), {"name", "time", "tests", "failures", "errors"}, {"testsuite"}),
    "testsuite": ({"name", "tests", "failures", "errors"},
                  {"group", "time", "skipped", "timestamp", "hostname", "id", "package", "file", "log",
                   "url"},
                  {"testsuite", "properties", "testcase", "system-out", "system-err"}),
    "properties": (set(), set(), {"property"}),
    "property": ({"name", "value"}, set(), set()),
    "testcase": ({"name"}, {"time", "classname", "group"},
                 {"skipped", "error", "failure", "system-out", "system-err"}),
    "failure": (set(), {"type", "message"}, set()),
    "error": (set(), {"type", "message"}, set()),
    "skipped": (set(), {"type", "message"}, set()),
    "system-out": (set(), set(), set()),
    "system-err": (set(), set(), set()),
}
SUREFIRE_TIME = re.compile(r"(([0-9]{0,3},)*[0-9]{3}|[0-9]{0,3})*(\.[0-9]*)?")


def check_junit_schema(element: ET.Element, parent: str | None = None) -> None:
    assert element.tag in JUNIT_RULES, element.tag
    required, optional, children = JUNIT_RULES[element.tag]
    assert required <= set(element.attrib), (element.tag, element.attrib)
    assert set(element.attrib) <= required | optional, (element.tag, element.attrib)
    if element.tag in ("testsuite", "testsuites") and "time" in element.attrib:
        assert SUREFIRE_TIME.fullmatch(element.get("time", "")), element.get("time")
    for child in element:
        assert child.tag in children, (element.tag, child.tag)
        check_junit_schema(child, element.tag)


def test_junit_has_a_case_per_run_and_checked_metric(tmp_path: Path) -> None:
    fail = {"protocol": "step", "outcome": "FAIL", "end_reason": "completed",
            "failures": ["overshoot_pct_6nm = 50.8, not ≤ 40"], "units": {"overshoot_pct_6nm": "%"},
            "checks": {"overshoot_pct_6nm": {"value": 50.8, "min": None, "max": 40.0, "pass": False},
                       "settling_time_s_6nm": {"value": 0.2, "min": None, "max": 0.5, "pass": True}}}
    nan = {"protocol": "chirp", "outcome": "FAIL", "end_reason": "completed", "failures": ["x"],
           "checks": {"phase_90_hz_high": {"value": None, "min": 5.0, "max": None, "pass": False}}}
    aborted = {"outcome": "ABORTED", "reason": "safety: torque 33 N·m > 32 N·m\x00", "samples": 10}
    error = {"outcome": "ERROR", "reason": "the analysis cannot run"}
    passed = {"protocol": "sine", "outcome": "PASS", "end_reason": "completed", "checks": {}}
    results = [RunResult.from_metrics(fail, tmp_path / "step", record=RunRecord(unit="SN-A", operator="ana"),
                                      wall_s=2.25),
               RunResult.from_metrics(nan, tmp_path),
               RunResult.from_metrics(aborted, tmp_path, name="collision"),
               RunResult.from_metrics(error, tmp_path, name="qs"),
               RunResult.from_metrics(passed, tmp_path, wall_s=1.5)]
    path = write_junit(results, tmp_path / "out.xml")
    root = ET.parse(path).getroot()
    check_junit_schema(root)
    suites = {s.get("name"): s for s in root}
    assert list(suites) == ["step", "chirp", "collision", "qs", "sine"]
    assert (root.get("tests"), root.get("failures"), root.get("errors")) == ("8", "4", "2")
    # The whole's time is the runs' sum (planted: the last run's alone passed the suite before).
    times = (root.get("time"), suites["step"].get("time"), suites["sine"].get("time"))
    assert times == ("3.750", "2.250", "1.500")
    step = suites["step"]
    assert [c.get("name") for c in step.iter("testcase")] == ["run", "overshoot_pct_6nm",
                                                              "settling_time_s_6nm"]
    assert step.find("testcase[@name='overshoot_pct_6nm']/failure").get("message").startswith(
        "overshoot_pct_6nm = 50.8 % (limits ≤ 40")
    assert step.find("testcase[@name='settling_time_s_6nm']/failure") is None
    properties = {p.get("name"): p.get("value") for p in step.iter("property")}
    assert properties == {"unit": "SN-A", "operator": "ana", "log": str(tmp_path / "step" / "run.mcap")}
    assert "not finite" in suites["chirp"].find("testcase[@name='phase_90_hz_high']/failure").get("message")
    assert suites["collision"].find("testcase/error").get("type") == "ABORTED"
    assert "\x00" not in suites["collision"].find("testcase/error").get("message")
    assert suites["qs"].find("testcase/error").get("type") == "ERROR"
    sine = suites["sine"].find("testcase")
    assert sine.get("time") == "1.500" and not list(sine)   # a pass: no failure, no error
