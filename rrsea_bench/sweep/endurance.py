"""Endurance (`rrsea-bench endurance`): a load profile cycled for N cycles, the unit's figures
(stiffness, hysteresis, friction: whatever the `measure` protocols report) re-measured before the
first block and after every block of `every` cycles, and the run stopped by a drift rule
(a figure moved more than its `drift_pct` from the first measurement). Each run is its own folder
(OUT/NNN-load, OUT/NNN-<measure>; a retry after an interruption gets NNN-….2), the record of the
finished blocks is OUT/endurance.json after each, and a run started again on the same folder, file
and unit goes on with the remaining cycles. OUT/endurance.png draws each figure against cycles.

On the simulator the unit ages: each run's [sim.plant] wear_cycles is the cycles done before it
(model/simulated.py aged), so a wear model ([sim.plant] stiffness_wear_per_kcycle,
hysteresis_wear_per_kcycle) drifts the figures as a real unit's would. A bench's unit ages by
itself and reads none of it.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rrsea_bench.config import data_dir, from_table, read_toml
from rrsea_bench.config import field as config_field
from rrsea_bench.errors import ConfigError, RunAborted
from rrsea_bench.log.folder import write_atomic
from rrsea_bench.measurements import declared
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.simulated import aged
from rrsea_bench.protocol import MAX_TICKS, Protocol, Sine, Triangle, load_protocol
from rrsea_bench.result import Output, RunRecord
from rrsea_bench.sweep.plan import resumable_record
from rrsea_bench.types import Outcome

SCHEMA = "rrsea-bench.endurance/1"
STATE_FILE = "endurance.json"
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, kw_only=True)
class DriftRule:
    drift_pct: float = config_field(range=(0.01, 1000.0), doc="the largest move from the first "
                                                              "measurement, in % of it, either way")


@dataclass(frozen=True, kw_only=True)
class EnduranceTable:
    """The [endurance] table of an endurance file."""

    cycles: int = config_field(range=(1, 10**9), doc="load cycles in all")
    every: int = config_field(range=(1, 10**9), doc="load cycles between two measurements")
    load: str = config_field(doc="the load profile: a protocol whose excitation (sine or triangle) "
                                 "runs `every` cycles")
    measure: list[str] = config_field(min_items=1, doc="protocols re-measured before the first block "
                                                       "and after each")
    stop: dict[str, DriftRule] = config_field({}, doc="\"protocol.metric\" = { drift_pct = … }")


@dataclass(frozen=True)
class Endurance:
    name: str
    description: str
    table: EnduranceTable
    load: Protocol        # with its excitation's cycles = every
    measure: tuple[Protocol, ...]
    path: Path
    sha256: str           # of the file: a resumed endurance is the same one

    @property
    def blocks(self) -> int:
        return math.ceil(self.table.cycles / self.table.every)


def load_endurance(name_or_path: str | Path) -> Endurance:
    """A built-in endurance file (plans/NAME.toml) or a file. Raises ConfigError naming the file
    and key: no [endurance] table, an unknown key, a protocol that does not load, a load profile
    that cannot be cycled, a drift rule on a metric no measure protocol reports."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = data_dir("plans") / f"{name_or_path}.toml"
        if not path.exists():
            raise ConfigError(f"unknown endurance file '{name_or_path}' (built in: endurance; or a .toml "
                              "file)")
    source = str(path)
    raw = read_toml(path)
    if set(raw) - {"name", "description", "endurance"} or not isinstance(raw.get("endurance"), dict):
        raise ConfigError(f"{source}: an endurance file holds name, description and an [endurance] table")
    table = from_table(EnduranceTable, raw["endurance"], source, "endurance")
    if table.every > table.cycles:
        raise ConfigError(f"{source}: 'endurance.every' = {table.every} is more than 'endurance.cycles' = "
                          f"{table.cycles}")

    def protocol(name: str, key: str) -> Protocol:
        given = path.parent / name if name.endswith(".toml") and not Path(name).is_absolute() else name
        try:
            return load_protocol(given)
        except ConfigError as e:
            raise ConfigError(f"{source}: '{key}': {e}") from e

    load = protocol(table.load, "endurance.load")
    if not isinstance(load.excitation, Sine | Triangle):
        raise ConfigError(f"{source}: 'endurance.load' = {table.load!r} is a {load.excitation.kind} "
                          "excitation; a load profile is a sine or triangle, run `every` cycles a block")
    load = _cycles(load, table.every)
    measure = tuple(protocol(m, f"endurance.measure[{k + 1}]") for k, m in enumerate(table.measure))
    by_name = {p.name: p for p in measure}
    for rule in table.stop:
        name, _, metric = rule.partition(".")
        if name not in by_name:
            raise ConfigError(f"{source}: 'endurance.stop.\"{rule}\"' names no measure protocol (measured: "
                              f"{', '.join(sorted(by_name))}; write \"protocol.metric\")")
        known = declared(by_name[name].spec.analysis, by_name[name].excitation.describe())
        if metric not in known:
            close = difflib.get_close_matches(metric, list(known), n=2)
            raise ConfigError(f"{source}: 'endurance.stop.\"{rule}\"': {name} reports no '{metric}'"
                              + (f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""))
    return Endurance(str(raw.get("name", path.stem)), str(raw.get("description", "")), table, load, measure,
                     path, hashlib.sha256(path.read_bytes()).hexdigest())


def _cycles(load: Protocol, cycles: int) -> Protocol:
    """The load profile running `cycles` cycles."""
    assert isinstance(load.excitation, Sine | Triangle)
    return dataclasses.replace(load, excitation=dataclasses.replace(load.excitation, cycles=cycles))


@dataclass
class Block:
    """One measurement: after `cycles` load cycles (0: before the first block)."""

    cycles: int
    folders: dict[str, str]           # protocol → its run's folder (and "load" → the load's)
    figures: dict[str, float]         # "protocol.metric" → value
    outcome: str = Outcome.PASS       # the runs' worst


@dataclass
class EnduranceResult:
    endurance: Endurance
    out_dir: Path
    unit: str
    blocks: list[Block] = field(default_factory=list)
    stopped: str = ""                 # why it stopped before the cycles were done ("" if it did not)
    resumed: int = 0                  # blocks taken from an earlier, interrupted attempt

    @property
    def cycles_done(self) -> int:
        return self.blocks[-1].cycles if self.blocks else 0

    @property
    def outcome(self) -> str:
        """PASS when every cycle ran with no figure past its drift rule; FAIL when a rule stopped
        it; ABORTED when a run did."""
        if any(b.outcome == Outcome.ABORTED for b in self.blocks) or self.stopped.startswith("aborted"):
            return Outcome.ABORTED
        return Outcome.FAIL if self.stopped else Outcome.PASS

    def drift_pct(self, figure: str) -> list[float]:
        first = self.blocks[0].figures.get(figure, math.nan)
        return [100.0 * (b.figures.get(figure, math.nan) - first) / first if first else math.nan
                for b in self.blocks]

    def state(self) -> dict[str, Any]:
        return {"schema": SCHEMA, "endurance": self.endurance.name, "file": str(self.endurance.path),
                "file_sha256": self.endurance.sha256, "unit": self.unit, "outcome": self.outcome,
                "cycles": self.endurance.table.cycles, "cycles_done": self.cycles_done,
                "stopped": self.stopped,
                "blocks": [dataclasses.asdict(b) for b in self.blocks]}


def _earlier(out_dir: Path, endurance: Endurance, unit: str) -> list[Block]:
    """The blocks an earlier attempt on this folder finished. Raises ConfigError where the
    folder holds something else, or another endurance's or unit's record."""
    state = resumable_record(out_dir, STATE_FILE, "endurance record")
    if state is None:
        return []
    try:
        blocks = [Block(**b) for b in state["blocks"]]
    except (KeyError, TypeError) as e:
        raise ConfigError(f"{out_dir / STATE_FILE}: not an endurance record ({e})") from e
    if state.get("file_sha256") != endurance.sha256 or state.get("unit") != unit:
        raise ConfigError(f"--out: {out_dir} holds the record of '{state.get('endurance')}' on unit "
                          f"'{state.get('unit')}'; this is '{endurance.name}' (as its file is now) on "
                          f"'{unit}': an endurance run resumes only itself")
    stopped = str(state.get("stopped") or "")
    if stopped and not stopped.startswith("aborted"):   # an aborted run is tried again
        raise ConfigError(f"--out: {out_dir}: this endurance run has ended ({stopped}); nothing is left "
                          "to run")
    return blocks


def run_endurance(endurance: Endurance, params: ActuatorParams, backend: str, out_dir: Path, *,
                  record: RunRecord, settings: Mapping[str, Any] | None = None,
                  outputs: tuple[Output, ...] = (), progress: Progress | None = None
                  ) -> EnduranceResult:
    """Measure, then load `every` cycles and measure again until the cycles are done or a drift
    rule or an aborted run stops it; the record in out_dir/endurance.json after each block, the
    figure at the end. Each run goes to `outputs` (the catalogue: every measurement a run of the
    unit, so that `runs trend` follows its figures). Raises ConfigError for an --out that holds
    something else or a block too long for one run; a Ctrl-C or a stop signal propagates once the
    record is written (run again to resume)."""
    ticks = endurance.load.duration_s() * params.controller.loop_rate_hz
    if ticks > MAX_TICKS:   # found before the first measurement, not after it
        raise ConfigError(f"{endurance.path}: 'endurance.every' = {endurance.table.every} cycles of "
                          f"'{endurance.table.load}' is {ticks:.0f} ticks; a run is at most {MAX_TICKS} "
                          "(its log is analysed in memory): measure more often")
    result = EnduranceResult(endurance, out_dir, record.unit, _earlier(out_dir, endurance, record.unit))
    result.resumed = len(result.blocks)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = endurance.table
    marks = [0, *range(t.every, t.cycles, t.every), t.cycles]   # the cycles at each measurement
    for index, cycles in enumerate(marks):
        if index < len(result.blocks):
            continue
        done_before = marks[index - 1] if index else 0
        block = Block(cycles, {}, {})
        try:
            if index:   # the load (the last block: only the cycles left), then the measurements
                load = endurance.load if cycles - done_before == t.every else _cycles(endurance.load,
                                                                                      cycles - done_before)
                _run_into(block, index, load, "load", aged(params, done_before), backend, out_dir, settings,
                          record, outputs)
            for protocol in endurance.measure:
                if progress:
                    progress(f"{cycles}/{t.cycles} cycles: {protocol.name}", index, len(marks))
                _run_into(block, index, protocol, protocol.name, aged(params, cycles), backend, out_dir,
                          settings, record, outputs)
        except RunAborted as e:
            result.stopped = f"aborted at {done_before}-{cycles} cycles: {e}"
            _save(result)
            break
        result.blocks.append(block)
        result.stopped = _drifted(result)
        _save(result)
        if result.stopped:
            break
    endurance_figure(result)
    if progress:
        progress("done", len(marks), len(marks))
    return result


def _run_into(block: Block, index: int, protocol: Protocol, tag: str, params: ActuatorParams, backend: str,
              out_dir: Path, settings: Mapping[str, Any] | None, record: RunRecord,
              outputs: tuple[Output, ...]) -> None:
    """One run of block `index` into a folder of its own (NNN-tag, or NNN-tag.2 … where an
    interrupted attempt left one); a measurement's metrics into the block's figures as
    "protocol.metric". Raises RunAborted as run_protocol does."""
    from rrsea_bench.runner import run_protocol

    folder, attempt = f"{index:03d}-{tag}", 1
    while (out_dir / folder).exists():
        attempt += 1
        folder = f"{index:03d}-{tag}.{attempt}"
    block.folders[tag] = folder
    done = run_protocol(protocol, params, backend, out_dir / folder, settings=settings, record=record,
                        plots=False, outputs=outputs)
    if done.outcome != Outcome.PASS:
        block.outcome = Outcome.FAIL
    if tag != "load":
        block.figures.update({f"{protocol.name}.{k}": v for k, v in done.metrics.items()
                              if not k.startswith("timing.") and math.isfinite(v)})


def _drifted(result: EnduranceResult) -> str:
    """The first drift rule the last measurement breaks, as a sentence; "" if none."""
    for figure, rule in result.endurance.table.stop.items():
        drift = result.drift_pct(figure)[-1]
        if math.isnan(drift):
            if len(result.blocks) > 1:
                return f"{figure} was not measured after {result.cycles_done} cycles"
            continue
        if abs(drift) > rule.drift_pct:
            return (f"{figure} moved {drift:+.2f} % after {result.cycles_done} cycles, past its "
                    f"±{rule.drift_pct:g} %")
    return ""


def _save(result: EnduranceResult) -> None:
    write_atomic(result.out_dir / STATE_FILE, json.dumps(result.state(), indent=2) + "\n")


def endurance_figure(result: EnduranceResult) -> Path | None:
    """Each drift-ruled figure (and the others measured) in % of its first value, against cycles."""
    if len(result.blocks) < 1:
        return None
    from matplotlib.figure import Figure

    from rrsea_bench.analysis.plots import save_figure

    ruled = list(result.endurance.table.stop)
    others = sorted({f for b in result.blocks for f in b.figures} - set(ruled))
    fig = Figure(figsize=(7.5, 5.0))
    ax = fig.subplots()
    cycles = [b.cycles for b in result.blocks]
    for figure in ruled:
        line, = ax.plot(cycles, result.drift_pct(figure), "o-", lw=1.8, label=f"{figure} (rule: "
                        f"±{result.endurance.table.stop[figure].drift_pct:g} %)")
        for sign in (1, -1):
            ax.axhline(sign * result.endurance.table.stop[figure].drift_pct, color=line.get_color(), ls=":")
    for figure in others[:6]:
        ax.plot(cycles, result.drift_pct(figure), ".-", lw=0.8, alpha=0.6, label=figure)
    ax.set_xlabel("load cycles")
    ax.set_ylabel("change from the first measurement (%)")
    ax.set_title(f"{result.endurance.name}: {result.cycles_done} of {result.endurance.table.cycles} cycles"
                 + (f" — stopped: {result.stopped}" if result.stopped else ""), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return save_figure(fig, result.out_dir / "endurance.png")
