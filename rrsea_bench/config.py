"""Strict loading of TOML tables into dataclasses.

Every dataclass field may carry `metadata={"range": (lo, hi)}` (inclusive),
`metadata={"choices": (...)}` or, for a list, `metadata={"min_items": n}`. Unknown keys,
missing fields, wrong types, non-finite numbers (TOML allows nan and inf) and out-of-range
values raise ConfigError naming the file and the dotted key.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import MutableMapping
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import tomlkit

from rrsea_bench.errors import ConfigError
from rrsea_bench.inputs import open_input

# The largest parameter, protocol, bench or sweep file read: the prototype's is 9 kB.
TOML_MAX_BYTES = 4_000_000

T = TypeVar("T")


def data_dir(name: str) -> Path:
    """The shipped `protocols`, `calib` or `plans` folder: package data when installed, else the
    folder beside the package in a source checkout (as with `python -m` from the repo)."""
    try:
        return Path(str(resources.files(f"rrsea_bench.{name}")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / name


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning I/O and syntax errors into one-line ConfigErrors."""
    try:
        with open_input(path, ConfigError, "a parameter or protocol file", TOML_MAX_BYTES) as f:
            return tomllib.load(f)
    except RecursionError as cause:   # arrays or inline tables nested thousands deep
        raise ConfigError(f"{path}: nested too deeply to be a parameter or protocol file") from cause
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {e.start}); is it the right file?") from e
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read ({e.strerror or e})") from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from e


def field(default: Any = dataclasses.MISSING, *, range: tuple[float, float] | None = None,
          choices: tuple[Any, ...] | None = None, min_items: int | None = None, doc: str = "") -> Any:
    """A dataclass field with a validated range, set of choices or least list length."""
    meta: dict[str, Any] = {"doc": doc}
    if range is not None:
        meta["range"] = range
    if choices is not None:
        meta["choices"] = choices
    if min_items is not None:
        meta["min_items"] = min_items
    if isinstance(default, list | dict):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def from_table(cls: type[T], table: Any, source: str, where: str = "") -> T:
    """Build dataclass `cls` from a TOML table, validating every key.

    `source` names the file for error messages, `where` the dotted path of the table.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [{where}] must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for key in table:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{source}: unknown key '{_dotted(where, key)}' (known: {known})")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key = _dotted(where, name)
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{source}: missing field '{key}'")
            continue
        values[name] = _convert(hints[name], table[name], source, key, f.metadata)
    try:
        return cls(**values)
    except ConfigError as e:  # a check across fields: say which file
        raise ConfigError(f"{source}: {e}") from e


def _dotted(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _convert(hint: Any, value: Any, source: str, key: str, meta: Any) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None and len(non_none) < len(args):
            return None
        hint, origin, args = non_none[0], typing.get_origin(non_none[0]), typing.get_args(non_none[0])
    if dataclasses.is_dataclass(hint):
        return from_table(hint, value, source, key)  # type: ignore[arg-type]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: '{key}' must be a table")
        vtype = args[1] if args else Any
        return {k: _convert(vtype, v, source, f"{key}.{k}", {}) for k, v in value.items()}
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{source}: '{key}' must be a list")
        if len(value) < meta.get("min_items", 0):
            raise ConfigError(f"{source}: '{key}' must hold at least {meta['min_items']} "
                              f"item{'s' if meta['min_items'] > 1 else ''}, got {len(value)}")
        item = args[0] if args else Any
        items = [_convert(item, v, source, f"{key}[{i}]", meta) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{source}: '{key}' must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{source}: '{key}' = {value} must be a finite number")
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: '{key}' must be an integer, got {value!r}")
    elif hint is bool and not isinstance(value, bool):
        raise ConfigError(f"{source}: '{key}' must be true or false, got {value!r}")
    elif hint is str and not isinstance(value, str):
        raise ConfigError(f"{source}: '{key}' must be a string, got {value!r}")
    _check_limits(value, source, key, meta)
    return value


def _check_limits(value: Any, source: str, key: str, meta: Any) -> None:
    if "range" in meta:
        lo, hi = meta["range"]
        if not (lo <= value <= hi):
            raise ConfigError(f"{source}: '{key}' = {value} is out of range [{lo}, {hi}]")
    if "choices" in meta and value not in meta["choices"]:
        options = ", ".join(map(str, meta["choices"]))
        raise ConfigError(f"{source}: '{key}' = {value!r} is not one of: {options}")


def to_toml(table: dict[str, Any], base: str = "") -> str:
    """Nested dicts of numbers, strings, booleans and lists as TOML, by tomlkit (so any string
    and any key is written as TOML allows). Given `base`, the text of the file `table` was made
    from, that file's comments and layout stay on every key the two share."""
    doc = tomlkit.parse(base) if base else tomlkit.document()
    _merge(doc, _plain(table))
    return tomlkit.dumps(doc)


def _merge(doc: MutableMapping[str, Any], table: dict[str, Any]) -> None:
    for key in [k for k in doc if k not in table]:
        del doc[key]
    for key, value in table.items():
        if isinstance(value, dict) and isinstance(doc.get(key), dict):
            _merge(doc[key], value)
        elif doc.get(key) != value or type(doc.get(key)) is not type(value):
            doc[key] = value


def _plain(v: Any) -> Any:
    """Python values TOML can hold: numpy scalars unwrapped, tuples as lists, None left out."""
    if hasattr(v, "item") and getattr(v, "shape", None) == ():
        v = v.item()
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, bool | int | float | str):
        return v
    raise TypeError(f"to_toml: cannot write {type(v).__name__} {v!r}")
