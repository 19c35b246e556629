"""Writing run logs in MCAP: per-tick protobuf samples, JSON events, metadata and attachments.

Channels: /sea/state (protobuf `rrsea.SeaState`, one message a tick, sequence = tick),
/sea/events and /sea/config (JSON), each topic's schema from log_schema. log_time = the run's
wall-clock start + sample time. The file is flushed periodically and finished on every exit
path, so it is never unreadable; the run's verdict, computed from the samples on disk, is
appended as its last records (Recorder.end, then Recorder.finish; log/recorder.py).
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import time
from pathlib import Path
from typing import IO, Any

from mcap.opcode import Opcode
from mcap.records import MessageIndex, Statistics
from mcap.writer import CompressionType, Writer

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
    file is byte for byte what add_message writes (tests/log/test_perf_paths.py checks it). It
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
        w = self._writer = Writer(self._stream, compression=CompressionType.ZSTD, enable_data_crcs=True)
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
