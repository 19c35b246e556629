"""Strict loading of TOML tables into dataclasses.

Every dataclass field may carry `metadata={"range": (lo, hi)}` (inclusive) or
`metadata={"choices": (...)}`. Unknown keys, missing fields, wrong types and
out-of-range values raise ConfigError naming the file and the dotted key.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from rrsea_bench.errors import ConfigError

T = TypeVar("T")


def data_dir(name: str) -> Path:
    """The shipped `protocols` or `calib` folder: package data when installed, else the
    folder beside the package in a source checkout (as with `python -m` from the repo)."""
    try:
        return Path(str(resources.files(f"rrsea_bench.{name}")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / name


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning I/O and syntax errors into one-line ConfigErrors."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def field(default: Any = dataclasses.MISSING, *, range: tuple[float, float] | None = None,
          choices: tuple[Any, ...] | None = None, doc: str = "") -> Any:
    """A dataclass field with a validated range or set of choices."""
    meta: dict[str, Any] = {"doc": doc}
    if range is not None:
        meta["range"] = range
    if choices is not None:
        meta["choices"] = choices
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
        raise ConfigError(f"{source}: {e}") from None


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
        item = args[0] if args else Any
        items = [_convert(item, v, source, f"{key}[{i}]", meta) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{source}: '{key}' must be a number, got {value!r}")
        value = float(value)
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


def to_toml(table: dict[str, Any]) -> str:
    """Write nested dicts of numbers, strings, booleans and lists as TOML (what tomllib reads)."""
    lines: list[str] = []
    _emit(table, [], lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def _emit(table: dict[str, Any], path: list[str], lines: list[str]) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict) and v is not None}
    tables = {k: v for k, v in table.items() if isinstance(v, dict)}
    if path and (scalars or not tables):
        lines += ["", f"[{'.'.join(path)}]"]
    lines += [f"{_key(k)} = {_value(v)}" for k, v in scalars.items()]
    for k, v in tables.items():
        _emit(v, [*path, _key(k)], lines)


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else f'"{k}"'


def _value(v: Any) -> str:
    if hasattr(v, "item") and getattr(v, "shape", None) == ():  # a numpy scalar: its Python value
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if not isinstance(v, str):  # a table in a list, say: never written as its repr
        raise TypeError(f"to_toml: cannot write {type(v).__name__} {v!r}")
    escaped = v.replace("\\", "\\\\").replace('"', '\\"')
    return f'"{escaped}"'
