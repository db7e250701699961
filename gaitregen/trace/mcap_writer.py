"""The MCAP records of a trace, written with a message path of one ``struct.pack``.

``McapWriter`` is the parts of ``mcap.writer.Writer`` a trace uses (``Writer.add_message`` costs
about 4 us a message in pure Python, a third of the 1 kHz loop's trace cost); the records and
their order are those of ``Writer`` (ZSTD chunks, message indexes, CRCs, schemas and channels
repeated in the summary, statistics, summary offsets), byte for byte when its chunks are closed
at the same points and compressed at the same level (:data:`ZSTD_LEVEL`; checked by the
tests). When to close a chunk is the caller's decision
(``TraceWriter``).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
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
from mcap.writer import MCAP0_MAGIC

MESSAGE_RECORD_OVERHEAD = 31
"""[bytes] of an MCAP Message record besides its data (opcode, length, channel, sequence, times)."""

MESSAGE_RECORD = struct.Struct("<BQHIQQ")
"""MCAP Message record up to its data: opcode, record length, channel id, sequence, log time,
publish time."""
assert MESSAGE_RECORD.size == MESSAGE_RECORD_OVERHEAD

SEQUENCE_AND_TIMES = struct.Struct("<IQQ")
"""A Message record's sequence, log time and publish time (at byte 11 of the record)."""

_CHUNK_HEAD = struct.Struct("<BQQQQII4sQ")
"""An MCAP Chunk record up to its records: opcode, record length, message start and end times,
uncompressed size and CRC, the compression ("zstd", length-prefixed), the records' length."""

ZSTD_LEVEL = 1
"""The chunks' zstd level: on a trace's chunks level 1 takes ~60 % of level 3's time (mcap's
Writer calls ``zstandard.compress``, level 3) for ~1 % more bytes."""

_ZSTD = zstandard.ZstdCompressor(level=ZSTD_LEVEL)   # one compressor instead of one per chunk


class McapWriter:
    """What ``TraceWriter`` needs of ``mcap.writer.Writer``, with a fast ``add_message``.

    The records, their contents and their order are those of ``Writer(stream,
    chunk_size=<never reached>, compression=ZSTD)`` with its defaults (all indexes, CRCs but no
    data-section CRC, schemas and channels repeated in the summary, statistics, summary offsets)
    whose chunks are closed by ``flush()`` at the same points: the same bytes (tests). Schemas
    and channels go into the open chunk, as ``Writer`` puts them. Chunks are closed only by
    ``flush()`` and ``finish()``; the caller decides when.
    """

    def __init__(self, stream, profile: str, library: str):
        self._stream = stream
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._chunk = bytearray()       # records of the open chunk
        # of the open chunk, per channel: its MessageIndex entries (log time, offset in the
        # chunk) as the record's little-endian uint64 pairs
        self._message_indexes: dict[int, bytearray] = {}
        self.chunk_messages = 0
        self._chunk_start_ns = self._chunk_end_ns = 0
        self._message_counts: dict[int, int] = {}   # per channel, in order of first message
        self._message_count = 0
        self._start_ns = self._end_ns = 0
        stream.write(MCAP0_MAGIC)
        self._write_record(Header(profile, library))

    @property
    def chunk_bytes(self) -> int:
        """[bytes] of the records in the open chunk (uncompressed)."""
        return len(self._chunk)

    def _write_record(self, record) -> int:
        """Write one record to the file; returns its length [bytes]."""
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._stream.write(data)
        return len(data)

    @staticmethod
    def _record_bytes(record) -> bytes:
        builder = RecordBuilder()
        record.write(builder)
        return builder.end()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._stream.tell()
        length = self._write_record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._chunk += self._record_bytes(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id, metadata={})
        self._channels.append(channel)
        self._chunk += self._record_bytes(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time_ns: int, sequence: int, data: bytes) -> None:
        """One Message record (publish time = log time) into the open chunk."""
        chunk = self._chunk
        self._chunk_start_ns = (min(self._chunk_start_ns, log_time_ns) if self.chunk_messages
                                else log_time_ns)
        self._chunk_end_ns = max(self._chunk_end_ns, log_time_ns)
        index = self._message_indexes.get(channel_id)
        if index is None:
            index = self._message_indexes[channel_id] = bytearray()
        index += _INDEX_ENTRY.pack(log_time_ns, len(chunk))
        chunk += MESSAGE_RECORD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence,
                                      log_time_ns, log_time_ns)
        chunk += data
        self.chunk_messages += 1
        self._start_ns = min(self._start_ns, log_time_ns) if self._message_count else log_time_ns
        self._end_ns = max(self._end_ns, log_time_ns)
        self._message_counts[channel_id] = self._message_counts.get(channel_id, 0) + 1
        self._message_count += 1

    def add_records(self, records: bytes, log_time_ns: int,
                    entries: Sequence[tuple[int, int]]) -> None:
        """Message records built by the caller (``StateFrame``), all at ``log_time_ns``,
        appended as ``add_message`` would append them one by one: ``entries`` (channel id,
        offset of the record in ``records``) in order."""
        chunk = self._chunk
        base = len(chunk)
        chunk += records
        if self.chunk_messages:
            self._chunk_start_ns = min(self._chunk_start_ns, log_time_ns)
            self._chunk_end_ns = max(self._chunk_end_ns, log_time_ns)
        else:
            self._chunk_start_ns = self._chunk_end_ns = log_time_ns
        if self._message_count:
            self._start_ns = min(self._start_ns, log_time_ns)
            self._end_ns = max(self._end_ns, log_time_ns)
        else:
            self._start_ns = self._end_ns = log_time_ns
        counts, indexes = self._message_counts, self._message_indexes
        for channel_id, offset in entries:
            index = indexes.get(channel_id)
            if index is None:
                index = indexes[channel_id] = bytearray()
            index += _INDEX_ENTRY.pack(log_time_ns, base + offset)
            counts[channel_id] = counts.get(channel_id, 0) + 1
        self.chunk_messages += len(entries)
        self._message_count += len(entries)

    def add_staged(self, records, earliest: int, latest: int, messages: int,
                   channels: Sequence[int], counts: Sequence[int], entries) -> None:
        """Message records built and indexed by the caller (``writer.RowWriter``): ``records``
        appended to the open chunk, ``messages`` of them logged from ``earliest`` to ``latest``
        [ns]; ``entries`` (a memoryview of bytes) their MessageIndex entries
        (:data:`_INDEX_ENTRY`, offsets counted from the chunk's start), ``counts[i]`` of them
        for ``channels[i]`` after those of the channels before it, each channel once, in the
        order of its first message. As :meth:`add_records` of each record in turn."""
        self._chunk += records
        if self.chunk_messages:
            self._chunk_start_ns = min(self._chunk_start_ns, earliest)
            self._chunk_end_ns = max(self._chunk_end_ns, latest)
        else:
            self._chunk_start_ns, self._chunk_end_ns = earliest, latest
        if self._message_count:
            self._start_ns = min(self._start_ns, earliest)
            self._end_ns = max(self._end_ns, latest)
        else:
            self._start_ns, self._end_ns = earliest, latest
        totals, indexes = self._message_counts, self._message_indexes
        at = 0
        for channel_id, count in zip(channels, counts):
            end = at + 16 * count
            index = indexes.get(channel_id)
            if index is None:
                indexes[channel_id] = bytearray(entries[at:end])
            else:
                index += entries[at:end]
            totals[channel_id] = totals.get(channel_id, 0) + count
            at = end
        self.chunk_messages += messages
        self._message_count += messages

    def flush(self) -> None:
        """Close the open chunk (if it holds a message) and flush the stream."""
        self._write_chunk()
        self._stream.flush()

    def _write_chunk(self) -> None:
        if not self.chunk_messages:
            return
        records = self._chunk
        compressed = _ZSTD.compress(records)
        # the Chunk record as mcap.records.Chunk.write writes it, in one struct
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, _CHUNK_HEAD.size - 9 + len(compressed),
                                self._chunk_start_ns, self._chunk_end_ns, len(records),
                                zlib.crc32(records), 4, b"zstd", len(compressed))
        stream = self._stream
        chunk_start = stream.tell()
        chunk_length = len(head) + len(compressed)
        index_start = chunk_start + chunk_length
        # the chunk and its message indexes in one write
        offsets, parts, position = {}, [head, compressed], index_start
        for channel_id, entries in self._message_indexes.items():
            offsets[channel_id] = position
            parts += (_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(entries), channel_id,
                                       len(entries)), entries)
            position += _INDEX_HEAD.size + len(entries)
        stream.write(b"".join(parts))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start_ns, message_end_time=self._chunk_end_ns,
            chunk_start_offset=chunk_start, chunk_length=chunk_length,
            message_index_offsets=offsets, message_index_length=position - index_start,
            compression="zstd", compressed_size=len(compressed),
            uncompressed_size=len(records)))
        self._chunk = bytearray()
        self._message_indexes = {}
        self.chunk_messages = 0
        self._chunk_start_ns = self._chunk_end_ns = 0

    def finish(self) -> None:
        """Close the open chunk, write the summary and the footer (``Writer.finish``)."""
        self._write_chunk()
        stream = self._stream
        self._write_record(DataEnd(0))
        summary_start = stream.tell()
        summary = RecordBuilder()
        offsets = []

        def group(opcode, records) -> None:
            start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=summary.count - start))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=0, channel_count=len(self._channels),
            channel_message_counts=self._message_counts, chunk_count=len(self._chunk_indexes),
            message_count=self._message_count, message_end_time=self._end_ns,
            message_start_time=self._start_ns, metadata_count=len(self._metadata_indexes),
            schema_count=len(self._schemas))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        summary_data = summary.end()
        summary_crc = zlib.crc32(summary_data)
        summary_crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4,
                                             0 if not summary_data else summary_start,
                                             summary_offset_start), summary_crc)
        stream.write(summary_data)
        self._write_record(Footer(summary_start=0 if not summary_data else summary_start,
                                  summary_offset_start=summary_offset_start,
                                  summary_crc=summary_crc))
        stream.write(MCAP0_MAGIC)


_INDEX_ENTRY = struct.Struct("<QQ")
"""One MessageIndex entry: log time [ns], offset of the Message record in the chunk [bytes]."""

_INDEX_HEAD = struct.Struct("<BQHI")
"""An MCAP MessageIndex record up to its entries: opcode, record length, channel id, the
entries' length [bytes]."""
