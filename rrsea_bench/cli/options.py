"""What commands read their options with: a backend's own options offered on a command
(`--backend NAME`, as its plug-in declares them), and the files given as inputs checked as text."""

from __future__ import annotations

from collections.abc import Sequence
from inspect import Parameter, Signature
from pathlib import Path
from typing import Annotated, Any

import typer
import typer.core

from rrsea_bench.backend.base import BackendPlugin, backend_plugin, backend_plugins
from rrsea_bench.config import TOML_MAX_BYTES
from rrsea_bench.errors import BackendConfigError, BackendError, ConfigError
from rrsea_bench.inputs import open_input

DEFAULT_BACKEND = "sim"
BACKEND_SETTINGS = "rrsea_bench.backend_settings"  # ctx.meta key: the chosen backend's options as given


def text_input(given: str | Path | None, option: str, *, named: bool = False) -> None:
    """A file given as input must be a readable UTF-8 text file (not a folder, not binary).
    `named`: a bare word not ending in .toml is a built-in's name, whatever lies in the folder (a
    protocol or plan: `run drag` beside a run folder called drag); a path is still a path."""
    if given is None:
        return
    path = Path(given)
    bare_name = named and len(path.parts) == 1
    if not (str(given).endswith(".toml") or (path.exists() and not bare_name)):
        return  # a built-in name: its own loader says whether it knows it
    if path.is_dir():
        raise ConfigError(f"{option}: {path} is a folder, not a file")
    if not path.exists():
        return  # the loader names the missing file
    try:
        with open_input(path, ConfigError, "a text file", TOML_MAX_BYTES) as f:
            f.read().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {e.start}); is it the right file?") from e
    except OSError as e:
        raise ConfigError(f"{option}: cannot read {path} ({e.strerror})") from e


class BackendOptionsCommand(typer.core.TyperCommand):
    """A command that takes the chosen backend's own options (`--backend NAME`, default sim),
    as that backend's plug-in declares them; only the chosen plug-in is loaded."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.own_params = list(self.params)  # the command's own; a backend's are added per parse

    # ctx: typer's base Context lives in its private vendored click; typer.Context is what arrives.
    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        own = self.own_params
        name = _chosen_backend(args, own)
        try:
            plugin = backend_plugin(name)
        except BackendError:
            if any(a in ("--help", "-h") for a in args):
                plugin = None  # the help is still shown; running it says what is wrong
            else:
                raise
        extra = _backend_params(name, plugin) if plugin is not None else []
        clash = {p.name for p in extra} & {p.name for p in own}
        if clash:
            raise BackendConfigError(f"backend {name}: its option {sorted(clash)[0]} is one of "
                               f"`{ctx.info_name}`'s own")
        self.params = [*own, *extra]
        ctx.meta[BACKEND_SETTINGS] = {p.name: None for p in extra}
        try:
            return super().parse_args(ctx, args)
        except typer.TyperException as e:  # the usage errors of typer's click derive from it
            flag = getattr(e, "option_name", None)
            if flag is not None and (owners := _backends_owning(flag, name)):
                which = f"{', '.join(owners)} backend" + ("s" if len(owners) > 1 else "")
                raise BackendConfigError(f"{flag}: an option of the {which}, not of {name} "
                                   f"(--backend {owners[0]} takes it)") from e
            raise

    def invoke(self, ctx: Any) -> Any:
        settings = ctx.meta.get(BACKEND_SETTINGS, {})
        for key in settings:
            settings[key] = ctx.params.pop(key, None)
        return super().invoke(ctx)


def _chosen_backend(args: Sequence[str], params: Sequence[Any]) -> str:
    """The --backend of a command line not yet parsed (the last, as the parser takes it), else
    the option's default."""
    chosen = next((p.default for p in params if p.name == "backend"), DEFAULT_BACKEND)
    for i, arg in enumerate(args):
        if arg == "--":
            break
        if arg == "--backend" and i + 1 < len(args):
            chosen = args[i + 1]
        elif arg.startswith("--backend="):
            chosen = arg.partition("=")[2]
    return chosen


def _backend_params(name: str, plugin: BackendPlugin) -> list[Any]:
    """The backend's declared options as typer makes options of a function's parameters."""
    declared = [Parameter(
        o.name, Parameter.KEYWORD_ONLY, default=None,
        annotation=Annotated[o.type | None, typer.Option(
            o.cli_flag, min=o.minimum, rich_help_panel=f"Options of the {name} backend",
            help=o.help + (f" [default: {o.default}]" if o.default is not None else ""))])
        for o in plugin.options]

    def holder(**values: Any) -> None:
        """Holds the backend's options."""

    holder.__signature__ = Signature(declared)  # type: ignore[attr-defined]
    holder.__annotations__ = {p.name: p.annotation for p in declared}
    probe = typer.Typer(add_completion=False)
    probe.command()(holder)
    return list(typer.main.get_command(probe).params)


def _backends_owning(flag: str, chosen: str) -> list[str]:
    """The other backends that declare `flag` (every plug-in is loaded: only on this error's path)."""
    return [other for other, plugin in backend_plugins().items()
            if other != chosen and any(o.cli_flag == flag for o in plugin.options)]


def backend_files(backend: str, settings: dict[str, Any]) -> list[tuple[Path, str]]:
    """The files among a backend's settings (a bench file), with their flags: inputs of the run."""
    if not settings:
        return []
    options = {o.name: o for o in backend_plugin(backend).options}
    return [(Path(value), options[name].cli_flag) for name, value in settings.items()
            if name in options and options[name].type is Path]


def one_unit_inputs(unit: str, what: str, named: str, argument: str, config: str | None, backend: str,
                    settings: dict[str, Any]) -> None:
    """The inputs of a command that runs one unit (`plan`, `endurance`): a serial number, the
    file or built-in name `named` (the argument `argument`), --config and the backend's files,
    each a readable text input. Raises ConfigError naming the option."""
    if not unit.strip():
        raise ConfigError(f"--unit: {what} one unit: give its serial number")
    text_input(named, argument, named=True)
    for given, option in ((config, "--config"), *backend_files(backend, settings)):
        text_input(given, option)
