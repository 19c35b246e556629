"""The backend lifecycle and the backend registry (State and Command are in rrsea_bench.types).

Backends are plug-ins (entry-point group `rrsea_bench.backends`, after python-can's interface
table and moteus's transport factories): each declares its own options (`BackendOption`), which
the command line offers when that backend is chosen; only the chosen one is imported.

Lifecycle (after ros2_control): configure (devices open, read allowed) → activate (drive
enabled) → read/write every tick → deactivate (zero current, drive disabled) → close.
`with backend:` configures and activates, and always deactivates and closes.
Every backend is supervised the same way here: its safety limits and following watchdog are
checked on each read, and a non-finite command never reaches its `_write`.
"""

from __future__ import annotations

import enum
import importlib
import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any, ClassVar

from rrsea_bench.backend.clock import Clock, RealTimeClock
from rrsea_bench.errors import BackendConfigError, BackendError, LifecycleError, RunAborted
from rrsea_bench.types import ZERO_CURRENT, Command, DriveMode, Fault, State, non_finite_field

if TYPE_CHECKING:  # params (numpy) is not needed to name it
    from importlib.metadata import EntryPoint

    from rrsea_bench.backend.safety import FollowingWatchdog, PassivityWatchdog, SafetyLimits, WindingWatchdog
    from rrsea_bench.model.params import ActuatorParams
    from rrsea_bench.model.spring import SpringModel

ENTRY_POINT_GROUP = "rrsea_bench.backends"
COMMAND_GROUP = "rrsea_bench.commands"   # plug-in commands of the CLI (the device twins: `twin`)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BackendOption:
    """One setting a backend takes: `name` in BackendOptions.settings, `flag` on the command line."""

    name: str
    type: type[Any]
    help: str
    default: Any = None        # None: unset unless given
    flag: str = ""             # default "--" + name with dashes
    minimum: float | None = None

    @property
    def cli_flag(self) -> str:
        return self.flag or "--" + self.name.replace("_", "-")

    def convert(self, value: Any, backend: str) -> Any:
        """The value as this option's type; a wrong one is a one-line error naming the option."""
        try:
            converted: Any = value if isinstance(value, self.type) else self.type(value)
        except (TypeError, ValueError) as cause:
            raise BackendConfigError(f"{self.cli_flag}: {value!r} is not a {self.type.__name__} "
                               f"(backend {backend})") from cause
        if self.minimum is not None and converted < self.minimum:
            raise BackendConfigError(f"{self.cli_flag}: {converted} is below {self.minimum:g} "
                                     f"(backend {backend})")
        return converted


class BackendOptions:
    """What the core tells a backend when creating it: the actuator, the fixture the protocol
    puts on its output, and the backend's own settings, by the names of its OPTIONS
    (`BackendOptions(params, seed=3)`: any other keyword is a setting)."""

    def __init__(self, params: ActuatorParams, fixture: str = "locked",
                 fixture_options: Mapping[str, Any] | None = None,
                 settings: Mapping[str, Any] | None = None, **more_settings: Any) -> None:
        self.params = params
        self.fixture = fixture
        self.fixture_options: dict[str, Any] = dict(fixture_options or {})
        self.settings: dict[str, Any] = {**(settings or {}), **more_settings}

    def __repr__(self) -> str:
        return f"BackendOptions(fixture={self.fixture!r}, settings={self.settings!r})"


def resolve_options(declared: tuple[BackendOption, ...], given: Mapping[str, Any],
                    backend: str) -> dict[str, Any]:
    """Every declared option's value: given (converted) or its default. A setting the backend
    does not declare is refused, naming it; None means not given."""
    by_name = {o.name: o for o in declared}
    values = {o.name: o.default for o in declared}
    for name, value in given.items():
        if value is None:
            continue
        option = by_name.get(name)
        if option is None:
            flag = "--" + name.replace("_", "-")
            takes = ", ".join(o.cli_flag for o in declared) or "none"
            raise BackendConfigError(f"{flag}: not an option of the {backend} backend (its options: {takes})")
        values[name] = option.convert(value, backend)
    return values


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    CLOSED = "closed"


class Backend(ABC):
    """A bench: something that reads an actuator's sensors and drives its motor."""

    name: str = "?"
    realtime: bool = True  # False where the backend runs on simulated time
    OPTIONS: ClassVar[tuple[BackendOption, ...]] = ()  # its own settings, offered by the CLI

    def __init__(self, options: BackendOptions) -> None:
        self.options = options
        self.option_values = resolve_options(type(self).OPTIONS, options.settings, self.name)
        self.lifecycle = Lifecycle.UNCONFIGURED
        self.last_command: Command | None = None  # what was really sent (clamped), not what was asked
        self.fault_detail = ""  # what the first fault means, named by device or limit
        self.faulted = False    # a fault was seen: the safe stop goes to zero at once, no ramp
        self.fault_at_s = math.nan  # State.t_s when the first fault was seen
        # Set by a backend from its settings; supervised on every read and write.
        self.safety: SafetyLimits | None = None
        self.safety_model: SpringModel | None = None  # the model the torque limit is judged by
        self.following: FollowingWatchdog | None = None
        self.winding: WindingWatchdog | None = None
        self.passivity: PassivityWatchdog | None = None

    # -- lifecycle, enforced here; backends implement the _on_* hooks ---------------------

    def configure(self) -> None:
        self._require(Lifecycle.UNCONFIGURED, "configure")
        self._on_configure()
        self.lifecycle = Lifecycle.INACTIVE

    def activate(self) -> None:
        """Enable the drive. If that fails part way (enabled, then a device silent), the drive
        is deactivated before the error goes on: whatever was enabled is undone."""
        self._require(Lifecycle.INACTIVE, "activate")
        self.lifecycle = Lifecycle.ACTIVE
        try:
            self._on_activate()
        except BaseException:
            self.deactivate()
            raise

    def read(self) -> State:
        """The sensors now; while active, with LIMIT set if a safety limit or the following
        watchdog is tripped (and fault_detail saying which)."""
        if self.lifecycle not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            raise LifecycleError(f"{self.name}: read while {self.lifecycle.value}")
        state = self._read()
        if state.faults:
            self.note_fault(state.t_s, self.fault_detail)
        elif self.lifecycle is Lifecycle.ACTIVE:
            problem = self._supervise(state)
            if problem:
                state.faults |= Fault.LIMIT
                self.note_fault(state.t_s, problem)
        return state

    def write(self, command: Command) -> Command:
        """Send a command; returns what was sent (the current clamped to the safety limit).
        A non-finite value is a fault: nothing is sent and the run aborts to zero current."""
        if self.lifecycle is not Lifecycle.ACTIVE:
            raise LifecycleError(f"{self.name}: command refused while {self.lifecycle.value}")
        bad = non_finite_field(command)
        if bad:
            detail = (f"{self.name}: {command.mode.name.lower()} command with {bad} = "
                      f"{getattr(command, bad)} refused")
            self.note_fault(math.nan, detail)
            raise RunAborted(f"{detail}; the drive was set to zero current")
        safety = self.safety
        if safety is not None and command.mode == DriveMode.CURRENT:
            clamped = safety.clamp_current(command.current_a)
            if clamped != command.current_a:
                command = Command(DriveMode.CURRENT, current_a=clamped)
        self._write(command)
        self.last_command = command
        return command

    def note_fault(self, t_s: float, detail: str) -> None:
        """Remember the first fault: when, and what it was."""
        if not self.faulted:
            self.faulted = True
            self.fault_detail = detail
            self.fault_at_s = t_s

    def settings(self) -> dict[str, Any]:
        """What this backend was set up with, recorded with the run (a bench file, say); a
        real bench names itself as `station`, and may bound the verdict's `timing_limits`."""
        return {}

    def _supervise(self, state: State) -> str:
        if self.safety is not None and self.safety_model is not None:
            tau_nm = self.safety_model.torque_at(state.deflection_rad)
            problem = self.safety.violation(state, tau_nm)
            if problem:
                return f"safety limit: {problem}"
            if self.passivity is not None and (problem := self.passivity.check(state, tau_nm)):
                return problem
        if self.winding is not None and (problem := self.winding.check(state)):
            return problem
        if self.following is not None:
            return self.following.check(self.last_command, state)
        return ""

    def deactivate(self) -> None:
        """Zero current, drive disabled. Safe to call in any state."""
        if self.lifecycle is Lifecycle.ACTIVE:
            try:
                self._safe_stop()
                self.last_command = ZERO_CURRENT
            finally:
                self._on_deactivate()
                self.lifecycle = Lifecycle.INACTIVE

    def close(self) -> None:
        if self.lifecycle is Lifecycle.CLOSED:
            return
        self.deactivate()
        self._on_close()
        self.lifecycle = Lifecycle.CLOSED

    def clock(self) -> Clock:
        """The clock the loop runs on; a simulator overrides it with simulated time."""
        return RealTimeClock()

    def __enter__(self) -> Backend:
        self.configure()
        self.activate()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            self.deactivate()
        finally:
            self.close()

    def _require(self, state: Lifecycle, action: str) -> None:
        if self.lifecycle is not state:
            raise LifecycleError(f"{self.name}: cannot {action} while {self.lifecycle.value}")

    @abstractmethod
    def _on_configure(self) -> None: ...

    def _on_activate(self) -> None:  # noqa: B027 - optional hook
        pass

    @abstractmethod
    def _read(self) -> State: ...

    @abstractmethod
    def _write(self, command: Command) -> None: ...

    def _safe_stop(self) -> None:
        """Bring the current to zero; a real drive may ramp, but must end on zero current."""
        self._write(ZERO_CURRENT)

    def _on_deactivate(self) -> None:  # noqa: B027 - optional hook
        pass

    def _on_close(self) -> None:  # noqa: B027 - optional hook
        pass


class BackendPlugin:
    """What the registry knows of a backend before importing it: where its class is, its options.
    An entry point names one of these (cheap to load: the CLI reads the options of the chosen
    backend at start-up), or a Backend subclass directly."""

    def __init__(self, target: str | type[Backend], options: tuple[BackendOption, ...] | None = None,
                 description: str = "") -> None:
        self.target = target   # "package.module:Class", imported by load()
        self.options = options if options is not None else getattr(target, "OPTIONS", ())
        self.description = description

    def load(self) -> type[Backend]:
        target = self.target
        if isinstance(target, str):
            module, _, attr = target.partition(":")
            target = getattr(importlib.import_module(module), attr)
        if not (isinstance(target, type) and issubclass(target, Backend)):
            raise BackendConfigError(f"--backend: {self.target!r} is not a Backend subclass")
        return target


def _entry_points(group: str) -> list[EntryPoint]:
    from importlib.metadata import entry_points  # here: it reads every installed package's metadata

    return sorted(entry_points(group=group), key=lambda ep: ep.name)


def available_backends() -> list[str]:
    """The installed backends' names, none of them imported."""
    return [ep.name for ep in _entry_points(ENTRY_POINT_GROUP)]


def load_plugin(ep: EntryPoint) -> BackendPlugin:
    """An entry point's plug-in; one that does not import is a one-line BackendError."""
    try:
        obj = ep.load()
    except Exception as e:  # a broken plug-in is any error of its import, not only ImportError
        raise BackendConfigError(f"backend plug-in '{ep.name}' ({ep.value}) does not load: "
                           f"{type(e).__name__}: {e}".splitlines()[0]) from e
    if isinstance(obj, BackendPlugin):
        return obj
    if isinstance(obj, type) and issubclass(obj, Backend):
        return BackendPlugin(obj, description=(obj.__doc__ or "").strip().split("\n")[0])
    raise BackendConfigError(f"--backend: entry point '{ep.name}' is not a Backend subclass")


def backend_plugin(name: str) -> BackendPlugin:
    """Backend `name`'s plug-in, loading that entry point only."""
    matches = [ep for ep in _entry_points(ENTRY_POINT_GROUP) if ep.name == name]
    if not matches:
        known = ", ".join(available_backends()) or "none installed"
        raise BackendConfigError(f"--backend: unknown backend '{name}' (available: {known})")
    return load_plugin(matches[0])


def backend_plugins() -> dict[str, BackendPlugin]:
    """Every backend that loads; one that does not is a warning line, and the others still work."""
    found = {}
    for ep in _entry_points(ENTRY_POINT_GROUP):
        try:
            found[ep.name] = load_plugin(ep)
        except BackendError as e:
            log.warning("%s; the other backends are unaffected", e)
    return found


def create_backend(name: str, options: BackendOptions) -> Backend:
    """Find backend `name` in the entry-point group and create it."""
    backend = backend_plugin(name).load()(options)
    backend.name = name
    return backend
