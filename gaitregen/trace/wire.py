"""Protobuf wire encoding of the trace's messages, written directly for the per-tick ones.

``FixedEncoder`` writes a state message (optional doubles and strings, packed repeated doubles)
and ``FrameTransformsEncoder`` a ``foxglove.FrameTransforms``, both byte for byte what the
protobuf library's ``SerializeToString`` writes for the same values (checked by the tests), at a
fraction of the cost of building the message objects; ``encode_message`` falls back to the
library for what they cannot write (open-ended records, None inside an array, numpy types).

None and non-finite floats: a number may be None (the field is left unset; inside an array it is
written as NaN); NaN and infinities are written as they are (protobuf doubles carry them), so a
diverging simulation neither crashes the writer nor loses what it diverged to.
"""

from __future__ import annotations

import functools
import json
import math
import struct
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from google.protobuf.descriptor import FieldDescriptor

from gaitregen.trace.schema import EXTRA_FIELD

if TYPE_CHECKING:
    from gaitregen.trace.writer import TopicChannel

_T_FIELD = b"\x09"              # field 1 (t), fixed64
_PACKED: dict[int, tuple[bytes, struct.Struct]] = {}   # array length -> (its byte count, packer)
_DOUBLE = struct.Struct("<d")


class FrameTransformsEncoder:
    """Protobuf bytes of a ``foxglove.FrameTransforms`` with one ``FrameTransform`` per body.

    For a fixed list of names, every transform has the same layout but its timestamp (whose
    varints change length with the time): ``transforms`` (field 1) = {timestamp (1),
    parent_frame_id (2), child_frame_id (3), translation (4) = {x, y, z}, rotation (5) =
    {x, y, z, w}}, the doubles as fixed64. One ``struct.pack`` per message, its format made
    once per timestamp length. Every double is written, zeros included (the library leaves
    zeros out; a reader gets the same message).
    """

    _TRANSLATION = b"\x22\x1b\x09"   # field 4, 27 bytes; x (field 1, fixed64)
    _ROTATION = b"\x2a\x24\x09"      # field 5, 36 bytes; x (field 1, fixed64)
    _FIELDS_PER_BODY = 16

    def __init__(self, parent: str, names: Sequence[str]):
        parent_field = _length_delimited(2, parent.encode())
        self._names = [parent_field + _length_delimited(3, name.encode()) for name in names]
        self._count = len(self._names)
        self._layouts: dict[int, tuple[struct.Struct, list]] = {}
        self._templates: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._values = np.empty((self._count, 7))   # x y z qx qy qz qw per body, little-endian

    def _layout(self, timestamp_length: int) -> tuple[struct.Struct, list]:
        fixed = len(self._TRANSLATION) + 3 * 8 + 2 + len(self._ROTATION) + 4 * 8 + 3
        formats, arguments = ["<"], []
        for names in self._names:
            head = b"\x0a" + _varint(timestamp_length + len(names) + fixed)
            formats.append(f"{len(head)}s{timestamp_length}s{len(names) + 3}sd1sd1sd3sd1sd1sd1sd")
            arguments += [head, None, names + self._TRANSLATION, 0.0, b"\x11", 0.0, b"\x19", 0.0,
                          self._ROTATION, 0.0, b"\x11", 0.0, b"\x19", 0.0, b"\x21", 0.0]
        layout = struct.Struct("".join(formats)), arguments
        self._layouts[timestamp_length] = layout
        return layout

    def template(self, timestamp_length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(message bytes with zeros for the timestamps and doubles, the byte offsets of the
        timestamps, those of the doubles in body order x y z qx qy qz qw), made once per
        timestamp length from the ``struct`` layout."""
        template = self._templates.get(timestamp_length)
        if template is not None:
            return template
        packer, arguments = self._layouts.get(timestamp_length) or self._layout(timestamp_length)
        arguments = list(arguments)
        arguments[1::self._FIELDS_PER_BODY] = [b"\0" * timestamp_length] * self._count
        data = np.frombuffer(packer.pack(*arguments), dtype=np.uint8).copy()
        # each field's offset: the sizes of the fields before it (bytes as long as they are,
        # doubles 8), as the layout's format packs them
        sizes = np.fromiter((len(a) if type(a) is bytes else 8 for a in arguments), dtype=np.int64,
                            count=len(arguments))
        offsets = (np.cumsum(sizes) - sizes).reshape(self._count, self._FIELDS_PER_BODY)
        stamps = offsets[:, 1:2] + np.arange(timestamp_length)   # (bodies, length)
        doubles = (offsets[:, [3, 5, 7, 9, 11, 13, 15], None] + np.arange(8)).ravel()
        template = self._templates[timestamp_length] = (data, stamps, doubles)
        return template

    def encode(self, time_ns: int, positions: np.ndarray, quaternions_wxyz: np.ndarray) -> bytes:
        """positions (n, 3) [m], quaternions (n, 4) (w, x, y, z), float arrays; time [ns] >= 0.

        The bytes of the ``struct`` layout, written into a template with two numpy scatters."""
        timestamp = timestamp_field(time_ns)
        data, stamps, doubles = self.template(len(timestamp))
        values = self._values
        values[:, :3] = positions
        values[:, 3:6] = quaternions_wxyz[:, 1:]
        values[:, 6] = quaternions_wxyz[:, 0]
        data[stamps] = np.frombuffer(timestamp, dtype=np.uint8)   # the same in every transform
        data[doubles] = values.view(np.uint8).ravel()
        return data.tobytes()


def timestamp_field(time_ns: int) -> bytes:
    """A FrameTransform's ``timestamp`` (field 1, google.protobuf.Timestamp: seconds, nanos)
    for a log time [ns] >= 0, tag and length included; zeros left out as the library does."""
    seconds, nanos = divmod(time_ns, 1_000_000_000)
    timestamp = _field(0x08, seconds) + _field(0x10, nanos)
    return b"\x0a" + _varint(len(timestamp)) + timestamp


@functools.lru_cache(maxsize=4096)
def _field(tag: int, value: int) -> bytes:
    """A varint field (``tag`` byte, then ``value``), empty for 0: the timestamps' seconds and
    nanos, which repeat from frame to frame (kept)."""
    return bytes((tag,)) + _varint(value) if value else b""


def _varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative integer."""
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _length_delimited(field_number: int, data: bytes) -> bytes:
    return _varint(field_number << 3 | 2) + _varint(len(data)) + data


class FixedEncoder:
    """Protobuf bytes of a state message, written directly: ``t`` and the other fields in field
    number order, each optional double or string when it is not None, each repeated double
    packed when not empty: what ``SerializeToString`` writes for the same values (checked by
    the tests), at a fifth of the cost of building the message object. Values it cannot write
    (None inside an array, a wrong type) raise, and ``encode_message`` then takes the
    library's path.
    """

    _DOUBLE, _REPEATED, _STRING = 0, 1, 2

    def __init__(self, fields: Sequence[tuple[str, int, bytes]]):
        self.fields = tuple(fields)
        """(name, kind, tag bytes) of each field but ``t``, in field number order."""

    @classmethod
    def for_message(cls, message_class: type) -> FixedEncoder | None:
        """The encoder of a generated state message, or None if a field is of another kind."""
        fields = []
        for field in sorted(message_class.DESCRIPTOR.fields, key=lambda f: f.number):
            if field.name == "t":
                if (field.number != 1 or field.type != FieldDescriptor.TYPE_DOUBLE
                        or not field.has_presence):
                    return None
                continue
            if field.type == FieldDescriptor.TYPE_DOUBLE and field.is_repeated and field.is_packed:
                kind, wire = cls._REPEATED, 2
            elif field.type == FieldDescriptor.TYPE_DOUBLE and field.has_presence:
                kind, wire = cls._DOUBLE, 1
            elif field.type == FieldDescriptor.TYPE_STRING and field.has_presence:
                kind, wire = cls._STRING, 2
            else:
                return None
            fields.append((field.name, kind, _varint(field.number << 3 | wire)))
        return cls(fields)

    def layout(self, lengths: Mapping[str, int | str]) -> tuple[bytes, list[int]]:
        """The bytes of a message whose fields are ``lengths`` (name -> array length, 0 for a
        double, or the text of a string; absent or None: unset) with every double zero, and
        the byte offsets of its doubles in order: ``t``, then each field's values."""
        data, offsets = bytearray(_T_FIELD), [1]
        data += bytes(8)
        for name, kind, tag in self.fields:
            value = lengths.get(name)
            if value is None:
                continue
            if kind == self._REPEATED:
                if not isinstance(value, int) or value < 1:
                    raise ValueError(f"{name}: an array field needs a length >= 1")
                data += tag + _varint(8 * value)
                offsets += range(len(data), len(data) + 8 * value, 8)
                data += bytes(8 * value)
            elif kind == self._DOUBLE:
                data += tag
                offsets.append(len(data))
                data += bytes(8)
            else:
                text = value.encode()
                data += tag + _varint(len(text)) + text
        return bytes(data), offsets

    def __call__(self, time_s: float, message: Mapping[str, Any]) -> bytes:
        parts = [_T_FIELD, _DOUBLE.pack(time_s)]
        get = message.get
        for name, kind, tag in self.fields:
            value = get(name)
            if value is None:
                continue
            if kind == self._REPEATED:
                if not isinstance(value, list):
                    value = value.tolist() if isinstance(value, np.ndarray) else list(value)
                count = len(value)
                if count:
                    packer = _PACKED.get(count)
                    if packer is None:
                        packer = _PACKED[count] = (_varint(8 * count), struct.Struct(f"<{count}d"))
                    parts += (tag, packer[0], packer[1].pack(*value))
            elif kind == self._DOUBLE:
                if isinstance(value, str):
                    raise TypeError(name)
                parts += (tag, _DOUBLE.pack(value))
            else:
                data = value.encode()
                parts += (tag, _varint(len(data)), data)
        return b"".join(parts)


def encode_message(channel: TopicChannel, time_s: float, message: Mapping[str, Any]) -> bytes:
    """The protobuf bytes of ``message`` (keys already checked) at ``time_s`` [s]."""
    if channel.fast is not None:
        try:
            return channel.fast(time_s, message)
        except (TypeError, ValueError, AttributeError, struct.error):
            pass   # the library's path below, which converts or reports it
    fields = message
    extra = None
    if channel.open_ended and not message.keys() <= channel.known:
        fields = {k: v for k, v in message.items() if k in channel.known}
        extra = _json_object({k: v for k, v in message.items() if k not in channel.known})
    if channel.renamed:
        fields = {channel.renamed.get(k, k): v for k, v in fields.items()}
    try:
        encoded = channel.message_class(t=time_s, **fields)
    except (TypeError, ValueError):  # None inside an array; anything else fails again below
        encoded = None
    if encoded is None:
        try:
            encoded = channel.message_class(
                t=time_s, **{k: _none_as_nan(v) for k, v in fields.items()}
            )
        except (TypeError, ValueError) as error:
            raise TypeError(f"{channel.topic}: {error}") from None
    if extra is not None:
        setattr(encoded, EXTRA_FIELD, extra)
    return encoded.SerializeToString()


def _none_as_nan(value: Any) -> Any:
    """An array with None items as NaN; anything else unchanged (a None scalar stays unset)."""
    if isinstance(value, (list, tuple)):
        return [math.nan if v is None else v for v in value]
    return value


def _json_object(fields: Mapping[str, Any]) -> str:
    try:
        return json.dumps(fields, allow_nan=False, default=_to_builtin)
    except ValueError:  # NaN or infinity: null, as JSON has no other way (a cycle fails again)
        return json.dumps(_finite_or_none(fields), allow_nan=False, default=_to_builtin)


def _to_builtin(value: Any) -> Any:
    """JSON fallback for numpy arrays and scalars."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _finite_or_none(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    if hasattr(value, "tolist"):
        return _finite_or_none(value.tolist())
    return value
