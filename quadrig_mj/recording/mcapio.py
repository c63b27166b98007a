"""Low-level MCAP output for recordings: a chunked writer that takes messages in bulk.

Why not ``mcap.writer.Writer.add_message``: it costs about 4 us per message in Python
(a dataclass, five ``struct.pack`` calls and seeks per record), which alone would be a
third of a 35 us control step with three channels. Here a whole second of one channel's
messages is laid out as one numpy structured array (opcode, length, channel, sequence,
log and publish time, payload) and appended to the chunk in one copy. Every record other
than the message records is serialized by the ``mcap`` package's own record classes, in
the same order as its ``Writer`` (header, data section, chunk + message indexes, data end,
summary with repeated schemas/channels, statistics, indexes, summary offsets, footer).

Schemas and channels are written to the data section outside any chunk, right when they
are registered, so a file cut anywhere after them still names its channels for
:func:`quadrig_mj.recording.reader.recover`.

Also here: :class:`PackedLayout`, the protobuf wire format of a message made only of
doubles, packed repeated doubles and bools, encoded for many rows at once with numpy.
All fields are always written (proto3 readers accept explicit zeros), so every message of
a layout has the same length, which is what makes the bulk encoding possible.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import IO

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import LIBRARY_IDENTIFIER

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
#: Bytes of a message record before its payload: opcode u8, length u64, channel u16,
#: sequence u32, log time u64, publish time u64.
MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8


def varint(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


@dataclass(frozen=True)
class Field:
    """One field of a :class:`PackedLayout`: ``kind`` is ``double``, ``doubles`` (packed
    repeated, ``count`` values) or ``bool``; ``doc`` goes into the channel metadata."""

    name: str
    kind: str
    count: int = 1
    doc: str = ""


_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def proto_name(key: str, taken: set[str]) -> str:
    """A protobuf field name for an arbitrary dict key (unique within ``taken``)."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", key) or "field"
    if not _IDENT.match(name):
        name = "f_" + name
    base, i = name, 2
    while name in taken:
        name, i = f"{base}_{i}", i + 1
    taken.add(name)
    return name


class PackedLayout:
    """A protobuf message type whose messages all have one fixed length.

    Parameters
    ----------
    full_name:
        Fully qualified message name, e.g. ``quadrig.RigState`` (the MCAP schema name).
    fields:
        The fields in field-number order (numbers 1, 2, ...).
    """

    def __init__(self, full_name: str, fields: Sequence[Field]) -> None:
        self.full_name = full_name
        self.fields = tuple(fields)
        package, _, self.message_name = full_name.rpartition(".")
        self.package = package
        parts: list[tuple[str, object, tuple[int, ...]]] = []
        self._tags: list[tuple[str, np.ndarray]] = []
        for number, f in enumerate(self.fields, start=1):
            if f.kind == "double":
                tag = varint(number << 3 | 1)
                value = ("<f8", ())
            elif f.kind == "doubles":
                if f.count < 1:
                    raise ValueError(f"field {f.name}: count must be >= 1")
                tag = varint(number << 3 | 2) + varint(8 * f.count)
                value = ("<f8", (f.count,))
            elif f.kind == "bool":
                tag = varint(number << 3 | 0)
                value = ("u1", ())
            else:
                raise ValueError(f"field {f.name}: unknown kind {f.kind!r}")
            tname = f"_tag{number}"
            parts.append((tname, "u1", (len(tag),)))
            parts.append((f.name, value[0], value[1]))
            self._tags.append((tname, np.frombuffer(tag, dtype=np.uint8)))
        self.dtype = np.dtype([(n, t, s) if s else (n, t) for n, t, s in parts])
        self.size = self.dtype.itemsize

    def empty(self, n: int) -> np.ndarray:
        """``n`` rows with the tags filled in; the caller fills the values."""
        rows = np.empty(n, dtype=self.dtype)
        for name, tag in self._tags:
            rows[name] = tag
        return rows

    def descriptor_set(self) -> bytes:
        """The serialized ``FileDescriptorSet`` (an MCAP ``protobuf`` schema)."""
        fdp = descriptor_pb2.FileDescriptorProto(
            name=self.full_name.replace(".", "/") + ".proto", package=self.package,
            syntax="proto3")
        msg = fdp.message_type.add(name=self.message_name)
        F = descriptor_pb2.FieldDescriptorProto
        for number, f in enumerate(self.fields, start=1):
            msg.field.add(
                name=f.name, number=number,
                type=F.TYPE_BOOL if f.kind == "bool" else F.TYPE_DOUBLE,
                label=F.LABEL_REPEATED if f.kind == "doubles" else F.LABEL_OPTIONAL)
        return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()

    def matches(self, payloads: np.ndarray) -> bool:
        """Whether ``payloads`` (rows of ``size`` bytes) carry exactly this layout's tags."""
        if payloads.ndim != 2 or payloads.shape[1] != self.size:
            return False
        rows = payloads.reshape(-1).view(self.dtype)
        return all(np.array_equal(rows[name], np.broadcast_to(tag, rows[name].shape))
                   for name, tag in self._tags)


def file_descriptor_set(message_class: type) -> bytes:
    """``FileDescriptorSet`` of a generated protobuf class and all its imports."""
    seen: dict[str, descriptor_pb2.FileDescriptorProto] = {}

    def add(fd) -> None:  # noqa: ANN001 - protobuf FileDescriptor
        if fd.name in seen:
            return
        for dep in fd.dependencies:
            add(dep)
        p = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(p)
        seen[fd.name] = p

    add(message_class.DESCRIPTOR.file)
    return descriptor_pb2.FileDescriptorSet(file=list(seen.values())).SerializeToString()


def _message_index(channel_id: int, log_times: np.ndarray, offsets: np.ndarray) -> bytes:
    """A MessageIndex record (same bytes as ``mcap.records.MessageIndex.write``)."""
    pairs = np.empty((len(log_times), 2), dtype="<u8")
    pairs[:, 0] = log_times
    pairs[:, 1] = offsets
    body = struct.pack("<HI", channel_id, pairs.nbytes) + pairs.tobytes()
    return struct.pack("<BQ", Opcode.MESSAGE_INDEX, len(body)) + body


class BulkMcapWriter:
    """Chunked, indexed, zstd-compressed MCAP output to an open binary stream.

    ``flush()`` closes the open chunk and flushes the stream: everything written before a
    flush survives the process being killed.
    """

    def __init__(self, stream: IO[bytes], library: str = "") -> None:
        self._out = stream
        self._pos = 0
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_parts: list[bytes] = []
        self._chunk_len = 0
        self._chunk_t0: int | None = None
        self._chunk_t1 = 0
        self._chunk_index: dict[int, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = defaultdict(int)
        self._n_messages = 0
        self._t_first: int | None = None
        self._t_last = 0
        self._n_chunks = 0
        self._finished = False
        # Level -1: 0.66 ms per second of a run here vs 0.95 ms at level 1, 6 % larger.
        self._zstd = zstandard.ZstdCompressor(level=-1)
        self._write(MAGIC)
        lib = f"{library} {LIBRARY_IDENTIFIER}".strip()
        self._write_record(Header(profile="", library=lib))

    # ------------------------------------------------------------------ low level
    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._pos += len(data)

    def _write_record(self, record) -> int:  # noqa: ANN001 - an mcap record
        """Serialize one record to the stream; returns its length in bytes."""
        b = RecordBuilder()
        record.write(b)
        data = b.end()
        self._write(data)
        return len(data)

    # ------------------------------------------------------------------ definitions
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        s = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._schemas[sid] = s
        self._write_record(s)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str] | None = None) -> int:
        cid = len(self._channels) + 1
        c = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                    schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels[cid] = c
        self._write_record(c)
        return cid

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        offset = self._pos
        n = self._write_record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=n, name=name))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int = 0,
                       create_time: int = 0) -> None:
        offset = self._pos
        n = self._write_record(Attachment(create_time=create_time, log_time=log_time,
                                          name=name, media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=offset, length=n, log_time=log_time, create_time=create_time,
            data_size=len(data), name=name, media_type=media_type))

    # ------------------------------------------------------------------ messages
    def add_messages(self, channel_id: int, log_times_ns: np.ndarray,
                     payloads: np.ndarray | bytes, size: int) -> None:
        """Append ``len(log_times_ns)`` messages of ``size`` bytes each to the open chunk.

        ``payloads`` holds the messages back to back (a structured array or bytes);
        publish time = log time, sequence = running count on the channel.
        """
        n = len(log_times_ns)
        if n == 0:
            return
        raw = payloads.tobytes() if isinstance(payloads, np.ndarray) else bytes(payloads)
        if len(raw) != n * size:
            raise ValueError(f"{len(raw)} payload bytes for {n} messages of {size}")
        rec = np.empty(n, dtype=np.dtype([
            ("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"),
            ("pub", "<u8"), ("data", f"V{size}")]) if size else np.dtype([
                ("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                ("log", "<u8"), ("pub", "<u8")]))
        t = np.asarray(log_times_ns, dtype=np.uint64)
        rec["op"] = int(Opcode.MESSAGE)
        rec["len"] = MESSAGE_HEADER - 9 + size
        rec["ch"] = channel_id
        seq0 = self._counts[channel_id]
        rec["seq"] = np.arange(seq0, seq0 + n, dtype=np.uint64) & 0xFFFFFFFF
        rec["log"] = t
        rec["pub"] = t
        if size:
            rec["data"] = np.frombuffer(raw, dtype=f"V{size}")
        offsets = self._chunk_len + (MESSAGE_HEADER + size) * np.arange(n, dtype=np.uint64)
        self._chunk_index[channel_id].append((t, offsets))
        block = rec.tobytes()
        self._chunk_parts.append(block)
        self._chunk_len += len(block)
        tmin, tmax = int(t.min()), int(t.max())
        self._chunk_t0 = tmin if self._chunk_t0 is None else min(self._chunk_t0, tmin)
        self._chunk_t1 = max(self._chunk_t1, tmax)
        self._t_first = tmin if self._t_first is None else min(self._t_first, tmin)
        self._t_last = max(self._t_last, tmax)
        self._counts[channel_id] += n
        self._n_messages += n

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Append one message of any length."""
        self.add_messages(channel_id, np.array([log_time_ns], dtype=np.uint64), data,
                          len(data))

    def _finish_chunk(self) -> None:
        if not self._chunk_parts:
            return
        data = b"".join(self._chunk_parts)
        compressed = self._zstd.compress(data)
        chunk = Chunk(compression="zstd", data=compressed,
                      message_start_time=int(self._chunk_t0 or 0),
                      message_end_time=int(self._chunk_t1),
                      uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data))
        start = self._pos
        length = self._write_record(chunk)
        index_start = self._pos
        offsets: dict[int, int] = {}
        blocks: list[bytes] = []
        pos = index_start
        for cid in sorted(self._chunk_index):
            parts = self._chunk_index[cid]
            t = np.concatenate([p[0] for p in parts])
            o = np.concatenate([p[1] for p in parts])
            order = np.argsort(t, kind="stable")
            offsets[cid] = pos
            block = _message_index(cid, t[order], o[order])
            blocks.append(block)
            pos += len(block)
        index_data = b"".join(blocks)
        self._write(index_data)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time, chunk_start_offset=start,
            chunk_length=length, message_index_offsets=offsets,
            message_index_length=len(index_data), compression="zstd",
            compressed_size=len(compressed), uncompressed_size=len(data)))
        self._n_chunks += 1
        self._chunk_parts, self._chunk_len = [], 0
        self._chunk_t0, self._chunk_t1 = None, 0
        self._chunk_index = defaultdict(list)

    def flush(self) -> None:
        """Close the open chunk (if any) and flush the stream to the operating system."""
        self._finish_chunk()
        self._out.flush()

    # ------------------------------------------------------------------ end
    def finish(self) -> None:
        """Write the summary and footer; the stream is flushed, not closed."""
        if self._finished:
            return
        self._finish_chunk()
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        b = RecordBuilder()
        groups: list[SummaryOffset] = []

        def group(opcode: Opcode, records: Sequence) -> None:  # noqa: ANN001
            start = b.count
            for r in records:
                r.write(b)
            if records:
                groups.append(SummaryOffset(group_opcode=int(opcode),
                                            group_start=summary_start + start,
                                            group_length=b.count - start))

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [Statistics(
            message_count=self._n_messages, schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes), chunk_count=self._n_chunks,
            message_start_time=int(self._t_first or 0), message_end_time=int(self._t_last),
            channel_message_counts=dict(self._counts))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + b.count
        for g in groups:
            g.write(b)
        summary = b.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                     offset_start), crc)
        self._write(summary)
        self._write_record(Footer(summary_start=summary_start,
                                  summary_offset_start=offset_start, summary_crc=crc))
        self._write(MAGIC)
        self._out.flush()
        self._finished = True

    @property
    def message_counts(self) -> dict[int, int]:
        return dict(self._counts)
