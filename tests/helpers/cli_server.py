"""The process tests/helpers/forked_cli.py forks `rrsea-bench` commands from: it imports the
libraries the commands import (numpy, scipy, pandas, the log and the catalogue: a second of every
command's start on this machine), then answers each request line on stdin with a child.

A request is one JSON line {"argv", "cwd", "env", "stdout", "stderr"}; the reply is the child's
pid on a line, then, when it has ended, its exit status (subprocess's returncode: minus the
signal that killed it). The child becomes what the installed script would be: the command's
folder, environment and argv, stdin /dev/null, stdout and stderr into the files named, and
`sys.exit(rrsea_bench.cli.entry.main())`, the script's own line, with entry imported afresh in
it (its stop-signal handling installed at its import, as at a start).

Nothing imported here reads the environment or the terminal when it is imported: what does
(the command line's rich consoles, matplotlib's configuration) is imported in each child.
"""

from __future__ import annotations

import gc
import json
import os
import sys
from typing import Any


def _warm() -> None:
    import google.protobuf  # noqa: F401
    import mcap.reader
    import mcap.writer  # noqa: F401
    import numpy  # noqa: F401
    import pandas  # noqa: F401
    import scipy.optimize
    import scipy.signal  # noqa: F401
    import sqlalchemy  # noqa: F401
    import tomlkit  # noqa: F401
    import typer  # noqa: F401

    import rrsea_bench.analysis.analyses
    import rrsea_bench.log.reader
    import rrsea_bench.records.catalog
    import rrsea_bench.runner  # noqa: F401


def serve() -> dict[str, Any]:
    """Fork a child per request; returns only in a child, with its request. Exits at end of input."""
    requests, replies = sys.stdin, sys.stdout
    for line in requests:
        request = json.loads(line)
        pid = os.fork()
        if pid == 0:
            return request
        replies.write(f"{pid}\n")
        replies.flush()
        _, status = os.waitpid(pid, 0)
        replies.write(f"{os.waitstatus_to_exitcode(status)}\n")
        replies.flush()
    os._exit(0)


def become(request: dict[str, Any]) -> None:
    """This child as the script the request names would start: folder, environment, files, argv."""
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    null = os.open(os.devnull, os.O_RDONLY)
    out = os.open(request["stdout"], os.O_WRONLY | os.O_TRUNC)
    err = os.open(request["stderr"], os.O_WRONLY | os.O_TRUNC)
    for fd, target in ((null, 0), (out, 1), (err, 2)):
        os.dup2(fd, target)
        os.close(fd)
    sys.argv = list(request["argv"])


if __name__ == "__main__":
    # The script's sys.path[0] is the environment's bin folder, not this file's.
    sys.path[0] = os.path.dirname(sys.executable)
    _warm()
    # What is imported stays: a child's exit then does not collect it (0.7 s a command).
    gc.freeze()
    become(serve())
    from rrsea_bench.cli.entry import main

    sys.exit(main())  # type: ignore[func-returns-value]
