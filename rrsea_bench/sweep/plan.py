"""Test plans (plans/*.toml): protocols run in order on one unit as one record, each run its own
folder and log, one plan verdict, resumable after Ctrl-C; at the end the unit's datasheet.

What a step measures feeds the steps after it: the torque constant's k_t is the torque per ampere
of every later run (drag and cogging read torque as k_t × current), as a calibration with it
would be. The datasheet (records/datasheet.py) is written from the runs' metrics.json alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rrsea_bench.config import field as config_field
from rrsea_bench.config import from_table, read_toml
from rrsea_bench.errors import ConfigError, RunAborted
from rrsea_bench.log.folder import write_atomic
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.simulated import with_measured_torque_constant
from rrsea_bench.protocol import load_protocol
from rrsea_bench.result import Output, RunRecord, RunResult
from rrsea_bench.types import Outcome

PLAN_SCHEMA = "rrsea-bench.plan/1"
STATE_FILE = "plan.json"
PlanProgress = Callable[[str, int, int], None]
# A plan step of this name is the bench's start-up checks, not a protocol; where the backend has no
# devices it is recorded as not applicable, which the verdict counts as passed.
CHECK_STEP = "check"
NOT_APPLICABLE = "n/a"
BenchCheck = Callable[[Path], tuple[str, str]]   # into this folder: (outcome, the first failure)


@dataclass(frozen=True, kw_only=True)
class PlanStep:
    """One [[step]] of a plan file."""

    protocol: str = config_field(doc="a built-in protocol's name, a protocol file, or `check` (the bench's "
                                     "start-up checks, the drive never enabled)")
    on_failure: str = config_field("stop", choices=("stop", "continue"),
                                   doc="a run that does not PASS stops the plan, or it goes on")


@dataclass(frozen=True)
class Plan:
    name: str
    description: str
    steps: tuple[PlanStep, ...]
    path: Path
    sha256: str   # of the file: a resumed plan is the same plan

    def only(self, *protocols: str) -> Plan:
        """The plan with only the steps of these protocols, in its own order (a shorter record
        of what one needs: compensation reads the torque constant, drag and cogging)."""
        return dataclasses.replace(self, steps=tuple(s for s in self.steps if s.protocol in protocols))

    def folder_of(self, index: int, attempt: int = 1) -> str:
        """Step `index`'s run folder (a retry after an abort gets a folder of its own)."""
        stem = f"{index + 1:02d}-{Path(self.steps[index].protocol).stem}"
        return stem if attempt == 1 else f"{stem}.{attempt}"


def builtin_plan_dir() -> Path:
    from rrsea_bench.config import data_dir

    return data_dir("plans")


def load_plan(name_or_path: str | Path) -> Plan:
    """A built-in plan by name, or a plan file. Raises ConfigError naming the file and key: an
    unknown name, a file that is not strict TOML, an unknown key, no steps, a step's protocol
    that does not load."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = builtin_plan_dir() / f"{name_or_path}.toml"
        if not path.exists():
            known = ", ".join(sorted(p.stem for p in builtin_plan_dir().glob("*.toml")))
            raise ConfigError(f"unknown plan '{name_or_path}' (built in: {known}; or a .toml file)")
    table = read_toml(path)
    source = str(path)
    if "endurance" in table:
        raise ConfigError(f"{source}: an endurance file, not a plan: `rrsea-bench endurance {name_or_path}`")
    unknown = set(table) - {"name", "description", "step"}
    if unknown:
        raise ConfigError(f"{source}: unknown key '{sorted(unknown)[0]}' (known: description, name, step)")
    steps = table.get("step")
    if not isinstance(steps, list) or not steps:
        raise ConfigError(f"{source}: a plan lists its runs as [[step]] tables, protocol = ...; it has none")
    def beside_the_plan(step: PlanStep) -> PlanStep:
        """A protocol file named by a relative path is the one beside the plan file."""
        if step.protocol.endswith(".toml") and not Path(step.protocol).is_absolute():
            return dataclasses.replace(step, protocol=str(path.parent / step.protocol))
        return step

    plan_steps = tuple(beside_the_plan(from_table(PlanStep, s, source, f"step[{k + 1}]"))
                       for k, s in enumerate(steps))
    for k, step in enumerate(plan_steps):
        if step.protocol == CHECK_STEP:
            continue
        try:
            load_protocol(step.protocol)
        except ConfigError as e:
            raise ConfigError(f"{source}: step[{k + 1}].protocol: {e}") from e
    name, description = table.get("name", path.stem), table.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise ConfigError(f"{source}: '{key}' must be a string")
    return Plan(name, description, plan_steps, path,
                hashlib.sha256(path.read_bytes()).hexdigest())


@dataclass
class StepRecord:
    protocol: str
    folder: str
    outcome: str          # an Outcome, "not run", or NOT_APPLICABLE
    reason: str = ""


@dataclass
class PlanResult:
    plan: Plan
    out_dir: Path
    unit: str
    steps: list[StepRecord] = field(default_factory=list)
    stopped_at: int | None = None    # the step whose failure stopped the plan
    resumed: int = 0                 # steps taken from an earlier, interrupted attempt

    @property
    def outcome(self) -> str:
        """PASS when every step PASSed (or did not apply); ABORTED when a step was; else FAIL."""
        outcomes = [s.outcome for s in self.steps]
        if Outcome.ABORTED in outcomes:
            return Outcome.ABORTED
        return Outcome.PASS if all(o in (Outcome.PASS, NOT_APPLICABLE) for o in outcomes) else Outcome.FAIL

    def state(self) -> dict[str, Any]:
        return {"schema": PLAN_SCHEMA, "plan": self.plan.name, "plan_file": str(self.plan.path),
                "plan_sha256": self.plan.sha256, "unit": self.unit, "outcome": self.outcome,
                "steps": [vars(s) for s in self.steps]}


def resumable_record(out_dir: Path, state_file: str, what: str) -> dict[str, Any] | None:
    """The record (JSON) an earlier attempt left in out_dir/state_file; None for a folder not
    there or empty. Raises ConfigError for a file where the folder goes, a folder holding other
    things and no record, or a record that is no JSON."""
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out: {out_dir} is a file, not a folder")
    path = out_dir / state_file
    if not path.exists():
        if out_dir.exists() and any(out_dir.iterdir()):
            raise ConfigError(f"--out: {out_dir} is not empty and holds no {what} ({state_file}); it "
                              "writes into a folder of its own")
        return None
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: not a {what} ({e})") from e
    if not isinstance(state, dict):
        raise ConfigError(f"{path}: not a {what} (not a JSON object)")
    return state


def _earlier(out_dir: Path, plan: Plan, unit: str) -> list[StepRecord]:
    """The steps an earlier attempt of this plan on this unit finished, from its plan.json.
    Raises ConfigError where the folder holds another plan's or another unit's record."""
    state = resumable_record(out_dir, STATE_FILE, "plan's record")
    if state is None:
        return []
    try:
        steps = [StepRecord(**s) for s in state["steps"]]
    except (KeyError, TypeError) as e:
        raise ConfigError(f"{out_dir / STATE_FILE}: not a plan's record ({e})") from e
    if state.get("plan_sha256") != plan.sha256 or state.get("unit") != unit:
        raise ConfigError(f"--out: {out_dir} holds the record of plan '{state.get('plan')}' on unit "
                          f"'{state.get('unit')}'; this is '{plan.name}' (as its file is now) on '{unit}': "
                          "a plan resumes only itself")
    return steps


def run_plan(plan: Plan, params: ActuatorParams, backend: str, out_dir: Path, *, record: RunRecord,
             settings: Mapping[str, Any] | None = None, outputs: tuple[Output, ...] = (),
             progress: PlanProgress | None = None,
             on_step: Callable[[int, RunResult], None] | None = None,
             check: BenchCheck | None = None) -> PlanResult:
    """Run the plan's steps in order into out_dir/NN-protocol/, skipping those an interrupted
    attempt finished (a step it left ABORTED runs again, in a folder of its own), and keep the
    plan's record in out_dir/plan.json after every step. A `check` step runs `check` into its
    folder; without one (the simulator: no devices) it is recorded NOT_APPLICABLE.

    Raises ConfigError for an --out that holds something else; a Ctrl-C or a stop signal
    propagates once the record is written (run again to resume)."""
    from rrsea_bench.runner import run_protocol

    done = _earlier(out_dir, plan, record.unit)
    out_dir.mkdir(parents=True, exist_ok=True)
    result = PlanResult(plan, out_dir, record.unit)
    for index, step in enumerate(plan.steps):
        earlier = done[index] if index < len(done) else None
        if earlier is not None and earlier.outcome not in (Outcome.ABORTED, "not run"):
            result.steps.append(earlier)
            result.resumed += 1
            if earlier.outcome not in (Outcome.PASS, NOT_APPLICABLE) and step.on_failure == "stop":
                result.stopped_at = index
                break
            if step.protocol != CHECK_STEP:
                params = _fed_forward(params, _metrics(out_dir / earlier.folder))
            continue
        if step.protocol == CHECK_STEP and check is None:
            result.steps.append(StepRecord(step.protocol, "", NOT_APPLICABLE,
                                           f"the {backend} backend has no devices to check"))
            _save(result)
            continue
        attempt = 1
        while (out_dir / plan.folder_of(index, attempt)).exists():
            attempt += 1
        folder = plan.folder_of(index, attempt)
        if progress:
            progress(f"{index + 1}/{len(plan.steps)} {Path(step.protocol).stem}", index, len(plan.steps))
        entry = StepRecord(step.protocol, folder, Outcome.ABORTED, "interrupted")
        result.steps.append(entry)
        if step.protocol == CHECK_STEP:
            assert check is not None
            try:
                (out_dir / folder).mkdir()
                entry.outcome, entry.reason = check(out_dir / folder)
            finally:
                _save(result)
            if entry.outcome != Outcome.PASS and step.on_failure == "stop":
                result.stopped_at = index
                break
            continue
        try:
            run = run_protocol(load_protocol(step.protocol), params, backend, out_dir / folder,
                               settings=settings, record=record, outputs=outputs)
        except RunAborted as e:
            entry.reason = str(e)
            result.stopped_at = index
            break
        finally:
            _save(result)
        entry.outcome, entry.reason = run.outcome, "; ".join(run.failures)
        _save(result)
        if on_step is not None:
            on_step(index, run)
        if run.outcome != Outcome.PASS and step.on_failure == "stop":
            result.stopped_at = index
            break
        params = _fed_forward(params, run.metrics)
    stopped = result.stopped_at if result.stopped_at is not None else len(plan.steps)
    for index in range(len(result.steps), len(plan.steps)):
        result.steps.append(StepRecord(plan.steps[index].protocol, "", "not run",
                                       f"stopped at step {stopped + 1}"))
    _save(result)
    if progress:
        progress("done", len(plan.steps), len(plan.steps))
    return result


def _metrics(folder: Path) -> dict[str, float]:
    try:
        return {k: v for k, v in json.loads((folder / "metrics.json").read_text())["metrics"].items()
                if isinstance(v, int | float)}
    except (OSError, ValueError, KeyError) as e:
        raise ConfigError(f"{folder}/metrics.json: the plan's record says this step finished, but its "
                          f"metrics cannot be read ({e})") from e


def _fed_forward(params: ActuatorParams, metrics: Mapping[str, float]) -> ActuatorParams:
    """The parameters the next steps run on: the measured k_t, where a step measured it."""
    k = metrics.get("torque_constant_nm_per_a")
    return with_measured_torque_constant(params, float(k)) if k else params


def _save(result: PlanResult) -> None:
    write_atomic(result.out_dir / STATE_FILE, json.dumps(result.state(), indent=2) + "\n", "--out")
