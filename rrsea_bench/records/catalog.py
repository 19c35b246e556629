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
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import Connection, Engine

from rrsea_bench.errors import BenchError, ConfigError, DataError, redact
from rrsea_bench.records.ingest import (
    MAP_FILES,
    check_columns,
    has_calibration,
    is_map,
    read_calibration_file,
    read_map,
    read_run,
)
from rrsea_bench.records.schema import (
    OUTCOMES,
    SCHEMA_VERSION,
    Metric,
    RunEntry,
    calibrations,
    info,
    meta,
    metrics,
    naive_utc,
    runs,
    units,
)

if TYPE_CHECKING:
    from rrsea_bench.log.reader import RunLog

DEFAULT_CATALOG = Path("runs") / "catalog.sqlite"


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
    """A connection to the catalogue; `create` makes it (and its tables) where there is none.

    Opening raises ConfigError for a `given` that names no catalogue (a folder, a URL of another
    database, a server that does not answer, a read-only file to write, no catalogue and not
    `create`) and DataError for a file that is not one (another SQLite database, a newer schema).
    A query raises ConfigError for what it was asked (an unknown run id, outcome or metric)."""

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
        """Index one run (a folder holding run.mcap, or the log itself) and return its id;
        DataError for a log that cannot be read, ConfigError for a field too long to keep.
        Re-indexing the same log (same path, same start) replaces its entry and keeps its id;
        the overrides fill what the log's "record" metadata lacks. `log`: that log, already
        read (the runner's), so that it is not read again."""
        entry, found = read_run(run_dir, log)
        given = {"unit_serial": unit, "operator": operator, "station": station, "note": note}
        entry.update({k: v for k, v in given.items() if v is not None})
        check_columns(entry, [], Path(run_dir))
        return self._index_entry(entry, found)

    def _index_entry(self, entry: dict[str, Any], found: dict[str, Any]) -> int:
        calibration = found.pop("calibration", None)
        with self._writing() as conn:
            run_id = self._upsert_run(conn, entry, found["metrics"])
            if calibration is not None:
                self._upsert_calibration(conn, calibration)
        return run_id

    def index_map(self, path: str | Path) -> int:
        """Index one Z-width map (a zwidth-<config>.json `run impedance_range` wrote) as an entry
        of its own (analysis "zwidth", its figures as metrics) and return its id; DataError for
        a file that is not a map's record. Re-indexing it replaces its entry and keeps its id."""
        return self._index_entry(*read_map(path))

    def index_calibration(self, path: str | Path, *, unit: str | None = None) -> int:
        """Index a parameter file written by `calib fit` (one with a [calibration] table);
        `unit` fills the serial where the file names none."""
        entry = read_calibration_file(Path(path))
        entry["unit_serial"] = entry["unit_serial"] or unit
        with self._writing() as conn:
            return self._upsert_calibration(conn, entry)

    def import_tree(self, root: str | Path) -> ImportReport:
        """Rebuild the catalogue from the logs under `root` (recursively): index every MCAP log,
        Z-width map and calibration file there, and forget entries under `root` whose file is gone."""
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
        for map_path in sorted(root.rglob(MAP_FILES)):
            if is_map(map_path):
                try:
                    report.runs.append(self.index_map(map_path))
                except DataError as e:
                    report.skipped.append(str(e))
        for toml in sorted(root.rglob("*.toml")):
            if has_calibration(toml):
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
            q = q.where(runs.c.started_utc >= naive_utc(since))
        if until is not None:
            q = q.where(runs.c.started_utc < naive_utc(until))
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

    def trend(self, metric: str, unit: Sequence[str] = (),
              configuration: Sequence[str] = ()) -> list[tuple[RunEntry, Metric]]:
        """Every run (or map) that measured `metric` (of these units and spring configurations,
        if given), oldest first; the entries carry only id, start, unit, configuration, protocol,
        outcome and path. A metric none measured is a ConfigError naming those that are known."""
        about = (runs.c.id, runs.c.started_utc, runs.c.unit_serial, runs.c.configuration, runs.c.protocol,
                 runs.c.outcome, runs.c.path)
        q = (sa.select(*about, metrics.c.value, metrics.c.unit, metrics.c.limit_min, metrics.c.limit_max,
                       metrics.c.passed)
             .join(metrics, metrics.c.run_id == runs.c.id).where(metrics.c.name == metric)
             .order_by(runs.c.started_utc, runs.c.id))
        if unit:
            q = q.where(runs.c.unit_serial.in_(list(unit)))
        if configuration:
            q = q.where(runs.c.configuration.in_(list(configuration)))
        with self._reading() as conn:
            rows = conn.execute(q).all()
            if not rows:
                known = conn.execute(sa.select(metrics.c.name).distinct().order_by(metrics.c.name)
                                     .limit(40)).scalars().all()
                which = " ".join(part for part in (f"of unit {', '.join(unit)}" if unit else "",
                                                   f"on {', '.join(configuration)}" if configuration else "")
                                 if part)
                raise ConfigError(f"metric {metric!r}: no run{' ' + which if which else ''} in {self.name} "
                                  "measured it" + (f" (known: {', '.join(known)})" if known else ""))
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

