"""``TraceWriter``: one run's trace, with chunks closed by simulated time.

- log time = publish time = simulated time [ns]; every state and event message also carries
  ``t``, the simulated time [s], so Foxglove can plot against it instead of a 1970 timeline;
- one channel per topic in ``TOPIC_SCHEMAS`` plus ``/tf`` (``TF_TOPIC``), all registered when
  the file is opened, so an empty topic is still listed;
- metadata records written first: whatever the caller passes (the scenario text as run, the
  package version, the model hash, the joint names);
- ZSTD chunks, each closed before it would pass ``CHUNK_SIZE`` bytes or as soon as its latest
  message is ``max_chunk_interval`` of log time past the latest one already on disk, and then
  handed to the operating system at once. So after every write, the messages not yet on disk
  span less than ``max_chunk_interval``: that is all a SIGKILL loses, and ``gaitregen recover``
  (``gaitregen.trace.recover``) rebuilds a finished file from the complete chunks. SIGINT and
  SIGTERM are held back while a chunk or the summary is being written, so an interrupt (whose
  KeyboardInterrupt closes the file normally) never tears a record.

The file holds no wall-clock time: the same messages give a byte-identical file. The records
are written by ``mcap_writer.McapWriter``, the messages encoded by ``wire``; ``StateFrame``
writes the state messages of one time in one pass.
"""

from __future__ import annotations

import _signal
import contextlib
import math
import os
import signal
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Self

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from mcap.opcode import Opcode

from gaitregen import __version__
from gaitregen.trace.mcap_writer import (
    MESSAGE_RECORD,
    MESSAGE_RECORD_OVERHEAD,
    SEQUENCE_AND_TIMES,
    McapWriter,
)
from gaitregen.trace.schema import (
    EXTRA_FIELD,
    FRAME_TRANSFORMS_SCHEMA,
    MESSAGES,
    RENAMED,
    TF_TOPIC,
    TOPIC_SCHEMAS,
    WORLD_FRAME,
)
from gaitregen.trace.wire import (
    FixedEncoder,
    FrameTransformsEncoder,
    encode_message,
    timestamp_field,
)

CHUNK_SIZE = 64 * 1024
"""[bytes] uncompressed size after which a chunk is written out (small: little lost on a kill)."""

MAX_CHUNK_INTERVAL = 0.08
"""[s] of log (simulated) time a killed writer may lose at most (see the module docstring).
A killed run may lose at most 0.1 s of what it simulated. Besides the messages not
yet on disk, the run has simulated up to 11 ms it has not written at all (the 10 ms reference
period between two state frames, plus the 1 ms control tick by which a frame's time label lags
``d.time``): 0.08 + 0.011 < 0.1 s."""


@dataclass
class TopicChannel:
    """A topic's channel in the file and how its messages are checked and encoded."""

    topic: str
    id: int
    message_class: type
    required: frozenset[str]
    known: frozenset[str]
    open_ended: bool
    renamed: dict[str, str]
    sequence: int = 0
    fast: FixedEncoder | None = None


class TraceWriter:
    """Writes one run's trace; use as a context manager or call ``close()``.

    Args:
        path: the ``.mcap`` file to create (overwritten if it exists).
        metadata: MCAP metadata records, name -> {key: value} (strings only), written first;
            e.g. ``{"scenario": {"toml": ...},
            "gaitregen": {"version": ..., "model_sha256": ...}}``.
        max_chunk_interval: [s] of simulated (log) time after which the open chunk is written
            out even if it is smaller than ``CHUNK_SIZE``; a killed writer loses the messages of
            less than this. ``math.inf``: chunks closed by size only.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: Mapping[str, Mapping[str, str]],
        *,
        max_chunk_interval: float = MAX_CHUNK_INTERVAL,
    ):
        for name, record in metadata.items():
            if not isinstance(name, str) or not all(
                isinstance(k, str) and isinstance(v, str) for k, v in record.items()
            ):
                raise TypeError(f"trace metadata {name!r}: names, keys and values must be str")
        if not max_chunk_interval > 0.0:
            raise ValueError(f"max_chunk_interval must be > 0 s, got {max_chunk_interval!r}")
        self._interval_ns = (
            math.inf if math.isinf(max_chunk_interval) else round(max_chunk_interval * 1e9)
        )
        self._stream = open(path, "wb")  # noqa: SIM115 - owned until close()
        self._closed = False
        self._latest_ns: int | None = None  # latest log time written
        self._on_disk_ns: int | None = None  # latest log time handed to the OS (or the first)
        self._body_names: tuple[str, ...] = ()
        # called before any record but a StateFrame's (and before closing): a holder of frames
        # writes them first, so the file keeps the order of the times
        self.before_write: Callable[[], None] | None = None
        self._tf_encoder: FrameTransformsEncoder | None = None
        try:
            self._writer = McapWriter(self._stream, profile="", library=f"gaitregen {__version__}")
            for name, record in metadata.items():
                self._writer.add_metadata(name, dict(record))
            self._channels = self._register_channels()
            self._tf_channel = self._writer.register_channel(
                TF_TOPIC, "protobuf",
                self._writer.register_schema(
                    FrameTransforms.DESCRIPTOR.full_name, "protobuf", FRAME_TRANSFORMS_SCHEMA
                ),
            )
            self._tf_sequence = 0
            self._stream.flush()  # header and metadata on disk before the first chunk
        except BaseException:
            self._stream.close()
            raise

    def _register_channels(self) -> dict[str, TopicChannel]:
        schema_ids: dict[str, int] = {}
        channels = {}
        for topic, (schema_name, schema) in TOPIC_SCHEMAS.items():
            message_class, descriptor_set = MESSAGES[schema_name]
            if schema_name not in schema_ids:
                schema_ids[schema_name] = self._writer.register_schema(
                    schema_name, "protobuf", descriptor_set
                )
            channels[topic] = TopicChannel(
                topic=topic,
                id=self._writer.register_channel(topic, "protobuf", schema_ids[schema_name]),
                message_class=message_class,
                required=frozenset(schema["required"]) - {"t"},
                known=frozenset(schema["properties"]) - {"t"},
                open_ended=schema["additionalProperties"],
                renamed=RENAMED[schema_name],
                fast=(None if schema["additionalProperties"] or RENAMED[schema_name]
                      else FixedEncoder.for_message(message_class)),
            )
        return channels

    def write(self, topic: str, time_s: float, message: Mapping[str, Any]) -> None:
        """Write one message at simulated time ``time_s`` [s].

        ``message`` holds the schema's fields except ``t``, which is added here. Numpy arrays
        and scalars are accepted (lists of floats are the fastest); None and non-finite floats
        as described in ``gaitregen.trace.wire``.

        Raises:
            KeyError: unknown topic. ValueError: fields missing or not in the schema, time
            negative or not finite, or the writer is closed. TypeError: a value of the wrong
            type (e.g. text for a number). (All programming errors.)
        """
        if self.before_write is not None:
            self.before_write()
        channel = self._channels.get(topic)
        if channel is None:
            raise KeyError(f"unknown trace topic {topic!r}; known: {', '.join(TOPIC_SCHEMAS)}")
        log_time_ns = self._check_time(topic, time_s)
        keys = message.keys()
        if channel.open_ended:
            if not channel.required <= keys or "t" in keys or EXTRA_FIELD in keys:
                self._mismatch(channel, keys)
        elif keys != channel.known and not (channel.required <= keys <= channel.known):
            self._mismatch(channel, keys)
        data = encode_message(channel, time_s, message)
        self._add(channel.id, channel.sequence, log_time_ns, data)
        channel.sequence += 1

    @staticmethod
    def _mismatch(channel: TopicChannel, keys) -> None:
        missing = channel.required - keys
        unexpected = keys & {"t", EXTRA_FIELD} if channel.open_ended else keys - channel.known
        raise ValueError(
            f"{channel.topic}: message does not match the schema: missing {sorted(missing)}, "
            f"unexpected {sorted(unexpected)} ('t' is added by the writer)"
        )

    def write_body_poses(
        self,
        time_s: float,
        names: Sequence[str],
        positions: Any,
        quaternions_wxyz: Any,
    ) -> None:
        """Write the pose of each body in MuJoCo's world at simulated time ``time_s`` [s].

        One ``foxglove.FrameTransforms`` message on ``/tf`` with one ``FrameTransform`` per
        body: parent frame ``"world"``, child frame = the body's name.

        Args:
            names: body names, one per row of ``positions``; the encoding for a list of names is
                prepared once and reused while the same names come back.
            positions: (n, 3) body origins in MuJoCo's world [m] (e.g. ``d.xpos[1:]``).
            quaternions_wxyz: (n, 4) body orientations in MuJoCo's world, unit quaternions in
                MuJoCo's (w, x, y, z) order (``d.xquat[1:]``); written in Foxglove's (x, y, z, w)
                order.

        Raises:
            ValueError: shapes do not match the names, bad time, or the writer is closed.
        """
        if self.before_write is not None:
            self.before_write()
        log_time_ns = self._check_time(TF_TOPIC, time_s)
        if self._tf_encoder is None or tuple(names) != self._body_names:
            self._body_names = tuple(names)
            self._tf_encoder = FrameTransformsEncoder(WORLD_FRAME, self._body_names)
        positions = np.asarray(positions, dtype=float)
        quaternions = np.asarray(quaternions_wxyz, dtype=float)
        count = len(self._body_names)
        if positions.shape != (count, 3) or quaternions.shape != (count, 4):
            raise ValueError(
                f"{TF_TOPIC}: {count} names need positions of shape ({count}, 3) and "
                f"quaternions of shape ({count}, 4), got {positions.shape} and {quaternions.shape}"
            )
        data = self._tf_encoder.encode(log_time_ns, positions, quaternions)
        self._add(self._tf_channel, self._tf_sequence, log_time_ns, data)
        self._tf_sequence += 1

    def state_frame(self, messages: Sequence[tuple[str, Mapping[str, int | str]]],
                    body_names: Sequence[str] | None = None) -> StateFrame:
        """A :class:`StateFrame` for state ``messages`` (topic, {field: array length, 0 for a
        double, or ``str`` for a string}) and, with ``body_names``, the ``/tf`` poses."""
        return StateFrame(self, messages, body_names)

    def _check_time(self, topic: str, time_s: float) -> int:
        """``time_s`` [s] as log time [ns], after checking the writer is open and the time valid."""
        if self._closed:
            raise ValueError(f"trace is closed; cannot write {topic}")
        if not (math.isfinite(time_s) and time_s >= 0.0):
            raise ValueError(f"{topic}: time must be finite and >= 0 s, got {time_s!r}")
        return round(time_s * 1e9)

    def _add(self, channel_id: int, sequence: int, log_time_ns: int, data: bytes) -> None:
        writer = self._writer
        if writer.chunk_messages and writer.chunk_bytes + MESSAGE_RECORD_OVERHEAD + len(data) \
                > CHUNK_SIZE:
            self._write_out_chunk()
        writer.add_message(channel_id, log_time_ns, sequence, data)
        self._after_add(log_time_ns)

    @property
    def closing_time_ns(self) -> float:
        """[ns] the log time from which a message written closes the open chunk (and hands it
        to the OS): a caller holding messages back writes them before one of this time, and so
        loses no more on a kill than the writer would (-inf before the first message)."""
        if self._on_disk_ns is None:
            return -math.inf
        return self._on_disk_ns + self._interval_ns

    def _after_add(self, log_time_ns: int) -> None:
        """After a message at ``log_time_ns``: close the chunk once it spans the interval."""
        if self._latest_ns is None or log_time_ns > self._latest_ns:
            self._latest_ns = log_time_ns
        if self._on_disk_ns is None:
            self._on_disk_ns = log_time_ns
        elif self._latest_ns - self._on_disk_ns >= self._interval_ns:
            self._write_out_chunk()

    def _write_out_chunk(self) -> None:
        """Close the open chunk and hand it (and everything before it) to the OS."""
        with signals_held():
            self._writer.flush()
            self._on_disk_ns = self._latest_ns

    def close(self) -> None:
        """Finish the file (summary and indexes) and close it. Safe to call more than once."""
        if self._closed:
            return
        if self.before_write is not None:
            self.before_write()
        self._closed = True
        try:
            with signals_held():
                self._writer.finish()
        finally:
            self._stream.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class StateFrame:
    """The state messages of one time written in one pass: the same bytes as ``write`` of each
    message in turn and ``write_body_poses`` after them, at a quarter of the cost.

    Made once per run for fixed topics and fields (:meth:`TraceWriter.state_frame`). Each
    :meth:`write` takes one float vector, :attr:`values`, filled by the caller at the slices
    :meth:`slot` names; per shape (which messages are present, the strings, the length of the
    ``/tf`` timestamp) the messages' bytes are kept as a template with the offsets of every
    double, so a write is one numpy scatter into the template, the record headers and one
    append to the open chunk. A chunk closes where it would close for the same messages
    written one by one (the time interval is checked after the first message of the frame;
    a frame that would pass ``CHUNK_SIZE`` is added message by message).
    """

    def __init__(self, writer: TraceWriter, messages, body_names=None):
        self._writer = writer
        self._messages = []          # (channel, fields) per message
        self._slots: dict[tuple[str, str], slice] = {}
        size = 0
        for topic, fields in messages:
            channel = writer._channels.get(topic)
            if channel is None or channel.fast is None:
                raise ValueError(f"{topic}: not a state topic a frame can write")
            if set(fields) != channel.known:
                raise ValueError(f"{topic}: a frame writes every field: {sorted(channel.known)}")
            start = size
            size += 1                                        # t
            for name, _, _ in channel.fast.fields:
                length = fields[name]
                if length is str:
                    continue
                self._slots[(topic, name)] = slice(size, size + max(length, 1))
                size += max(length, 1)
            self._messages.append((channel, dict(fields), start))
        self._body_names = tuple(body_names) if body_names is not None else None
        if self._body_names is not None:
            self._tf = FrameTransformsEncoder(WORLD_FRAME, self._body_names)
            self._tf_start = size
            size += 7 * len(self._body_names)
        self.values = np.zeros(size)
        self._layouts: dict[tuple, tuple] = {}
        self._run_plans: dict[tuple, tuple] = {}   # per shape: write_many's header offsets
        self.frames_written = 0   # frames whose messages are all in the file's chunks

    def slot(self, topic: str, field: str) -> slice:
        """Where ``values`` holds ``field`` of ``topic``."""
        return self._slots[(topic, field)]

    @property
    def poses(self) -> np.ndarray:
        """``values``' /tf part, (bodies, 7): x y z, then the quaternion as x y z w."""
        return self.values[self._tf_start:].reshape(len(self._body_names), 7)

    def _layout(self, key: tuple) -> tuple:
        present, strings, stamp_length = key
        data, value_index, byte_index, headers = bytearray(), [], [], []
        text = iter(strings)
        for (channel, fields, start), here in zip(self._messages, present):
            if not here:
                continue
            lengths = {name: (next(text) if length is str else length)
                       for name, length in fields.items()}
            body, offsets = channel.fast.layout(lengths)
            record = len(data)
            data += MESSAGE_RECORD.pack(Opcode.MESSAGE, 22 + len(body), channel.id, 0, 0, 0)
            doubles = [start]                                 # t
            for name, _, _ in channel.fast.fields:
                length = fields[name]
                if length is not str:
                    doubles += range(self._slots[(channel.topic, name)].start,
                                     self._slots[(channel.topic, name)].stop)
            value_index += doubles
            byte_index += [record + MESSAGE_RECORD_OVERHEAD + o for o in offsets]
            headers.append((channel, record, start))
            data += body
        tf = None
        if self._body_names is not None:
            template, stamps, doubles = self._tf.template(stamp_length)
            record = len(data)
            data += MESSAGE_RECORD.pack(Opcode.MESSAGE, 22 + len(template),
                                         self._writer._tf_channel, 0, 0, 0)
            base = record + MESSAGE_RECORD_OVERHEAD
            data += template.tobytes()
            count = len(self._body_names)
            value_index += range(self._tf_start, self._tf_start + 7 * count)
            byte_index += (base + doubles.reshape(-1, 8)[:, 0]).tolist()
            tf = (record, base + stamps)
        bytes_index = (np.asarray(byte_index)[:, None] + np.arange(8)).ravel()
        layout = (np.frombuffer(bytes(data), dtype=np.uint8).copy(),
                  np.asarray(value_index), bytes_index, headers, tf)
        self._layouts[key] = layout
        return layout

    def write(self, time_s: float, present: Sequence[bool], strings: Sequence[str],
              values: np.ndarray | None = None) -> None:
        """Write the frame at simulated time ``time_s`` [s]: the messages whose ``present`` is
        true (in the order they were given), ``strings`` their string fields in order, the
        numbers from ``values`` (laid out as :attr:`values`; default: :attr:`values` itself;
        its time slots are overwritten)."""
        writer = self._writer
        log_time_ns = writer._check_time("state frame", time_s)
        stamp = timestamp_field(log_time_ns)
        key = (tuple(present), tuple(strings), len(stamp))
        layout = self._layouts.get(key) or self._layout(key)
        data, value_index, byte_index, headers, tf = layout
        if values is None:
            values = self.values
        for _, _, start in headers:
            values[start] = time_s
        data[byte_index] = values[value_index].view(np.uint8)
        entries = []
        for channel, record, _ in headers:
            SEQUENCE_AND_TIMES.pack_into(data, record + 11, channel.sequence, log_time_ns,
                                          log_time_ns)
            channel.sequence += 1
            entries.append((channel.id, record))
        if tf is not None:
            record, stamps = tf
            SEQUENCE_AND_TIMES.pack_into(data, record + 11, writer._tf_sequence, log_time_ns,
                                          log_time_ns)
            writer._tf_sequence += 1
            data[stamps] = np.frombuffer(stamp, dtype=np.uint8)
            entries.append((writer._tf_channel, record))
        self._add_frame(data.tobytes(), log_time_ns, entries)
        self.frames_written += 1

    def write_many(self, times: Sequence[float], values: np.ndarray,
                   present: Sequence[Sequence[bool]], strings: Sequence[Sequence[str]],
                   encoder=None) -> None:
        """:meth:`write` of each frame in turn (the same bytes): at ``times`` [s], the numbers
        from the rows of ``values`` (frames x at least the size of :attr:`values`, floats;
        numpy's path overwrites its time slots), ``present`` and ``strings`` one per frame. The
        frames of one shape in a row are made at once: by ``encoder`` if given
        (compiled.CompiledTicks.frame_encoder: called once per shape with the frame's template
        and offsets, it gives the function that fills the frames), else by numpy."""
        writer = self._writer
        times = [float(t) for t in times]
        if times and not (math.isfinite(sum(times)) and min(times) >= 0.0):
            for t in times:   # the first bad one, as write() names it
                writer._check_time("state frame", t)
        if writer._closed:
            raise ValueError("trace is closed; cannot write state frame")
        log_times = [round(t * 1e9) for t in times]   # TraceWriter._check_time's
        stamps = [timestamp_field(ns) for ns in log_times]
        keys = [(p if type(p) is tuple else tuple(p), s if type(s) is tuple else tuple(s),
                 len(stamp)) for p, s, stamp in zip(present, strings, stamps)]
        first, count = 0, len(keys)
        while first < count:
            end = first + 1
            while end < count and keys[end] == keys[first]:
                end += 1
            self._write_run(keys[first], times[first:end], log_times[first:end],
                            stamps[first:end], values[first:end], encoder)
            first = end

    def _write_run(self, key, times, log_times, stamps, values, encoder) -> None:
        """Frames of one shape ``key``, in order (:meth:`write_many`)."""
        writer = self._writer
        data, value_index, byte_index, headers, tf = self._layouts.get(key) or self._layout(key)
        plan = self._run_plans.get(key)
        if plan is None:
            plan = self._run_plans[key] = self._run_plan(key, encoder)
        head_at, starts, entries, encode = plan
        k = len(times)
        channels = [channel for channel, _, _ in headers]
        first = [channel.sequence for channel in channels]
        for channel in channels:
            channel.sequence += k
        if tf is not None:
            first.append(writer._tf_sequence)
            writer._tf_sequence += k
        if encode is not None:
            block = encode(values, times, first, log_times, b"".join(stamps))
        else:
            block = np.empty((k, data.size), dtype=np.uint8)
            block[:] = data
            values[:, starts] = np.asarray(times)[:, None]
            block[:, byte_index] = np.ascontiguousarray(values[:, value_index]).view(np.uint8)
            if tf is not None:
                block[:, tf[1]] = np.frombuffer(b"".join(stamps),
                                                dtype=np.uint8).reshape(k, 1, -1)
            stamped = np.empty((k, len(first)), dtype=_SEQUENCE_AND_TIMES_DTYPE)
            stamped["sequence"] = np.asarray(first) + np.arange(k)[:, None]
            stamped["log"] = stamped["publish"] = np.asarray(log_times)[:, None]
            block[:, head_at] = stamped.view(np.uint8).reshape(k, -1)
        # the frames as one buffer, sliced without copies (each slice is copied once, into the chunk)
        records, size = memoryview(block).cast("B"), block.shape[1]
        mcap, interval = writer._writer, writer._interval_ns
        first = 0
        while first < k:
            # the frames from ``first`` on that close no chunk, as _add_frame would add them
            end, chunk_bytes = first, mcap.chunk_bytes
            latest, on_disk = writer._latest_ns, writer._on_disk_ns
            while end < k and chunk_bytes + size <= CHUNK_SIZE:
                log_time_ns = log_times[end]
                if latest is None or log_time_ns > latest:
                    latest_after = log_time_ns
                else:
                    latest_after = latest
                if on_disk is None:
                    on_disk = log_time_ns
                elif latest_after - on_disk >= interval:
                    break
                latest, chunk_bytes, end = latest_after, chunk_bytes + size, end + 1
            if end > first:
                mcap.add_frames(records[first * size:end * size], size, log_times[first:end],
                                entries)
                writer._latest_ns, writer._on_disk_ns = latest, on_disk
                self.frames_written += end - first
            if end < k:   # this one closes a chunk (or passes CHUNK_SIZE)
                self._add_frame(records[end * size:(end + 1) * size], log_times[end], entries)
                self.frames_written += 1
                end += 1
            first = end

    def _run_plan(self, key, encoder) -> tuple:
        """For frames of shape ``key``: where each record's sequence and times go (bytes),
        the time slots, the records' (channel id, offset), and ``encoder``'s function for it
        (write_many), or None."""
        writer = self._writer
        data, value_index, byte_index, headers, tf = self._layouts[key]
        records = [record for _, record, _ in headers] + ([tf[0]] if tf is not None else [])
        head_at = (np.asarray(records)[:, None] + 11 + np.arange(SEQUENCE_AND_TIMES.size)).ravel()
        starts = [start for _, _, start in headers]
        entries = ([(channel.id, record) for channel, record, _ in headers]
                   + ([(writer._tf_channel, tf[0])] if tf is not None else []))
        encode = None
        if encoder is not None:
            offsets = byte_index.reshape(-1, 8)[:, 0]
            is_time = np.isin(value_index, starts)
            stamp_at = tf[1] if tf is not None else np.zeros((0, 0), dtype=np.int64)
            encode = encoder(data, value_index[~is_time], offsets[~is_time], offsets[is_time],
                             np.asarray(records) + 11, stamp_at[:, 0] if stamp_at.size else
                             stamp_at.ravel(), key[2] if tf is not None else 0)
        return head_at, starts, entries, encode

    def _add_frame(self, records: bytes, log_time_ns: int, entries) -> None:
        """One frame's message records (``entries``: channel id, offset in ``records``) to the
        open chunk, closing chunks where the messages written one by one would."""
        writer = self._writer
        ends = [record for _, record in entries[1:]] + [len(records)]
        mcap = writer._writer
        if mcap.chunk_bytes + len(records) > CHUNK_SIZE:
            for (channel_id, record), end in zip(entries, ends):   # as write() would
                if mcap.chunk_messages and mcap.chunk_bytes + end - record > CHUNK_SIZE:
                    writer._write_out_chunk()
                mcap.add_records(records[record:end], log_time_ns, [(channel_id, 0)])
                writer._after_add(log_time_ns)
            return
        first_end = ends[0]
        mcap.add_records(records[:first_end], log_time_ns, entries[:1])
        writer._after_add(log_time_ns)
        if len(entries) > 1:
            mcap.add_records(records[first_end:], log_time_ns,
                             [(c, r - first_end) for c, r in entries[1:]])
            writer._after_add(log_time_ns)


# SEQUENCE_AND_TIMES as a numpy record (write_many: the headers of many records at once)
_SEQUENCE_AND_TIMES_DTYPE = np.dtype([("sequence", "<u4"), ("log", "<u8"), ("publish", "<u8")])


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back (delivered on exit) so a record is never half written.

    A signal that came just before (its Python handler not yet run) is raised before the block
    starts, not inside it."""
    if not hasattr(signal, "pthread_sigmask"):  # Windows: nothing to hold back with
        yield
        return
    # _signal's function: signal.pthread_sigmask turns the returned mask into a set of enums,
    # ~100 us a call, here twice per chunk
    previous = None
    try:
        previous = _signal.pthread_sigmask(signal.SIG_BLOCK, _HELD_SIGNALS)
        _run_pending_handlers()
        yield
    finally:
        if previous is not None:
            _signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        else:   # raised as the mask was set: the handler of a signal that came before it
            _signal.pthread_sigmask(signal.SIG_UNBLOCK, _HELD_SIGNALS)


def _run_pending_handlers() -> None:
    """Nothing: entering a Python function runs the handlers of signals already received."""


_HELD_SIGNALS = (int(signal.SIGINT), int(signal.SIGTERM))

