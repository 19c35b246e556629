"""Set-up of a worker process of a sweep or of `run all`: it dies with its parent, and leaves
the terminal's stop signals to its parent (which stops the runs and reports once).

The forkserver that starts the workers imports `worker_preload` first, which calls
`die_with_parent`: it dies with the command that started it (even a SIGKILLed one); each
worker, forked from the forkserver, calls `die_with_parent` again (a fork clears the
parent-death signal) and so dies with the forkserver. A run in progress takes the SIGTERM as
any run does: the drive safe, its log closed."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import warnings
from collections.abc import Iterator
from typing import Any

_PR_SET_PDEATHSIG = 1   # linux/prctl.h
_parent: int | None = None   # this worker's parent, once die_with_parent has run here
_forkserver: int | None = None   # set in the forkserver (its pid): what its workers' parent must be


def die_with_parent() -> None:
    """SIGTERM when the parent process dies (Linux; elsewhere nothing), the terminal's SIGINT,
    SIGHUP and SIGQUIT ignored between runs and SIGTERM the default (a run installs its own
    handlers for its time). Never raises."""
    global _parent
    _parent = os.getppid()
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):   # no libc to ask: as before, nothing
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        # A parent that died before the prctl (a loaded machine starts a worker slowly) sends no
        # signal ever: the worker would wait for work forever, holding the command's pipes.
        if os.getppid() != _parent or _parent == 1 or (_forkserver is not None and _parent != _forkserver):
            os._exit(0)
    for name in ("SIGINT", "SIGHUP", "SIGQUIT"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)
    # Between runs a SIGTERM (its parent gone) ends it quietly; the forkserver imported the
    # command's own __main__, whose start-up handler would turn it into a traceback.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # What the command line keeps off the terminal, a worker too: a glyph missing from the font
    # (a name from a sweep file holding an escape, drawn as a box), numpy's warnings on data a
    # check refuses in one line.
    warnings.filterwarnings("ignore", message=r"Glyph \d+ .* missing from font")
    warnings.filterwarnings("ignore", category=RuntimeWarning)


def forkserver_context(preload: list[str]) -> Any:
    """The multiprocessing context every pool of the project uses: a forkserver (a clean worker,
    not a fork of a client that may hold threads and locks) that imports `preload` once, its
    first module tying it to the command (worker_preload).

    The resource tracker the first pool starts is a process of its own with this environment:
    told here to say nothing when the command is SIGKILLed (its "leaked semaphore objects" is
    about the pool's locks, which die with it, and reached the terminal of a killed command)."""
    import multiprocessing as mp

    quiet = "ignore::UserWarning:multiprocessing.resource_tracker"
    given = os.environ.get("PYTHONWARNINGS", "")
    if quiet not in given.split(","):
        os.environ["PYTHONWARNINGS"] = f"{given},{quiet}" if given else quiet
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(preload)
    return ctx


def forkserver_started() -> None:
    """In the forkserver: die with the command, and note its own pid, which every worker it
    forks checks its parent against (die_with_parent). Never raises."""
    global _forkserver
    die_with_parent()
    _forkserver = os.getpid()


@contextlib.contextmanager
def orphan_exits() -> Iterator[None]:
    """Around a job in a worker: if the parent died meanwhile (its SIGTERM stopped the run, whose
    log is closed), the worker ends here; a pool worker would wait for the next job forever,
    holding the resource tracker up too. Outside a worker, nothing."""
    try:
        yield
    finally:
        if _parent is not None and os.getppid() != _parent:
            os._exit(0)
