"""Writing run logs in MCAP: per-tick protobuf samples, JSON events, metadata and attachments.

Channels: /sea/state (protobuf `rrsea.SeaState`, one message a tick, sequence = tick),
/sea/events and /sea/config (JSON), each topic's schema from log_schema. log_time = the run's
wall-clock start + sample time. The file is flushed periodically and finished on every exit
path, so it is never unreadable; the run's verdict, computed from the samples on disk, is
appended as its last records (Recorder.end, then Recorder.finish).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import importlib
import json
import logging
import os
import pickle
import queue
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from mcap.opcode import Opcode
from mcap.records import MessageIndex, Statistics
from mcap.writer import CompressionType, Writer

from rrsea_bench.errors import DataError, DiskFull
from rrsea_bench.log.schema import (
    CONFIG_SCHEMA_BYTES,
    CONFIG_SCHEMA_NAME,
    CONFIG_TOPIC,
    EVENT_SCHEMA_BYTES,
    EVENT_SCHEMA_NAME,
    EVENTS_TOPIC,
    STATE_FIELD_NAMES,
    STATE_SCHEMA_NAME,
    STATE_TOPIC,
    state_message_class,
)

log = logging.getLogger(__name__)

# The writer's own copy of the message class (the schema module's names and records are shared
# by what reads logs too).
SeaState, _SCHEMA_BYTES = state_message_class()


# A chunk is ended and fsync'ed once it spans this much sample time or wall time, so a crash
# or power cut costs at most this much of what reached the writer (the README's bound).
FLUSH_EVERY_S = 0.2


class MessageAppender:
    """Adds a batch of one channel's messages to a `mcap` Writer's open chunk in one write.

    Writer.add_message costs ~10 µs a message in Python, most of the writer process's time.
    This packs the same Message records and keeps the same chunk index and statistics, so the
    file is byte for byte what add_message writes (tests/test_perf_paths.py checks it). It
    reaches into the Writer's private chunk builder; where a `mcap` version lays that out
    otherwise, or a batch would overflow the chunk, it falls back on add_message.
    """

    _HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log and publish time

    def __init__(self, writer: Writer, channel_id: int) -> None:
        self._writer = writer
        self._channel_id = channel_id
        self._builder: Any = getattr(writer, "_Writer__chunk_builder", None)  # checked below, by layout
        self._stats: Any = getattr(writer, "_Writer__statistics", None)
        self._chunk_size = getattr(writer, "_Writer__chunk_size", 0)
        # The private layout of mcap 1.x; any other and every message goes through add_message.
        self.fast = (type(self._builder).__name__ == "ChunkBuilder" and isinstance(self._stats, Statistics)
                     and all(hasattr(self._builder, a) for a in ("record_writer", "message_indices",
                                                                 "num_messages", "count")))

    def add(self, messages: list[tuple[int, int, bytes]]) -> None:
        """(sequence, log_time, data) in order, each with log_time = publish_time."""
        if not messages:
            return
        builder, channel = self._builder, self._channel_id
        size = sum(len(data) for _, _, data in messages) + self._HEADER.size * len(messages)
        if not self.fast or builder.count + size > self._chunk_size:
            for sequence, log_time, data in messages:
                self._writer.add_message(channel, log_time, data, log_time, sequence=sequence)
            return
        pack, opcode, header = self._HEADER.pack, Opcode.MESSAGE, self._HEADER.size - 9
        index = builder.message_indices.get(channel)
        if index is None:
            index = builder.message_indices[channel] = MessageIndex(channel_id=channel, records=[])
        offsets = index.records
        offset = builder.count
        parts = []
        for sequence, log_time, data in messages:
            offsets.append((log_time, offset))
            parts.append(pack(opcode, header + len(data), channel, sequence, log_time, log_time))
            parts.append(data)
            offset += header + 9 + len(data)
        builder.record_writer.write(b"".join(parts))
        times = [log_time for _, log_time, _ in messages]
        first, lo, hi = times[0], min(times), max(times)
        stats = self._stats
        # What add_message keeps, message by message: the chunk's and the file's time span and counts.
        builder.message_start_time = first if builder.num_messages == 0 else builder.message_start_time
        builder.message_start_time = min(builder.message_start_time, lo)
        builder.message_end_time = max(builder.message_end_time, hi)
        builder.num_messages += len(messages)
        stats.message_start_time = first if stats.message_count == 0 else stats.message_start_time
        stats.message_start_time = min(stats.message_start_time, lo)
        stats.message_end_time = max(stats.message_end_time, hi)
        stats.channel_message_counts[channel] += len(messages)
        stats.message_count += len(messages)


class McapSink:
    """Writes one run's MCAP file in the calling process."""

    def __init__(self, path: Path, *, metadata: dict[str, dict[str, str]],
                 attachments: dict[str, tuple[str, bytes]], config: dict[str, Any],
                 start_ns: int, flush_every_s: float = FLUSH_EVERY_S) -> None:
        self._stream: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in finish()
        w = self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        w.start(profile="", library="rrsea-bench")
        self.start_ns = start_ns
        schema = w.register_schema(STATE_SCHEMA_NAME, "protobuf", _SCHEMA_BYTES)
        event_schema = w.register_schema(EVENT_SCHEMA_NAME, "jsonschema", EVENT_SCHEMA_BYTES)
        config_schema = w.register_schema(CONFIG_SCHEMA_NAME, "jsonschema", CONFIG_SCHEMA_BYTES)
        self._state_channel = w.register_channel(STATE_TOPIC, "protobuf", schema)
        self._events_channel = w.register_channel(EVENTS_TOPIC, "json", event_schema)
        self._config_channel = w.register_channel(CONFIG_TOPIC, "json", config_schema)
        for name, data in metadata.items():
            w.add_metadata(name, data)
        for name, (media_type, content) in attachments.items():
            w.add_attachment(start_ns, start_ns, name, media_type, content)
        self.json(self._config_channel, 0.0, config)
        self._message = SeaState()
        self._messages = MessageAppender(w, self._state_channel)
        self.samples = 0
        self.ended = False   # the end event is written: what follows is the verdict
        self.last_tick = -1
        self.last_t_s = 0.0
        self._flush_every_s = flush_every_s
        self.flush()  # the first chunk: schemas, channels and config only, on disk at once

    def rows(self, rows: list[tuple[Any, ...]]) -> None:
        """Samples as tuples in STATE_FIELD_NAMES order; field 0 is the tick, 1 the time.
        A tick already written (a batch handed over twice) is skipped."""
        start_ns, message, names = self.start_ns, self._message, STATE_FIELD_NAMES
        encode = message.SerializeToString
        pending: list[tuple[int, int, bytes]] = []  # (sequence, log_time, data) not yet added
        for row in rows:
            if row[0] <= self.last_tick:
                continue
            # One message object, every field set each time: a third cheaper than one a row.
            for name, value in zip(names, row, strict=True):
                setattr(message, name, value)
            pending.append((row[0], start_ns + round(row[1] * 1e9), encode()))
            self.last_tick = row[0]
            self.last_t_s = row[1]
            self.samples += 1
            if self.last_t_s >= self._flushed_t_s + self._flush_every_s:
                self._messages.add(pending)
                pending.clear()
                self._end_chunk()
        self._messages.add(pending)
        if time.monotonic() >= self._next_flush:
            self.flush()

    def flush(self) -> None:
        """End the chunk in progress and put the file on the disk (a chunk without messages is
        not written, so an idle writer costs nothing)."""
        self._end_chunk()
        os.fsync(self._stream.fileno())
        self._next_flush = time.monotonic() + self._flush_every_s

    def _end_chunk(self) -> None:
        """Hand the chunk in progress to the OS: a killed writer then loses none of it. The disk
        gets it at the next fsync, at most flush_every_s of wall time later; on simulated time an
        fsync per flush_every_s of samples would cost a disk round trip every few ms."""
        self._writer.flush()
        self._flushed_t_s = self.last_t_s

    def event(self, payload: dict[str, Any]) -> None:
        if payload.get("kind") == "end":
            payload = {**payload, "samples": self.samples}  # what is in the file, counted here
            self.ended = True
        self.json(self._events_channel, payload["t_s"], payload)

    def json(self, channel: int, t_s: float, payload: dict[str, Any]) -> None:
        log_time = self.start_ns + round(t_s * 1e9)
        self._writer.add_message(channel, log_time, json.dumps(payload, default=str).encode(),
                                 log_time)

    def verdict(self, metadata: dict[str, dict[str, str]],
                attachments: dict[str, tuple[str, bytes]]) -> None:
        """The end-of-run records (outcome, metrics.json), after every sample and the end event."""
        log_time = self.start_ns + round(self.last_t_s * 1e9)
        for name, data in metadata.items():
            self._writer.add_metadata(name, data)
        for name, (media_type, content) in attachments.items():
            self._writer.add_attachment(time.time_ns(), log_time, name, media_type, content)

    def finish(self) -> None:
        try:
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()

    def abandon(self) -> None:
        """Close the file as it is (after a write failed): the reader recovers its chunks."""
        with contextlib.suppress(OSError):
            self._stream.close()


def writer_main() -> None:
    """Body of the writer process: unpickle items from stdin into the MCAP file until EOF.

    The first item holds the sink's arguments. EOF without a "close" item means the run's
    process died: the file is still finished, with that as its end (unless the end was
    recorded: then only the verdict is missing). "sync" puts everything on disk and answers
    "ended" on stdout. A failure is one line on stdout ("error: ...") and a non-zero exit,
    never a traceback. A follower (a live dashboard) gets every batch too, and "follow_up".
    """
    # Below the control loop: where the two share a core, the loop should get it first.
    with contextlib.suppress(OSError):
        os.nice(10)
    # The run's process decides when to stop; a signal meant for it must not end the writer.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    # Its warnings (a dashboard that stopped) reach the run's terminal as the CLI's do.
    logging.basicConfig(level=logging.WARNING, format="warning: %(message)s")
    out = sys.stdout.buffer
    stream = sys.stdin.buffer
    path, sink_args, *follower_spec = pickle.load(stream)  # a follower is optional
    try:
        sink = McapSink(path, **sink_args)
    except OSError as e:
        _writer_failed(out, path, e)
    follower = _Follower(follower_spec[0] if follower_spec else None)
    out.write(b"ready\n")
    out.flush()
    try:
        while True:
            try:
                kind, payload = pickle.load(stream)
            except (EOFError, pickle.UnpicklingError):  # the run died, perhaps mid-batch
                if not sink.ended:
                    sink.event({"kind": "end", "t_s": sink.last_t_s,
                                "reason": "recorder lost the run's process (killed?)"})
                break
            if kind == "rows":
                sink.rows(payload)
                follower.call("add", payload)
            elif kind == "follow_up":
                follower.call("finish", payload)
            elif kind == "event":
                sink.event(payload)
            elif kind == "sync":
                sink.flush()
                out.write(b"ended\n")
                out.flush()
            elif kind == "verdict":
                sink.verdict(*payload)
            elif kind == "close":
                break
        sink.finish()
    except BaseException as e:
        sink.abandon()
        _writer_failed(out, path, e)
    finally:
        follower.call("close")


def _failure_line(path: Path, e: BaseException) -> tuple[str, int]:
    """What a failure to write the log means, in one line, and the writer's exit code for it."""
    if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"disk full: {path}: {e.strerror}; the log holds every sample up to the failure",
                WRITER_DISK_FULL)
    if isinstance(e, OSError):
        return f"{path}: cannot write ({e.strerror})", WRITER_FAILED
    return f"{path}: the recorder process failed ({type(e).__name__}: {e})", WRITER_FAILED


class _Follower:
    """What else the writer feeds: made from ("module:factory", argument) in this process, so
    that its work (a Rerun stream) stays off the control loop's process. Its failure is one
    warning on stderr; the log goes on without it."""

    def __init__(self, spec: tuple[str, Any] | None) -> None:
        self._target: Any = None
        if spec is not None:
            name, argument = spec
            module, _, factory = name.partition(":")
            self._target = self._guard("start", lambda: getattr(importlib.import_module(module),
                                                                factory)(argument))

    def call(self, method: str, *args: Any) -> None:
        if self._target is not None:
            self._guard(method, lambda: getattr(self._target, method)(*args))

    def _guard(self, what: str, action: Callable[[], Any]) -> Any:
        """`action`'s result; None, the follower dropped and a warning, if it raised."""
        try:
            return action()
        except Exception as e:
            self._target = None
            log.warning("dashboard stopped at %s (%s: %s); the log goes on", what, type(e).__name__, e)
            return None


def _writer_failed(out: IO[bytes], path: Path, e: BaseException) -> None:
    line, code = _failure_line(path, e)
    with contextlib.suppress(OSError):
        out.write(f"error: {line}\n".encode())
        out.flush()
    os._exit(code)


WRITER_FAILED = 4
WRITER_DISK_FULL = 5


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
        if line is None and self._process.stdout is not None and self._process.poll() is not None:
            with contextlib.suppress(OSError, ValueError):
                line = self._process.stdout.read()
        said = (self._said + (line or b"")).decode(errors="replace").strip().splitlines()
        said = [s.removeprefix("error: ") for s in said if s.startswith("error: ")]
        code = self._process.poll()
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
        self._follower = _Follower(follower)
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
            line, code = _failure_line(self.path, e)
            raise (DiskFull if code == WRITER_DISK_FULL else DataError)(line) from e

