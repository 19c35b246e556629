"""What every command prints and exits with: the two consoles, the exit codes, an error line and
a warning line. One copy for rrsea_bench.cli and the command modules it mounts."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.markup import escape

console = Console()
err_console = Console(stderr=True)

EXIT_FAIL = 1      # the run completed, a metric is outside its limits (or nothing meets a spec)
EXIT_USAGE = 2     # bad input (nothing ran), or a log an analysis cannot run on
EXIT_ABORTED = 3   # the run stopped after the drive was activated; the log holds what happened
EXIT_BUG = 4       # an unexpected error: the traceback is in a file, its path printed


def fail(message: str, code: int = EXIT_USAGE) -> typer.Exit:
    """Print `message` as the one error line; the Exit to raise with `code`."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return typer.Exit(code)


def warn(message: str) -> None:
    err_console.print(f"[yellow]warning:[/] {escape(message)}", highlight=False, soft_wrap=True)
