"""Trace files: one MCAP file per run, JSON messages typed by a JSON Schema per topic.

Layout (SPEC.md, "Trace files"):

- log time = publish time = simulated time [ns]; every message also carries ``t``, the
  simulated time [s], so Foxglove can plot against it instead of a 1970 wall-clock timeline;
- one channel per topic in ``TOPIC_SCHEMAS`` (schema encoding ``jsonschema``, message encoding
  ``json``), all registered when the file is opened, so an empty topic is still listed;
- metadata records written first: whatever the caller passes (the scenario text as run, the
  package version and the model hash);
- ZSTD chunks of at most ``CHUNK_SIZE`` bytes, so a run killed before ``close()`` loses little
  (notes/ecosystem.md section 4: a linear scan recovers every complete chunk).

Messages are flat numbers or fixed-length arrays of numbers, positions and forces in the world
frame, so that Foxglove's Plot panel can plot any field (``/com/true.position[1]``). A
non-finite float (NaN, inf) is not valid JSON: it is written as ``null`` (the schemas allow
null for every number) and logged once per topic, so a diverging simulation does not crash the
run that is recording it.

The file holds no wall-clock time: the same messages give a byte-identical file.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Self

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from gaitregen import __version__

logger = logging.getLogger("gaitregen")

CHUNK_SIZE = 64 * 1024
"""[bytes] uncompressed size after which a chunk is written out (small: little lost on a kill)."""


def _number(description: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": description}


def _vector(size: int | None, description: str) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "array", "items": {"type": ["number", "null"]},
                              "description": description}
    if size is not None:
        schema.update(minItems=size, maxItems=size)
    return schema


def _choice(*choices: str) -> dict[str, Any]:
    return {"type": "string", "enum": list(choices)}


def _text(description: str) -> dict[str, Any]:
    return {"type": "string", "description": description}


def _record(
    name: str, description: str, *, open_ended: bool = False, **properties: dict[str, Any]
) -> tuple[str, dict[str, Any]]:
    """(schema name, JSON Schema) of a message: ``t`` plus ``properties``, all required.

    ``open_ended``: the message may carry more fields than listed (records mirrored from
    summary.json, where keys may be added).
    """
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": name,
        "description": description,
        "type": "object",
        "properties": {"t": _number("simulated time [s]"), **properties},
        "required": ["t", *properties],
        "additionalProperties": open_ended,
    }
    return name, schema


_COM_STATE = _record(
    "gaitregen.ComState", "centre of mass in the world frame",
    position=_vector(3, "COM position [x, y, z] in world [m]"),
    velocity=_vector(3, "COM velocity [x, y, z] in world [m/s]"),
)
_ZMP = _record(
    "gaitregen.Zmp", "zero-moment point on the floor, world frame",
    position=_vector(2, "ZMP [x, y] in world [m]"),
)

TOPIC_SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "/com/reference": _COM_STATE,  # the pattern
    "/com/estimate": _COM_STATE,  # the state estimator (paper Sec. III-A)
    "/com/true": _COM_STATE,  # simulator ground truth
    "/zmp/reference": _ZMP,
    "/zmp/measured": _ZMP,  # from the foot contact wrenches
    "/feet": _record(
        "gaitregen.Feet", "ankle positions (reference and measured) and support, world frame",
        left_reference=_vector(3, "left ankle position, pattern [m]"),
        left_measured=_vector(3, "left ankle position, simulator [m]"),
        right_reference=_vector(3, "right ankle position, pattern [m]"),
        right_measured=_vector(3, "right ankle position, simulator [m]"),
        support=_choice("left", "right", "double"),
        left_force=_number("vertical contact force on the left foot [N]"),
        right_force=_number("vertical contact force on the right foot [N]"),
    ),
    "/step": _record(
        "gaitregen.Step", "one foot exchange: the summary.json step record (SPEC)",
        open_ended=True,
        index={"type": "integer", "description": "1-based step index"},
        foot=_choice("left", "right"),
        start=_number("measured start of the step [s]"),
        duration=_number("measured time between foot exchanges [s]"),
        planned_duration=_number("duration the pattern planned [s]"),
        position=_vector(2, "footstep [x, y] in world [m]"),
    ),
    "/regeneration": _record(
        "gaitregen.Regeneration", "one regeneration (paper Sec. II-B, eqs. 1-14)",
        open_ended=True,
        time=_number("when the regeneration was triggered [s]"),
        com_position=_vector(2, "estimated COM [x, y] it started from, world [m]"),
        com_velocity=_vector(2, "estimated COM velocity [x, y] it started from, world [m/s]"),
        T=_vector(3, "solution: remaining step time T0 and the next step times T1, T2 [s]"),
        step_length=_number("solution: present step length x_SL [m]"),
        status=_text("solver status, 'ok' when solved"),
        iterations={"type": ["integer", "null"], "description": "solver iterations"},
        solve_time_ms=_number("wall time of the optimization [ms]"),
        total_time_ms=_number("wall time of the whole regeneration [ms]"),
    ),
    "/push": _record(
        "gaitregen.Push", "start or end of an external push",
        event=_choice("start", "end"),
        force=_vector(3, "force [x, y, z] in world [N]; zero at the end"),
        body=_text("body the force acts on, at its COM"),
    ),
    "/controller": _record(
        "gaitregen.Controller", "COM feedback terms (paper Sec. III-B), world frame",
        zmp_modified=_vector(2, "ZMP reference after COM feedback [x, y] [m]"),
        pelvis_shift=_vector(2, "pelvis position shift from the ZMP stage [x, y] [m]"),
        com_error=_vector(2, "COM reference minus estimate [x, y] [m]"),
    ),
    "/joints": _record(
        "gaitregen.Joints",
        "joint states; the joint order is the metadata record 'joints', key 'names' "
        "(a JSON array of names)",
        link_position=_vector(None, "link-side joint positions [rad]"),
        motor_position=_vector(None, "motor-side joint positions [rad]"),
        spring_torque=_vector(None, "spring torques [N m]"),
    ),
    "/fault": _record(
        "gaitregen.Fault", "a logged fault (solver failure, estimator reset, ...)",
        kind=_text("short machine-readable kind"),
        message=_text("human-readable description"),
    ),
}
"""topic -> (schema name, JSON Schema). Topics sharing a schema name share one schema record."""


@dataclass
class _Channel:
    id: int
    required: frozenset[str]
    allowed: frozenset[str] | None  # None: open-ended
    sequence: int = 0
    warned_non_finite: bool = False


class TraceWriter:
    """Writes one run's trace; use as a context manager or call ``close()``.

    Args:
        path: the ``.mcap`` file to create (overwritten if it exists).
        metadata: MCAP metadata records, name -> {key: value} (strings only), written first;
            e.g. ``{"scenario": {"toml": ...},
            "gaitregen": {"version": ..., "model_sha256": ...}}``.
    """

    def __init__(self, path: str | os.PathLike[str], metadata: Mapping[str, Mapping[str, str]]):
        for name, record in metadata.items():
            if not isinstance(name, str) or not all(
                isinstance(k, str) and isinstance(v, str) for k, v in record.items()
            ):
                raise TypeError(f"trace metadata {name!r}: names, keys and values must be str")
        self._stream = open(path, "wb")  # noqa: SIM115 - owned until close()
        self._closed = False
        try:
            self._writer = Writer(
                self._stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD
            )
            self._writer.start(profile="", library=f"gaitregen {__version__}")
            for name, record in metadata.items():
                self._writer.add_metadata(name, dict(record))
            self._channels = self._register_channels()
        except BaseException:
            self._stream.close()
            raise

    def _register_channels(self) -> dict[str, _Channel]:
        schema_ids: dict[str, int] = {}
        channels = {}
        for topic, (schema_name, schema) in TOPIC_SCHEMAS.items():
            if schema_name not in schema_ids:
                schema_ids[schema_name] = self._writer.register_schema(
                    schema_name, "jsonschema", json.dumps(schema).encode()
                )
            fields = frozenset(schema["properties"]) - {"t"}
            channels[topic] = _Channel(
                id=self._writer.register_channel(topic, "json", schema_ids[schema_name]),
                required=frozenset(schema["required"]) - {"t"},
                allowed=None if schema["additionalProperties"] else fields,
            )
        return channels

    def write(self, topic: str, time_s: float, message: Mapping[str, Any]) -> None:
        """Write one message at simulated time ``time_s`` [s].

        ``message`` holds the schema's fields except ``t``, which is added here. Numpy arrays
        and scalars are accepted. Non-finite floats are written as null (see module docstring).

        Raises:
            KeyError: unknown topic. ValueError: fields missing or not in the schema, time
            negative or not finite, or the writer is closed. (All programming errors.)
        """
        channel = self._channels.get(topic)
        if channel is None:
            raise KeyError(f"unknown trace topic {topic!r}; known: {', '.join(TOPIC_SCHEMAS)}")
        if self._closed:
            raise ValueError(f"trace is closed; cannot write {topic}")
        if not (math.isfinite(time_s) and time_s >= 0.0):
            raise ValueError(f"{topic}: time must be finite and >= 0 s, got {time_s!r}")
        keys = message.keys()
        missing = channel.required - keys
        unexpected = keys - channel.allowed if channel.allowed is not None else keys & {"t"}
        if missing or unexpected:
            raise ValueError(
                f"{topic}: message does not match the schema: missing {sorted(missing)}, "
                f"unexpected {sorted(unexpected)} ('t' is added by the writer)"
            )
        log_time_ns = round(time_s * 1e9)
        self._writer.add_message(
            channel.id,
            log_time=log_time_ns,
            publish_time=log_time_ns,
            sequence=channel.sequence,
            data=self._encode(topic, channel, {"t": float(time_s), **message}),
        )
        channel.sequence += 1

    @staticmethod
    def _encode(topic: str, channel: _Channel, record: dict[str, Any]) -> bytes:
        try:
            text = json.dumps(record, allow_nan=False, default=_to_builtin)
        except ValueError:  # NaN or infinity somewhere (a circular reference fails again below)
            if not channel.warned_non_finite:
                channel.warned_non_finite = True
                logger.warning(
                    "%s at t=%.3f s: non-finite value written as null (reported once per topic)",
                    topic, record["t"],
                )
            text = json.dumps(_finite_or_none(record), allow_nan=False, default=_to_builtin)
        return text.encode()

    def close(self) -> None:
        """Finish the file (summary and indexes) and close it. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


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


def read_trace(path: str | os.PathLike[str]) -> dict[str, list[tuple[float, dict[str, Any]]]]:
    """All messages of a finished trace: topic -> [(log time [s], decoded message)], in time
    order. Every channel of the file is present, empty if it has no messages."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        topics: dict[str, list[tuple[float, dict[str, Any]]]] = {
            channel.topic: [] for channel in (summary.channels.values() if summary else ())
        }
        for _, channel, message in reader.iter_messages(log_time_order=True):
            topics.setdefault(channel.topic, []).append(
                (message.log_time / 1e9, json.loads(message.data))
            )
    return topics


def read_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """The metadata records of a finished trace: name -> {key: value}."""
    with open(path, "rb") as stream:
        records = make_reader(stream).iter_metadata()
        return {record.name: dict(record.metadata) for record in records}
