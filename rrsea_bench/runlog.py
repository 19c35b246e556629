"""Reading a run's MCAP log back: samples as a DataFrame, events, config, metadata."""

from __future__ import annotations

import contextlib
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from rrsea_bench.errors import DataError
from rrsea_bench.recording import CONFIG_TOPIC, EVENTS_TOPIC, STATE_FIELD_NAMES, STATE_TOPIC


@dataclass
class RunLog:
    """A recorded run read back: samples, events, config, metadata and attachments."""

    path: Path
    samples: pd.DataFrame
    events: list[dict[str, Any]]
    config: dict[str, Any]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]

    @property
    def end_reason(self) -> str | None:
        ends = [e for e in self.events if e.get("kind") == "end"]
        return ends[-1].get("reason") if ends else None

    def event(self, kind: str) -> dict[str, Any] | None:
        return next((e for e in self.events if e.get("kind") == kind), None)


_UNREADABLE = (McapError, ValueError, EOFError, TypeError, struct.error)


@contextlib.contextmanager
def open_log(path: Path) -> Iterator[Any]:
    """An mcap reader on `path`; a missing or unreadable file is a one-line DataError."""
    try:
        with open(path, "rb") as f:
            yield make_reader(f)
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a folder, not an MCAP file") from None
    except _UNREADABLE as e:
        raise DataError(f"{path}: not a readable MCAP run log ({e or type(e).__name__})") from None


@dataclass
class LogSummary:
    """What a log holds, from its summary section: channels, counts, metadata, attachments."""

    path: Path
    messages: int
    chunks: int
    duration_s: float
    channels: list[tuple[str, str, str, int]]  # topic, encoding, schema, messages
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[tuple[str, int]] = field(default_factory=list)


def summarize(path: str | Path) -> LogSummary:
    """Read the summary of a log without decoding its messages."""
    path = Path(path)
    with open_log(path) as reader:
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise DataError(f"{path}: MCAP file has no summary (was it finished?)")
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = [(a.name, len(a.data)) for a in reader.iter_attachments()]
    stats = summary.statistics
    channels = []
    for cid, channel in sorted(summary.channels.items()):
        schema = summary.schemas.get(channel.schema_id)
        channels.append((channel.topic, channel.message_encoding, schema.name if schema else "",
                         stats.channel_message_counts.get(cid, 0)))
    duration = (stats.message_end_time - stats.message_start_time) / 1e9
    return LogSummary(path, stats.message_count, stats.chunk_count, duration, channels,
                      metadata, attachments)


def load_run(path: str | Path) -> RunLog:
    """Read a run's MCAP file back; /sea/state becomes a DataFrame indexed by tick."""
    path = Path(path)
    protobuf_decoders = DecoderFactory()
    columns: dict[str, list[Any]] = {name: [] for name in STATE_FIELD_NAMES}
    events: list[dict[str, Any]] = []
    config: dict[str, Any] = {}
    with open_log(path) as reader:
        decode_state = None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic == STATE_TOPIC:
                if decode_state is None:
                    decode_state = protobuf_decoders.decoder_for(channel.message_encoding, schema)
                decoded = decode_state(message.data)
                for name, values in columns.items():
                    values.append(getattr(decoded, name))
            elif channel.topic == EVENTS_TOPIC:
                events.append(json.loads(message.data))
            elif channel.topic == CONFIG_TOPIC:
                config = json.loads(message.data)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    samples = pd.DataFrame(columns).set_index("tick", drop=False)
    return RunLog(path, samples, events, config, metadata, attachments)
