"""`rrsea-bench recover`: a finished, indexed copy of a log cut short or with corrupt chunks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from rrsea_bench.errors import DataError
from rrsea_bench.log.folder import atomic_file
from rrsea_bench.log.mcap_records import Records, channel_of, read_records
from rrsea_bench.log.reader import RunLog, load_run
from rrsea_bench.log.schema import EVENT_SCHEMA_BYTES, EVENT_SCHEMA_NAME, EVENTS_TOPIC, STATE_TOPIC


def recover_log(path: Path, out: Path) -> tuple[RunLog, int, str]:
    """Copy every intact record of `path` into a new, finished MCAP file `out` (written whole or
    not at all). A log without an end event gets one saying it was recovered.
    Returns the log as read, the samples kept and what was wrong."""
    records, _ = read_records(path, recover=True)
    log = load_run(path, recover=True)  # checks it is a run log, and gives the note
    note = log.warning() or f"{path}: the log was whole"
    note = note.removeprefix(f"{path}: ")
    with atomic_file(out, "-o") as f:
        samples = _write_copy(f, records, log, note)
    return log, samples, note


def _write_copy(f: IO[bytes], records: Records, log: RunLog, note: str) -> int:
    writer = Writer(f, compression=CompressionType.ZSTD, enable_data_crcs=True)
    writer.start(profile="", library="rrsea-bench recover")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    used = sorted({m.channel_id for m in records.messages})
    events_channel = None
    for cid in used:
        channel, schema = channel_of(records, cid)
        if channel is None:
            continue
        if schema is not None and schema.id not in schema_ids:
            schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        schema_id = schema_ids.get(channel.schema_id, 0)
        channel_ids[cid] = writer.register_channel(channel.topic, channel.message_encoding, schema_id,
                                                   dict(channel.metadata))
        if channel.topic == EVENTS_TOPIC:
            events_channel = channel_ids[cid]
    for m in records.metadata:
        writer.add_metadata(m.name, dict(m.metadata))
    for a in records.attachments:
        writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
    samples = 0
    last_time = 0
    for message in records.messages:
        if message.channel_id not in channel_ids:
            continue
        writer.add_message(channel_ids[message.channel_id], message.log_time, message.data,
                           message.publish_time, sequence=message.sequence)
        last_time = max(last_time, message.log_time)
        channel, _ = channel_of(records, message.channel_id)
        samples += channel is not None and channel.topic == STATE_TOPIC
    lost = log.damage is not None and bool(log.damage.corrupt)
    if log.event("end") is None or lost:
        if events_channel is None:
            schema = writer.register_schema(EVENT_SCHEMA_NAME, "jsonschema", EVENT_SCHEMA_BYTES)
            events_channel = writer.register_channel(EVENTS_TOPIC, "json", schema)
        t_s = float(log.samples["t_s"].iloc[-1]) if len(log.samples) else 0.0
        # The copy says what it lacks: an end the run never wrote, or records left out of it.
        event = ({"kind": "end", "t_s": t_s, "samples": samples,
                  "reason": f"log cut short, recovered by rrsea-bench recover ({note})"}
                 if log.event("end") is None else
                 {"kind": "recovered", "t_s": t_s, "samples": samples,
                  "reason": f"recovered by rrsea-bench recover: {note}"})
        writer.add_message(events_channel, last_time, json.dumps(event).encode(), last_time)
    if samples == 0 and not log.config:
        raise DataError(f"{log.path}: nothing to recover")
    writer.finish()
    return samples
