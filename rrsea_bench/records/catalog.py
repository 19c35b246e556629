"""The run catalogue: every run, calibration and unit in one database, to find, compare and trend.

The MCAP logs stay the truth: `index_run` reads a run folder (its run.mcap, and metrics.json
where the log holds no verdict of its own) and `import_tree` rebuilds the catalogue from the logs.
One schema, written through SQLAlchemy Core, on two backends:

- SQLite (default, one file beside the runs: `runs/catalog.sqlite`). Not DuckDB: several run
  processes on one machine index their runs at the same moment, and DuckDB lets one process
  write to a database file at a time (another gets a lock error: its entry would be lost).
  SQLite in WAL mode with a busy timeout queues the writers (BEGIN IMMEDIATE) and lets readers
  read meanwhile; the queries here are small indexed lookups, where a row store is as fast.
- PostgreSQL (`postgresql://user@host/db`, through psycopg 3) for a lab whose benches share one.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import io
import json
import math
import os
import time
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import Connection, Engine

from rrsea_bench.errors import BenchError, ConfigError, DataError, redact
from rrsea_bench.measurements import declared
from rrsea_bench.types import Outcome

if TYPE_CHECKING:
    from rrsea_bench.log.reader import RunLog

SCHEMA_VERSION = "1"
DEFAULT_CATALOG = Path("runs") / "catalog.sqlite"
OUTCOMES = tuple(Outcome)
RECORD_KEYS = ("unit", "operator", "station", "note")   # the MCAP "record" metadata we read

meta = sa.MetaData()
runs = sa.Table(
    "runs", meta,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("path", sa.String(1024), nullable=False),        # the run's MCAP log, absolute
    sa.Column("started_utc", sa.DateTime, nullable=False),     # naive, UTC
    sa.Column("protocol", sa.String(200)),
    sa.Column("analysis", sa.String(64)),
    sa.Column("outcome", sa.String(16)),                       # OUTCOMES, or NULL: never judged
    sa.Column("backend", sa.String(64)),
    sa.Column("configuration", sa.String(200)),
    sa.Column("parameters_file", sa.String(1024)),
    sa.Column("parameters_sha256", sa.String(64)),             # of the file as the log attached it
    sa.Column("seed", sa.Integer),
    sa.Column("version", sa.String(64)),
    sa.Column("git_commit", sa.String(64)),
    sa.Column("unit_serial", sa.String(200)),
    sa.Column("operator", sa.String(200)),
    sa.Column("station", sa.String(200)),
    sa.Column("note", sa.Text),
    sa.Column("end_reason", sa.Text),
    sa.Column("samples", sa.Integer),
    sa.Column("sim_s", sa.Float),
    sa.Column("wall_s", sa.Float),
    sa.Column("indexed_utc", sa.DateTime, nullable=False),
    sa.UniqueConstraint("path", "started_utc", name="runs_path_started"),
    sa.Index("runs_unit_started", "unit_serial", "started_utc"),
    sa.Index("runs_protocol_started", "protocol", "started_utc"),
    sa.Index("runs_outcome_started", "outcome", "started_utc"),
    sa.Index("runs_started", "started_utc"),
)
metrics = sa.Table(
    "metrics", meta,
    sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
    sa.Column("name", sa.String(200), nullable=False),
    sa.Column("value", sa.Float),                              # NULL: not finite (the data did not define it)
    sa.Column("unit", sa.String(32), nullable=False, default=""),
    sa.Column("limit_min", sa.Float),                          # the protocol's limits, where it had any
    sa.Column("limit_max", sa.Float),
    sa.Column("passed", sa.Boolean),                           # NULL: no limit on it
    sa.PrimaryKeyConstraint("run_id", "name"),
    sa.Index("metrics_name_run", "name", "run_id"),
)
calibrations = sa.Table(
    "calibrations", meta,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("path", sa.String(1024), nullable=False),
    sa.Column("created_utc", sa.DateTime, nullable=False),     # when it was fitted
    sa.Column("unit_serial", sa.String(200)),
    sa.Column("fitted", sa.JSON, nullable=False),              # fitted values by name
    sa.Column("data_sha256", sa.String(64)),                   # of the data it was fitted to
    sa.Column("indexed_utc", sa.DateTime, nullable=False),
    sa.UniqueConstraint("path", "created_utc", name="calibrations_path_created"),
)
units = sa.Table(
    "units", meta,
    sa.Column("serial", sa.String(200), primary_key=True),
    sa.Column("first_seen_utc", sa.DateTime, nullable=False),
    sa.Column("last_seen_utc", sa.DateTime, nullable=False),
)
info = sa.Table(
    "catalog_info", meta,
    sa.Column("key", sa.String(64), primary_key=True),
    sa.Column("value", sa.String(200), nullable=False),
)
RUN_FIELDS = tuple(c.name for c in runs.columns)


@dataclass
class Metric:
    """One metric of a run, with its unit and, where the protocol set limits, its verdict."""

    name: str
    value: float | None
    unit: str = ""
    limit_min: float | None = None
    limit_max: float | None = None
    passed: bool | None = None


@dataclass
class RunEntry:
    """A run as the catalogue holds it (RUN_FIELDS), with its metrics when asked for."""

    fields: dict[str, Any]
    metrics: dict[str, Metric] = field(default_factory=dict)

    @property
    def id(self) -> int:
        return int(self.fields["id"])

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["fields"][name]
        except KeyError as cause:
            raise AttributeError(name) from cause

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON: times as ISO 8601 UTC, metrics by name."""
        out = {k: _json_value(v) for k, v in self.fields.items()}
        if self.metrics:
            out["metrics"] = {m.name: {k: v for k, v in vars(m).items() if k != "name"}
                              for m in self.metrics.values()}
        return out


@dataclass
class ImportReport:
    """What `import_tree` did: entries indexed, logs it could not read (one line each), pruned."""

    runs: list[int] = field(default_factory=list)
    calibrations: list[int] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)   # indexed, but not as their verdict said
    pruned: int = 0


# -- opening ---------------------------------------------------------------------------------------

def catalog_url(given: str | Path | None) -> sa.URL:
    """A `--catalog` value as an SQLAlchemy URL: a file path is SQLite, postgresql:// goes
    through psycopg 3 (SQLAlchemy's own default driver for it is psycopg2)."""
    text = str(given if given is not None else DEFAULT_CATALOG).strip()
    if not text:
        raise ConfigError("--catalog: empty")
    if "://" not in text:
        path = Path(text).expanduser()
        if path.is_dir():
            raise ConfigError(f"--catalog: {path} is a folder; give a file, e.g. {path / 'catalog.sqlite'}")
        return sa.URL.create("sqlite", database=str(path.absolute()))
    try:
        url = sa.make_url(text)
    except (sa.exc.ArgumentError, ValueError) as cause:   # ValueError: a port that is not a number
        raise ConfigError(f"--catalog: {redact(text)!r} is not a database URL (postgresql://user@host/db) "
                          "nor a file") from cause
    if url.get_backend_name() == "postgresql":
        return url.set(drivername="postgresql+psycopg") if url.drivername == "postgresql" else url
    if url.get_backend_name() == "sqlite":
        return url
    raise ConfigError(f"--catalog: {url.render_as_string(hide_password=True)}: only SQLite files and "
                      "postgresql:// servers are supported")


class Catalog:
    """A connection to the catalogue; `create` makes it (and its tables) where there is none."""

    def __init__(self, given: str | Path | None = None, *, create: bool = True) -> None:
        self.url = catalog_url(given)
        self.name = self.url.render_as_string(hide_password=True)
        if self.url.get_backend_name() == "sqlite":
            self.name = self.url.database or self.name
            self.engine = _sqlite_engine(self.url, create)
        else:
            try:
                self.engine = sa.create_engine(self.url, pool_pre_ping=True)
            except ModuleNotFoundError as e:
                raise ConfigError(f"--catalog {self.name}: PostgreSQL needs {e.name}: "
                                  "pip install 'rrsea-bench[lab]'") from e
        with self._errors():
            self._prepare(create)

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> Catalog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writing ---------------------------------------------------------------------------------

    def index_run(self, run_dir: str | Path, *, unit: str | None = None, operator: str | None = None,
                  station: str | None = None, note: str | None = None, log: RunLog | None = None) -> int:
        """Index one run (a folder holding run.mcap, or the log itself) and return its id.
        Re-indexing the same log (same path, same start) replaces its entry and keeps its id;
        the overrides fill what the log's "record" metadata lacks. `log`: that log, already
        read (the runner's), so that it is not read again."""
        entry, found = read_run(run_dir, log)
        given = {"unit_serial": unit, "operator": operator, "station": station, "note": note}
        entry.update({k: v for k, v in given.items() if v is not None})
        _check_columns(entry, [], Path(run_dir))
        return self._index_entry(entry, found)

    def _index_entry(self, entry: dict[str, Any], found: dict[str, Any]) -> int:
        calibration = found.pop("calibration", None)
        with self._writing() as conn:
            run_id = self._upsert_run(conn, entry, found["metrics"])
            if calibration is not None:
                self._upsert_calibration(conn, calibration)
        return run_id

    def index_calibration(self, path: str | Path, *, unit: str | None = None) -> int:
        """Index a parameter file written by `calib fit` (one with a [calibration] table);
        `unit` fills the serial where the file names none."""
        entry = read_calibration_file(Path(path))
        entry["unit_serial"] = entry["unit_serial"] or unit
        with self._writing() as conn:
            return self._upsert_calibration(conn, entry)

    def import_tree(self, root: str | Path) -> ImportReport:
        """Rebuild the catalogue from the logs under `root` (recursively): index every MCAP log
        and calibration file there, and forget entries under `root` whose log is gone."""
        root = Path(root)
        if not root.is_dir():
            raise ConfigError(f"{root}: no such folder" if not root.exists() else f"{root}: not a folder")
        report = ImportReport()
        for log in sorted(root.rglob("*.mcap")):
            try:
                entry, found = read_run(log)
            except DataError as e:   # one bad log: said, and the others indexed
                report.skipped.append(str(e))
                continue
            if found.get("warning"):
                report.warnings.append(found["warning"])
            report.runs.append(self._index_entry(entry, found))
        for toml in sorted(root.rglob("*.toml")):
            if _has_calibration(toml):
                try:
                    report.calibrations.append(self.index_calibration(toml))
                except BenchError as e:
                    report.skipped.append(str(e))
        report.pruned = self._prune(root.absolute())
        return report

    # -- reading ---------------------------------------------------------------------------------

    def find(self, *, unit: Sequence[str] = (), protocol: Sequence[str] = (), outcome: Sequence[str] = (),
             since: dt.datetime | None = None, until: dt.datetime | None = None,
             limit: int | None = None, with_metrics: bool = False) -> list[RunEntry]:
        """Runs matching every filter given (each a list: any of its values), newest first."""
        q = sa.select(runs)
        if unit:
            q = q.where(runs.c.unit_serial.in_(list(unit)))
        if protocol:
            q = q.where(runs.c.protocol.in_(list(protocol)))
        if outcome:
            # "unjudged": the runs `runs list` shows so, no verdict stored (cut short, damaged).
            bad = [o for o in outcome if o.upper() not in OUTCOMES and o.lower() != "unjudged"]
            if bad:
                raise ConfigError(f"--outcome: {bad[0]!r} is not one of: {', '.join(OUTCOMES)}, unjudged")
            judged = runs.c.outcome.in_([o.upper() for o in outcome if o.lower() != "unjudged"])
            unjudged = any(o.lower() == "unjudged" for o in outcome)
            q = q.where(sa.or_(judged, runs.c.outcome.is_(None)) if unjudged else judged)
        if since is not None:
            q = q.where(runs.c.started_utc >= _naive_utc(since))
        if until is not None:
            q = q.where(runs.c.started_utc < _naive_utc(until))
        q = q.order_by(runs.c.started_utc.desc(), runs.c.id.desc())
        if limit is not None:
            q = q.limit(limit)
        with self._reading() as conn:
            found = [RunEntry(dict(r._mapping)) for r in conn.execute(q)]
            if with_metrics:
                self._attach_metrics(conn, found)
        return found

    def get(self, run_id: int) -> RunEntry:
        """One run with its metrics; an unknown id is a ConfigError."""
        if not 0 < run_id < 2**63:   # no database integer holds it: no such run
            raise ConfigError(f"run {run_id}: not in the catalogue {self.name}")
        with self._reading() as conn:
            row = conn.execute(sa.select(runs).where(runs.c.id == run_id)).first()
            if row is None:
                raise ConfigError(f"run {run_id}: not in the catalogue {self.name}")
            entry = RunEntry(dict(row._mapping))
            self._attach_metrics(conn, [entry])
        return entry

    def trend(self, metric: str, unit: Sequence[str] = ()) -> list[tuple[RunEntry, Metric]]:
        """Every run that measured `metric` (of these units, if given), oldest first; the runs
        carry only id, start, unit, protocol, outcome and path."""
        about = (runs.c.id, runs.c.started_utc, runs.c.unit_serial, runs.c.protocol, runs.c.outcome,
                 runs.c.path)
        q = (sa.select(*about, metrics.c.value, metrics.c.unit, metrics.c.limit_min, metrics.c.limit_max,
                       metrics.c.passed)
             .join(metrics, metrics.c.run_id == runs.c.id).where(metrics.c.name == metric)
             .order_by(runs.c.started_utc, runs.c.id))
        if unit:
            q = q.where(runs.c.unit_serial.in_(list(unit)))
        with self._reading() as conn:
            rows = conn.execute(q).all()
            if not rows:
                known = conn.execute(sa.select(metrics.c.name).distinct().order_by(metrics.c.name)
                                     .limit(40)).scalars().all()
                which = f" of unit {', '.join(unit)}" if unit else ""
                raise ConfigError(f"metric {metric!r}: no run{which} in {self.name} measured it"
                                  + (f" (known: {', '.join(known)})" if known else ""))
        n = len(about)
        return [(RunEntry(dict(zip((c.name for c in about), r[:n], strict=True))), Metric(metric, *r[n:]))
                for r in rows]

    def tables(self) -> dict[str, list[dict[str, Any]]]:
        """Every table's rows, for an export."""
        with self._reading() as conn:
            return {t.name: [dict(r._mapping) for r in conn.execute(sa.select(t))]
                    for t in (runs, metrics, calibrations, units)}

    def count(self) -> int:
        with self._reading() as conn:
            return int(conn.execute(sa.select(sa.func.count()).select_from(runs)).scalar_one())

    # -- internals -------------------------------------------------------------------------------

    def _prepare(self, create: bool) -> None:
        # Under the write lock (SQLite), or tried again (PostgreSQL): several processes opening
        # a new catalogue at once must not both create a table, nor fail when another did.
        for attempt in (1, 2):
            try:
                self._check_schema(create)
                return
            except (sa.exc.IntegrityError, sa.exc.ProgrammingError):
                if attempt == 2 or self.engine.dialect.name == "sqlite":
                    raise

    def _check_schema(self, create: bool) -> None:
        with self._writing(raw=True) as conn:
            if create:
                meta.create_all(conn, checkfirst=True)
            elif not sa.inspect(conn).has_table("runs"):
                raise DataError(f"{self.name}: not a run catalogue (no 'runs' table); "
                                "`rrsea-bench runs import DIR` builds one")
            version = conn.execute(sa.select(info.c.value).where(info.c.key == "schema")).scalar()
            if version is None:
                conn.execute(sa.insert(info).values(key="schema", value=SCHEMA_VERSION))
            elif version != SCHEMA_VERSION:
                raise DataError(f"{self.name}: catalogue schema {version}, this version reads "
                                f"{SCHEMA_VERSION}; rebuild it from the logs with `runs import DIR`")

    def _upsert_run(self, conn: Connection, entry: dict[str, Any], found: list[Metric]) -> int:
        # A seed past the column's integer (PostgreSQL's INTEGER is 32-bit, SQLite's 64) is kept
        # by the log alone: NULL here, rather than the run left out.
        bits = 63 if conn.dialect.name == "sqlite" else 31
        if entry.get("seed") is not None and not -2**bits <= entry["seed"] < 2**bits:
            entry = {**entry, "seed": None}
        insert = _insert_for(conn)(runs).values(**entry)
        keys = ("path", "started_utc")
        insert = insert.on_conflict_do_update(
            index_elements=list(keys), set_={k: insert.excluded[k] for k in entry if k not in keys})
        run_id = int(conn.execute(insert.returning(runs.c.id)).scalar_one())
        conn.execute(sa.delete(metrics).where(metrics.c.run_id == run_id))
        if found:
            conn.execute(sa.insert(metrics), [{"run_id": run_id, **vars(m)} for m in found])
        if entry.get("unit_serial"):
            self._saw_unit(conn, entry["unit_serial"], entry["started_utc"])
        return run_id

    def _upsert_calibration(self, conn: Connection, entry: dict[str, Any]) -> int:
        insert = _insert_for(conn)(calibrations).values(**entry)
        keys = ("path", "created_utc")
        insert = insert.on_conflict_do_update(
            index_elements=list(keys), set_={k: insert.excluded[k] for k in entry if k not in keys})
        cal_id = int(conn.execute(insert.returning(calibrations.c.id)).scalar_one())
        if entry.get("unit_serial"):
            self._saw_unit(conn, entry["unit_serial"], entry["created_utc"])
        return cal_id

    def _saw_unit(self, conn: Connection, serial: str, when: dt.datetime) -> None:
        insert = _insert_for(conn)(units).values(serial=serial, first_seen_utc=when, last_seen_utc=when)
        new = insert.excluded
        insert = insert.on_conflict_do_update(index_elements=["serial"], set_={
            "first_seen_utc": sa.case((new.first_seen_utc < units.c.first_seen_utc, new.first_seen_utc),
                                      else_=units.c.first_seen_utc),
            "last_seen_utc": sa.case((new.last_seen_utc > units.c.last_seen_utc, new.last_seen_utc),
                                     else_=units.c.last_seen_utc)})
        conn.execute(insert)

    def _prune(self, root: Path) -> int:
        """Forget runs under `root` whose log is no longer there."""
        prefix = str(root).rstrip("/") + "/"
        with self._writing() as conn:
            rows = conn.execute(sa.select(runs.c.id, runs.c.path)
                                .where(runs.c.path.startswith(prefix, autoescape=True))).all()
            gone = [r.id for r in rows if not Path(r.path).is_file()]
            if gone:
                conn.execute(sa.delete(metrics).where(metrics.c.run_id.in_(gone)))
                conn.execute(sa.delete(runs).where(runs.c.id.in_(gone)))
        return len(gone)

    def _attach_metrics(self, conn: Connection, entries: list[RunEntry]) -> None:
        by_id = {e.id: e for e in entries}
        ids = list(by_id)
        for start in range(0, len(ids), 500):  # bound the IN list
            q = (sa.select(metrics.c.run_id, metrics.c.name, metrics.c.value, metrics.c.unit,
                           metrics.c.limit_min, metrics.c.limit_max, metrics.c.passed)
                 .where(metrics.c.run_id.in_(ids[start:start + 500]))
                 .order_by(metrics.c.run_id, metrics.c.name))
            for run_id, *values in conn.execute(q):
                by_id[run_id].metrics[values[0]] = Metric(*values)

    @contextlib.contextmanager
    def _writing(self, raw: bool = False) -> Iterator[Connection]:
        """A write transaction: BEGIN IMMEDIATE on SQLite, so that a writer queues behind the
        others (busy timeout) and never fails halfway. `raw` leaves database errors as they are."""
        with contextlib.nullcontext() if raw else self._errors(), self.engine.connect() as conn:
            conn.execution_options(catalog_write=True)
            with conn.begin():
                yield conn

    @contextlib.contextmanager
    def _reading(self) -> Iterator[Connection]:
        with self._errors(), self.engine.connect() as conn:
            yield conn

    @contextlib.contextmanager
    def _errors(self) -> Iterator[None]:
        """Database errors as one line naming the catalogue."""
        try:
            yield
        except sa.exc.DBAPIError as e:
            reason = str(e.orig).strip().splitlines()[0] if e.orig is not None else type(e).__name__
            if "readonly" in reason or "read-only" in reason:   # SQLite's, and PostgreSQL's own
                raise ConfigError(f"--catalog {self.name}: read-only, nothing indexed ({reason})") from e
            if "file is not a database" in reason:
                raise DataError(f"{self.name}: not an SQLite catalogue ({reason})") from e
            if self.engine.dialect.name != "sqlite" and isinstance(e, sa.exc.OperationalError):
                raise ConfigError(f"--catalog {self.name}: cannot connect ({reason})") from e
            raise DataError(f"{self.name}: {reason}") from e


def record_run(run_dir: str | Path, catalog: str | Path | None = None, *, log: RunLog | None = None,
               **overrides: str | None) -> str | None:
    """Index a run just made (for the runner and `run all`; `log` is its log as the runner read
    it back): None when indexed, else one line to warn with. A catalogue that cannot be written
    never fails a run: the log holds it all, and `runs import` indexes it later."""
    try:
        with Catalog(catalog) as cat:
            cat.index_run(run_dir, log=log, **overrides)
    except BenchError as e:
        return f"not in the catalogue: {e} (`rrsea-bench runs import` adds it later)"
    return None


def _wal(dbapi: Any, cur: Any) -> None:
    """WAL mode, waiting as a writer would: switching a new file to WAL needs it alone for a
    moment, and SQLite answers "database is locked" at once, not after the busy timeout, while
    another connection holds it (several runs opening a new catalogue together)."""
    give_up = time.monotonic() + 60.0
    while True:
        try:
            cur.execute("PRAGMA journal_mode = WAL")
            return
        except dbapi.OperationalError as e:
            if "locked" not in str(e) or time.monotonic() > give_up:
                raise
            time.sleep(0.01)


def _sqlite_engine(url: sa.URL, create: bool) -> Engine:
    path = Path(url.database or "")
    if not create and not path.is_file():
        raise ConfigError(f"--catalog: no catalogue at {path}; `rrsea-bench runs import DIR` builds one")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--catalog: cannot create {path.parent} ({e.strerror})") from e
    engine = sa.create_engine(url, connect_args={"timeout": 60.0})

    @event.listens_for(engine, "connect")
    def _connect(dbapi: Any, record: Any) -> None:
        # SQLAlchemy's recipe for SQLite transactions: the driver emits no BEGIN of its own, we do.
        dbapi.isolation_level = None
        cur = dbapi.cursor()
        cur.execute("PRAGMA busy_timeout = 60000")   # writers wait for each other, up to a minute
        _wal(dbapi, cur)                             # readers never block the writer, nor it them
        cur.execute("PRAGMA foreign_keys = ON")
        cur.close()

    @event.listens_for(engine, "begin")
    def _begin(conn: Connection) -> None:
        # A deferred transaction that read first cannot wait for the write lock (SQLITE_BUSY at
        # once); IMMEDIATE takes it up front, so a writer only ever waits.
        write = conn.get_execution_options().get("catalog_write", False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")

    return engine


def _insert_for(conn: Connection) -> Any:
    return postgresql.insert if conn.dialect.name == "postgresql" else sqlite.insert


# -- reading a run folder --------------------------------------------------------------------------

def read_run(run_dir: str | Path, log: RunLog | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """A run's catalogue entry (runs columns) and what goes with it ({"metrics": [Metric],
    "calibration": calibrations columns or None}), from its log (read here unless given) and,
    where the log holds no verdict, the metrics.json beside it. Raises DataError, naming the
    log, for a log or metrics.json whose records are not of the shape rrsea-bench writes, or
    whose values the catalogue cannot hold as they are."""
    where = Path(run_dir)
    try:
        os.fsencode(where).decode("utf-8")
    except UnicodeDecodeError as cause:
        name = os.fsencode(where).decode("utf-8", "backslashreplace")
        raise DataError(f"{name}: its name is not UTF-8; a catalogue cannot hold it") from cause
    try:
        entry, found = _read_run(where, log)
    except (TypeError, ValueError, AttributeError, KeyError, OverflowError, RecursionError) as e:
        # A crafted or foreign record (a list where an object goes, a number past any range).
        raise DataError(f"{where}: a record is not of the shape rrsea-bench writes "
                        f"({type(e).__name__}: {str(e)[:120]})") from e
    _check_columns(entry, found["metrics"], where)
    return entry, found


def _check_columns(entry: dict[str, Any], metrics: list[Metric], where: Path) -> None:
    """Every value fits its column as it is (no database truncates or refuses it halfway)."""
    for name, value in entry.items():
        length = getattr(runs.c[name].type, "length", None)
        if isinstance(value, str) and length is not None and len(value) > length:
            raise DataError(f"{where}: {name} is {len(value)} characters, more than the catalogue's {length}")
    for m in metrics:
        if len(m.name) > 200 or len(m.unit) > 32:
            raise DataError(f"{where}: metric {m.name[:60]!r}: its name or unit is too long "
                            f"for the catalogue (200, 32 characters)")


def _read_run(given: Path, log: RunLog | None) -> tuple[dict[str, Any], dict[str, Any]]:
    log_path = given / "run.mcap" if given.is_dir() else given
    if given.is_dir() and not log_path.is_file():
        raise DataError(f"{given}: no run.mcap in this folder")
    if log is None:
        from rrsea_bench.log.reader import load_run  # here: runlog is heavy, and only indexing needs it

        log = load_run(log_path, recover=True)
    run_meta = log.metadata.get("run", {})
    record = log.metadata.get("record", {})
    started = _parse_time(run_meta.get("started_utc"), f"{log_path}: metadata run.started_utc")
    if started is None:  # an old or foreign log: the first message's time is when it started
        started = _file_time(log_path)
    payload = _verdict(log, log_path)
    excitation = log.config.get("excitation", {})
    analysis = payload.get("analysis") or log.config.get("protocol", {}).get("analysis")
    outcome = payload.get("outcome") or record.get("outcome")
    if outcome is None and log.end_reason not in (None, "completed"):
        outcome = Outcome.ABORTED
    warning = None
    if outcome is not None and ((log.damage is not None and log.damage.corrupt) or log.event("recovered")):
        # Samples lost inside the log since its verdict: the verdict is not the log's any more.
        warning = f"{log.warning()}; indexed unjudged (`rrsea-bench recover` it, then `analyze` the copy)"
        outcome = None
    elif outcome in (Outcome.PASS, Outcome.FAIL) and (log.end_reason != "completed" or not len(log.samples)):
        warning = (f"{log_path}: a recorded {outcome} the log does not back ("
                   + ("no samples" if not len(log.samples) else f"ended: {log.end_reason or 'no end event'}")
                   + "); indexed unjudged")
        outcome = None
    attached = {name: data for name, data in log.attachments.items() if name.startswith("calib/")}
    parameters_file = run_meta.get("parameters_file") or None
    sha = next((hashlib.sha256(d).hexdigest() for d in attached.values()), None)
    state_messages = len(log.samples)  # one a message on /sea/state
    end = log.event("end") or {}
    entry: dict[str, Any] = {
        "path": str(log_path.absolute()),
        "started_utc": started,
        "protocol": run_meta.get("protocol") or payload.get("protocol")
        or log.config.get("protocol", {}).get("name"),
        "analysis": analysis,
        "outcome": outcome,
        "backend": run_meta.get("backend") or log.config.get("backend"),
        "configuration": run_meta.get("configuration"),
        "parameters_file": parameters_file,
        "parameters_sha256": sha,
        "seed": _int(run_meta.get("seed", log.config.get("seed"))),
        "version": run_meta.get("version") or log.config.get("version"),
        "git_commit": run_meta.get("git_commit"),
        "unit_serial": record.get("unit") or None,
        "operator": record.get("operator") or None,
        "station": record.get("station") or None,
        "note": record.get("note") or None,
        "end_reason": log.end_reason or payload.get("end_reason") or payload.get("reason"),
        "samples": state_messages,
        "sim_s": _float(end.get("t_s")) if end else (float(log.samples["t_s"].iloc[-1])
                                                      if len(log.samples) else None),
        "wall_s": _float(record.get("wall_s")),
        "indexed_utc": _naive_utc(dt.datetime.now(dt.UTC)),
    }
    known = declared(analysis or "", excitation)
    found = {"metrics": _metrics(payload, known),
             "calibration": _calibration_of_run(log.config.get("params", {}), parameters_file, record),
             "warning": warning}
    return entry, found


def _verdict(log: Any, log_path: Path) -> dict[str, Any]:
    """The run's metrics.json: attached to the log (the log is the record), else beside it."""
    if "metrics.json" in log.attachments:
        return _load_json(log.attachments["metrics.json"], f"{log_path}: attachment metrics.json")
    beside = log_path.with_name("metrics.json")
    if log_path.name == "run.mcap" and beside.is_file():
        try:
            return _load_json(beside.read_bytes(), str(beside))
        except OSError as e:
            raise DataError(f"{beside}: cannot read ({e.strerror})") from e
    return {}


def _load_json(data: bytes, where: str) -> dict[str, Any]:
    try:
        payload = json.loads(data)
    except (ValueError, UnicodeDecodeError) as e:
        raise DataError(f"{where}: not JSON ({e})") from e
    if not isinstance(payload, dict):
        raise DataError(f"{where}: not a JSON object")
    return payload


def _metrics(payload: dict[str, Any], known: dict[str, Any]) -> list[Metric]:
    """Metrics, timing figures and checks of a metrics.json (schemas 2 and 3, or the flat schema 1)."""
    units = payload.get("units", {}) if isinstance(payload.get("units"), dict) else {}
    values: dict[str, Any] = dict(payload.get("metrics") or {})
    values.update({f"timing.{k}": v for k, v in (payload.get("timing") or {}).items()})
    checks = payload.get("checks") or {}
    for name, check in checks.items():  # a limit on something not among the metrics (a timing bound)
        values.setdefault(name, check.get("value") if isinstance(check, dict) else None)
    out = []
    for name, value in values.items():
        given = checks.get(name)
        check = given if isinstance(given, dict) else {}
        unit = units.get(name) or (known[name].unit if name in known else "")
        out.append(Metric(str(name), _float(value), str(unit), _float(check.get("min")),
                          _float(check.get("max")),
                          bool(check["pass"]) if check.get("pass") is not None else None))
    return out


def _calibration_of_run(params: dict[str, Any], path: str | None,
                        record: dict[str, str]) -> dict[str, Any] | None:
    """The calibration a run used, as its log recorded the parameters (None: a nominal file)."""
    calibration = params.get("calibration") or {}
    if not calibration or not path:
        return None
    return _calibration_entry(calibration, params, path, f"{path} [calibration]")


def read_calibration_file(path: Path) -> dict[str, Any]:
    """A calibration file's catalogue entry; a file without [calibration] is a ConfigError."""
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from e
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not TOML ({e})") from e
    calibration = table.get("calibration")
    if not isinstance(calibration, dict) or not calibration:
        raise ConfigError(f"{path}: no [calibration] table; not a file `calib fit` wrote")
    return _calibration_entry(calibration, table, str(path.absolute()), f"{path} [calibration]")


def _calibration_entry(calibration: dict[str, Any], table: dict[str, Any], path: str,
                       where: str) -> dict[str, Any]:
    created = _parse_time(calibration.get("fitted_utc"), f"{where}.fitted_utc")
    fitted = calibration.get("parameters") or {}
    if isinstance(calibration.get("dynamics"), dict):
        fitted = {**fitted, **{f"dynamics.{k}": v for k, v in
                               (calibration["dynamics"].get("parameters") or {}).items()}}
        created = created or _parse_time(calibration["dynamics"].get("fitted_utc"), f"{where}.dynamics")
    serial = calibration.get("unit") or table.get("unit") or None
    return {"path": path, "created_utc": created or _naive_utc(dt.datetime(1970, 1, 1, tzinfo=dt.UTC)),
            "unit_serial": str(serial) if serial else None,
            "fitted": {k: _float(v) for k, v in fitted.items()},
            "data_sha256": calibration.get("data_sha256"),
            "indexed_utc": _naive_utc(dt.datetime.now(dt.UTC))}


def _has_calibration(path: Path) -> bool:
    try:
        return b"[calibration" in path.read_bytes()
    except OSError:
        return False


# -- small conversions -----------------------------------------------------------------------------

def parse_since(text: str, option: str = "--since") -> dt.datetime:
    """A date or an ISO 8601 time (UTC unless it says otherwise)."""
    try:
        when = dt.datetime.fromisoformat(text.strip())
    except ValueError as cause:
        raise ConfigError(f"{option}: {text!r} is not a date (YYYY-MM-DD) or an ISO 8601 time") from cause
    when = when if when.tzinfo else when.replace(tzinfo=dt.UTC)
    try:
        when.astimezone(dt.UTC)
    except OverflowError as cause:   # 9999-12-31T23:00-12:00 is past the year 9999 in UTC
        raise ConfigError(f"{option}: {text!r} is beyond the years 1-9999 in UTC") from cause
    return when


def _parse_time(text: Any, where: str) -> dt.datetime | None:
    if text in (None, ""):
        return None
    try:
        when = dt.datetime.fromisoformat(str(text))
    except ValueError as cause:
        raise DataError(f"{where}: {text!r} is not an ISO 8601 time") from cause
    return _naive_utc(when)


def _naive_utc(when: dt.datetime) -> dt.datetime:
    """Stored as naive UTC: SQLite keeps no time zone, and both backends compare alike."""
    return when.astimezone(dt.UTC).replace(tzinfo=None) if when.tzinfo else when


def _file_time(path: Path) -> dt.datetime:
    return _naive_utc(dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC))


def _float(value: Any) -> float | None:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _int(value: Any) -> int | None:
    try:
        return int(value)
    except (TypeError, ValueError):
        return None


def _json_value(value: Any) -> Any:
    if isinstance(value, dt.datetime):
        return value.replace(tzinfo=dt.UTC).isoformat(timespec="seconds")
    return value


def to_parquet(catalog: Catalog, out_dir: Path) -> list[Path]:
    """Every table as a Parquet file in `out_dir` (runs, metrics, calibrations, units), each
    written whole or not at all."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from rrsea_bench.log.folder import write_derived

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--parquet: cannot create {out_dir} ({e.strerror})") from e
    if not out_dir.is_dir():
        raise ConfigError(f"--parquet: {out_dir} is not a folder")
    written = []
    for name, rows in catalog.tables().items():
        table = meta.tables[name]
        schema = pa.schema([pa.field(c.name, _arrow_type(c.type)) for c in table.columns])
        if name == "calibrations":  # JSON as text: Parquet has no type for a free-form mapping
            rows = [{**r, "fitted": json.dumps(r["fitted"])} for r in rows]
        data = pa.Table.from_pylist(rows, schema=schema)
        buffer = io.BytesIO()
        pq.write_table(data, buffer)
        written.append(write_derived(out_dir / f"{name}.parquet", buffer.getvalue(), "--parquet"))
    return written


def _arrow_type(kind: sa.types.TypeEngine[Any]) -> Any:
    import pyarrow as pa

    if isinstance(kind, sa.Boolean):
        return pa.bool_()
    if isinstance(kind, sa.Integer):
        return pa.int64()
    if isinstance(kind, sa.Float):
        return pa.float64()
    if isinstance(kind, sa.DateTime):
        return pa.timestamp("us", tz="UTC")
    return pa.string()
