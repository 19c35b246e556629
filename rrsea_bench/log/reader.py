"""Reading a run's MCAP log back: samples as a DataFrame, events, config, metadata.

The log is read record by record from its start (the summary section is not needed), every
chunk's CRC checked. A log cut short (power loss, SIGKILL, a full disk) is read up to its last
intact chunk and says so; a corrupt chunk is an error naming it, or, with `recover`, is skipped.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from mcap_protobuf.decoder import DecoderFactory

from rrsea_bench.errors import DataError
from rrsea_bench.log.mcap_records import Damage, MessageTable, channel_of, read_records
from rrsea_bench.log.protobuf_columns import decode_columns
from rrsea_bench.log.schema import (
    ADDED_LATER,
    CONFIG_SCHEMA,
    CONFIG_TOPIC,
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    METRICS_ATTACHMENT,
    STATE_FIELD_NAMES,
    STATE_TOPIC,
    VERDICT_METADATA,
    json_problem,
)


@dataclass
class RunLog:
    """A recorded run read back: samples, events, config, metadata and attachments."""

    path: Path
    samples: pd.DataFrame
    events: list[dict[str, Any]]
    config: dict[str, Any]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    damage: Damage | None = None   # set where the log was not whole

    @property
    def end_reason(self) -> str | None:
        ends = [e for e in self.events if e.get("kind") == "end"]
        return ends[-1].get("reason") if ends else None

    def event(self, kind: str) -> dict[str, Any] | None:
        return next((e for e in self.events if e.get("kind") == kind), None)

    @property
    def verdict(self) -> dict[str, str] | None:
        """The outcome, failures, unit, operator and station the run recorded at its end (None
        for a log cut short, or written before logs carried it)."""
        return self.metadata.get(VERDICT_METADATA)

    def recorded_metrics(self) -> dict[str, Any] | None:
        """The metrics.json attached at the run's end, as it was written beside the log."""
        data = self.attachments.get(METRICS_ATTACHMENT)
        if data is None:
            return None
        try:
            payload = json.loads(data)
        except (ValueError, RecursionError) as cause:
            raise DataError(f"{self.path}: its {METRICS_ATTACHMENT} attachment is not JSON") from cause
        if not isinstance(payload, dict):
            raise DataError(f"{self.path}: its {METRICS_ATTACHMENT} attachment is not a JSON object")
        return payload

    @property
    def complete(self) -> bool:
        """The run reached its end and the log is whole."""
        return self.damage is None and self.end_reason == "completed"

    def warning(self) -> str | None:
        """One line for a damaged log or a recovered copy with records left out, None for a
        whole one."""
        if self.damage is None:
            recovered = self.event("recovered")
            return f"{self.path}: {recovered.get('reason', 'a recovered copy')}" if recovered else None
        last = float(self.samples["t_s"].iloc[-1]) if len(self.samples) else None
        return f"{self.path}: {self.damage.describe(len(self.samples), last)}"


@dataclass
class LogSummary:
    """What a log holds: channels, counts, metadata, attachments."""

    path: Path
    messages: int
    chunks: int
    duration_s: float
    channels: list[tuple[str, str, str, int]]  # topic, encoding, schema, messages
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[tuple[str, int]] = field(default_factory=list)


    # Indexes and anything else in the data section are not needed to read the run.


def read_log(path: str | Path, recover: bool = False) -> tuple[RunLog, LogSummary]:
    """The run and a summary of the file, in one pass.

    Raises DataError naming the file: one that cannot be read, is not MCAP, is damaged (a CRC
    that does not match, a record cut short; with `recover` the damage is skipped and said in
    `RunLog.damage`), or is another tool's MCAP, or holds a record of a shape it does not know."""
    path = Path(path)
    records, damage = read_records(path, recover)
    table = records.table
    topics: dict[int, str | None] = {}
    for cid in np.unique(table.channel_id).tolist():
        channel, _ = channel_of(records, cid)
        topics[cid] = channel.topic if channel is not None else None
    # A message on a channel nobody registered is counted in the file, not read.
    known = np.isin(table.channel_id, [c for c, t in topics.items() if t is not None])
    is_state = np.isin(table.channel_id, [c for c, t in topics.items() if t == STATE_TOPIC])
    states = np.flatnonzero(is_state)

    def state_decoder() -> Callable[[bytes], Any]:
        # The first sample's channel says how the samples are encoded.
        channel, schema = channel_of(records, int(table.channel_id[states[0]]))
        assert channel is not None
        try:
            decode = DecoderFactory().decoder_for(channel.message_encoding, schema)
        except Exception as e:   # protobuf's DecodeError and kin: a schema record that is not one
            raise DataError(f"{path}: the schema of {STATE_TOPIC} cannot be read "
                            f"({type(e).__name__})") from e
        if decode is None:
            raise DataError(f"{path}: not an rrsea-bench run log ({STATE_TOPIC} is "
                            f"{channel.message_encoding!r}, not protobuf)")
        return decode

    events: list[dict[str, Any]] = []
    config: dict[str, Any] | None = None
    for i in np.flatnonzero(known & ~is_state).tolist():   # the events and the config: a few
        topic = topics[int(table.channel_id[i])]
        if topic not in (EVENTS_TOPIC, CONFIG_TOPIC):   # another tool's topic: counted, not read
            continue
        try:
            record = json.loads(table.data(i))
            problem = json_problem(record, EVENT_SCHEMA if topic == EVENTS_TOPIC else CONFIG_SCHEMA)
        except Exception as e:  # a message that decodes to nonsense: the log is not ours
            problem = f"cannot be decoded ({type(e).__name__})"
        if problem:
            before = states[states < i]
            if before.size:  # a sample before it that is nonsense comes first
                _state_columns(path, table, before, state_decoder())
            raise DataError(f"{path}: message on {topic} at log time {int(table.log_time[i])}: {problem}")
        if topic == EVENTS_TOPIC:
            events.append(record)
        else:
            config = record
    columns: dict[str, Any] = (_state_columns(path, table, states, state_decoder()) if states.size
                               else {name: [] for name in STATE_FIELD_NAMES})
    if config is None and not len(columns["tick"]):
        why = (f"nothing intact after byte {damage.cut_at_byte}"
               if damage and damage.cut_at_byte and not len(table)
               else f"no {CONFIG_TOPIC} or {STATE_TOPIC} messages: not rrsea-bench's")
        raise DataError(f"{path}: not a readable MCAP run log ({why})")
    # Indexed by tick, and the tick a column too; the index unnamed, so that reset_index()
    # (after a filter or a concat) does not clash with the column.
    samples = pd.DataFrame(columns, index=pd.Index(columns["tick"], dtype="int64"))
    metadata = {m.name: dict(m.metadata) for m in records.metadata}
    attachments = {a.name: bytes(a.data) for a in records.attachments}
    run = RunLog(path, samples, events, config or {}, metadata, attachments, damage)
    channels = []
    ids, counts = np.unique(table.channel_id[known], return_counts=True)
    for cid, count in zip(ids.tolist(), counts.tolist(), strict=True):
        channel, schema = channel_of(records, cid)
        assert channel is not None
        channels.append((channel.topic, channel.message_encoding, schema.name if schema else "", count))
    times = table.log_time[known]
    duration = (int(times.max()) - int(times.min())) / 1e9 if times.size else 0.0
    summary = LogSummary(path, len(table), records.chunks, duration, channels, metadata,
                         [(a.name, len(a.data)) for a in records.attachments])
    return run, summary


def _state_columns(path: Path, table: MessageTable, states: np.ndarray,
                   decode: Callable[[bytes], Any]) -> dict[str, Any]:
    """The samples column by column, in STATE_FIELD_NAMES order: decoded all at once from the
    layout below where every message has it, else message by message (naming one that is nonsense)."""
    if not states.size:
        return {name: [] for name in STATE_FIELD_NAMES}
    columns = decode_columns(type(decode(b"")).DESCRIPTOR, table.raw, table.start[states], table.end[states])
    if columns is not None and all(name in columns or name in ADDED_LATER for name in STATE_FIELD_NAMES):
        return {name: columns[name] if name in columns else np.full(states.size, ADDED_LATER[name])
                for name in STATE_FIELD_NAMES}
    out: dict[str, list[Any]] = {name: [] for name in STATE_FIELD_NAMES}
    for i in states.tolist():
        try:
            decoded = decode(table.data(i))
            for name, values in out.items():
                values.append(getattr(decoded, name, ADDED_LATER[name]) if name in ADDED_LATER
                              else getattr(decoded, name))
        except Exception as e:  # a message that decodes to nonsense: the log is not ours
            raise DataError(f"{path}: message on {STATE_TOPIC} at log time {int(table.log_time[i])} "
                            f"cannot be decoded ({type(e).__name__})") from e
    return out


def summarize(path: str | Path, recover: bool = False) -> LogSummary:
    """What a log holds: channels, message counts, duration, metadata, attachments. Raises
    DataError as read_log does."""
    return read_log(path, recover)[1]


def load_run(path: str | Path, recover: bool = False) -> RunLog:
    """Read a run's MCAP file back; /sea/state becomes a DataFrame indexed by tick (the index
    unnamed, the tick also a column). Raises DataError as read_log does."""
    return read_log(path, recover)[0]


def iter_state_rows(log: RunLog) -> Iterator[tuple[Any, ...]]:
    """The samples as tuples in STATE_FIELD_NAMES order (what the recorder was handed)."""
    columns = [log.samples[name].to_numpy() for name in STATE_FIELD_NAMES]
    yield from zip(*columns, strict=True)
