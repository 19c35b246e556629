"""Writing run logs in MCAP: per-tick protobuf samples, JSON events, metadata and attachments.

Channels: /sea/state (protobuf `rrsea.SeaState`, one message a tick, sequence = tick),
/sea/events and /sea/config (JSON). log_time = the run's wall-clock start + sample time.
The file is flushed periodically and finished on every exit path, so it is never unreadable.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import pickle
import queue
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from google.protobuf import descriptor_pb2, descriptor_pool
from google.protobuf.message_factory import GetMessageClass
from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer

from rrsea_bench.errors import DataError, DiskFull

STATE_TOPIC = "/sea/state"
EVENTS_TOPIC = "/sea/events"
CONFIG_TOPIC = "/sea/config"
SCHEMA_NAME = "rrsea.SeaState"

_F = descriptor_pb2.FieldDescriptorProto
# (name, protobuf type, meaning). Append only: field numbers are positions in this list.
STATE_FIELDS: tuple[tuple[str, int, str], ...] = (
    ("tick", _F.TYPE_UINT64, "tick number from 0"),
    ("t_s", _F.TYPE_DOUBLE, "sample time since the run started, s"),
    ("phase", _F.TYPE_INT32, "protocol phase index (names in the start event)"),
    ("setpoint_mode", _F.TYPE_INT32, "SetpointMode: 0 off, 1 torque, 2 deflection, 3 current"),
    ("setpoint", _F.TYPE_DOUBLE, "the protocol's reference in the mode's unit"),
    ("tau_desired_nm", _F.TYPE_DOUBLE, "desired torque, NaN unless torque mode"),
    ("tau_model_nm", _F.TYPE_DOUBLE, "spring model at the measured deflection"),
    ("tau_sensor_nm", _F.TYPE_DOUBLE, "torque sensor, NaN where there is none"),
    ("deflection_rad", _F.TYPE_DOUBLE, "β = θ - q"),
    ("inner_angle_rad", _F.TYPE_DOUBLE, "θ, inner plate encoder"),
    ("outer_angle_rad", _F.TYPE_DOUBLE, "q, outer plate encoder"),
    ("motor_angle_rad", _F.TYPE_DOUBLE, "motor encoder"),
    ("motor_velocity_rad_s", _F.TYPE_DOUBLE, "motor velocity from the drive"),
    ("velocity_estimate_rad_s", _F.TYPE_DOUBLE, "θ̇ from the controller's differentiator"),
    ("motor_current_a", _F.TYPE_DOUBLE, "measured motor current"),
    ("command_mode", _F.TYPE_INT32, "DriveMode sent: 0 off, 1 current, 2 velocity, 3 position"),
    ("current_command_a", _F.TYPE_DOUBLE, "current sent, in current mode"),
    ("position_command_rad", _F.TYPE_DOUBLE, "motor position sent, in position mode"),
    ("faults", _F.TYPE_UINT32, "Fault flags"),
    ("lateness_s", _F.TYPE_DOUBLE, "how late the tick started against its deadline"),
    ("busy_s", _F.TYPE_DOUBLE, "from the tick's start to its command written (0 on simulated time)"),
)
STATE_FIELD_NAMES = tuple(name for name, _, _ in STATE_FIELDS)


def _state_message_class() -> Any:
    fdp = descriptor_pb2.FileDescriptorProto(name="rrsea/sea_state.proto", package="rrsea",
                                             syntax="proto3")
    msg = fdp.message_type.add(name="SeaState")
    for number, (name, ftype, _) in enumerate(STATE_FIELDS, start=1):
        msg.field.add(name=name, number=number, type=ftype, label=_F.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    descriptor = pool.FindMessageTypeByName(SCHEMA_NAME)
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp])
    return GetMessageClass(descriptor), fds.SerializeToString()


SeaState, _SCHEMA_BYTES = _state_message_class()


# The ids the writer below always gives (schemas and channels in registration order): a
# reader whose copy of the first chunk was lost can still decode the rest.
KNOWN_SCHEMAS = {1: Schema(id=1, name=SCHEMA_NAME, encoding="protobuf", data=_SCHEMA_BYTES),
                 2: Schema(id=2, name="rrsea.Event", encoding="jsonschema", data=b'{"type": "object"}')}
KNOWN_CHANNELS = {1: Channel(id=1, topic=STATE_TOPIC, message_encoding="protobuf", schema_id=1, metadata={}),
                  2: Channel(id=2, topic=EVENTS_TOPIC, message_encoding="json", schema_id=2, metadata={}),
                  3: Channel(id=3, topic=CONFIG_TOPIC, message_encoding="json", schema_id=2, metadata={})}
# A chunk is ended and fsync'ed once it spans this much sample time or wall time, so a crash
# or power cut costs at most this much of what reached the writer (the README's bound).
FLUSH_EVERY_S = 0.2


class McapSink:
    """Writes one run's MCAP file in the calling process."""

    def __init__(self, path: Path, *, metadata: dict[str, dict[str, str]],
                 attachments: dict[str, tuple[str, bytes]], config: dict[str, Any],
                 start_ns: int, flush_every_s: float = FLUSH_EVERY_S) -> None:
        self._stream: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in finish()
        w = self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        w.start(profile="", library="rrsea-bench")
        self.start_ns = start_ns
        schema = w.register_schema(SCHEMA_NAME, "protobuf", _SCHEMA_BYTES)
        json_schema = w.register_schema("rrsea.Event", "jsonschema", b'{"type": "object"}')
        self._state_channel = w.register_channel(STATE_TOPIC, "protobuf", schema)
        self._events_channel = w.register_channel(EVENTS_TOPIC, "json", json_schema)
        self._config_channel = w.register_channel(CONFIG_TOPIC, "json", json_schema)
        for name, data in metadata.items():
            w.add_metadata(name, data)
        for name, (media_type, data) in attachments.items():
            w.add_attachment(start_ns, start_ns, name, media_type, data)
        self.json(self._config_channel, 0.0, config)
        self.samples = 0
        self.last_tick = -1
        self.last_t_s = 0.0
        self._flush_every_s = flush_every_s
        self.flush()  # the first chunk: schemas, channels and config only, on disk at once

    def rows(self, rows: list[tuple[Any, ...]]) -> None:
        """Samples as tuples in STATE_FIELD_NAMES order; field 0 is the tick, 1 the time.
        A tick already written (a batch handed over twice) is skipped."""
        add, channel, start_ns = self._writer.add_message, self._state_channel, self.start_ns
        for row in rows:
            if row[0] <= self.last_tick:
                continue
            log_time = start_ns + round(row[1] * 1e9)
            data = SeaState(**dict(zip(STATE_FIELD_NAMES, row, strict=True))).SerializeToString()
            add(channel, log_time, data, log_time, sequence=row[0])
            self.last_tick = row[0]
            self.last_t_s = row[1]
            self.samples += 1
            if self.last_t_s >= self._flushed_t_s + self._flush_every_s:
                self.flush()
        if time.monotonic() >= self._next_flush:
            self.flush()

    def flush(self) -> None:
        """End the chunk in progress and put it on the disk (a chunk without messages is not
        written, so an idle writer costs nothing)."""
        self._writer.flush()
        os.fsync(self._stream.fileno())
        self._flushed_t_s = self.last_t_s
        self._next_flush = time.monotonic() + self._flush_every_s

    def event(self, payload: dict[str, Any]) -> None:
        if payload.get("kind") == "end":
            payload = {**payload, "samples": self.samples}  # what is in the file, counted here
        self.json(self._events_channel, payload["t_s"], payload)

    def json(self, channel: int, t_s: float, payload: dict[str, Any]) -> None:
        log_time = self.start_ns + round(t_s * 1e9)
        self._writer.add_message(channel, log_time, json.dumps(payload, default=str).encode(),
                                 log_time)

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
    process died: the file is still finished, with that as its end. A failure is one line
    on stdout ("error: ...") and a non-zero exit, never a traceback.
    """
    # Below the control loop: where the two share a core, the loop should get it first.
    with contextlib.suppress(OSError):
        os.nice(10)
    # The run's process decides when to stop; a signal meant for it must not end the writer.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    out = sys.stdout.buffer
    stream = sys.stdin.buffer
    path, sink_args = pickle.load(stream)
    try:
        sink = McapSink(path, **sink_args)
    except OSError as e:
        _writer_failed(out, path, e)
    out.write(b"ready\n")
    out.flush()
    try:
        while True:
            try:
                kind, payload = pickle.load(stream)
            except (EOFError, pickle.UnpicklingError):  # the run died, perhaps mid-batch
                sink.event({"kind": "end", "t_s": sink.last_t_s,
                            "reason": "recorder lost the run's process (killed?)"})
                break
            if kind == "rows":
                sink.rows(payload)
            elif kind == "event":
                sink.event(payload)
            elif kind == "close":
                break
        sink.finish()
    except BaseException as e:
        sink.abandon()
        _writer_failed(out, path, e)


def _writer_failed(out: IO[bytes], path: Path, e: BaseException) -> None:
    if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
        line = f"disk full: {path}: {e.strerror}; the log holds every sample up to the failure"
        code = WRITER_DISK_FULL
    elif isinstance(e, OSError):
        line, code = f"{path}: cannot write ({e.strerror})", WRITER_FAILED
    else:
        line, code = f"{path}: the recorder process failed ({type(e).__name__}: {e})", WRITER_FAILED
    with contextlib.suppress(OSError):
        out.write(f"error: {line}\n".encode())
        out.flush()
    os._exit(code)


WRITER_FAILED = 4
WRITER_DISK_FULL = 5


class Recorder:
    """Records one run to MCAP from the control loop without stalling it.

    The loop hands over a tuple per tick. Batches go into a bounded queue; a feeder thread
    pipes them to a writer process that encodes, compresses and writes on the other core.
    On a real-time loop a full queue drops the batch and counts it (the count is in the end
    event); on simulated time (`drop_when_full=False`) the loop waits for the writer instead,
    with a short queue, so a crash of the run loses little. `close(reason)` drains everything
    and finishes the file.
    """

    BATCH = 100
    SIMULATED_QUEUE_BATCHES = 1

    def __init__(self, path: Path, *, metadata: dict[str, dict[str, str]],
                 attachments: dict[str, tuple[str, bytes]], config: dict[str, Any],
                 queue_batches: int | None = None, drop_when_full: bool = True,
                 tap: Callable[[list[tuple[Any, ...]]], None] | None = None) -> None:
        """`tap`, if given, also gets every batch of samples, on the feeder thread (a dashboard)."""
        self.path = path
        self.tap = tap
        self.drop_when_full = drop_when_full
        self.start_ns = time.time_ns()
        if queue_batches is None:
            queue_batches = 200 if drop_when_full else self.SIMULATED_QUEUE_BATCHES
        # A session of its own: Ctrl-C at the terminal reaches the run, which then closes
        # the log; the writer must not die of the same signal first.
        self._process = subprocess.Popen(
            [sys.executable, "-c", "from rrsea_bench.recording import writer_main; writer_main()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True)
        self._pipe = self._process.stdin
        # A pipe of one page: samples wait in the queue (counted), not unseen in a 64 kB buffer,
        # so a writer killed mid-run takes at most a batch in flight with it.
        with contextlib.suppress(OSError, AttributeError):
            fcntl.fcntl(self._pipe.fileno(), fcntl.F_SETPIPE_SZ, 4096)
        sink_args = {"metadata": metadata, "attachments": attachments, "config": config,
                     "start_ns": self.start_ns}
        self._pipe.write(pickle.dumps((path, sink_args)))
        self._pipe.flush()  # the writer opens the file, and says so, as soon as it has these
        self._queue: queue.Queue[tuple[str, Any] | None] = queue.Queue(maxsize=queue_batches)
        self._feed_error: BaseException | None = None
        self._feeder = threading.Thread(target=self._feed, name="rrsea-recorder-feed", daemon=True)
        self._feeder.start()
        self._batch: list[tuple[Any, ...]] = []
        self.samples = 0
        self.dropped = 0
        self.closed = False

    @property
    def pid(self) -> int:
        """The writer process."""
        return self._process.pid

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Block until the writer process has started and opened the file: a real-time loop
        should not share the CPU with the writer's start-up."""
        assert self._process.stdout is not None
        ready, _, _ = select.select([self._process.stdout], [], [], timeout_s)
        line = self._process.stdout.readline() if ready else b""
        if line != b"ready\n":
            self._process.wait(timeout=10.0)
            raise self._failure(line, "did not start")

    def state(self, row: tuple[Any, ...]) -> None:
        """One tick's sample: a tuple in STATE_FIELD_NAMES order."""
        self._batch.append(row)
        if len(self._batch) >= self.BATCH:
            self._send_batch()

    def event(self, t_s: float, kind: str, **data: Any) -> None:
        self._send_batch()
        self._put(("event", {"kind": kind, "t_s": t_s, **data}), block=True)

    def close(self, reason: str, t_s: float = 0.0, **data: Any) -> None:
        """Record why the run ended and finish the file. Idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            self._send_batch(block=True)
            self._put(("event", {"kind": "end", "t_s": t_s, "reason": reason,
                                 "samples": self.samples, "dropped_samples": self.dropped,
                                 **data}), block=True)
            self._put(("close", None), block=True)
        finally:
            self._stop_feeder()
            code = self._process.wait(timeout=60.0)
        if code != 0 or self._feed_error is not None:
            raise self._failure(None, "failed")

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
        said = (line or b"").decode(errors="replace").strip().splitlines()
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
            while (item := self._queue.get()) is not None:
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

    def _to_tap(self, rows: list[tuple[Any, ...]]) -> None:
        # A failing dashboard must never end the run or lose the log: it is switched off.
        try:
            self.tap(rows)  # type: ignore[misc]
        except Exception as e:
            print(f"warning: dashboard stopped ({type(e).__name__}: {e}); the log goes on",
                  file=sys.stderr)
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
            except queue.Full:
                if not block:
                    return False
                if time.monotonic() > deadline:
                    raise DataError(f"{self.path}: the recorder stopped taking samples") from None
