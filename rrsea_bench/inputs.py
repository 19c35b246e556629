"""Input files: a regular file, of a bounded size, or one line naming it. A FIFO would block
the command forever and a device (/dev/zero, /dev/urandom) would fill the memory: each is
refused before a byte is read (opened without blocking, then checked)."""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

from rrsea_bench.errors import BenchError

_KINDS = {stat.S_IFDIR: "a folder", stat.S_IFIFO: "a FIFO (named pipe)", stat.S_IFCHR: "a character device",
          stat.S_IFBLK: "a block device", stat.S_IFSOCK: "a socket"}


def open_input(path: str | Path, error: type[BenchError], what: str,
               max_bytes: int | None = None) -> BinaryIO:
    """`path` opened for reading in binary. Raises `error` (one line naming `path`) for a missing
    or unreadable file, anything but a regular file (`what` says what was expected there), or
    a file over `max_bytes`."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)   # a FIFO opens at once, and is refused below
    except FileNotFoundError as cause:
        raise error(f"{path}: no such file") from cause
    except OSError as e:
        raise error(f"{path}: cannot be read ({e.strerror or e})") from e
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise error(f"{path}: is {_KINDS.get(stat.S_IFMT(mode), 'not a regular file')}, not {what}")
        size = os.fstat(fd).st_size
        if max_bytes is not None and size > max_bytes:
            raise error(f"{path}: {size / 1e6:.1f} MB, more than {what} can be ({max_bytes / 1e6:g} MB)")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
