"""Oracles for the records (issue 31): properties of the lock, the log's format and the
catalogue, each written from what the property means, each catching a bug planted by hand that
once passed the whole suite (the plant is in each test's docstring).

The recovered log's end against its last sample: tests/log/test_log_recovery.py
(test_recover_writes_a_finished_indexed_copy; plant: log/recovery.py takes `iloc[0]` for the end)."""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from rrsea_bench.cli.app import app
from rrsea_bench.errors import ConfigError, DataError
from rrsea_bench.log.folder import RunFolder
from rrsea_bench.log.mcap_records import read_records
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.records.catalog import Catalog
from rrsea_bench.result import RunRecord
from rrsea_bench.runner import run_protocol
from tests.helpers.mcap_copy import rewrite

DATA = Path(__file__).parents[1] / "data"


@pytest.fixture(scope="module")
def a_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("oracle") / "R"
    run_protocol(load_protocol(DATA / "tiny_quasi_static.toml"), load_params("high"), "sim", out,
                 record=RunRecord(unit="SN-7"))
    return out / "run.mcap"


HOLDER = """
import sys
from pathlib import Path
from rrsea_bench.log.folder import RunFolder
folder = RunFolder(Path(sys.argv[1])).open()
print("holding", flush=True)
sys.stdin.read()   # until the test closes our stdin
folder.close()
"""


def test_a_second_process_cannot_write_into_a_folder_another_holds(tmp_path: Path) -> None:
    """Two processes against one lock: while one holds a run folder, the other is refused;
    once it lets go, the other gets it. Plant: log/folder.py takes fcntl.LOCK_SH for LOCK_EX
    (two runs then write one folder)."""
    folder = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "holding"
        with pytest.raises(ConfigError, match="another run is writing into"):
            RunFolder(folder).open()
    finally:
        assert holder.stdin is not None
        holder.stdin.close()
        holder.wait(timeout=60)
    assert holder.returncode == 0
    RunFolder(folder).open().close()   # free again


def _attachment_offsets(path: Path, name: str) -> tuple[int, int]:
    """Where attachment `name`'s record and its data start in the file, from the format: an
    attachment record's data follows its name, media type and data length (the MCAP spec)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    index = next(i for i in summary.attachment_indexes if i.name == name)
    raw = path.read_bytes()
    at = index.offset + 9 + 8 + 8                      # opcode, length; log and create time
    at += 4 + int.from_bytes(raw[at:at + 4], "little")  # name
    at += 4 + int.from_bytes(raw[at:at + 4], "little")  # media type
    return index.offset, at + 8                         # data length


def test_a_byte_flipped_in_an_attachment_is_found_by_its_crc(tmp_path: Path, a_log: Path) -> None:
    """Each kind of record our logs carry is checked when read: the chunks (their CRC and
    framing: tests/log/test_log_recovery.py), and the attachments, whose CRC covers the metrics.json
    the log holds as its record. Plant: runlog._take no longer checks an attachment's CRC."""
    raw = bytearray(a_log.read_bytes())
    record, at = _attachment_offsets(a_log, "metrics.json")
    assert raw[at:at + 1] == b"{"
    raw[at + 20] ^= 0x01
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(raw))
    with pytest.raises(DataError, match=rf"record at byte {record} is corrupt \(CRC mismatch\)"):
        read_records(flipped)
    records, damage = read_records(flipped, recover=True)
    assert damage is not None and not [a for a in records.attachments if a.name == "metrics.json"]
    assert len(load_run(flipped, recover=True).samples) == len(load_run(a_log).samples)


# The MCAP spec's opcodes (mcap.dev/spec), each record framed as opcode (1 byte), length (u64 LE).
RECORD_KINDS = {0x01: "header", 0x02: "footer", 0x03: "schema", 0x04: "channel", 0x06: "chunk",
                0x07: "message index", 0x08: "chunk index", 0x09: "attachment", 0x0A: "attachment index",
                0x0B: "statistics", 0x0C: "metadata", 0x0D: "metadata index", 0x0E: "summary offset",
                0x0F: "data end"}


def _records(raw: bytes) -> dict[str, tuple[int, int]]:
    """The first record of each kind: (offset, body length), walked by the spec's framing."""
    found: dict[str, tuple[int, int]] = {}
    at = 8                                        # after the magic
    while at < len(raw) - 8:
        opcode, length = raw[at], int.from_bytes(raw[at + 1:at + 9], "little")
        found.setdefault(RECORD_KINDS.get(opcode, hex(opcode)), (at, length))
        at += 9 + length
    return found


@pytest.mark.parametrize("kind", sorted(set(RECORD_KINDS.values())))
def test_a_bit_flipped_in_any_kind_of_record_is_found_and_recover_keeps_the_samples(
        tmp_path: Path, a_log: Path, kind: str) -> None:
    """A bit flipped in the middle of each kind of record our logs carry makes the log refused in
    one line (chunks and attachments by their own CRCs; the metadata, the message indexes and
    the header by the data section's CRC in DataEnd; the summary's schemas, channels, statistics
    and indexes, which other MCAP tools read instead of the data, by the footer's CRC of them),
    and `--recover` still reads every sample a flip outside a chunk left intact.
    Plants: the metadata (the run's unit, its parameters) flipped and read as if whole, which
    it was before DataEnd carried a CRC; mcap_records._check_summary not called."""
    raw = bytearray(a_log.read_bytes())
    records = _records(bytes(raw))
    assert kind in records, sorted(records)
    at, length = records[kind]
    raw[at + 9 + length // 2] ^= 0x04
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(raw))
    with pytest.raises(DataError) as refused:
        load_run(flipped)
    assert str(flipped) in str(refused.value) and "\n" not in str(refused.value)
    recovered = load_run(flipped, recover=True)
    if kind != "chunk":
        assert len(recovered.samples) == len(load_run(a_log).samples)


def test_a_catalogue_fed_runs_out_of_time_order_keeps_each_units_first_and_last(tmp_path: Path,
                                                                                 a_log: Path) -> None:
    """A unit's first and last seen are the earliest and the latest of its runs, in whatever
    order they are indexed (runs import walks folders by name, not by time), and its trend runs
    oldest first. Plants: catalog._saw_unit keeps the later time as first_seen; Catalog.trend
    ordered by `runs.c.id` (the order indexed) instead of the start."""
    times = ["2026-05-01T08:00:00+00:00", "2026-02-01T08:00:00+00:00", "2026-09-01T08:00:00+00:00"]
    logs = [rewrite(a_log, tmp_path / f"r{i}" / "run.mcap", metadata={"run": {"started_utc": t}})
            for i, t in enumerate(times)]
    with Catalog(tmp_path / "cat.sqlite") as cat:
        for log in logs:   # May, then February, then September
            cat.index_run(log)
        unit = {u["serial"]: u for u in cat.tables()["units"]}["SN-7"]
        metric = next(iter(cat.find(with_metrics=True)[0].metrics))
        trend = [entry.started_utc for entry, _ in cat.trend(metric, unit=["SN-7"])]
    assert trend == [dt.datetime(2026, 2, 1, 8), dt.datetime(2026, 5, 1, 8), dt.datetime(2026, 9, 1, 8)]
    assert unit["first_seen_utc"] == dt.datetime(2026, 2, 1, 8)
    assert unit["last_seen_utc"] == dt.datetime(2026, 9, 1, 8)


def _catalogue(tmp_path: Path, a_log: Path, started: dict[str, str]) -> Path:
    """A catalogue of copies of `a_log`, one a folder named by its key, each started at its time."""
    catalog = tmp_path / "cat.sqlite"
    with Catalog(catalog) as cat:
        for name, when in started.items():
            copy = rewrite(a_log, tmp_path / name / "run.mcap", metadata={"run": {"started_utc": when}})
            cat.index_run(copy)
    return catalog


def _listed(catalog: Path, *options: str) -> list[str]:
    """`runs list --json`: the folder name of each run, in the order listed."""
    listed = CliRunner().invoke(app, ["runs", "list", *options, "--json", "--catalog", str(catalog)])
    assert listed.exit_code == 0, listed.output
    return [Path(e["path"]).parent.name for e in json.loads(listed.stdout)]


def test_runs_list_and_find_give_the_newest_runs_first_and_limit_keeps_the_newest(
        tmp_path: Path, a_log: Path) -> None:
    """`runs list --limit N` is "the last N runs": newest first by when each run started, in
    whatever order they were indexed. The order below is written down by hand from the times.

    Planted: rrsea_bench/records/catalog.py, Catalog.find, `.order_by(runs.c.started_utc.desc(), …)`
    -> `.order_by(runs.c.started_utc, …)` (oldest first: `--limit 2` listed the two oldest runs)
    passed the suite before this test."""
    catalog = _catalogue(tmp_path, a_log, {
        "may": "2026-05-01T08:00:00+00:00", "feb": "2026-02-01T08:00:00+00:00",
        "sep": "2026-09-01T08:00:00+00:00", "jan": "2026-01-15T23:59:59-02:00"})  # Jan 16, 01:59:59 UTC
    with Catalog(catalog) as cat:
        assert [Path(e.path).parent.name for e in cat.find()] == ["sep", "may", "feb", "jan"]
        assert [Path(e.path).parent.name for e in cat.find(limit=2)] == ["sep", "may"]
    assert _listed(catalog, "--limit", "2") == ["sep", "may"]


def test_times_with_a_utc_offset_are_the_same_instants_in_the_catalogue(tmp_path: Path, a_log: Path) -> None:
    """ISO 8601: 10:00+02:00 is 08:00 UTC. Runs whose logs say when they started with an offset,
    and a `--since` given with one, compare as instants: worked out by hand, "a" started at
    07:30 UTC, "b" at 08:30 UTC, "c" at 09:00 UTC; since 08:00 UTC are b and c.

    Planted: rrsea_bench/records/schema.py, naive_utc, `when.astimezone(dt.UTC).replace(tzinfo=None)`
    -> `when.replace(tzinfo=None)` (the offset dropped, not applied: a local time stored as UTC)
    passed the suite before this test."""
    catalog = _catalogue(tmp_path, a_log, {"a": "2026-05-01T07:30:00+00:00", "b": "2026-05-01T10:30:00+02:00",
                                           "c": "2026-05-01T04:00:00-05:00"})
    with Catalog(catalog) as cat:
        started = {Path(e.path).parent.name: e.started_utc for e in cat.find()}
    assert started == {"a": dt.datetime(2026, 5, 1, 7, 30), "b": dt.datetime(2026, 5, 1, 8, 30),
                       "c": dt.datetime(2026, 5, 1, 9, 0)}
    assert _listed(catalog, "--since", "2026-05-01T10:00+02:00") == ["c", "b"]
    assert _listed(catalog, "--since", "2026-05-01T08:00") == ["c", "b"]   # no offset: UTC
    # The bounds are [since, until): a run that started at the very instant is in from `since`
    # and out until it (a day's runs by since = the day, until = the next, each run in one day).
    # Planted: `started_utc >= since` -> `>` passed the suite before these lines.
    assert _listed(catalog, "--since", "2026-05-01T10:30+02:00") == ["c", "b"]
    with Catalog(catalog) as cat:
        b_started = dt.datetime(2026, 5, 1, 8, 30, tzinfo=dt.UTC)
        assert [Path(e.path).parent.name for e in cat.find(until=b_started)] == ["a"]
        assert [Path(e.path).parent.name for e in cat.find(since=b_started)] == ["c", "b"]


def test_a_metric_or_limit_no_column_can_compare_is_indexed_as_no_value(a_log: Path, tmp_path: Path) -> None:
    """A metrics.json written by another tool with Python's default `json.dumps` may hold
    Infinity and NaN (ours is strict JSON: tests/test_records.py). SQLite keeps an infinite
    REAL, so a trend or a `runs find --where` against it would compare with infinity; the
    catalogue holds no value instead, for the metric and for each limit, and keeps the rest.

    Plant caught: records/schema.py as_float `x if math.isfinite(x)` -> `x if not math.isnan(x)`
    (the catalogue then held inf for the metric and the limit)."""
    payload = json.loads(load_run(a_log).attachments["metrics.json"])
    name = next(iter(payload["metrics"]))
    payload["metrics"].update({name: float("inf"), "extra_nan": float("nan"), "extra_ok": 2.5})
    payload.setdefault("checks", {})[name] = {"value": float("inf"), "min": float("-inf"), "max": 1e999,
                                              "pass": False}
    run = tmp_path / "R"
    rewrite(a_log, run / "run.mcap", attachments={"metrics.json": json.dumps(payload).encode()})
    assert json.loads(load_run(run / "run.mcap").attachments["metrics.json"])["metrics"][name] == float("inf")
    with Catalog(tmp_path / "c.sqlite") as cat:
        metrics = cat.get(cat.index_run(run)).metrics
    assert metrics[name].value is None and metrics[name].limit_min is None and metrics[name].limit_max is None
    assert metrics[name].passed is False
    assert metrics["extra_nan"].value is None and metrics["extra_ok"].value == 2.5
