"""Where runs write: run folders are never overwritten nor shared, outputs never an input.

A folder holding a run (run.mcap or metrics.json) is refused unless `overwrite`, which moves it
aside to `DIR.old-<time>` first; a run that fails before its first tick moves it back. A lock
(fcntl.flock on `.DIR.lock` beside the folder) keeps a second run out while one is writing.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import fcntl
import os
import re
import shutil
import stat
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from rrsea_bench.errors import BenchError, ConfigError, OutputError

RUN_FILES = ("run.mcap", "metrics.json", "summary.json")
MCAP_MAGIC = b"\x89MCAP0\r\n"


def safe_name(name: str) -> str:
    """A protocol name as a folder name: no separators, no dots up front, nothing outside runs/."""
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "_", name).lstrip("._-")
    return cleaned[:80] or "run"


def output_path(raw: str | Path | None, option: str) -> Path | None:
    """An output option as given: None stays None, an empty one is refused."""
    if raw is None:
        return None
    if str(raw).strip() == "":
        raise ConfigError(f"{option}: empty path")
    return Path(raw)


def folder_path(raw: str | Path | None, option: str) -> Path | None:
    """A folder output as given: None stays None; empty, or `-` (standard output, which a
    folder cannot be), is refused with a ConfigError."""
    path = output_path(raw, option)
    if path is not None and str(raw).strip() == "-":
        raise ConfigError(f"{option}: '-' is standard output, and {option} names a folder")
    return path


def holds_run(folder: Path) -> bool:
    """True where `folder` holds a run's log, metrics or a suite's summary."""
    return folder.is_dir() and any((folder / name).exists() for name in RUN_FILES)


def holds_suite(folder: Path) -> bool:
    """A `run all` folder: a summary, or any run in it (a suite cut short has no summary)."""
    return holds_run(folder) or (folder.is_dir() and any(holds_run(p) for p in folder.iterdir()))


def never_started(folder: Path) -> bool:
    """A folder whose only run file is a log without one sample: a run that failed its
    start-up checks. It is moved aside without --overwrite (nothing of value is in the way)."""
    log = folder / "run.mcap"
    if any((folder / name).exists() for name in RUN_FILES if name != "run.mcap"):
        return False
    return log_never_started(log)


def log_never_started(log: Path) -> bool:
    """A log without one sample (a start that failed its checks): nothing of value to keep."""
    if not log.is_file() or log.is_symlink() or log.stat().st_size > (4 << 20):
        return False
    from rrsea_bench.log.reader import load_run  # here: runlog is heavy, and only this needs it

    try:
        return len(load_run(log, recover=True).samples) == 0
    except BenchError:
        return False


def same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except (OSError, RuntimeError):   # RuntimeError: a symlink loop
        return False


def _refuse_loop(path: Path, option: str) -> None:
    """A name whose symbolic links point at each other is no place to write (nor to read)."""
    try:
        os.stat(path)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise ConfigError(f"{option}: {path} is a loop of symbolic links") from e


def _inside(path: Path, folder: Path) -> bool:
    try:
        return folder.is_dir() and path.resolve().is_relative_to(folder.resolve())
    except (OSError, RuntimeError):   # RuntimeError: a symlink loop
        return False


def is_stream(path: Path) -> bool:
    """`-` (standard output), or an existing device node or FIFO: written directly, never replaced."""
    if str(path) == "-":
        return True
    try:
        return stat.S_ISCHR(os.stat(path).st_mode) or stat.S_ISFIFO(os.stat(path).st_mode)
    except OSError:
        return False


def run_file(path: Path) -> str:
    """What of a run `path` is ('a run log', 'a run's metrics', …), '' if nothing: any MCAP file,
    and a run folder's metrics.json or a suite's summary.json. Judged where the bytes would go:
    a symlink by its target, `missing/../R/metrics.json` as R/metrics.json (the missing folder is
    created before the write, and its `..` is then this one)."""
    path = Path(os.path.realpath(path))
    if is_mcap(path):
        return "a run log"
    if path.name in RUN_FILES and path.is_file() and holds_run(path.parent):
        return "a run's log" if path.name == "run.mcap" else f"a run's {path.name}"
    return ""


def refuse_inputs(output: Path, inputs: Iterable[Path | None], option: str, *,
                  run_log_ok: bool = False, rewrites: Path | None = None) -> None:
    """The output guard: `output` must not be, nor be inside, one of the command's inputs, nor
    (unless `run_log_ok`: the run folder's own files, which RunFolder guards) any run's log or
    metrics, but for `rewrites`, the one file the command is there to rewrite (analyze: its log's
    metrics.json). `-`, a device node or a FIFO replaces nothing: not refused here
    (check_writable_file says whether this output may be one). Raises ConfigError naming
    `option` and the file."""
    _refuse_loop(output, option)
    if is_stream(output):
        return
    for given in inputs:
        if given is None:
            continue
        if same_file(output, given):
            raise ConfigError(f"{option}: {output} is also an input of this command; it would be overwritten")
        if _inside(output, given):
            raise ConfigError(f"{option}: {output} is inside {given}, an input of this command")
    if run_log_ok or (rewrites is not None and same_file(output, rewrites)):
        return
    if what := run_file(output):
        raise ConfigError(f"{option}: {output} is {what}; it would be overwritten")


def is_mcap(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


def check_writable_file(path: Path, option: str, *, stream_ok: bool = False) -> None:
    """The file can be created or replaced: not a folder, its folder exists (it is created) and
    is writable; a link is checked where it points. `-`, a device node or a FIFO only where
    `stream_ok` (a report read once, as JUnit XML): anything else is a file read back later,
    which a device would swallow. A parameter file holding a [calibration] is never replaced
    (a fit's record of a unit). Raises ConfigError naming `option`."""
    _refuse_loop(path, option)
    if is_stream(path):
        if not stream_ok:
            what = "standard output" if str(path) == "-" else "a device node or FIFO"
            raise ConfigError(f"{option}: {path} is {what}; this output is a file (give a path)")
        if str(path) != "-" and not os.access(path, os.W_OK):
            raise ConfigError(f"{option}: cannot write {path} (permission denied)")
        return
    path = write_target(path)
    if path.is_dir():
        raise ConfigError(f"{option}: {path} is a folder, not a file")
    if path.is_file() and (links := os.stat(path).st_nlink) > 1:
        # A writer that writes in place (Rerun's save) would change every other name of it.
        raise ConfigError(f"{option}: {path} has {links - 1} other hard link(s); writing it would change "
                          f"or orphan them: give a new name")
    parent = path.parent
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"{option}: cannot create {parent} ({e.strerror})") from e
    if not parent.is_dir():
        raise ConfigError(f"{option}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ConfigError(f"{option}: cannot write {path} (permission denied or read-only)")
    if what := kept_record(path):
        raise ConfigError(f"{option}: {path} is {what}, which no output replaces (give a new name)")


def kept_record(path: Path) -> str:
    """What an existing file is that a lab keeps and no command's output may replace, '' if
    nothing: a calibration (what `calib fit` wrote of a unit), a run catalogue, a bench file."""
    if holds_calibration(path):
        return "a calibration ([calibration])"
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError:
        return ""
    if head == b"SQLite format 3\x00":
        return "an SQLite database (a run catalogue?)"
    if path.suffix.lower() == ".toml" and _is_bench_file(path):
        if in_use(path):
            return "the bench file of a running twin"
        text = path.read_text(errors="replace")
        if TWIN_MARK not in text[:400] or "bench zero " in text:
            return "a bench file ([motor], [encoders])"
    return ""


# The first lines of every bench file `rrsea-bench twin` writes: a stopped twin's file (one
# `bench zero` did not edit) is the only bench file an output may replace.
TWIN_MARK = "written by `rrsea-bench twin`"


def in_use(path: Path) -> bool:
    """A process holds a lock on the file (a twin serving its bench file)."""
    try:
        with open(path, "rb") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except BlockingIOError:
        return True
    except OSError:
        return False
    return False


def _is_bench_file(path: Path) -> bool:
    table = _toml_table(path)
    return isinstance(table.get("motor"), dict) and isinstance(table.get("encoders"), dict)


def holds_calibration(path: Path) -> bool:
    """An existing TOML file with a non-empty [calibration] table: what `calib fit` wrote of a unit."""
    if path.suffix.lower() != ".toml" or not path.is_file():
        return False
    table = _toml_table(path).get("calibration")
    return isinstance(table, dict) and bool(table)


def _toml_table(path: Path) -> dict[str, Any]:
    """A TOML file's table, {} where it is none (the caller judges what it holds, never raises)."""
    import tomllib

    try:
        with open(path, "rb") as f:
            return tomllib.loads(f.read(4_000_000).decode("utf-8", "replace"))
    except (OSError, tomllib.TOMLDecodeError):
        return {}


def write_target(path: Path) -> Path:
    """Where writing `path` puts the bytes: a symlink's target (a link is a name the user keeps);
    what a file written beside and renamed must be renamed onto."""
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def kept_mode(target: Path) -> int:
    """The mode a file written over `target` gets: the one it has, or a new file's (the umask's)."""
    return stat.S_IMODE(os.stat(target).st_mode) if target.exists() else _new_file_mode()


def _new_file_mode() -> int:
    """The mode open() gives a new file: 0666 less the umask (mkstemp's own is 0600)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)   # no /proc: read it by setting it, and put it back at once
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_file(path: Path, option: str = "output") -> Iterator[IO[bytes]]:
    """A file written whole or not at all: a temporary file beside it, fsync'ed, then renamed
    over `path`; on any failure the temporary file is removed and `path` left as it was. A
    symlink is written through (its target replaced, the link kept); the file keeps the mode
    it had, a new one gets the umask's. `-` (standard output), a device node or a FIFO is
    written directly. Raises OutputError (a full disk, a read-only place)."""
    if is_stream(path):
        with _stream(path, option) as f:
            yield f
        return
    target = write_target(path)
    try:
        mode = kept_mode(target)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as e:
        raise OutputError(path, e, option) from e
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError):
            raise OutputError(path, e, option) from e
        raise


@contextlib.contextmanager
def _stream(path: Path, option: str) -> Iterator[IO[bytes]]:
    if str(path) == "-":
        sys.stdout.flush()
        yield sys.stdout.buffer
        sys.stdout.buffer.flush()
        return
    try:
        with open(path, "wb") as f:   # a device or a FIFO: O_TRUNC means nothing to it
            yield f
    except OSError as e:
        raise OutputError(path, e, option) from e


def write_atomic(path: Path, data: str | bytes, option: str = "output") -> Path:
    """Write a file whole or not at all (atomic_file). Raises OutputError."""
    with atomic_file(path, option) as f:
        f.write(data.encode() if isinstance(data, str) else data)
    return path


def write_derived(path: Path, data: bytes, option: str = "output") -> Path:
    """A file whose name the command chose (a run's plots, `<name>_fit.png`, an export's tables),
    written whole or not at all. A name nobody typed is not followed anywhere: a symlink, a file
    with other hard links, a device node or FIFO there, or a run's own file, is refused.
    Raises ConfigError (OutputError for a full disk)."""
    if path.is_symlink() or is_stream(path):
        raise ConfigError(f"{option}: {path} is a link, device node or FIFO, not the file this command "
                          f"writes there; remove it")
    if path.is_file() and os.stat(path).st_nlink > 1:
        raise ConfigError(f"{option}: {path} has other hard links; remove it, this command writes its own")
    refuse_inputs(path, [], option)
    return write_atomic(path, data, option)


def save_figure(fig: Any, path: Path, option: str = "output", dpi: int = 120) -> Path:
    """A matplotlib figure as `path` (its format by its suffix), by write_derived's rules."""
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lower().lstrip(".") or "png", dpi=dpi)
    return write_derived(path, buffer.getvalue(), option)


class RunFolder:
    """The folder one run writes into, locked while it does; see the module docstring."""

    def __init__(self, path: Path, *, overwrite: bool = False, option: str = "--out",
                 holds: Callable[[Path], bool] | None = None) -> None:
        self.path = path
        self._holds = holds or holds_run
        self.overwrite = overwrite
        self.option = option
        self.moved_aside: Path | None = None   # where the old run went (--overwrite)
        self.created = False
        self.started = False
        self._lock: IO[bytes] | None = None
        self._abs = Path(os.path.abspath(path))   # "." has no name to put beside it
        self._lock_path = self._abs.parent / f".{self._abs.name}.lock"

    def open(self) -> RunFolder:
        """Check, lock, move an old run aside (with overwrite), create the folder."""
        path, option = self.path, self.option
        if path.exists() and not path.is_dir():
            raise ConfigError(f"{option}: {path} is a file, not a folder")
        if self._holds(path) and not self.overwrite and not never_started(path):
            raise ConfigError(f"{option}: {path} already holds a run; choose another folder, or "
                              f"--overwrite to move the old one aside")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"{option}: cannot create {path} ({e.strerror})") from e
        self._take_lock()
        try:
            if self._holds(path):  # checked again under the lock
                if not self.overwrite and not never_started(path):
                    raise ConfigError(f"{option}: {path} already holds a run; choose another folder, "
                                      f"or --overwrite to move the old one aside")
                if _inside(Path.cwd(), self._abs):
                    # The rename would take the working folder along: this run's relative
                    # paths would then write into the old run it moved aside.
                    raise ConfigError(f"{option}: {path} holds the working folder; --overwrite cannot "
                                      f"move it aside (run from outside it, or choose another folder)")
                self.moved_aside = _aside(self._abs)
                os.rename(self._abs, self.moved_aside)
            self.created = not path.exists()
            path.mkdir(parents=True, exist_ok=True)
            if not os.access(path, os.W_OK | os.X_OK):
                raise ConfigError(f"{option}: cannot write into {path} (permission denied or read-only)")
        except OSError as e:
            self.release()
            raise ConfigError(f"{option}: cannot create {path} ({e.strerror})") from e
        except BaseException:
            self.release()
            raise
        return self

    def start(self) -> None:
        """The drive is on: from here the folder is this run's, whatever happens."""
        self.started = True

    def close(self) -> None:
        """A run that never started gives the old run back its place; then unlock."""
        try:
            if not self.started and self.moved_aside is not None:
                shutil.rmtree(self._abs, ignore_errors=True)
                os.rename(self.moved_aside, self._abs)
                self.moved_aside = None
            elif not self.started and self.created:
                with contextlib.suppress(OSError):
                    self._abs.rmdir()  # only if nothing was written into it
        finally:
            self.release()

    def release(self) -> None:
        if self._lock is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self._lock_path)
        self._lock.close()  # closing the file releases the flock
        self._lock = None

    def __enter__(self) -> RunFolder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _take_lock(self) -> None:
        while True:
            try:
                lock = open(self._lock_path, "ab")  # noqa: SIM115 - held until release()
            except OSError as e:
                raise ConfigError(f"{self.option}: cannot create {self.path} ({e.strerror})") from e
            try:
                fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError as cause:
                lock.close()
                raise ConfigError(f"{self.option}: another run is writing into {self.path} "
                                  f"(lock {self._lock_path})") from cause
            # The holder before us may have unlinked the file between our open and our lock:
            # then we hold a lock nobody else can see, and must take the one on the path.
            try:
                if os.fstat(lock.fileno()).st_ino == os.stat(self._lock_path).st_ino:
                    self._lock = lock
                    return
            except FileNotFoundError:
                pass
            lock.close()


def _aside(path: Path) -> Path:
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    candidate = path.with_name(f"{path.name}.old-{stamp}")
    n = 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}.old-{stamp}-{n}")
    return candidate
