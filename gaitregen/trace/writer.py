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
writes the state messages of one time in one pass, and ``RowWriter`` the frames of many rows in
one compiled call per chunk (a traced run's captured rows).
"""

from __future__ import annotations

import _signal
import ctypes
import math
import os
import signal
from collections.abc import Callable, Mapping, Sequence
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
        if not max_chunk_interval >= 1e-9:
            raise ValueError(f"max_chunk_interval must be >= 1e-9 s (a log time step), got "
                             f"{max_chunk_interval!r}")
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
            self._close_chunk()

    def _close_chunk(self) -> None:
        """:meth:`_write_out_chunk` for a caller already holding the signals back."""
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
        self._bodies: dict[tuple, tuple] = {}   # per message and its strings (_layout)
        self.frames_written = 0   # frames whose messages are all in the file's chunks

    def slot(self, topic: str, field: str) -> slice:
        """Where ``values`` holds ``field`` of ``topic``."""
        return self._slots[(topic, field)]

    @property
    def poses(self) -> np.ndarray:
        """``values``' /tf part, (bodies, 7): x y z, then the quaternion as x y z w."""
        return self.values[self._tf_start:].reshape(len(self._body_names), 7)

    def row_writer(self, library, **layout) -> RowWriter:
        """A :class:`RowWriter` of this frame's frames from rows (``layout``: its keywords),
        written by ``library`` (the compiled loop's, ``loop_library.load()``)."""
        return RowWriter(self, library, **layout)

    def _layout(self, key: tuple) -> tuple:
        present, strings, stamp_length = key
        data, value_index, byte_index, headers = bytearray(), [], [], []
        text = iter(strings)
        for number, ((channel, fields, start), here) in enumerate(zip(self._messages, present)):
            if not here:
                continue
            texts = tuple(next(text) for length in fields.values() if length is str)
            message = self._bodies.get((number, texts))
            if message is None:   # the message's bytes and doubles, the same in every shape
                given = iter(texts)
                body, offsets = channel.fast.layout(
                    {name: (next(given) if length is str else length)
                     for name, length in fields.items()})
                doubles = [start]                                 # t
                for name, _, _ in channel.fast.fields:
                    if fields[name] is not str:
                        doubles += range(self._slots[(channel.topic, name)].start,
                                         self._slots[(channel.topic, name)].stop)
                message = self._bodies[(number, texts)] = (body, offsets, doubles)
            body, offsets, doubles = message
            record = len(data)
            data += MESSAGE_RECORD.pack(Opcode.MESSAGE, 22 + len(body), channel.id, 0, 0, 0)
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


class signals_held:   # used as a function: ``with signals_held():``
    """Hold SIGINT and SIGTERM back (delivered on exit) so a record is never half written.

    While the block runs, their Python handlers are replaced by one that only notes the signal;
    on exit the handlers are put back and each signal noted goes to its own handler. Blocking
    the signals in this thread would not do: the process's other threads (BLAS workers, say)
    receive them, and Python runs the handler in this thread at whatever bytecode comes next.
    A signal that came just before (its Python handler not yet run) is raised before the block
    starts, not inside it. Outside the main thread (whose handlers they are) it does nothing."""

    __slots__ = ("_noted", "_previous")

    def __enter__(self) -> None:
        self._previous = None
        _run_pending_handlers()
        noted = self._noted = []

        def note(signum, _frame) -> None:
            noted.append(signum)
        previous = []
        try:
            for signum in _HELD_SIGNALS:
                previous.append((signum, _signal.signal(signum, note)))
        except ValueError:   # not the main thread: its signals are not ours to hold
            for signum, handler in previous:
                _signal.signal(signum, handler)
            return
        except BaseException:   # a signal's handler before ours was in place
            for signum, handler in previous:
                _signal.signal(signum, handler)
            raise
        self._previous = previous

    def __exit__(self, *exc_info: object) -> None:
        previous = self._previous
        if previous is None:
            return
        for signum, handler in previous:
            _signal.signal(signum, handler)
        for signum in self._noted:   # in the order they came
            handler = dict(previous)[signum]
            if callable(handler):
                handler(signum, None)
            elif handler == signal.SIG_DFL:   # its default action, now
                signal.raise_signal(signum)


def _run_pending_handlers() -> None:
    """Nothing: entering a Python function runs the handlers of signals already received."""


_HELD_SIGNALS = (int(signal.SIGINT), int(signal.SIGTERM))



# RowWriter's io[] (the compiled gr_fw_write's; _loop.c): what it reads, then the same eleven
# as they are after the call at _IO_OUT + each, then what it staged
(_IO_CHUNK_SIZE, _IO_INTERVAL, _IO_CHUNK_BYTES, _IO_CHUNK_MESSAGES, _IO_HAS_LATEST, _IO_LATEST,
 _IO_HAS_ON_DISK, _IO_ON_DISK, _IO_FRAME, _IO_RECORD, _IO_EXCEED) = range(11)
_IO_OUT = 16
(_IO_STAGED, _IO_STAGED_MESSAGES, _IO_FIRST_NS, _IO_LAST_NS, _IO_ORDERED, _IO_NEED_FLAG,
 _IO_NEED_SUPPORT, _IO_NEED_STAMP, _IO_FRAMES_DONE) = range(32, 41)
_IO_ORDER = 48
_FW_CHANNELS, _FW_RECORDS = 32, 16
_IO_COUNT = _IO_ORDER + _FW_CHANNELS
_IO_SEQUENCE = _IO_COUNT + _FW_CHANNELS
_IO_SEQUENCE_OUT = _IO_SEQUENCE + _FW_RECORDS
_IO_THEN = _IO_SEQUENCE_OUT + _FW_RECORDS   # after a close: staged, messages, first, last, ordered
_IO_CLOSE_LATEST = _IO_THEN + 5
_IO_THEN_ORDER = _IO_THEN + 8
_IO_THEN_COUNT = _IO_THEN_ORDER + _FW_CHANNELS
_IO_SIZE = _IO_THEN_COUNT + _FW_CHANNELS
_FW_DONE, _FW_CLOSE, _FW_NEED_TEMPLATE, _FW_FULL, _FW_CLOSE_THEN = 0, 1, 2, 3, 4
_FW_BAD_TIME, _FW_BAD_SUPPORT = -1, -2
_FW_OPS = {"minus_scaled": 0, "scaled_difference": 1, "copy": 2}


class RowWriter:
    """A :class:`StateFrame`'s frames from rows of numbers, written by the compiled library
    (``_loop.c``'s ``gr_fw_write``) as far as the open chunk's records and indexes: the same
    bytes as :meth:`StateFrame.write` of each row in turn, with one call into C per chunk
    instead of the Python of each frame's records, index entries and chunk bounds.

    A row is laid out as :attr:`StateFrame.values`, with more columns after it: its time [s]
    at column ``time``, the frame's shape given by the column ``flag`` (the messages present:
    ``present[flag != 0]``) and the column ``support`` (the strings: ``strings[int(support)]``).
    ``ops`` (kind, out, a, b, w) compute columns of each row in place before it is written:
    ``"minus_scaled"`` out = a - w b, ``"scaled_difference"`` out = (a - b) w, ``"copy"`` out =
    a (running them twice gives the same row).

    :meth:`write` takes the rows gathered so far, always from the first (a capture buffer):
    it writes those from :attr:`written` on. :meth:`restart` when the buffer is emptied. What
    one call into C staged is added to the chunk and its counters committed with SIGINT and
    SIGTERM held, or not at all: an interrupt repeats that call's frames, and never loses or
    doubles one.
    """

    def __init__(self, frame: StateFrame, library, *, time: int, support: int, flag: int,
                 present: Mapping[bool, Sequence[bool]], strings: Sequence[Sequence[str]],
                 ops: Sequence[tuple[str, int, int, int, float]] = ()):
        self._frame = frame
        self._trace = writer = frame._writer
        self._lib = library
        self._present = {bool(k): tuple(v) for k, v in present.items()}
        self._time = time
        self._strings = [tuple(s) for s in strings]
        self._channels = [channel for channel, _, _ in frame._messages]
        self._slot = {channel.id: slot for slot, channel in enumerate(self._channels)}
        self._tf_slot = len(self._channels)
        if self._tf_slot + 1 > _FW_RECORDS:
            raise ValueError("state frame: too many messages for the compiled writer")
        kinds = np.array([_FW_OPS[kind] for kind, *_ in ops], dtype=np.intc)
        columns = np.array([(out, a, b) for _, out, a, b, _ in ops],
                           dtype=np.int_).reshape(-1, 3)
        weights = np.array([w for *_, w in ops], dtype=float)
        self._columns = 1 + max([frame.values.size - 1, time, support, flag,
                                 *columns.ravel().tolist()])
        out, a, b = (np.ascontiguousarray(columns[:, i]) for i in range(3))
        self._handle = library.gr_fw_new(CHUNK_SIZE, time, support, flag, len(self._strings),
                                          len(ops), kinds.ctypes.data, out.ctypes.data,
                                          a.ctypes.data, b.ctypes.data, weights.ctypes.data)
        if not self._handle:
            raise ValueError("state frame: the compiled writer refused the columns or ops")
        self._free = library.gr_fw_free
        self._call = library.gr_fw_write
        self._io = io = np.zeros(_IO_SIZE, dtype=np.int64)
        if library.gr_fw_io_size() != _IO_SIZE:
            raise OSError("_loop.c's frame writer has another io[] layout than trace/writer.py")
        io[_IO_CHUNK_SIZE] = CHUNK_SIZE
        io[_IO_INTERVAL] = -1 if math.isinf(writer._interval_ns) else writer._interval_ns
        self._io_at = io.ctypes.data
        self._views()

    def _views(self) -> None:
        """Views of the C writer's staged records and index entries (moved by a template)."""
        lib, handle = self._lib, self._handle
        entries = (ctypes.c_uint8 * (16 * lib.gr_fw_index_capacity(handle))).from_address(
            lib.gr_fw_packed(handle))
        self._entries = memoryview(entries).cast("B")
        staged = (ctypes.c_uint8 * lib.gr_fw_capacity(handle)).from_address(
            lib.gr_fw_staged(handle))
        self._staged = memoryview(staged).cast("B")

    def __del__(self) -> None:
        handle, self._handle = getattr(self, "_handle", None), None
        if handle:
            self._free(handle)

    @property
    def written(self) -> int:
        """Rows of the buffer whose frames are all in the file's chunks."""
        return int(self._io[_IO_FRAME])

    def restart(self) -> None:
        """The buffer was emptied: the next row given is its first."""
        self._io[_IO_FRAME:_IO_EXCEED + 1] = 0

    def write(self, rows: np.ndarray) -> None:
        """Write the frames of ``rows`` (float, frames x at least the row width, rows possibly
        spaced wider) from :attr:`written` on; their computed columns filled in place."""
        trace, frame, io = self._trace, self._frame, self._io
        if trace._closed:
            raise ValueError("trace is closed; cannot write state frame")
        if (rows.dtype != float or rows.ndim != 2 or rows.shape[1] < self._columns
                or rows.strides[1] != 8 or rows.strides[0] % 8):
            raise ValueError(f"state frame: rows of {self._columns} floats expected")
        k = len(rows)
        stride = rows.strides[0] // 8 if k > 1 else rows.shape[1]
        channels = self._channels
        sequences = [channel.sequence for channel in channels]
        sequences.append(trace._tf_sequence)
        count = len(sequences)
        io[_IO_SEQUENCE:_IO_SEQUENCE + count] = sequences
        mcap = trace._writer
        while True:
            latest, on_disk = trace._latest_ns, trace._on_disk_ns
            io[_IO_CHUNK_BYTES:_IO_ON_DISK + 1] = (
                mcap.chunk_bytes, mcap.chunk_messages, latest is not None, latest or 0,
                on_disk is not None, on_disk or 0)
            status = self._call(self._handle, rows.ctypes.data, k, stride, self._io_at)
            # what was staged added to the chunk, the chunk closed where the call said, and the
            # call's counters committed, or none of it (an interrupt before: the call is repeated
            # from the same state)
            with signals_held():
                staged = io[_IO_STAGED:_IO_ORDERED + 1].tolist()
                if staged[0]:
                    self._add(*staged)
                if status == _FW_CLOSE_THEN:   # the close, then the rest of its frame
                    trace._latest_ns = int(io[_IO_CLOSE_LATEST])
                    trace._close_chunk()
                    then = io[_IO_THEN:_IO_THEN + 5].tolist()
                    if then[0]:
                        self._add(*then, at=staged[0], order=_IO_THEN_ORDER,
                                  counts=_IO_THEN_COUNT, entries=int(io[_IO_THEN + 6]))
                (_, _, has_latest, latest, has_on_disk, on_disk, _, _, _) = \
                    io[_IO_OUT + _IO_CHUNK_BYTES:_IO_OUT + _IO_EXCEED + 1].tolist()
                trace._latest_ns = latest if has_latest else None
                trace._on_disk_ns = on_disk if has_on_disk else None
                io[_IO_FRAME:_IO_EXCEED + 1] = io[_IO_OUT + _IO_FRAME:_IO_OUT + _IO_EXCEED + 1]
                sequences = io[_IO_SEQUENCE_OUT:_IO_SEQUENCE_OUT + count].tolist()
                io[_IO_SEQUENCE:_IO_SEQUENCE + count] = sequences
                for channel, sequence in zip(channels, sequences):
                    channel.sequence = sequence
                trace._tf_sequence = sequences[-1]
                frame.frames_written += int(io[_IO_FRAMES_DONE])
                if status == _FW_CLOSE:
                    trace._close_chunk()
            if status == _FW_DONE or (status == _FW_CLOSE_THEN and io[_IO_FRAME] == k):
                return
            if status == _FW_NEED_TEMPLATE:
                with signals_held():   # the C writer's buffers may move: the views follow
                    try:
                        self._template(*io[_IO_NEED_FLAG:_IO_NEED_STAMP + 1].tolist())
                    finally:
                        self._views()
            elif status == _FW_BAD_TIME:   # write()'s error for it
                trace._check_time("state frame", float(rows[self.written, self._time]))
                raise ValueError("state frame: time must be finite and >= 0 s and below "
                                 "9.2e9 s")
            elif status == _FW_BAD_SUPPORT:
                raise ValueError(f"state frame: support column of row {self.written} is "
                                 f"not one of 0..{len(self._strings) - 1}")
            # _FW_CLOSE, _FW_CLOSE_THEN with rows left, _FW_FULL: the call goes on

    def _add(self, length, messages, earliest, latest, ordered, *, at=0, order=_IO_ORDER,
             counts=_IO_COUNT, entries=0) -> None:
        """What the last call staged (from byte ``at``; its channels at io[order], their
        entries' counts at io[counts], the entries from byte ``entries``), into the open chunk
        (``McapWriter.add_staged``)."""
        io = self._io
        self._trace._writer.add_staged(
            self._staged[at:at + length], earliest, latest, messages,
            io[order:order + ordered].tolist(), io[counts:counts + ordered].tolist(),
            self._entries[entries:])

    def _template(self, flag: int, support: int, stamp_length: int) -> None:
        """Register the frames of shape (flag, support, stamp length) with the C writer."""
        frame, trace = self._frame, self._trace
        key = (self._present[bool(flag)], self._strings[support], stamp_length)
        data, value_index, byte_index, headers, tf = frame._layouts.get(key) or frame._layout(key)
        starts = [start for _, _, start in headers]
        offsets = byte_index.reshape(-1, 8)[:, 0]
        is_start = np.zeros(frame.values.size, dtype=bool)
        is_start[starts] = True
        is_time = is_start[value_index]   # the doubles that are a message's t
        record_at = [record for _, record, _ in headers]
        channel_ids = [channel.id for channel, _, _ in headers]
        slots = [self._slot[channel.id] for channel, _, _ in headers]
        stamps = np.zeros(0, dtype=np.int_)
        if tf is not None:
            record_at.append(tf[0])
            channel_ids.append(trace._tf_channel)
            slots.append(self._tf_slot)
            stamps = tf[1][:, 0]
        record_at.append(data.size)
        arrays = [np.ascontiguousarray(a, dtype=np.int_) for a in (
            value_index[~is_time], offsets[~is_time], offsets[is_time], record_at, channel_ids,
            slots, stamps)]
        values, at, times, records, ids, slot, stamp = arrays
        template = np.ascontiguousarray(data, dtype=np.uint8)
        number = self._lib.gr_fw_template(
            self._handle, flag, support, stamp_length,
            template.ctypes.data, template.size, values.ctypes.data, at.ctypes.data, len(values),
            times.ctypes.data, len(times), records.ctypes.data, ids.ctypes.data,
            slot.ctypes.data, len(ids), stamp.ctypes.data, len(stamp))
        if number < 0:
            raise ValueError(f"state frame: the compiled writer refused the shape {key}")
