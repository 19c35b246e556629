"""Reading a run's MCAP log back: samples as a DataFrame, events, config, metadata."""

from __future__ import annotations

import json
from dataclasses import dataclass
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


def load_run(path: str | Path) -> RunLog:
    """Read a run's MCAP file back; /sea/state becomes a DataFrame indexed by tick."""
    path = Path(path)
    protobuf_decoders = DecoderFactory()
    columns: dict[str, list[Any]] = {name: [] for name in STATE_FIELD_NAMES}
    events: list[dict[str, Any]] = []
    config: dict[str, Any] = {}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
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
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (McapError, ValueError, EOFError, TypeError) as e:
        raise DataError(f"{path}: not a readable MCAP run log ({e})") from None
    samples = pd.DataFrame(columns).set_index("tick", drop=False)
    return RunLog(path, samples, events, config, metadata, attachments)
