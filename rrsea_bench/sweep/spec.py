"""A sweep file: its protocols, configuration, [grid] and [random] draws, each by the dotted key
of a parameter-file field; and the points and tasks it makes, in a fixed order.

Sample s is the same simulated unit at every grid point (common random numbers: its draws and its
simulator seed depend on the sweep's seed, s and the key or protocol, never on the grid point), so
a change across the grid is the grid's doing.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsea_bench.config import from_table, read_toml
from rrsea_bench.errors import ConfigError
from rrsea_bench.model.params import MOVED_KEYS, ActuatorParams, file_table, load_params, with_controller
from rrsea_bench.protocol import load_protocol

KEEP = ("all", "failed", "none")
DISTRIBUTIONS = {"normal": "[mean, standard deviation]", "uniform": "[low, high]"}
NORMAL_SPAN = 4.0        # a normal draw must be valid to ±4σ (a draw beyond is clipped there)
_SWEEP_KEYS = ("name", "description", "protocols", "config", "controller", "grid", "random", "pareto")


# -- the sweep file ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Distribution:
    kind: str   # normal | uniform
    a: float    # mean | low
    b: float    # standard deviation | high

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        return float(np.clip(rng.normal(self.a, self.b), *self.support()))

    def support(self) -> tuple[float, float]:
        if self.kind == "uniform":
            return self.a, self.b
        return self.a - NORMAL_SPAN * self.b, self.a + NORMAL_SPAN * self.b


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file; paths in it are resolved against the file's folder."""

    name: str
    source: str
    protocols: tuple[str, ...]          # built-in names or absolute .toml paths
    config: str                         # a named configuration or an absolute .toml path
    controller: str | None
    grid: dict[str, tuple[Any, ...]]
    samples: int
    seed: int
    random: dict[str, Distribution]
    pareto: tuple[str, str] | None      # ("protocol.metric", "protocol.metric")
    description: str = ""

    @property
    def swept(self) -> tuple[str, ...]:
        return (*self.grid, *self.random)

    def table(self) -> dict[str, Any]:
        """The spec as a sweep file again (resolved paths): what DIR/sweep.toml holds."""
        t: dict[str, Any] = {"name": self.name, "description": self.description,
                             "protocols": list(self.protocols), "config": self.config}
        if self.controller:
            t["controller"] = self.controller
        if self.pareto:
            t["pareto"] = list(self.pareto)
        t["grid"] = {k: list(v) for k, v in self.grid.items()}
        t["random"] = {"samples": self.samples, "seed": self.seed,
                       **{k: {d.kind: [d.a, d.b]} for k, d in self.random.items()}}
        return t


def load_sweep(path: Path) -> SweepSpec:
    """Read and validate a sweep file: every error is one line naming the file and the key."""
    src = str(path)
    raw = read_toml(path)
    for key in raw:
        if key not in _SWEEP_KEYS:
            raise ConfigError(f"{src}: unknown key '{key}' (known: {', '.join(_SWEEP_KEYS)})")
    name = _get(raw, "name", str, src)
    protocols = raw.get("protocols")
    if not isinstance(protocols, list) or not protocols or not all(isinstance(p, str) for p in protocols):
        raise ConfigError(f"{src}: 'protocols' must be a non-empty list of protocol names or files")
    base_dir = path.resolve().parent
    resolved = tuple(_resolve(p, base_dir) for p in protocols)
    for i, p in enumerate(resolved):
        try:
            load_protocol(p)
        except ConfigError as e:
            raise ConfigError(f"{src}: 'protocols[{i}]': {e}") from e
    names = [load_protocol(p).name for p in resolved]
    if len(set(names)) != len(names):
        raise ConfigError(f"{src}: 'protocols' names a protocol twice ({', '.join(names)})")
    config = _resolve(_get(raw, "config", str, src), base_dir)
    controller = raw.get("controller")
    if controller is not None and controller not in ("pi", "scheduled"):
        raise ConfigError(f"{src}: 'controller' = {controller!r} is not one of: pi, scheduled")
    try:
        base = with_controller(load_params(config), controller)
    except ConfigError as e:
        raise ConfigError(f"{src}: 'config': {e}") from e
    base_table = file_table(base, base.name, base.description)
    grid = _grid(raw.get("grid", {}), base_table, src)
    samples, seed, random = _random(raw.get("random", {}), base_table, src)
    for key in random:
        if key in grid:
            raise ConfigError(f"{src}: '{key}' is in both [grid] and [random]")
    pareto = raw.get("pareto")
    if pareto is not None:
        if (not isinstance(pareto, list) or len(pareto) != 2
                or not all(isinstance(p, str) and p.split(".", 1)[0] in names and "." in p for p in pareto)):
            raise ConfigError(f"{src}: 'pareto' must be two \"protocol.metric\" names of this sweep's "
                              f"protocols ({', '.join(names)})")
        pareto = (pareto[0], pareto[1])
    return SweepSpec(name, src, resolved, config, controller, grid, samples, seed, random, pareto,
                     str(raw.get("description", "")))


def _get(raw: dict[str, Any], key: str, kind: type, src: str) -> Any:
    if key not in raw:
        raise ConfigError(f"{src}: missing field '{key}'")
    if not isinstance(raw[key], kind):
        raise ConfigError(f"{src}: '{key}' must be a {kind.__name__}, got {raw[key]!r}")
    return raw[key]


def _resolve(name: str, base_dir: Path) -> str:
    """A .toml path relative to the sweep file's folder; a name stays a name."""
    if not name.endswith(".toml"):
        return name
    p = Path(name)
    return str(p if p.is_absolute() else (base_dir / p).resolve())


def _leaf(table: dict[str, Any], key: str, src: str, section: str) -> Any:
    node: Any = table
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            moved = [new + key[len(old):] for old, new in MOVED_KEYS.items()
                     if key == old or key.startswith(old + ".")]
            now = f" (it is '{moved[0]}' now: plant knowledge left [sim])" if moved else ""
            raise ConfigError(f"{src}: [{section}] '{key}' is not a field of the parameter file{now}")
        node = node[part]
    if isinstance(node, dict | list | tuple):
        raise ConfigError(f"{src}: [{section}] '{key}' is a table or list, not a single value")
    return node


def with_values(table: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """A copy of a parameter table with dotted keys set."""
    out = copy.deepcopy(table)
    for key, value in values.items():
        *parents, last = key.split(".")
        node = out
        for p in parents:
            node = node[p]
        node[last] = value
    return out


def _params(base_table: dict[str, Any], values: dict[str, Any], source: str) -> ActuatorParams:
    params = from_table(ActuatorParams, with_values(base_table, values), source)
    return dataclasses.replace(params, source="")


def _grid(raw: Any, base_table: dict[str, Any], src: str) -> dict[str, tuple[Any, ...]]:
    if not isinstance(raw, dict):
        raise ConfigError(f"{src}: [grid] must be a table")
    grid = {}
    for key, values in raw.items():
        current = _leaf(base_table, key, src, "grid")
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{src}: [grid] '{key}' must be a non-empty list of values")
        for v in values:
            if isinstance(current, float) and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            _params(base_table, {key: v}, f"{src} [grid]")  # range, type, cross-field checks
        grid[key] = tuple(float(v) if isinstance(current, float) and not isinstance(v, bool) else v
                          for v in values)
    return grid


def _random(raw: Any, base_table: dict[str, Any], src: str
            ) -> tuple[int, int, dict[str, Distribution]]:
    if not isinstance(raw, dict):
        raise ConfigError(f"{src}: [random] must be a table")
    samples, seed = raw.get("samples", 1), raw.get("seed", 0)
    for key, v in (("samples", samples), ("seed", seed)):
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if key == "samples" else 0):
            raise ConfigError(f"{src}: 'random.{key}' must be an integer ≥ {1 if key == 'samples' else 0}")
    dists = {}
    for key, spec in raw.items():
        if key in ("samples", "seed"):
            continue
        current = _leaf(base_table, key, src, "random")
        if not isinstance(current, float):
            raise ConfigError(f"{src}: [random] '{key}' is not a real-valued field: draws need one")
        if not (isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in DISTRIBUTIONS):
            raise ConfigError(f"{src}: [random] '{key}' must be one of "
                              + ", ".join(f"{{ {k} = {v} }}" for k, v in DISTRIBUTIONS.items()))
        kind, args = next(iter(spec.items()))
        if (not isinstance(args, list) or len(args) != 2
                or not all(isinstance(a, int | float) and not isinstance(a, bool) and math.isfinite(a)
                           for a in args)):
            raise ConfigError(f"{src}: [random] '{key}'.{kind} must be {DISTRIBUTIONS[kind]}, two numbers")
        d = Distribution(kind, float(args[0]), float(args[1]))
        if (kind == "uniform" and d.b < d.a) or (kind == "normal" and d.b < 0.0):
            raise ConfigError(f"{src}: [random] '{key}'.{kind} = {args}: "
                              + ("low above high" if kind == "uniform" else "negative deviation"))
        for end in d.support():  # every draw must be a valid file
            _params(base_table, {key: float(f"{end:.12g}")}, f"{src} [random] ({kind} {args}"
                    + (f", ±{NORMAL_SPAN:g}σ)" if kind == "normal" else ")"))
        dists[key] = d
    return samples, seed, dists


# -- points -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Task:
    """One run: a point of the sweep on one protocol; everything a worker needs, picklable."""

    point: str
    grid_index: int
    sample: int
    protocol: str          # as load_protocol takes it
    protocol_name: str
    seed: int
    values: dict[str, Any]
    params: ActuatorParams
    keep: str

    @property
    def key(self) -> str:
        return f"{self.point}/{self.protocol_name}"


def _stable(text: str) -> int:
    return zlib.crc32(text.encode())


def point_values(spec: SweepSpec) -> list[tuple[str, int, int, dict[str, Any]]]:
    """(point id, grid index, sample, values) of every point, in a fixed order."""
    combos = list(itertools.product(*spec.grid.values())) if spec.grid else [()]
    draws = []
    for s in range(spec.samples):
        draws.append({key: d.draw(np.random.default_rng([spec.seed, s, _stable(key)]))
                      for key, d in spec.random.items()})
    points = []
    for g, combo in enumerate(combos):
        for s in range(spec.samples):
            values = dict(zip(spec.grid, combo, strict=True)) | draws[s]
            points.append((f"g{g:04d}-s{s:03d}", g, s, values))
    return points


def run_seed(spec: SweepSpec, sample: int, protocol_name: str) -> int:
    """The simulator seed of sample s on a protocol: the same unit's noise at every grid point."""
    return int(np.random.SeedSequence([spec.seed, sample, _stable(protocol_name)]).generate_state(1)[0])


def tasks(spec: SweepSpec, keep: str = "failed") -> list[Task]:
    base = with_controller(load_params(spec.config), spec.controller)
    base_table = file_table(base, base.name, base.description)
    names = [load_protocol(p).name for p in spec.protocols]
    out = []
    for point, g, s, values in point_values(spec):
        params = _params(base_table, values, f"{spec.source} point {point}")
        params = dataclasses.replace(params, configuration_name=f"{spec.name}/{point}")
        for proto, name in zip(spec.protocols, names, strict=True):
            out.append(Task(point, g, s, proto, name, run_seed(spec, s, name), values, params, keep))
    return out


def size(spec: SweepSpec) -> int:
    """The runs a sweep makes: protocols × grid points × samples (counted, not listed)."""
    return len(spec.protocols) * math.prod(len(v) for v in spec.grid.values()) * spec.samples
