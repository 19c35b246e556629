"""Declarative test protocols (protocols/*.toml) and the reference signals they define.

A protocol names the fixture, the setpoint mode, an excitation and its analysis with
pass/fail limits. Excitation values are in the mode's unit: torque → N·m, current → A,
deflection → N·m too: the nominal model's deflection at that torque, so one file suits every
configuration (clipped to `working_space_fraction` of the element's deflection limits);
velocity → rad/s of the inner plate (the output, when it is free), held by the drive's own loop;
impedance → the output's rest angle q_0 in degrees, about which the [impedance] table's virtual
stiffness and damping are rendered. An [impedance] table of lists is a grid (`impedance_range`):
one run a point, each judged stable or not (sweep/zwidth.py).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from rrsea_bench.config import data_dir, field, from_table, read_toml
from rrsea_bench.errors import ConfigError
from rrsea_bench.measurements import ANALYSIS_NEEDS, DRIVEN_ANALYSES, declared
from rrsea_bench.types import Limit, SetpointMode

# numpy is imported by the methods that compute a signal: reading, listing and checking protocol
# files (`rrsea-bench protocols`, a bad file named on the command line) need none of it.
if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

MODES = {"off": SetpointMode.OFF, "torque": SetpointMode.TORQUE,
         "deflection": SetpointMode.DEFLECTION, "current": SetpointMode.CURRENT,
         "velocity": SetpointMode.VELOCITY, "impedance": SetpointMode.IMPEDANCE}


@dataclass(frozen=True, kw_only=True)
class Signal:
    """Reference samples on the tick grid, with the phase each tick belongs to."""

    value: NDArray[np.float64]
    phase: NDArray[np.int32]
    phase_names: tuple[str, ...]


class Excitation:
    """Base of the excitation kinds; `samples(t)` is the reference after the settle phase."""

    kind: ClassVar[str]
    phase_names: ClassVar[tuple[str, ...]] = ("run",)

    def duration_s(self) -> float:
        raise NotImplementedError

    def initial(self) -> float:
        """The value held during the settle phase."""
        return 0.0

    def samples(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """What an analysis needs to know of the excitation, recorded with the run."""
        return {"kind": self.kind, **dataclasses.asdict(self)}  # type: ignore[call-overload]


@dataclass(frozen=True, kw_only=True)
class Triangle(Excitation):
    """0 → +A → -A → 0, `cycles` times, at constant rate."""

    kind: ClassVar[str] = "triangle"
    amplitude: float = field(range=(-1e3, 1e3))
    period_s: float = field(range=(0.01, 1e4))
    cycles: int = field(1, range=(1, 1000))

    def duration_s(self) -> float:
        return self.period_s * self.cycles

    def samples(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        import numpy as np

        x = (t / self.period_s + 0.25) % 1.0  # phase so that t = 0 starts at 0 going up
        tri = 4.0 * np.abs(x - 0.5) - 1.0
        return -self.amplitude * tri, np.zeros(t.size, dtype=np.int32)


@dataclass(frozen=True, kw_only=True)
class Sine(Excitation):
    """bias + A·sin(2π f t) for a whole number of cycles."""

    kind: ClassVar[str] = "sine"
    amplitude: float = field(range=(-1e3, 1e3))
    frequency_hz: float = field(range=(1e-3, 1e3))
    cycles: int = field(1, range=(1, 10000))
    bias: float = field(0.0, range=(-1e3, 1e3))

    def duration_s(self) -> float:
        return self.cycles / self.frequency_hz

    def initial(self) -> float:
        return self.bias

    def samples(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        import numpy as np

        value = self.bias + self.amplitude * np.sin(2.0 * np.pi * self.frequency_hz * t)
        return value, np.zeros(t.size, dtype=np.int32)


@dataclass(frozen=True, kw_only=True)
class Constant(Excitation):
    """One value held for hold_s."""

    kind: ClassVar[str] = "constant"
    value: float = field(range=(-1e3, 1e3))
    hold_s: float = field(range=(0.001, 1e5))

    def duration_s(self) -> float:
        return self.hold_s

    def initial(self) -> float:
        return self.value

    def samples(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        import numpy as np

        return np.full(t.size, self.value), np.zeros(t.size, dtype=np.int32)


@dataclass(frozen=True, kw_only=True)
class Steps(Excitation):
    """From 0 to each level and back, holding each for hold_s: one phase a level."""

    kind: ClassVar[str] = "steps"
    levels: list[float] = field(min_items=1, doc="step heights")
    hold_s: float = field(range=(0.01, 1e4))

    @property
    def phase_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(f"step {level:g}" for level in self.levels)

    def duration_s(self) -> float:
        return 2.0 * self.hold_s * len(self.levels)

    def samples(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        import numpy as np

        segment = np.minimum((t // self.hold_s).astype(int), 2 * len(self.levels) - 1)
        levels = np.asarray(self.levels, dtype=float)
        value = np.where(segment % 2 == 0, levels[segment // 2], 0.0)
        return value, (segment // 2).astype(np.int32)


@dataclass(frozen=True, kw_only=True)
class Chirp(Excitation):
    """bias + A·(periodic logarithmic chirp f0 → f1), `periods` periods at each bias level.

    Each level is one phase: `lead_s` of its bias alone, then the periods. f0 and f1 are
    moved together (same ratio) so that a period holds a whole number of cycles: the signal
    is periodic and, with period_s a whole number of ticks, leak-free.
    """

    kind: ClassVar[str] = "chirp"
    f0_hz: float = field(range=(1e-3, 1e3))
    f1_hz: float = field(range=(1e-3, 1e4))
    period_s: float = field(range=(0.1, 1e3))
    periods: int = field(5, range=(2, 1000))
    amplitude: float = field(range=(-1e3, 1e3))
    biases: list[float] = field([0.0], min_items=1)
    lead_s: float = field(1.0, range=(0.0, 100.0))

    def __post_init__(self) -> None:
        # A logarithmic sweep needs two distinct frequencies, and a period long enough to hold
        # a cycle of f0; f1 past the loop's Nyquist frequency is checked against the rate in use.
        if not self.f1_hz > self.f0_hz:
            raise ConfigError(f"'excitation.f1_hz' = {self.f1_hz:g} must be above 'excitation.f0_hz' = "
                              f"{self.f0_hz:g}")
        if self.f0_hz * self.period_s < 1.0:
            raise ConfigError(f"'excitation.period_s' = {self.period_s:g} s does not hold one cycle "
                              f"of 'excitation.f0_hz' = {self.f0_hz:g}")

    @property
    def phase_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(f"bias {b:g}" for b in self.biases)

    def exact_f0_hz(self) -> float:
        k = self.f1_hz / self.f0_hz
        cycles = max(1, round(self.f0_hz * self.period_s * (k - 1.0) / math.log(k)))
        return cycles * math.log(k) / (self.period_s * (k - 1.0))

    def level_s(self) -> float:
        return self.lead_s + self.periods * self.period_s

    def describe(self) -> dict[str, Any]:
        f0 = self.exact_f0_hz()
        return {**super().describe(), "exact_f0_hz": f0, "exact_f1_hz": f0 * self.f1_hz / self.f0_hz,
                "level_s": self.level_s()}

    def duration_s(self) -> float:
        return self.level_s() * len(self.biases)

    def initial(self) -> float:
        return self.biases[0]

    def unit_chirp(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """The periodic chirp of unit amplitude at times t from the start of a period train."""
        import numpy as np

        rate = math.log(self.f1_hz / self.f0_hz) / self.period_s
        tau = np.mod(t, self.period_s)
        return np.sin(2.0 * np.pi * self.exact_f0_hz() * (np.exp(rate * tau) - 1.0) / rate)

    def samples(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        import numpy as np

        level = np.minimum((t // self.level_s()).astype(int), len(self.biases) - 1)
        local = t - level * self.level_s() - self.lead_s
        chirp = np.where(local >= 0.0, self.unit_chirp(np.maximum(local, 0.0)), 0.0)
        value = np.asarray(self.biases, dtype=float)[level] + self.amplitude * chirp
        return value, level.astype(np.int32)


@dataclass(frozen=True, kw_only=True)
class Staircase(Excitation):
    """Each level in turn, held for hold_s (a ladder up and down through a range): one phase a
    level. With ramp_s the value moves to each level in a straight line over the first ramp_s of
    its phase (from 0 before the first): a plate that creeps to rest stops with the friction
    against the way it came, where a step would throw it past its rest."""

    kind: ClassVar[str] = "staircase"
    levels: list[float] = field(min_items=2, doc="the values, in order")
    hold_s: float = field(range=(0.01, 1e4))
    ramp_s: float = field(0.0, range=(0.0, 1e4), doc="time to move to each level, within its hold")

    @property
    def phase_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(f"level {i + 1}: {level:g}" for i, level in enumerate(self.levels))

    def duration_s(self) -> float:
        return self.hold_s * len(self.levels)

    def samples(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        import numpy as np

        segment = np.minimum((t // self.hold_s).astype(int), len(self.levels) - 1)
        levels = np.asarray(self.levels, dtype=float)
        value = levels[segment]
        if self.ramp_s > 0.0:
            previous = np.concatenate([[0.0], levels[:-1]])[segment]
            along = np.clip((t - segment * self.hold_s) / min(self.ramp_s, self.hold_s), 0.0, 1.0)
            value = previous + (value - previous) * along
        return value, segment.astype(np.int32)


def multisine_tones(min_hz: float, max_hz: float, tones: int, period_s: float) -> list[float]:
    """`tones` frequencies log-spaced from min_hz to max_hz, each moved to a whole number of cycles
    a period (leak-free over whole periods), distinct: fewer where the period's grid is coarser
    than the spacing. Raises ConfigError where none fits (a period shorter than a cycle of max_hz)."""
    lo, hi = max(1, round(min_hz * period_s)), max(1, round(max_hz * period_s))
    if tones < 1 or hi < lo:
        raise ConfigError(f"a multisine of {tones} tones from {min_hz:g} to {max_hz:g} Hz over "
                          f"{period_s:g} s has no frequency on its period's grid")
    ratio = (hi / lo) ** (1.0 / max(1, tones - 1))
    cycles = sorted({round(lo * ratio**i) for i in range(tones)})
    return [c / period_s for c in cycles]


EXCITATIONS: dict[str, type[Excitation]] = {c.kind: c for c in (Triangle, Sine, Constant, Steps, Chirp,
                                                                Staircase)}


@dataclass(frozen=True, kw_only=True)
class RenderedImpedance:
    """What `mode = "impedance"` renders at the output: τ_d = −K_v·(q − q_0) − B_v·q̇, q the
    output's measured angle, q̇ its derivative through the controller's velocity filter."""

    stiffness_nm_per_rad: float = field(range=(-1e4, 1e4), doc="virtual stiffness K_v")
    damping_nms_per_rad: float = field(range=(-1e3, 1e3), doc="virtual damping B_v (negative: "
                                                             "the actuator gives energy)")


@dataclass(frozen=True, kw_only=True)
class ImpedanceGrid:
    """The [impedance] table: each a number, or a list of them for a grid of points."""

    stiffness_nm_per_rad: list[float] = field(min_items=1, range=(-1e4, 1e4))
    damping_nms_per_rad: list[float] = field(min_items=1, range=(-1e3, 1e3))

    def __post_init__(self) -> None:
        # Each point is a run in a folder named by its values: a value twice would be one folder.
        for name in ("stiffness_nm_per_rad", "damping_nms_per_rad"):
            values = [f"{v:g}" for v in getattr(self, name)]
            if len(set(values)) < len(values):
                twice = next(v for v in values if values.count(v) > 1)
                raise ConfigError(f"'impedance.{name}' holds {twice} twice: one run a point")

    def points(self) -> list[RenderedImpedance]:
        """Every (K_v, B_v), damping varying fastest."""
        return [RenderedImpedance(stiffness_nm_per_rad=k, damping_nms_per_rad=b)
                for k in self.stiffness_nm_per_rad for b in self.damping_nms_per_rad]


@dataclass(frozen=True, kw_only=True)
class ProtocolFile:
    """The TOML table of a protocol file, validated."""

    name: str = field()
    description: str = field("")
    fixture: str = field("locked")
    fixture_options: dict[str, Any] = field({})
    mode: str = field(choices=tuple(MODES))
    settle_s: float = field(0.5, range=(0.0, 600.0))
    working_space_fraction: float = field(0.9, range=(0.05, 1.0))
    analysis: str = field(doc="the analysis' name; in a table, `kind`")
    analysis_options: dict[str, float] = field({}, doc="what the analysis needs to know of the run, "
                                                       "from the [analysis] table")
    excitation: dict[str, Any] = field()
    limits: dict[str, Limit] = field({})
    impedance: dict[str, Any] = field({}, doc="with mode = \"impedance\": stiffness_nm_per_rad and "
                                              "damping_nms_per_rad, each a number or a list (a grid)")

    def __post_init__(self) -> None:
        for name, limit in self.limits.items():
            if limit.min is not None and limit.max is not None and limit.min > limit.max:
                raise ConfigError(f"'limits.{name}': min = {limit.min:g} is above max = {limit.max:g}")


@dataclass(frozen=True)
class Protocol:
    """A loaded protocol: its definition, excitation and where it came from."""

    spec: ProtocolFile
    excitation: Excitation
    path: Path

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def mode(self) -> SetpointMode:
        return MODES[self.spec.mode]

    def impedance_grid(self) -> ImpedanceGrid | None:
        """The [impedance] table (checked when the file loaded); None in another mode."""
        if self.spec.mode != "impedance":
            return None
        table = {k: v if isinstance(v, list) else [v] for k, v in self.spec.impedance.items()}
        return from_table(ImpedanceGrid, table, str(self.path), "impedance")

    @property
    def is_grid(self) -> bool:
        """An impedance grid: run point by point (sweep/zwidth.py), not as one run. A list in
        [impedance] makes one, of a single point too (its run records that point alone)."""
        lists = (isinstance(v, list) for v in self.spec.impedance.values())
        return self.spec.mode == "impedance" and any(lists)

    @property
    def impedance(self) -> RenderedImpedance | None:
        """The one impedance this run renders; None in another mode. Raises ConfigError for
        a grid (each of its points is a run of its own: `at`)."""
        grid = self.impedance_grid()
        if grid is None:
            return None
        points = grid.points()
        if len(points) > 1:
            raise ConfigError(f"{self.path}: [impedance] is a grid of {len(points)} points, one run each "
                              f"(`rrsea-bench run {self.name}` runs them); a single run renders one")
        return points[0]

    def at(self, point: RenderedImpedance) -> Protocol:
        """This protocol rendering only `point` (a grid's point as a run of its own)."""
        table = {"stiffness_nm_per_rad": point.stiffness_nm_per_rad,
                 "damping_nms_per_rad": point.damping_nms_per_rad}
        return dataclasses.replace(self, spec=dataclasses.replace(self.spec, impedance=table))

    def duration_s(self) -> float:
        return self.spec.settle_s + self.excitation.duration_s()

    def signal(self, dt_s: float) -> Signal:
        """The reference on the tick grid: settle phase (0), then the excitation's phases.
        Raises ConfigError for a run longer than MAX_TICKS (its log would not fit in memory)."""
        import numpy as np

        n = round(self.duration_s() / dt_s)
        if not 0 < n <= MAX_TICKS:
            raise ConfigError(f"{self.path}: {self.duration_s():g} s at {1 / dt_s:g} Hz is {n} ticks; a run "
                              f"is 1 to {MAX_TICKS} ticks (its log is analysed in memory)")
        t = np.arange(n, dtype=np.float64) * dt_s
        value = np.full(n, self.excitation.initial())
        phase = np.zeros(n, dtype=np.int32)
        running = t >= self.spec.settle_s - 0.5 * dt_s
        v, p = self.excitation.samples(t[running] - self.spec.settle_s)
        value[running] = v
        phase[running] = p + 1
        return Signal(value=value, phase=phase,
                      phase_names=("settle", *self.excitation.phase_names))


# 4 million ticks: 67 min at 1 kHz, a log of about 1 GB in memory when it is analysed.
MAX_TICKS = 4_000_000


def builtin_protocol_dir() -> Path:
    return data_dir("protocols")


def builtin_protocols() -> list[str]:
    return sorted(p.stem for p in builtin_protocol_dir().glob("*.toml"))


def load_protocol(name_or_path: str | Path) -> Protocol:
    """A built-in protocol by name, or a protocol file by path.

    Raises ConfigError naming the file and field: an unknown name, a file that cannot be read
    or is not strict TOML, an unknown or ill-typed key, a limit on a metric its analysis does
    not declare, a mode its analysis cannot judge."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = builtin_protocol_dir() / f"{name_or_path}.toml"
        if not path.exists():
            known = ", ".join(builtin_protocols())
            raise ConfigError(f"unknown protocol '{name_or_path}' (built in: {known}; or a .toml file)")
    source = str(path)
    spec, excitation = spec_from_table(_analysis_table(read_toml(path), source), source)
    _check_limits_are_declared(spec, excitation, source)
    if spec.mode == "impedance":
        if not spec.impedance:
            raise ConfigError(f"{source}: 'mode' = \"impedance\" renders the [impedance] table's "
                              "stiffness_nm_per_rad and damping_nms_per_rad; the file has none")
        Protocol(spec, excitation, path).impedance_grid()   # every key and value checked now
    elif spec.impedance:
        raise ConfigError(f"{source}: [impedance] is rendered only with 'mode' = \"impedance\" "
                          f"(the file's mode: {spec.mode!r})")
    if spec.mode == "off" and spec.analysis in DRIVEN_ANALYSES:
        raise ConfigError(f"{source}: 'mode' = \"off\" leaves the drive unpowered, so analysis "
                          f"'{spec.analysis}' would have no response to analyse (use a driven mode: "
                          f"{', '.join(m for m in MODES if m != 'off')})")
    for need in ANALYSIS_NEEDS.get(spec.analysis, {}):
        if need not in spec.analysis_options and need not in spec.fixture_options:
            raise ConfigError(f"{source}: analysis '{spec.analysis}' needs 'analysis.{need}' "
                              f"(write analysis = {{ kind = \"{spec.analysis}\", {need} = ... }})")
    if spec.analysis == "output_impedance":   # the band, tones and period must make a multisine
        o = spec.analysis_options
        try:
            multisine_tones(o["min_hz"], o["max_hz"], int(o["tones"]), o["period_s"])
        except (ConfigError, KeyError) as e:
            raise ConfigError(f"{source}: 'analysis': {e}") from e
    return Protocol(spec, excitation, path)


def spec_from_table(table: dict[str, Any], source: str, where: str = "") -> tuple[ProtocolFile, Any]:
    """A protocol's table (as its file, or a log's /sea/config at `where`, holds it): its spec
    and its excitation, every key checked."""
    spec = from_table(ProtocolFile, table, source, where)
    excitation = dict(spec.excitation)
    kind = excitation.pop("kind", None)
    at = f"{where}.excitation" if where else "excitation"
    if kind not in EXCITATIONS:
        raise ConfigError(f"{source}: '{at}.kind' = {kind!r} is not one of: {', '.join(EXCITATIONS)}")
    return spec, from_table(EXCITATIONS[kind], excitation, source, at)


def _analysis_table(table: dict[str, Any], source: str) -> dict[str, Any]:
    """`analysis = "name"`, or an [analysis] table: `kind` and what that analysis needs (the
    same on a hardware log as on the simulator's: a release time, a motion frequency)."""
    analysis = table.get("analysis")
    if not isinstance(analysis, dict):
        return table
    options = dict(analysis)
    kind = options.pop("kind", None)
    if not isinstance(kind, str):
        raise ConfigError(f"{source}: 'analysis.kind' must name the analysis (a string)")
    needs = ANALYSIS_NEEDS.get(kind, {})
    for key, value in options.items():
        if key not in needs:
            known = ", ".join(needs) or "nothing"
            raise ConfigError(f"{source}: unknown key 'analysis.{key}' (analysis '{kind}' takes: {known})")
        lo, hi = needs[key]
        if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
            raise ConfigError(f"{source}: 'analysis.{key}' = {value!r} must be a number in [{lo:g}, {hi:g}]")
    return {**table, "analysis": kind, "analysis_options": {k: float(v) for k, v in options.items()}}


def _check_limits_are_declared(spec: ProtocolFile, excitation: Excitation, source: str) -> None:
    """Every [limits] key names a metric the analysis reports, and one a limit makes sense on."""
    known = declared(spec.analysis, excitation.describe())
    for name in spec.limits:
        m = known.get(name)
        if m is None:
            close = difflib.get_close_matches(name, list(known), n=3)
            hint = f"did you mean {' or '.join(repr(c) for c in close)}?" if close else (
                f"'{spec.analysis}' reports: {', '.join(k for k in known if not k.startswith('timing.'))}")
            raise ConfigError(f"{source}: 'limits.{name}' is not a metric of analysis '{spec.analysis}' "
                              f"({hint})")
        if not m.limitable:
            raise ConfigError(f"{source}: 'limits.{name}' describes the run ({m.doc}); a limit on it "
                              "would judge the protocol, not the actuator")
