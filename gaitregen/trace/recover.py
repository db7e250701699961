"""Rebuild a finished trace from one whose writer was killed (``gaitregen recover``).

A run killed with SIGKILL (or by the OOM killer, or a crash of the interpreter) never writes the
trace's summary and footer, and MCAP readers refuse such a file (the ``mcap`` reader raises
``RecordLengthLimitExceeded``, reading data as the footer it looks for). Every chunk ``TraceWriter``
closed is on disk, though: it hands each chunk to the operating system as soon as it closes it, at
least every ``MAX_CHUNK_INTERVAL`` of simulated time (``gaitregen.trace.writer``).

``recover_trace`` reads the file front to back, record by record, and copies what it can trust
into a new, finished MCAP file: the header's profile and library, the metadata, the attachments,
and every schema, channel and message of every complete chunk (chunk CRC checked). It stops at the
first record that is cut short or does not check out; what follows is the torn tail of the run and
is dropped. The summary, statistics and indexes are written anew. The input is only read.

The same input always gives the same output bytes.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from gaitregen.errors import GaitregenError
from gaitregen.trace.writer import CHUNK_SIZE

MAGIC = MCAP0_MAGIC
"""The 8 bytes every MCAP file starts (and a finished one ends) with."""

_RECORD_PREFIX = struct.Struct("<BQ")  # opcode (uint8), record length (uint64)


class RecoveryError(GaitregenError):
    """The input cannot be recovered or the output cannot be written; the message is one line
    naming the file and the problem."""


@dataclass(frozen=True)
class Recovery:
    """What ``recover_trace`` copied.

    Attributes:
        output: the finished file written.
        messages: messages copied.
        chunks: complete chunks they came from.
        start_time, end_time: [s] earliest and latest log (simulated) time copied, None if no
            message was.
        finished: the input already had its footer (nothing was lost).
        dropped_bytes: [bytes] at the end of the input that were not copied (the torn tail).
    """

    output: Path
    messages: int
    chunks: int
    start_time: float | None
    end_time: float | None
    finished: bool
    dropped_bytes: int


def default_output(trace: str | os.PathLike[str]) -> Path:
    """``TRACE.recovered.mcap`` next to ``TRACE.mcap``."""
    trace = Path(trace)
    stem = trace.name.removesuffix(".mcap")
    return trace.with_name(f"{stem}.recovered.mcap")


def recover_trace(
    trace: str | os.PathLike[str], output: str | os.PathLike[str] | None = None
) -> Recovery:
    """Copy every complete record of ``trace`` into ``output`` (default ``default_output``).

    Raises:
        RecoveryError: ``trace`` is missing, unreadable or not an MCAP file; ``output`` exists
            (it is never overwritten, so neither is the input) or cannot be written.
    """
    trace = Path(trace)
    output = default_output(trace) if output is None else Path(output)
    try:
        data = trace.read_bytes()
    except FileNotFoundError:
        raise RecoveryError(f"{trace}: no such file") from None
    except IsADirectoryError:
        raise RecoveryError(f"{trace}: is a directory, not a trace file") from None
    except OSError as error:
        raise RecoveryError(f"{trace}: cannot read: {error.strerror}") from None
    if not data.startswith(MAGIC):
        what = "empty" if not data else "does not start with the MCAP magic bytes"
        raise RecoveryError(f"{trace}: not an MCAP file ({what})")
    if output.exists() or output.is_symlink():
        raise RecoveryError(f"{output}: exists; remove it or choose another --out "
                            "(recovery never overwrites a file)")
    try:
        stream = open(output, "xb")  # noqa: SIM115 - closed below; 'x': never overwrite
    except OSError as error:
        raise RecoveryError(f"{output}: cannot create: {error.strerror}") from None
    try:
        with stream:
            recovery = _copy(data, stream, output)
    except BaseException:
        output.unlink(missing_ok=True)
        raise
    return recovery


def _copy(data: bytes, stream: io.BufferedWriter, output: Path) -> Recovery:
    writer: Writer | None = None
    schema_ids: dict[int, int] = {0: 0}  # input id -> output id (0: no schema)
    channel_ids: dict[int, int] = {}
    messages = chunks = 0
    start_ns = end_ns = None
    finished = False
    offset = len(MAGIC)  # end of the last record copied
    for opcode, body, end in _records(data, offset):
        try:
            records = _parse(opcode, body)
        except Exception:  # noqa: BLE001 - a complete record that does not parse (bad CRC,
            break  # zstd/lz4 errors of their own types, ...) is corrupt: the torn tail
        offset = end
        chunks += opcode == Opcode.CHUNK
        for record in records:
            if isinstance(record, Footer):
                finished = True
                break
            if writer is None:
                header = record if isinstance(record, Header) else Header(profile="", library="")
                writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
                writer.start(profile=header.profile, library=header.library)
            if isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding,
                                                               record.data)
            elif isinstance(record, Channel) and record.id not in channel_ids:
                channel_ids[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0),
                    dict(record.metadata))
            elif isinstance(record, Message) and record.channel_id in channel_ids:
                writer.add_message(channel_ids[record.channel_id], log_time=record.log_time,
                                   data=record.data, publish_time=record.publish_time,
                                   sequence=record.sequence)
                messages += 1
                start_ns = record.log_time if start_ns is None else min(start_ns, record.log_time)
                end_ns = record.log_time if end_ns is None else max(end_ns, record.log_time)
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name,
                                      record.media_type, record.data)
        if finished:
            break
    if writer is None:  # not even a complete header: an empty, valid file
        writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile="", library="")
    writer.finish()
    return Recovery(
        output=output, messages=messages, chunks=chunks,
        start_time=None if start_ns is None else start_ns / 1e9,
        end_time=None if end_ns is None else end_ns / 1e9,
        finished=finished, dropped_bytes=0 if finished else len(data) - offset,
    )


def _records(data: bytes, offset: int) -> Iterator[tuple[int, bytes, int]]:
    """(opcode, body, end offset) of each complete top-level record from ``offset`` on."""
    while offset + _RECORD_PREFIX.size <= len(data):
        opcode, length = _RECORD_PREFIX.unpack_from(data, offset)
        start = offset + _RECORD_PREFIX.size
        end = start + length
        if opcode == 0 or end > len(data):  # opcode 0 is reserved: zero-filled or garbage
            return
        yield opcode, data[start:end], end
        offset = end


_READERS = {Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema,
            Opcode.CHANNEL: Channel, Opcode.METADATA: Metadata, Opcode.ATTACHMENT: Attachment}


def _parse(opcode: int, body: bytes) -> list[Any]:
    """The records we copy in one top-level record: a chunk's schemas, channels and messages
    (CRC checked), or the record itself; [] for the rest (indexes, statistics, ...)."""
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.CHUNK:
        return breakup_chunk(Chunk.read(stream), validate_crc=True)
    if opcode == Opcode.MESSAGE:  # only inside chunks in our traces, but valid MCAP anywhere
        return [Message.read(stream, len(body))]
    reader = _READERS.get(opcode)
    return [reader.read(stream)] if reader is not None else []
