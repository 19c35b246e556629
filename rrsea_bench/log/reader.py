"""Reading a run's MCAP log back: samples as a DataFrame, events, config, metadata.

The log is read record by record from its start (the summary section is not needed), every
chunk's CRC checked. A log cut short (power loss, SIGKILL, a full disk) is read up to its last
intact chunk and says so; a corrupt chunk is an error naming it, or, with `recover`, is skipped.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd
import zstandard
from google.protobuf.descriptor import FieldDescriptor
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap_protobuf.decoder import DecoderFactory

from rrsea_bench.errors import DataError
from rrsea_bench.inputs import open_input
from rrsea_bench.log.schema import (
    CONFIG_SCHEMA,
    CONFIG_TOPIC,
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    KNOWN_CHANNELS,
    KNOWN_SCHEMAS,
    METRICS_ATTACHMENT,
    STATE_FIELD_NAMES,
    STATE_TOPIC,
    VERDICT_METADATA,
    json_problem,
)

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")
# What a corrupt record can raise while being parsed or decompressed.
# What one chunk may unpack to: the recorder writes chunks of about a megabyte.
MAX_CHUNK_BYTES = 256 << 20
_BROKEN = (McapError, ValueError, EOFError, TypeError, struct.error, UnicodeDecodeError,
           zstandard.ZstdError, IndexError, KeyError)


@dataclass
class Damage:
    """What was wrong with a log as read: where it was cut short, which chunks were corrupt."""

    size_bytes: int
    finished: bool = True                 # the writer wrote its summary
    cut_at_byte: int | None = None        # data ends here (unfinished, truncated or unframed)
    corrupt: list[str] = field(default_factory=list)   # "chunk 12 at byte 34567 (CRC mismatch)"

    @property
    def any(self) -> bool:
        return not self.finished or bool(self.corrupt)

    def describe(self, samples: int, last_t_s: float | None) -> str:
        """One line: how much was recovered and where the log was cut."""
        parts = []
        if self.corrupt:
            parts.append(f"{len(self.corrupt)} corrupt record(s) skipped: {'; '.join(self.corrupt[:3])}"
                         + (" …" if len(self.corrupt) > 3 else ""))
        if self.cut_at_byte is not None:
            parts.append(f"cut at byte {self.cut_at_byte} of {self.size_bytes}")
        elif not self.finished:
            parts.append("unfinished (no summary)")
        upto = f" up to t = {last_t_s:.3f} s" if last_t_s is not None else ""
        return f"{', '.join(parts)}; recovered {samples} samples{upto}"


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


@dataclass
class MessageBlock:
    """Message records laid end to end (a chunk's decompressed records, or one record alone) and
    where each starts: their fields are read column-wise from there, not message by message."""

    data: bytes
    starts: np.ndarray  # int64: the offset of each message record's opcode byte in `data`


@dataclass
class Records:
    """Every intact record of a log's data section, in file order (messages as blocks of records)."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    blocks: list[MessageBlock] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    chunks: int = 0

    @cached_property
    def table(self) -> MessageTable:
        return MessageTable.of(self.blocks)

    @cached_property
    def messages(self) -> list[Message]:
        """The messages as mcap's Message records (for a copy of the log; reading it needs none)."""
        t = self.table
        return [Message(channel_id=int(c), log_time=int(lt), data=t.data(i), publish_time=int(pt),
                        sequence=int(q))
                for i, (c, lt, pt, q) in enumerate(zip(t.channel_id, t.log_time, t.publish_time,
                                                        t.sequence, strict=True))]


# Where a message record's fields are, from its opcode byte: opcode (1), record length (8),
# channel id (2), sequence (4), log time (8), publish time (8), then the message's data.
_CHANNEL_AT, _SEQUENCE_AT, _LOG_TIME_AT, _PUBLISH_TIME_AT, _DATA_AT = 9, 11, 15, 23, 31
_PAD = bytes(32)  # after the records: a read of a field that runs past the last stays in the buffer


@dataclass
class MessageTable:
    """Every message of a log column by column: its header fields, and where its data is in `raw`."""

    raw: bytes                 # the blocks end to end, then _PAD
    channel_id: np.ndarray     # int64
    sequence: np.ndarray       # int64
    log_time: np.ndarray       # uint64 ns, as recorded
    publish_time: np.ndarray   # uint64 ns
    start: np.ndarray          # the data of message i is raw[start[i]:end[i]]
    end: np.ndarray

    @classmethod
    def of(cls, blocks: list[MessageBlock]) -> MessageTable:
        raw = b"".join(b.data for b in blocks) + _PAD
        base = np.cumsum([0] + [len(b.data) for b in blocks[:-1]], dtype=np.int64)
        at = (np.concatenate([b.starts + o for b, o in zip(blocks, base, strict=True)]) if blocks
              else np.zeros(0, dtype=np.int64))
        length = _view(raw, "<u8")[at + 1].astype(np.int64)
        return cls(raw, _view(raw, "<u2")[at + _CHANNEL_AT].astype(np.int64),
                   _view(raw, "<u4")[at + _SEQUENCE_AT].astype(np.int64),
                   _view(raw, "<u8")[at + _LOG_TIME_AT], _view(raw, "<u8")[at + _PUBLISH_TIME_AT],
                   at + _DATA_AT, at + _RECORD_HEADER.size + length)

    def __len__(self) -> int:
        return int(self.start.size)

    def data(self, i: int) -> bytes:
        return self.raw[self.start[i]:self.end[i]]


def _view(raw: bytes, dtype: str) -> np.ndarray:
    """`raw` read as `dtype` at every byte offset (unaligned, little-endian): view[i] is the
    value whose first byte is raw[i]. Indexing it gathers a column in one call."""
    size = np.dtype(dtype).itemsize
    return np.ndarray(shape=(max(0, len(raw) - size + 1),), dtype=dtype, buffer=raw, strides=(1,))


def read_records(path: str | Path, recover: bool = False) -> tuple[Records, Damage | None]:
    """Read every record from the start of the file, each chunk's CRC checked.

    A log cut short is read to its last intact record. A corrupt record is a DataError naming
    it unless `recover`, which skips it (and, where its framing is lost, finds the next chunk).
    """
    path = Path(path)
    with open_input(path, DataError, "an MCAP file") as f:
        try:
            return _read_records(path, f, recover)
        except OSError as e:
            raise DataError(f"{path}: cannot read ({e.strerror})") from e


def _read_records(path: Path, f: IO[bytes], recover: bool) -> tuple[Records, Damage | None]:
    size = f.seek(0, io.SEEK_END)
    f.seek(0)
    if f.read(len(MAGIC)) != MAGIC:
        raise DataError(f"{path}: not a readable MCAP run log (no MCAP magic at its start)")
    damage = Damage(size, finished=False)
    out = Records()
    offset = len(MAGIC)
    while True:
        f.seek(offset)
        header = f.read(_RECORD_HEADER.size)
        if len(header) < _RECORD_HEADER.size:
            damage.cut_at_byte = offset if offset < size else None
            break
        opcode, length = _RECORD_HEADER.unpack(header)
        body_at = offset + _RECORD_HEADER.size
        if body_at + length > size or not _known_opcode(opcode):
            # The record runs past the end of the file: cut short here, or a flipped bit in the
            # record's framing. A finished file ends with the magic; then it was a flip.
            if recover and _ends_with_magic(f, size) and (found := _next_chunk(f, offset + 1, size)):
                damage.corrupt.append(f"record at byte {offset} (its length or kind is corrupt)")
                offset = found
                continue
            if _ends_with_magic(f, size):
                raise DataError(f"{path}: record at byte {offset} is corrupt (its length or kind); "
                                f"--recover reads the rest")
            damage.cut_at_byte = offset
            break
        body = f.read(length)
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            damage.finished = True
            break
        try:
            _take(opcode, body, out)
        except _BROKEN as e:
            what = f"{'chunk ' + str(out.chunks) if opcode == Opcode.CHUNK else 'record'} at byte {offset}"
            if not recover:
                raise DataError(f"{path}: {what} is corrupt ({_why(e)}); --recover reads the rest"
                                ) from e
            damage.corrupt.append(f"{what} ({_why(e)})")
            if opcode == Opcode.CHUNK:
                out.chunks += 1
        offset = body_at + length
    return out, (damage if damage.any else None)


def _take(opcode: int, body: bytes, out: Records) -> None:
    """Parse one record into `out`; raises on anything corrupt, adding nothing then."""
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.CHUNK:
        chunk = Chunk.read(stream)
        if chunk.compression not in ("", "zstd"):
            raise ValueError(f"unknown compression {chunk.compression!r}")
        if chunk.uncompressed_size > MAX_CHUNK_BYTES:   # a header claiming a terabyte
            raise ValueError(f"it declares {chunk.uncompressed_size} bytes uncompressed, more than "
                             f"{MAX_CHUNK_BYTES >> 20} MiB")
        data = _unzstd(chunk.data, chunk.uncompressed_size) if chunk.compression == "zstd" else chunk.data
        if len(data) != chunk.uncompressed_size:
            raise ValueError(f"it unpacks to {'more than ' if len(data) > chunk.uncompressed_size else ''}"
                             f"{len(data)} bytes, not the {chunk.uncompressed_size} it declares")
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            raise ValueError("CRC mismatch")
        records, starts = _chunk_records(data)
        out.chunks += 1
        for record in records:
            _add(record, out)
        if starts.size:
            out.blocks.append(MessageBlock(data, starts))
    elif opcode == Opcode.SCHEMA:
        _add(Schema.read(stream), out)
    elif opcode == Opcode.CHANNEL:
        _add(Channel.read(stream), out)
    elif opcode == Opcode.MESSAGE:
        if len(body) < _DATA_AT - _RECORD_HEADER.size:
            raise ValueError(f"a message record of {len(body)} bytes")
        out.blocks.append(MessageBlock(_RECORD_HEADER.pack(opcode, len(body)) + body,
                                       np.zeros(1, dtype=np.int64)))
    elif opcode == Opcode.METADATA:
        out.metadata.append(Metadata.read(stream))
    elif opcode == Opcode.ATTACHMENT:
        attachment = Attachment.read(stream)
        # The attachment's own CRC covers everything before it in the record.
        crc = struct.unpack_from("<I", body, len(body) - 4)[0]
        if crc and zlib.crc32(body[:-4]) != crc:
            raise ValueError(f"attachment {attachment.name!r}: CRC mismatch")
        out.attachments.append(attachment)
    # Indexes and anything else in the data section are not needed to read the run.


def _unzstd(data: bytes, declared: int) -> bytes:
    """At most `declared` + 1 bytes of a zstd stream: a bomb (160 kB unpacking to gigabytes) stops
    one byte past what its chunk declares, and is refused for it."""
    parts: list[bytes] = []
    total = 0
    with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as reader:
        while total <= declared:
            part = reader.read(min(1 << 22, declared + 1 - total))
            if not part:
                break
            parts.append(part)
            total += len(part)
    return b"".join(parts)


_MESSAGE = int(Opcode.MESSAGE)
_CHANNEL = int(Opcode.CHANNEL)
_SCHEMA = int(Opcode.SCHEMA)


def _chunk_records(data: bytes) -> tuple[list[Schema | Channel], np.ndarray]:
    """The schemas and channels in a chunk's decompressed records, in order, and where each
    message record starts (its fields are read later, column-wise: making a Python object per
    message was most of reading a log back)."""
    records: list[Schema | Channel] = []
    starts: list[int] = []
    header, add = _RECORD_HEADER.unpack_from, starts.append
    pos, end = 0, len(data)
    while pos < end:
        opcode, length = header(data, pos)
        stop = pos + 9 + length
        if stop > end:
            raise ValueError(f"a record runs past the end of its chunk (at {pos})")
        if opcode == _MESSAGE:
            if length < 22:
                raise ValueError(f"a message record of {length} bytes (at {pos})")
            add(pos)
        elif opcode == _CHANNEL:
            records.append(Channel.read(ReadDataStream(io.BytesIO(data[pos + 9:stop]))))
        elif opcode == _SCHEMA:
            records.append(Schema.read(ReadDataStream(io.BytesIO(data[pos + 9:stop]))))
        pos = stop
    return records, np.array(starts, dtype=np.int64)


def _add(record: Any, out: Records) -> None:
    if isinstance(record, Schema):
        out.schemas[record.id] = record
    elif isinstance(record, Channel):
        out.channels[record.id] = record


_OPCODES = {int(v) for k, v in vars(Opcode).items() if k.isupper()}


def _known_opcode(opcode: int) -> bool:
    return opcode in _OPCODES


def _ends_with_magic(f: IO[bytes], size: int) -> bool:
    if size < 2 * len(MAGIC):
        return False
    f.seek(size - len(MAGIC))
    return f.read(len(MAGIC)) == MAGIC


def _next_chunk(f: IO[bytes], start: int, size: int) -> int | None:
    """The offset of the next record after `start` that parses as an intact chunk."""
    block = 1 << 20
    pos = start
    while pos < size:
        f.seek(pos)
        data = f.read(block + 64)
        at = data.find(bytes([Opcode.CHUNK]))
        while 0 <= at < block:
            candidate = pos + at
            f.seek(candidate)
            header = f.read(_RECORD_HEADER.size)
            if len(header) == _RECORD_HEADER.size:
                _, length = _RECORD_HEADER.unpack(header)
                if candidate + _RECORD_HEADER.size + length <= size:
                    try:
                        _take(Opcode.CHUNK, f.read(length), Records())
                        return candidate
                    except _BROKEN:
                        pass
            at = data.find(bytes([Opcode.CHUNK]), at + 1)
        pos += block
    return None


def _why(e: BaseException) -> str:
    return "CRC mismatch" if "CRC" in str(e) else f"{type(e).__name__}: {e}" if str(e) else type(e).__name__


def channel_of(records: Records, channel_id: int) -> tuple[Channel | None, Schema | None]:
    """A channel and its schema; a log whose first chunk was lost falls back on the ids the
    recorder always registers."""
    channel = records.channels.get(channel_id) or KNOWN_CHANNELS.get(channel_id)
    if channel is None:
        return None, None
    schema = records.schemas.get(channel.schema_id) or KNOWN_SCHEMAS.get(channel.schema_id)
    return channel, schema


def read_log(path: str | Path, recover: bool = False) -> tuple[RunLog, LogSummary]:
    """The run and a summary of the file, in one pass; a foreign MCAP is a DataError."""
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
    columns = _decode_columns(type(decode(b"")).DESCRIPTOR, table.raw, table.start[states], table.end[states])
    if columns is not None and all(name in columns for name in STATE_FIELD_NAMES):
        return {name: columns[name] for name in STATE_FIELD_NAMES}
    out: dict[str, list[Any]] = {name: [] for name in STATE_FIELD_NAMES}
    for i in states.tolist():
        try:
            decoded = decode(table.data(i))
            for name, values in out.items():
                values.append(getattr(decoded, name))
        except Exception as e:  # a message that decodes to nonsense: the log is not ours
            raise DataError(f"{path}: message on {STATE_TOPIC} at log time {int(table.log_time[i])} "
                            f"cannot be decoded ({type(e).__name__})") from e
    return out


# Scalar field types the layout decoder reads: (wire type, numpy type of the column).
_F = FieldDescriptor
_WIRE = {_F.TYPE_DOUBLE: (1, np.float64), _F.TYPE_INT32: (0, np.int64), _F.TYPE_INT64: (0, np.int64),
         _F.TYPE_UINT32: (0, np.int64), _F.TYPE_UINT64: (0, np.int64), _F.TYPE_ENUM: (0, np.int64)}
_STOP_BITS = np.uint64(0x8080808080808080)   # each byte's continuation bit, in a little-endian word
_LOW7 = np.uint64(0x7F)


def _decode_layout(descriptor: Any, datas: list[bytes]) -> dict[str, np.ndarray] | None:
    """_decode_columns of messages given one by one."""
    end = np.cumsum(np.fromiter(map(len, datas), dtype=np.int64, count=len(datas)))
    return _decode_columns(descriptor, b"".join(datas) + _PAD, end - np.fromiter(map(len, datas), np.int64),
                           end)


def _decode_columns(descriptor: Any, raw: bytes, start: np.ndarray, end: np.ndarray
                    ) -> dict[str, np.ndarray] | None:
    """Every message's fields at once with numpy, message i being raw[start[i]:end[i]] (raw ending
    in _PAD), for the layout protobuf writes: each field present at most once, in field-number
    order, a zero value left out (then 0 in its column). None where a message is laid out
    otherwise (unknown fields, other types, a field twice)."""
    fields = sorted(descriptor.fields, key=lambda f: f.number)
    if any(f.type not in _WIRE or f.is_repeated or f.default_value != 0 or f.number >= 2048 for f in fields):
        return None
    n = start.size
    pos = start.astype(np.int64)   # a copy: where each message's next field starts
    # A read is only made where pos < end, and a field (tag ≤ 2 bytes, value ≤ 10) moves pos by
    # at most 12: every byte read lies before end + 12 + 8, inside raw's padding.
    u8, u16, u64, f8 = (np.frombuffer(raw, dtype=np.uint8), _view(raw, "<u2"), _view(raw, "<u8"),
                        _view(raw, "<f8"))
    columns: dict[str, np.ndarray] = {}
    for f in fields:
        wire, dtype = _WIRE[f.type]
        tag = _varint(f.number << 3 | wire)
        has = np.flatnonzero((pos < end) & ((u8[pos] == tag[0]) if len(tag) == 1 else
                                            (u16[pos] == int.from_bytes(tag, "little"))))
        at = pos[has] + len(tag)
        width: int | np.ndarray   # 8 bytes, or each varint's own
        if wire == 1:  # 8 bytes, little-endian
            values, width = f8[at], 8
        else:
            raw_value, width = _varints(u8, u64, at)
            if raw_value is None or (f.type == _F.TYPE_UINT64 and np.any(raw_value >= np.uint64(2**63))):
                return None
            # As protobuf reads them: a 32-bit field is the varint's low 32 bits.
            values = (raw_value.astype(np.uint32).view(np.int32) if f.type in (_F.TYPE_INT32, _F.TYPE_ENUM)
                      else raw_value.astype(np.uint32) if f.type == _F.TYPE_UINT32
                      else raw_value.view(np.int64))
        column = np.zeros(n, dtype=dtype)
        column[has] = values
        columns[f.name] = column
        pos[has] = at + width
    return columns if np.array_equal(pos, end) else None


def _varints(u8: np.ndarray, u64: np.ndarray, at: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """The varints starting at `at` (values as uint64, widths in bytes); None if one runs past
    10 bytes. Up to 8 bytes from one little-endian word; the rare longer ones (a negative int)
    byte by byte."""
    word = u64[at]
    stops = ~word & _STOP_BITS                 # the bytes that end a varint
    lowest = stops & (~stops + np.uint64(1))   # the first of them; 0 if all eight continue
    longer = lowest == 0
    # Its bit is 8·w − 1 for a varint of w bytes (a power of two: exact in float64).
    width = ((np.log2(np.where(longer, np.uint64(1), lowest)).astype(np.int64) + 1) // 8)
    width[longer] = 8
    kept = np.where(width == 8, word, word & ((np.uint64(1) << (width * 8).astype(np.uint64)) - np.uint64(1)))
    value = np.zeros(at.size, dtype=np.uint64)
    for j in range(8):
        value |= ((kept >> np.uint64(8 * j)) & _LOW7) << np.uint64(7 * j)
    if longer.any():
        idx = np.flatnonzero(longer)
        going = np.ones(idx.size, dtype=bool)
        for j in (8, 9):
            byte = u8[at[idx] + j].astype(np.uint64)
            value[idx[going]] |= (byte[going] & _LOW7) << np.uint64(7 * j)
            done = going & (byte < 0x80)
            width[idx[done]] = j + 1
            going &= ~done
        if going.any():
            return None, width
    return value, width


def _varint(n: int) -> bytes:
    out = bytearray()
    while n >= 0x80:
        out.append(n & 0x7F | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def summarize(path: str | Path, recover: bool = False) -> LogSummary:
    """What a log holds: channels, message counts, duration, metadata, attachments."""
    return read_log(path, recover)[1]


def load_run(path: str | Path, recover: bool = False) -> RunLog:
    """Read a run's MCAP file back; /sea/state becomes a DataFrame indexed by tick (the index
    unnamed, the tick also a column)."""
    return read_log(path, recover)[0]


def iter_state_rows(log: RunLog) -> Iterator[tuple[Any, ...]]:
    """The samples as tuples in STATE_FIELD_NAMES order (what the recorder was handed)."""
    columns = [log.samples[name].to_numpy() for name in STATE_FIELD_NAMES]
    yield from zip(*columns, strict=True)
