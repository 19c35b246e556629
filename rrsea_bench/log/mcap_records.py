"""An MCAP file's records read from its start (the summary section is not needed), every chunk's
CRC checked, the messages laid out column by column; what was damaged (cut short, corrupt chunks)
said in a Damage, and with `recover` a corrupt chunk skipped."""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import IO, Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema

from rrsea_bench.errors import DataError
from rrsea_bench.inputs import open_input
from rrsea_bench.log.schema import KNOWN_CHANNELS, KNOWN_SCHEMAS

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
PAD = bytes(32)  # after the records: a read of a field that runs past the last stays in the buffer


@dataclass
class MessageTable:
    """Every message of a log column by column: its header fields, and where its data is in `raw`."""

    raw: bytes                 # the blocks end to end, then PAD
    channel_id: np.ndarray     # int64
    sequence: np.ndarray       # int64
    log_time: np.ndarray       # uint64 ns, as recorded
    publish_time: np.ndarray   # uint64 ns
    start: np.ndarray          # the data of message i is raw[start[i]:end[i]]
    end: np.ndarray

    @classmethod
    def of(cls, blocks: list[MessageBlock]) -> MessageTable:
        raw = b"".join(b.data for b in blocks) + PAD
        base = np.cumsum([0] + [len(b.data) for b in blocks[:-1]], dtype=np.int64)
        at = (np.concatenate([b.starts + o for b, o in zip(blocks, base, strict=True)]) if blocks
              else np.zeros(0, dtype=np.int64))
        length = as_array(raw, "<u8")[at + 1].astype(np.int64)
        return cls(raw, as_array(raw, "<u2")[at + _CHANNEL_AT].astype(np.int64),
                   as_array(raw, "<u4")[at + _SEQUENCE_AT].astype(np.int64),
                   as_array(raw, "<u8")[at + _LOG_TIME_AT], as_array(raw, "<u8")[at + _PUBLISH_TIME_AT],
                   at + _DATA_AT, at + _RECORD_HEADER.size + length)

    def __len__(self) -> int:
        return int(self.start.size)

    def data(self, i: int) -> bytes:
        return self.raw[self.start[i]:self.end[i]]


def as_array(raw: bytes, dtype: str) -> np.ndarray:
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
    # DataEnd's CRC covers what has no CRC of its own: the metadata (the run's record), the
    # message indexes, the header. The chunks' and attachments' own CRCs say which one broke.
    crc = zlib.crc32(MAGIC)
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
            stored = struct.unpack_from("<I", body)[0] if opcode == Opcode.DATA_END and length >= 4 else 0
            if stored and stored != crc and not damage.corrupt:
                _corrupt(path, recover, damage, f"the data section before byte {offset} fails its CRC "
                                                "(a metadata or index record is corrupt)")
            if not damage.corrupt:
                _check_summary(path, f, size, recover, damage)
            break
        crc = zlib.crc32(body, zlib.crc32(header, crc))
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


def _corrupt(path: Path, recover: bool, damage: Damage, what: str) -> None:
    """A DataError saying what, or (recover) a note of it in the damage."""
    if not recover:
        raise DataError(f"{path}: {what}; --recover reads the rest")
    damage.corrupt.append(what)


_FOOTER = struct.Struct("<BQQQI")   # opcode, length, summary start, summary offset start, summary CRC


def _check_summary(path: Path, f: IO[bytes], size: int, recover: bool, damage: Damage) -> None:
    """The summary section (the schemas, channels, statistics and indexes other MCAP tools read
    instead of the data) against the footer's CRC of it. This reader does not use it, but a log
    whose index lies would mislead every viewer; `rrsea-bench recover` writes a fresh one."""
    at = size - len(MAGIC) - _FOOTER.size
    if at < len(MAGIC):
        return
    f.seek(at)
    footer = f.read(_FOOTER.size)
    opcode, length, start, _, stored = _FOOTER.unpack(footer)
    if opcode != Opcode.FOOTER or length != _FOOTER.size - 9 or not stored or not 0 < start <= at:
        return
    f.seek(start)
    if zlib.crc32(footer[:-4], zlib.crc32(f.read(at - start))) != stored:
        _corrupt(path, recover, damage, f"the summary section at byte {start} (its index) fails its CRC")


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
