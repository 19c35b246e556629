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
from rrsea_bench.log_schema import METRICS_ATTACHMENT, VERDICT_METADATA
from rrsea_bench.recording import (
    CONFIG_TOPIC,
    EVENTS_TOPIC,
    KNOWN_CHANNELS,
    KNOWN_SCHEMAS,
    STATE_FIELD_NAMES,
    STATE_TOPIC,
)

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")
# What a corrupt record can raise while being parsed or decompressed.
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
            return json.loads(data)
        except ValueError:
            raise DataError(f"{self.path}: its {METRICS_ATTACHMENT} attachment is not JSON") from None

    @property
    def complete(self) -> bool:
        """The run reached its end and the log is whole."""
        return self.damage is None and self.end_reason == "completed"

    def warning(self) -> str | None:
        """One line for a damaged log, None for a whole one."""
        if self.damage is None:
            return None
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
class Records:
    """Every intact record of a log's data section, in file order."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    chunks: int = 0


def read_records(path: str | Path, recover: bool = False) -> tuple[Records, Damage | None]:
    """Read every record from the start of the file, each chunk's CRC checked.

    A log cut short is read to its last intact record. A corrupt record is a DataError naming
    it unless `recover`, which skips it (and, where its framing is lost, finds the next chunk).
    """
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a folder, not an MCAP file") from None
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror})") from None
    with f:
        try:
            return _read_records(path, f, recover)
        except OSError as e:
            raise DataError(f"{path}: cannot read ({e.strerror})") from None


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
                                ) from None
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
        data = (zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
                if chunk.compression == "zstd" else chunk.data)
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            raise ValueError("CRC mismatch")
        records, messages = _chunk_records(data)
        out.chunks += 1
        for record in records:
            _add(record, out)
        out.messages.extend(messages)
    elif opcode == Opcode.SCHEMA:
        _add(Schema.read(stream), out)
    elif opcode == Opcode.CHANNEL:
        _add(Channel.read(stream), out)
    elif opcode == Opcode.MESSAGE:
        _add(Message.read(stream, len(body)), out)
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


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time


def _chunk_records(data: bytes) -> tuple[list[Schema | Channel], list[Message]]:
    """The schemas and channels, and the messages, in a chunk's decompressed records, in order:
    what mcap's breakup_chunk gives, with each message record unpacked in one call (reading
    the records field by field was most of reading a log back)."""
    records: list[Schema | Channel] = []
    messages: list[Message] = []
    header, message_head = _RECORD_HEADER.unpack_from, _MESSAGE_HEAD.unpack_from
    pos, end = 0, len(data)
    while pos < end:
        opcode, length = header(data, pos)
        body, stop = pos + _RECORD_HEADER.size, pos + _RECORD_HEADER.size + length
        if stop > end:
            raise ValueError(f"a record runs past the end of its chunk (at {pos})")
        if opcode == Opcode.MESSAGE:
            if length < 22:
                raise ValueError(f"a message record of {length} bytes (at {pos})")
            _, _, channel_id, sequence, log_time, publish_time = message_head(data, pos)
            messages.append(Message(channel_id=channel_id, log_time=log_time, data=data[body + 22:stop],
                                    publish_time=publish_time, sequence=sequence))
        elif opcode == Opcode.CHANNEL:
            records.append(Channel.read(ReadDataStream(io.BytesIO(data[body:stop]))))
        elif opcode == Opcode.SCHEMA:
            records.append(Schema.read(ReadDataStream(io.BytesIO(data[body:stop]))))
        pos = stop
    return records, messages


def _add(record: Any, out: Records) -> None:
    if isinstance(record, Schema):
        out.schemas[record.id] = record
    elif isinstance(record, Channel):
        out.channels[record.id] = record
    elif isinstance(record, Message):
        out.messages.append(record)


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
    decoders = DecoderFactory()
    decode_state = None
    states: list[Message] = []  # decoded together, column by column, below
    events: list[dict[str, Any]] = []
    config: dict[str, Any] | None = None
    counts: dict[int, int] = {}
    topics: dict[int, str | None] = {}
    first_time, last_time = None, None
    for message in records.messages:
        cid = message.channel_id
        topic = topics.get(cid, "")
        if topic == "":
            channel, schema = channel_of(records, cid)
            topic = topics[cid] = channel.topic if channel is not None else None
        if topic is None:
            continue
        counts[cid] = counts.get(cid, 0) + 1
        t = message.log_time
        if first_time is None or t < first_time:
            first_time = t
        if last_time is None or t > last_time:
            last_time = t
        if topic == STATE_TOPIC:
            if decode_state is None:
                channel, schema = channel_of(records, cid)
                assert channel is not None
                decode_state = decoders.decoder_for(channel.message_encoding, schema)
                if decode_state is None:
                    raise DataError(f"{path}: not an rrsea-bench run log ({STATE_TOPIC} is "
                                    f"{channel.message_encoding!r}, not protobuf)")
            states.append(message)
            continue
        try:
            if topic == EVENTS_TOPIC:
                events.append(json.loads(message.data))
            elif topic == CONFIG_TOPIC:
                config = json.loads(message.data)
        except Exception as e:  # a message that decodes to nonsense: the log is not ours
            if decode_state is not None:
                _state_columns(path, states, decode_state)  # a sample before it that is nonsense comes first
            raise DataError(f"{path}: message on {topic} at log time {message.log_time} cannot "
                            f"be decoded ({type(e).__name__})") from None
    columns: dict[str, Any] = ({name: [] for name in STATE_FIELD_NAMES} if decode_state is None
                               else _state_columns(path, states, decode_state))
    if config is None and not len(columns["tick"]):
        why = (f"nothing intact after byte {damage.cut_at_byte}"
               if damage and damage.cut_at_byte and not records.messages
               else f"no {CONFIG_TOPIC} or {STATE_TOPIC} messages: not rrsea-bench's")
        raise DataError(f"{path}: not a readable MCAP run log ({why})")
    # Indexed by tick, and the tick a column too; the index unnamed, so that reset_index()
    # (after a filter or a concat) does not clash with the column.
    samples = pd.DataFrame(columns, index=pd.Index(columns["tick"], dtype="int64"))
    metadata = {m.name: dict(m.metadata) for m in records.metadata}
    attachments = {a.name: bytes(a.data) for a in records.attachments}
    run = RunLog(path, samples, events, config or {}, metadata, attachments, damage)
    channels = []
    for cid in sorted(counts):
        channel, schema = channel_of(records, cid)
        assert channel is not None
        channels.append((channel.topic, channel.message_encoding, schema.name if schema else "", counts[cid]))
    duration = (last_time - first_time) / 1e9 if first_time is not None and last_time is not None else 0.0
    summary = LogSummary(path, len(records.messages), records.chunks, duration, channels, metadata,
                         [(a.name, len(a.data)) for a in records.attachments])
    return run, summary


def _state_columns(path: Path, states: list[Message], decode: Callable[[bytes], Any]) -> dict[str, Any]:
    """The samples column by column, in STATE_FIELD_NAMES order: decoded all at once from the
    layout below where every message has it, else message by message (naming one that is nonsense)."""
    if not states:
        return {name: [] for name in STATE_FIELD_NAMES}
    columns = _decode_layout(type(decode(b"")).DESCRIPTOR, [m.data for m in states])
    if columns is not None and all(name in columns for name in STATE_FIELD_NAMES):
        return {name: columns[name] for name in STATE_FIELD_NAMES}
    out: dict[str, list[Any]] = {name: [] for name in STATE_FIELD_NAMES}
    for message in states:
        try:
            decoded = decode(message.data)
            for name, values in out.items():
                values.append(getattr(decoded, name))
        except Exception as e:  # a message that decodes to nonsense: the log is not ours
            raise DataError(f"{path}: message on {STATE_TOPIC} at log time {message.log_time} cannot "
                            f"be decoded ({type(e).__name__})") from None
    return out


# Scalar field types the layout decoder reads: (wire type, numpy type of the column).
_F = FieldDescriptor
_WIRE = {_F.TYPE_DOUBLE: (1, np.float64), _F.TYPE_INT32: (0, np.int64), _F.TYPE_INT64: (0, np.int64),
         _F.TYPE_UINT32: (0, np.int64), _F.TYPE_UINT64: (0, np.int64), _F.TYPE_ENUM: (0, np.int64)}


def _decode_layout(descriptor: Any, datas: list[bytes]) -> dict[str, np.ndarray] | None:
    """Every message's fields at once with numpy, for the layout protobuf writes: each field
    present at most once, in field-number order, a zero value left out (then 0 in its column).
    None where a message is laid out otherwise (unknown fields, other types, a field twice)."""
    fields = sorted(descriptor.fields, key=lambda f: f.number)
    if any(f.type not in _WIRE or f.is_repeated or f.default_value != 0 for f in fields):
        return None
    n = len(datas)
    end = np.cumsum(np.fromiter(map(len, datas), dtype=np.int64, count=n))
    pos = np.concatenate(([0], end[:-1]))
    buf = np.frombuffer(b"".join(datas) + bytes(16), dtype=np.uint8)  # reads a field past the last stay in
    columns: dict[str, np.ndarray] = {}
    for f in fields:
        wire, dtype = _WIRE[f.type]
        tag = _varint(f.number << 3 | wire)
        has = pos < end
        for j, byte in enumerate(tag):
            has &= buf[np.minimum(pos + j, buf.size - 1)] == byte
        at = pos[has] + len(tag)
        if wire == 1:  # 8 bytes, little-endian
            values = buf[at[:, None] + np.arange(8)].copy().view("<f8").ravel()
            width = np.full(at.size, 8)
        else:  # a varint of up to 10 bytes; int32 negatives are sign-extended to 64 bits
            raw = np.zeros(at.size, dtype=np.uint64)
            width = np.zeros(at.size, dtype=np.int64)
            for j in range(10):
                byte = buf[np.minimum(at + j, buf.size - 1)].astype(np.uint64)
                going = width == 0
                raw[going] |= (byte[going] & np.uint64(0x7F)) << np.uint64(7 * j)
                width[going & (byte < 0x80)] = j + 1
            if np.any(width == 0) or (f.type == _F.TYPE_UINT64 and np.any(raw >= np.uint64(2**63))):
                return None
            # As protobuf reads them: a 32-bit field is the varint's low 32 bits.
            values = (raw.astype(np.uint32).view(np.int32) if f.type in (_F.TYPE_INT32, _F.TYPE_ENUM)
                      else raw.astype(np.uint32) if f.type == _F.TYPE_UINT32 else raw.view(np.int64))
        column = np.zeros(n, dtype=dtype)
        column[has] = values
        columns[f.name] = column
        pos[has] = at + width
    return columns if np.array_equal(pos, end) else None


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
