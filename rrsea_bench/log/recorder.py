"""A run's recorder, what the loop and the runner write the log through: Recorder (a writer
process fed from a feeder thread, the loop never stalled) or InProcessRecorder (the same file
written in the run's own process, for a sweep's workers)."""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import pickle
import queue
import select
import subprocess
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rrsea_bench.errors import DataError, DiskFull
from rrsea_bench.log.sink import McapSink
from rrsea_bench.log.writer import WRITER_DISK_FULL, Follower, failure_line

log = logging.getLogger(__name__)


class RunRecorder(ABC):
    """What the loop and the runner ask of a run's recorder: a tuple a tick, batched; events;
    `end(reason)` (every sample and the end event on disk), `finish(verdict)`, or `close` for both."""

    BATCH = 100
    path: Path
    samples: int
    dropped: int
    ended: bool
    closed: bool
    _batch: list[tuple[Any, ...]]

    def state(self, row: tuple[Any, ...]) -> None:
        """One tick's sample: a tuple in STATE_FIELD_NAMES order."""
        self._batch.append(row)
        if len(self._batch) >= self.BATCH:
            self._send_batch()

    def close(self, reason: str, t_s: float = 0.0, **data: Any) -> None:
        """Record why the run ended and finish the file. Idempotent."""
        self.end(reason, t_s, **data)
        self.finish()

    @property
    @abstractmethod
    def pid(self) -> int:
        """The process that writes the file."""

    @abstractmethod
    def wait_ready(self, timeout_s: float = 30.0) -> None: ...

    @abstractmethod
    def event(self, t_s: float, kind: str, **data: Any) -> None: ...

    @abstractmethod
    def end(self, reason: str, t_s: float = 0.0, **data: Any) -> None: ...

    @abstractmethod
    def follow_up(self, payload: Any) -> None: ...

    @abstractmethod
    def finish(self, metadata: dict[str, dict[str, str]] | None = None,
               attachments: dict[str, tuple[str, bytes]] | None = None) -> None: ...

    @abstractmethod
    def abandon(self) -> None: ...

    @abstractmethod
    def _send_batch(self) -> None: ...


class Recorder(RunRecorder):
    """Records one run to MCAP from the control loop without stalling it.

    The loop hands over a tuple per tick. Batches go into a bounded queue; a feeder thread
    pipes them to a writer process that encodes, compresses and writes on the other core.
    On a real-time loop a full queue drops the batch and counts it (the count is in the end
    event); on simulated time (`drop_when_full=False`) the loop waits for the writer instead,
    when the writer is a 64 kB pipe (~4 batches) behind. `close(reason)` drains everything
    and finishes the file; or `end(reason)` puts every sample and the end event on disk, and
    `finish(verdict)` appends the run's verdict (computed from that data) and finishes it.
    """

    SIMULATED_QUEUE_BATCHES = 1
    REALTIME_PIPE_BYTES = 4096
    SIMULATED_PIPE_BYTES = 1 << 16   # Linux's default pipe

    def __init__(self, path: Path, *, metadata: dict[str, dict[str, str]],
                 attachments: dict[str, tuple[str, bytes]], config: dict[str, Any],
                 queue_batches: int | None = None, drop_when_full: bool = True,
                 tap: Callable[[list[tuple[Any, ...]]], None] | None = None,
                 follower: tuple[str, Any] | None = None) -> None:
        """`tap`, if given, also gets every batch of samples, on the feeder thread; `follower`
        ("module:factory", argument) is made in the writer process and gets them there (a live
        dashboard: its `add(rows)`, `finish(payload)` via `follow_up`, `close()`)."""
        self.path = path
        self.tap = tap
        self.drop_when_full = drop_when_full
        self.start_ns = time.time_ns()
        if queue_batches is None:
            queue_batches = 200 if drop_when_full else self.SIMULATED_QUEUE_BATCHES
        # A session of its own: Ctrl-C at the terminal reaches the run, which then closes
        # the log; the writer must not die of the same signal first.
        self._process = subprocess.Popen(
            [sys.executable, "-c", "from rrsea_bench.log.writer import writer_main; writer_main()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True)
        assert self._process.stdin is not None  # stdin=PIPE
        self._pipe = self._process.stdin
        # Real time: a pipe of one page, so that samples wait in the queue (counted, dropped when
        # it is full), not unseen in a 64 kB buffer, and a writer killed mid-run takes at most a
        # batch in flight with it. Simulated time: the default 64 kB, which takes a batch in one
        # write where a page took five, each a hand-over of the interpreter lock between the
        # loop and the feeder (benchmarks/recorder_handoff.py: a larger pipe adds nothing).
        pipe_bytes = self.REALTIME_PIPE_BYTES if drop_when_full else self.SIMULATED_PIPE_BYTES
        with contextlib.suppress(OSError, AttributeError):
            fcntl.fcntl(self._pipe.fileno(), fcntl.F_SETPIPE_SZ, pipe_bytes)
        sink_args = {"metadata": metadata, "attachments": attachments, "config": config,
                     "start_ns": self.start_ns}
        self._pipe.write(pickle.dumps((path, sink_args, follower)))
        self._pipe.flush()  # the writer opens the file, and says so, as soon as it has these
        self._queue: queue.Queue[tuple[str, Any] | None] = queue.Queue(maxsize=queue_batches)
        self._feed_error: BaseException | None = None
        self._feeder = threading.Thread(target=self._feed, name="rrsea-recorder-feed", daemon=True)
        self._feeder.start()
        self._batch: list[tuple[Any, ...]] = []
        self.samples = 0
        self.dropped = 0
        self.ended = False
        self.closed = False
        self._said = b""   # what the writer said on stdout, not yet read as a line

    @property
    def pid(self) -> int:
        """The writer process."""
        return self._process.pid

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Block until the writer process has started and opened the file: a real-time loop
        should not share the CPU with the writer's start-up."""
        assert self._process.stdout is not None
        ready, _, _ = select.select([self._process.stdout], [], [], timeout_s)
        if not ready:   # still starting (a busy machine): waiting for it to exit would hang
            raise DataError(f"{self.path}: the recorder process did not start in {timeout_s:g} s")
        line = self._process.stdout.readline()
        if line != b"ready\n":
            self._process.wait(timeout=10.0)
            raise self._failure(line, "did not start")

    def event(self, t_s: float, kind: str, **data: Any) -> None:
        self._send_batch()
        self._put(("event", {"kind": kind, "t_s": t_s, **data}), block=True)

    def end(self, reason: str, t_s: float = 0.0, **data: Any) -> None:
        """Record why the run ended; returns once every sample and the end event are on disk
        (a reader can analyse the file), which stays open for `finish`. Idempotent."""
        if self.ended or self.closed:
            return
        self.ended = True
        try:
            self._send_batch(block=True)
            self._put(("event", {"kind": "end", "t_s": t_s, "reason": reason,
                                 "samples": self.samples, "dropped_samples": self.dropped,
                                 **data}), block=True)
            self._put(("sync", None), block=True)
            self._await_line(b"ended")
        except BaseException:
            self.closed = True
            self._stop_feeder()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._process.wait(timeout=60.0)
            raise

    def follow_up(self, payload: Any) -> None:
        """Hand the follower the run's analysis (after `end`, before `finish`)."""
        if not self.closed:
            self._put(("follow_up", payload), block=True)

    def finish(self, metadata: dict[str, dict[str, str]] | None = None,
               attachments: dict[str, tuple[str, bytes]] | None = None) -> None:
        """Append the end-of-run records (the verdict), if any, and finish the file. Idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            if metadata or attachments:
                self._put(("verdict", (metadata or {}, attachments or {})), block=True)
            self._put(("close", None), block=True)
        finally:
            self._stop_feeder()
            code = self._process.wait(timeout=60.0)
        if code != 0 or self._feed_error is not None:
            raise self._failure(None, "failed")

    def _await_line(self, want: bytes, timeout_s: float = 60.0) -> None:
        """Block until the writer says `want` on a line of its own (lines before it, such as
        "ready", are passed over); its death or silence is a DataError with its reason."""
        assert self._process.stdout is not None
        fd = self._process.stdout.fileno()
        deadline = time.monotonic() + timeout_s
        while True:
            *lines, rest = self._said.split(b"\n")
            if want in lines:
                self._said = b"\n".join([*lines[lines.index(want) + 1:], rest])
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select([fd], [], [], remaining)[0]:
                # Alive but silent: waiting for it to exit as well would only add to the wait.
                raise DataError(f"{self.path}: the recorder process did not put the log on disk "
                                f"(no answer in {timeout_s:g} s)")
            chunk = os.read(fd, 4096)
            if not chunk:  # the writer exited (EOF): its exit code and last line say why
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self._process.wait(timeout=10.0)
                raise self._failure(None, "did not put the log on disk")
            self._said += chunk

    def abandon(self) -> None:
        """The writer is gone or failing: stop feeding it, keep what is on disk."""
        self.closed = True
        self._stop_feeder()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._process.wait(timeout=10.0)

    def _failure(self, line: bytes | None, what: str) -> DataError:
        """The writer's own one-line reason, if it gave one, as the error to raise."""
        code = self._process.poll()
        if code is None:   # the pipe broke before the OS reaped the writer (a loaded machine)
            with contextlib.suppress(subprocess.TimeoutExpired):
                code = self._process.wait(timeout=2.0)
        if line is None and self._process.stdout is not None and code is not None:
            with contextlib.suppress(OSError, ValueError):
                line = self._process.stdout.read()
        said = (self._said + (line or b"")).decode(errors="replace").strip().splitlines()
        said = [s.removeprefix("error: ") for s in said if s.startswith("error: ")]
        if said and code == WRITER_DISK_FULL:
            return DiskFull(said[-1])
        if said:
            return DataError(said[-1])
        return DataError(f"{self.path}: the recorder process {what} (exit code {code})")

    def _stop_feeder(self) -> None:
        while self._feeder.is_alive():
            try:
                self._queue.put(None, timeout=0.2)
                break
            except queue.Full:
                if self._feed_error is not None or self._process.poll() is not None:
                    with contextlib.suppress(queue.Empty):  # nobody will drain it: make room
                        self._queue.get_nowait()
                continue
        self._feeder.join(timeout=60.0)

    def _feed(self) -> None:
        pipe = self._pipe
        try:
            while (item := self._next_item()) is not None:
                pipe.write(pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL))
                if self._queue.empty():
                    pipe.flush()
                if self.tap is not None and item[0] == "rows":
                    self._to_tap(item[1])
        except (BrokenPipeError, OSError) as e:
            self._feed_error = e
        finally:
            with contextlib.suppress(OSError):
                pipe.close()

    def _next_item(self) -> tuple[str, Any] | None:
        # Polled: a Ctrl-C that lands inside the loop's put, after the item is queued but before
        # the feeder is woken, must not leave the feeder asleep beside a full queue.
        while True:
            with contextlib.suppress(queue.Empty):
                return self._queue.get(timeout=0.2)

    def _to_tap(self, rows: list[tuple[Any, ...]]) -> None:
        # A failing dashboard must never end the run or lose the log: it is switched off.
        try:
            self.tap(rows)  # type: ignore[misc]
        except Exception as e:
            log.warning("dashboard stopped (%s: %s); the log goes on", type(e).__name__, e)
            self.tap = None

    def _send_batch(self, block: bool = False) -> None:
        # The batch is let go only once it is queued: a signal interrupting the put leaves it
        # here for close() to send (the writer skips ticks it already has).
        if not self._batch:
            return
        batch = self._batch
        if self._put(("rows", batch), block=block or not self.drop_when_full):
            self.samples += len(batch)
        else:
            self.dropped += len(batch)
        self._batch = []

    def _put(self, item: tuple[str, Any], block: bool) -> bool:
        """Queue an item; False if the queue is full and `block` is off."""
        deadline = time.monotonic() + 30.0
        while True:
            if self._feed_error is not None or self._process.poll() is not None:
                raise self._failure(None, "died")
            try:
                self._queue.put(item, block=block, timeout=0.2 if block else None)
                return True
            except queue.Full as cause:
                if not block:
                    return False
                if time.monotonic() > deadline:
                    raise DataError(f"{self.path}: the recorder stopped taking samples") from cause


class InProcessRecorder(RunRecorder):
    """The Recorder's interface, writing the MCAP in the run's own process, tick batch by tick
    batch. For simulated runs under a sweep engine, which gives each run one core: a writer
    process per run would double the processes on the machine's cores and halve what a second
    worker adds. The file is the same, chunk for chunk; a killed run leaves it unfinished
    (`recover` finishes it), where a writer process would have finished it."""

    def __init__(self, path: Path, *, metadata: dict[str, dict[str, str]],
                 attachments: dict[str, tuple[str, bytes]], config: dict[str, Any],
                 follower: tuple[str, Any] | None = None) -> None:
        self.path = path
        self.start_ns = time.time_ns()
        self._sink = self._guard(lambda: McapSink(path, metadata=metadata, attachments=attachments,
                                                  config=config, start_ns=self.start_ns))
        self._follower = Follower(follower)
        self._batch: list[tuple[Any, ...]] = []
        self.samples = 0
        self.dropped = 0  # never: the loop waits for the disk
        self.ended = False
        self.closed = False

    @property
    def pid(self) -> int:
        return os.getpid()

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Ready once made."""

    def event(self, t_s: float, kind: str, **data: Any) -> None:
        self._send_batch()
        self._guard(lambda: self._sink.event({"kind": kind, "t_s": t_s, **data}))

    def end(self, reason: str, t_s: float = 0.0, **data: Any) -> None:
        """Every sample and the end event on disk, the file open for `finish`. Idempotent."""
        if self.ended or self.closed:
            return
        self.ended = True
        self._send_batch()
        self._guard(lambda: self._sink.event({"kind": "end", "t_s": t_s, "reason": reason,
                                              "samples": self.samples, "dropped_samples": 0, **data}))
        self._guard(self._sink.flush)

    def follow_up(self, payload: Any) -> None:
        self._follower.call("finish", payload)

    def finish(self, metadata: dict[str, dict[str, str]] | None = None,
               attachments: dict[str, tuple[str, bytes]] | None = None) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            if metadata or attachments:
                self._guard(lambda: self._sink.verdict(metadata or {}, attachments or {}))
            self._guard(self._sink.finish)
        finally:
            self._follower.call("close")

    def abandon(self) -> None:
        self.closed = True
        self._sink.abandon()
        self._follower.call("close")

    def _send_batch(self) -> None:
        if self._batch:
            batch, self._batch = self._batch, []
            self._guard(lambda: self._sink.rows(batch))
            self.samples += len(batch)
            self._follower.call("add", batch)

    def _guard(self, action: Callable[[], Any]) -> Any:
        """A failed write is the writer process's one line (DiskFull for a full disk)."""
        try:
            return action()
        except OSError as e:
            line, code = failure_line(self.path, e)
            raise (DiskFull if code == WRITER_DISK_FULL else DataError)(line) from e
