"""The command line's entry point (rrsea_bench.cli.entry imports it): every error one line on
stderr with its exit code, an unexpected one's traceback written to a file."""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import os
import signal
import sys
import traceback
import warnings
from pathlib import Path
from typing import NoReturn

import typer

import rrsea_bench  # its __version__ is read on use: importlib.metadata is not for every start
from rrsea_bench.cli import app as cli_app
from rrsea_bench.cli import output as cli_output
from rrsea_bench.cli import signals as cli_signals
from rrsea_bench.cli import suite as cli_suite
from rrsea_bench.cli.app import add_plugin_commands, app, core_command
from rrsea_bench.cli.output import EXIT_ABORTED, EXIT_BUG, EXIT_USAGE, err_console, error, quiet_output
from rrsea_bench.cli.signals import ignore_stop_signals, stopped, terminated
from rrsea_bench.errors import STOP_SIGNALS, BenchError, Terminated, redact, remember_secrets

TYPER_INTERRUPTED = 130   # typer.core: `except KeyboardInterrupt: raise Exit(130)`


def main() -> None:
    """Entry point: every error is one line on stderr and its exit code (see EXIT_*)."""
    cli_signals._script = True   # ignore_stop_signals then leaves them ignored to the exit
    # A password given is redacted wherever it turns up, whole or in part (a driver's message).
    remember_secrets(" ".join(sys.argv))
    if password := os.environ.get("PGPASSWORD"):
        remember_secrets(f"password={password}")
    for sig in STOP_SIGNALS:   # outside a run too: one line and exit 3, not -15 or -1
        if sig != signal.SIGINT:
            signal.signal(sig, terminated)
    try:
        _main()
    finally:
        ignore_stop_signals()  # the exit code is decided: a signal now would turn it into -15


def _main() -> None:
    if bad := next((a for a in sys.argv[1:] if not _utf8(a)), None):
        # Logs, catalogues and JSON hold UTF-8 only: bytes that are not are refused here, once.
        shown_bytes = bad.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
        error(f"argument '{shown_bytes}' is not UTF-8 text (rrsea-bench's records are UTF-8)")
        sys.exit(EXIT_USAGE)
    # A protocol or unit name that is not in the font (an escape sequence in a crafted log) is
    # matplotlib's warning, naming the glyph raw: drawn as a box, not said.
    warnings.filterwarnings("ignore", message=r"Glyph \d+ .* missing from font")
    # numpy's "invalid value"/"overflow" on data a check then refuses in one line: not said twice.
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    try:
        if not core_command(sys.argv[1:]) or "_RRSEA_BENCH_COMPLETE" in os.environ:
            add_plugin_commands()  # the help and shell completion list them, and a plug-in's own name
        code = app(standalone_mode=False)
    except typer.TyperException as e:  # typer's own click raises its usage errors as these
        ctx = getattr(e, "ctx", None)
        message = e.format_message().strip()
        if not message or "\n" in message:  # no arguments: the help (no_args_is_help), shown already by
            err_console.print(message)        # typer's rich help, else in the message
        else:
            hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            error(message + hint)
        sys.exit(EXIT_USAGE)
    except BrokenPipeError:   # the reader of our output went away (`| head`): nobody to tell
        quiet_output()
        sys.exit(cli_output.closed_output_exit)
    except stopped(typer.Abort):
        error("interrupted")
        sys.exit(EXIT_ABORTED)
    except BenchError as e:  # anything a command did not catch itself
        error(str(e))
        sys.exit(EXIT_USAGE)
    except OSError as e:
        if e.errno != errno.ENAMETOOLONG:   # a path given past the system's limits: bad input
            _bug(e)
        name = str(e.filename or "")
        error(f"{name[:60]}{'…' if len(name) > 60 else ''}: a name too long for this system "
              f"(a file name is at most 255 bytes, a path 4096)")
        sys.exit(EXIT_USAGE)
    except Exception as e:
        if _interrupted_inside(e):   # Ctrl-C inside a class body Python wraps (an import typer makes late)
            error("interrupted")
            sys.exit(EXIT_ABORTED)
        _bug(e)
    if code == TYPER_INTERRUPTED:   # typer turns a Ctrl-C no command caught into this, silently
        error("interrupted")
        sys.exit(EXIT_ABORTED)
    sys.exit(code if isinstance(code, int) else 0)


def _interrupted_inside(e: BaseException) -> bool:
    """A KeyboardInterrupt (or a stop signal) that Python wrapped into another error: a Ctrl-C
    landing in `__set_name__` while a module imports comes out as a RuntimeError caused by it."""
    seen: set[int] = set()
    cause: BaseException | None = e
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt | Terminated):
            return True
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return False


def _bug(e: BaseException) -> NoReturn:
    """An unexpected error: one line naming it and where its traceback went; exit 4."""
    where = _write_traceback(e)
    first = f"unexpected {type(e).__name__}: {e}".splitlines()[0]
    error(f"{first} (a bug; the traceback is in {where})")
    sys.exit(EXIT_BUG)


def _utf8(text: str) -> bool:
    try:
        text.encode("utf-8")   # a byte that is not UTF-8 arrives as a lone surrogate
    except UnicodeEncodeError:
        return False
    return True


def _write_traceback(e: BaseException) -> str:
    """The traceback in a new file of the run folder if there is one, else of the user's own cache
    folder: created exclusively, 0600, never through a link (a name planted in a shared folder
    is not followed), credentials redacted. Returns its path, or says it was written nowhere."""
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    text = redact(f"rrsea-bench {rrsea_bench.__version__}: {' '.join(sys.argv)}\n"
                  + "".join(traceback.format_exception(e)))
    # Where the command said it is: `run`'s folder (cli/app.py), or `run all`'s (cli/suite.py).
    crash_dir = cli_app._crash_dir or cli_suite._crash_dir
    folders = [crash_dir] if crash_dir is not None and crash_dir.is_dir() else []
    for folder in [*folders, _user_cache_dir()]:
        for n in range(100):
            path = folder / f"traceback-{stamp}{f'-{n}' if n else ''}.txt"
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
            except FileExistsError:
                continue
            except OSError:
                break
            with os.fdopen(fd, "w") as f:
                f.write(text)
            return str(path)
    return "nowhere (no writable folder)"


def _user_cache_dir() -> Path:
    """$XDG_CACHE_HOME/rrsea-bench (~/.cache/rrsea-bench): the user's own, 0700."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    folder = Path(base) / "rrsea-bench"
    with contextlib.suppress(OSError):   # the file's own open then says nothing can be written
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    return folder


if __name__ == "__main__":
    main()
