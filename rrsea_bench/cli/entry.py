"""The `rrsea-bench` script's entry: stop signals are caught from its first instruction, before
the command line's imports (a quarter of a second) would leave SIGTERM or SIGHUP to kill it."""

from __future__ import annotations

import signal
import sys

_started = False   # main() runs: a stop signal may raise where the import is
_stopped = False   # a stop signal came while this module itself was being imported


def _stop(signum: int, frame: object) -> None:
    global _stopped
    if not _started:   # the script's own `from rrsea_bench.cli.entry import main`: no place to raise
        _stopped = True
        return
    raise KeyboardInterrupt


_STOPS = [getattr(signal, name) for name in ("SIGTERM", "SIGHUP", "SIGQUIT") if hasattr(signal, name)]
# Held while the handlers go in one by one: a SIGQUIT arriving between SIGTERM's handler and its
# own (a loaded machine preempts the process there) waits for its handler, not the default's kill;
# a SIGINT before its own, for it rather than Python's KeyboardInterrupt in this import.
_masks = hasattr(signal, "pthread_sigmask")
if _masks:
    signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGINT, *_STOPS])
for _sig in _STOPS:
    signal.signal(_sig, _stop)
signal.signal(signal.SIGINT, _stop)
if _masks:
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT, *_STOPS])


def _hold_stops_while_extensions_initialise() -> None:
    """A C extension's initialisation that a stop signal's KeyboardInterrupt lands in fails
    ("ImportError: initialization failed": matplotlib's ft2font, under `analyze`'s Ctrl-C) and
    pybind11's then aborts the interpreter. Stop signals wait the milliseconds it takes."""
    import importlib.machinery
    import types

    held = [signal.SIGINT, *_STOPS]
    loader = importlib.machinery.ExtensionFileLoader
    create, execute = loader.create_module, loader.exec_module

    def create_module(self: importlib.machinery.ExtensionFileLoader, spec: importlib.machinery.ModuleSpec
                      ) -> types.ModuleType:
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, held)
        try:
            return create(self, spec)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)

    def exec_module(self: importlib.machinery.ExtensionFileLoader, module: types.ModuleType) -> None:
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, held)
        try:
            execute(self, module)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)

    loader.create_module = create_module  # type: ignore[method-assign]
    loader.exec_module = exec_module  # type: ignore[method-assign]


if _masks:
    _hold_stops_while_extensions_initialise()


def _interrupted() -> None:
    sys.stderr.write("error: interrupted during start-up; nothing ran\n")
    sys.exit(3)


def main() -> None:
    """Import the command line and run it; a stop signal before it runs is one line, exit 3
    (nothing ran)."""
    global _started
    _started = True
    if _stopped:
        _interrupted()
    try:
        from rrsea_bench.cli.main import main as cli_main
    except KeyboardInterrupt:
        _interrupted()
    signal.signal(signal.SIGINT, signal.default_int_handler)
    cli_main()
