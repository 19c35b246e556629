"""What a run folder (its run.mcap, and metrics.json where the log holds no verdict of its own),
a Z-width map (zwidth-<config>.json) and a calibration file hold, as the catalogue's entries:
read, checked against its columns."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rrsea_bench.errors import ConfigError, DataError
from rrsea_bench.measurements import ZWIDTH_MAP, ZWIDTH_MAP_KIND, declared
from rrsea_bench.records.schema import Metric, as_float, as_int, file_time, naive_utc, parse_time, runs
from rrsea_bench.types import Outcome

if TYPE_CHECKING:
    from rrsea_bench.log.reader import RunLog


RECORD_KEYS = ("unit", "operator", "station", "note")   # the MCAP "record" metadata we read
MAP_FILES = "zwidth-*.json"   # what `runs import` reads as maps beside the logs
MAP_ANALYSIS = "zwidth"   # a map's entry's analysis: no run's, so never taken for a log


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
    check_columns(entry, found["metrics"], where)
    return entry, found


def check_columns(entry: dict[str, Any], metrics: list[Metric], where: Path) -> None:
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
    started = parse_time(run_meta.get("started_utc"), f"{log_path}: metadata run.started_utc")
    if started is None:  # an old or foreign log: the first message's time is when it started
        started = file_time(log_path)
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
        "seed": as_int(run_meta.get("seed", log.config.get("seed"))),
        "version": run_meta.get("version") or log.config.get("version"),
        "git_commit": run_meta.get("git_commit"),
        "unit_serial": record.get("unit") or None,
        "operator": record.get("operator") or None,
        "station": record.get("station") or None,
        "note": record.get("note") or None,
        "end_reason": log.end_reason or payload.get("end_reason") or payload.get("reason"),
        "samples": state_messages,
        "sim_s": as_float(end.get("t_s")) if end else (float(log.samples["t_s"].iloc[-1])
                                                      if len(log.samples) else None),
        "wall_s": as_float(record.get("wall_s")),
        "indexed_utc": naive_utc(dt.datetime.now(dt.UTC)),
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
        out.append(Metric(str(name), as_float(value), str(unit), as_float(check.get("min")),
                          as_float(check.get("max")),
                          bool(check["pass"]) if check.get("pass") is not None else None))
    return out


def is_map(path: Path) -> bool:
    """A file `run impedance_range` wrote as one map's record (by its name and what it says)."""
    try:
        return path.is_file() and ZWIDTH_MAP_KIND.encode() in path.read_bytes()[:200]
    except OSError:
        return False


def read_map(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """A Z-width map's catalogue entry (runs columns: the map's file as its path, analysis
    "zwidth", outcome PASS: every point measured) and its figures as metrics. Raises DataError,
    naming the file, for one that is not a map's record or whose values do not fit."""
    where = Path(path)
    try:
        payload = _load_json(where.read_bytes(), str(where))
    except OSError as e:
        raise DataError(f"{where}: cannot read ({e.strerror})") from e
    if payload.get("kind") != ZWIDTH_MAP_KIND:
        raise DataError(f"{where}: not a Z-width map's record (its kind is not {ZWIDTH_MAP_KIND!r})")
    try:
        record = payload.get("record") or {}
        started = parse_time(payload.get("started_utc"), f"{where}: started_utc") or file_time(where)
        entry: dict[str, Any] = {
            "path": str(where.absolute()), "started_utc": started, "protocol": payload.get("protocol"),
            "analysis": MAP_ANALYSIS, "outcome": Outcome.PASS, "backend": payload.get("backend"),
            "configuration": payload.get("configuration"), "parameters_file": None,
            "parameters_sha256": None, "seed": None, "version": payload.get("version"),
            "git_commit": payload.get("git_commit"),
            **{column: (str(record[key]) if record.get(key) else None) for column, key in
               (("unit_serial", "unit"), ("operator", "operator"), ("station", "station"), ("note", "note"))},
            "end_reason": "completed", "samples": as_int(payload["metrics"].get("points")),
            "sim_s": as_float(payload.get("sim_s")), "wall_s": as_float(payload.get("wall_s")),
            "indexed_utc": naive_utc(dt.datetime.now(dt.UTC)),
        }
        metrics = _metrics({"metrics": payload["metrics"]}, {m.name: m for m in ZWIDTH_MAP})
    except (TypeError, ValueError, AttributeError, KeyError) as e:
        raise DataError(f"{where}: not of the shape rrsea-bench writes a map in "
                        f"({type(e).__name__}: {str(e)[:120]})") from e
    check_columns(entry, metrics, where)
    return entry, {"metrics": metrics, "calibration": None, "warning": None}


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
    created = parse_time(calibration.get("fitted_utc"), f"{where}.fitted_utc")
    fitted = calibration.get("parameters") or {}
    if isinstance(calibration.get("dynamics"), dict):
        fitted = {**fitted, **{f"dynamics.{k}": v for k, v in
                               (calibration["dynamics"].get("parameters") or {}).items()}}
        created = created or parse_time(calibration["dynamics"].get("fitted_utc"), f"{where}.dynamics")
    serial = calibration.get("unit") or table.get("unit") or None
    return {"path": path, "created_utc": created or naive_utc(dt.datetime(1970, 1, 1, tzinfo=dt.UTC)),
            "unit_serial": str(serial) if serial else None,
            "fitted": {k: as_float(v) for k, v in fitted.items()},
            "data_sha256": calibration.get("data_sha256"),
            "indexed_utc": naive_utc(dt.datetime.now(dt.UTC))}


def has_calibration(path: Path) -> bool:
    try:
        return b"[calibration" in path.read_bytes()
    except OSError:
        return False
