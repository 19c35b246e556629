"""Real-time scheduling of the loop's thread, where the bench file asks for it (Linux).

SCHED_FIFO puts the loop ahead of every normally scheduled process: on a shared 2-core machine
that is what keeps a busy neighbour (the log's writer, a compiler, a test run) from holding a
tick off. Affinity keeps the thread on CPUs of its own; mlockall keeps its pages in RAM so a
tick never waits for a page fault. Everything is undone when the bench closes.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass

from rrsea_bench.config import field
from rrsea_bench.errors import BackendConfigError

_MCL_CURRENT, _MCL_FUTURE = 1, 2


@dataclass(frozen=True, kw_only=True)
class RealtimeBench:
    """How the loop's thread is scheduled; the defaults leave the operating system's choice."""

    priority: int = field(0, range=(0, 99),
                          doc="SCHED_FIFO priority of the loop thread, 1-99; 0: the normal scheduler. "
                              "Needs root, CAP_SYS_NICE or an rtprio limit (/etc/security/limits.conf)")
    cpus: tuple[int, ...] = field((), range=(0, 4095), doc="CPUs the loop thread may run on; empty: any")
    lock_memory: bool = field(False, doc="mlockall: the process's memory stays in RAM (no page faults)")

    @property
    def requested(self) -> bool:
        return self.priority > 0 or bool(self.cpus) or self.lock_memory


def apply(settings: RealtimeBench, where: str) -> Callable[[], None]:
    """Schedule the calling thread and the process's others as `settings` say; returns what
    undoes it. One line naming `where` (the bench file's key) if the system refuses."""
    undo: list[Callable[[], None]] = []
    try:
        # Every thread of the process, not only the loop's: a thread that holds the interpreter
        # lock while a busy neighbour holds it off its core would hold the loop off too.
        for tid in _threads():
            if settings.cpus:
                undo.append(_set_affinity(tid, settings.cpus, f"{where}.cpus = {list(settings.cpus)}"))
            if settings.priority > 0:
                undo.append(_set_fifo(tid, settings.priority, f"{where}.priority = {settings.priority}"))
        if settings.lock_memory:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                err = ctypes.get_errno()
                raise BackendConfigError(f"{where}.lock_memory = true: mlockall refused: {os.strerror(err)} "
                                   "(needs root, CAP_IPC_LOCK or a memlock limit)")
            undo.append(libc.munlockall)
    except BaseException:
        _undo(undo)
        raise
    return lambda: _undo(undo)


def _threads() -> list[int]:
    """The ids of this process's threads, the calling thread first."""
    try:
        others = [int(t) for t in os.listdir("/proc/self/task") if int(t) != threading.get_native_id()]
    except OSError:
        others = []
    return [0, *others]


def _set_affinity(tid: int, cpus: tuple[int, ...], what: str) -> Callable[[], None]:
    before = os.sched_getaffinity(tid)
    _call(lambda: os.sched_setaffinity(tid, cpus), what)
    return lambda: os.sched_setaffinity(tid, before)


def _set_fifo(tid: int, priority: int, what: str) -> Callable[[], None]:
    policy, param = os.sched_getscheduler(tid), os.sched_getparam(tid)
    # Reset on fork: a process the loop starts stays normally scheduled.
    fifo = os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
    _call(lambda: os.sched_setscheduler(tid, fifo, os.sched_param(priority)), what)
    return lambda: os.sched_setscheduler(tid, policy, param)


def _call(action: Callable[[], object], what: str) -> None:
    try:
        action()
    except PermissionError as cause:
        raise BackendConfigError(f"{what}: not permitted (needs root, CAP_SYS_NICE or an rtprio limit in "
                           "/etc/security/limits.conf)") from cause
    except (OSError, ValueError) as e:
        raise BackendConfigError(f"{what}: refused: {e}") from e


def _undo(steps: list[Callable[[], None]]) -> None:
    for step in reversed(steps):
        with contextlib.suppress(OSError):  # a thread already gone: nothing left to restore
            step()
    steps.clear()
