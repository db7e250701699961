"""The trace's topics, their JSON Schemas and the protobuf messages generated from them.

Rerun imports JSON channels only as raw blobs, Foxglove's well-known protobuf schemas natively
and any other protobuf message as reflected, typed fields; Foxglove plots and shows all of them.
So every topic is protobuf:

- ``/tf``: ``foxglove.FrameTransforms`` (``TraceWriter.write_body_poses``), one message per call
  holding one ``FrameTransform`` per body: parent frame ``"world"``, child frame = body name.
  Rerun 0.41 turns each transform into a ``Transform3D`` row with ``parent_frame``/
  ``child_frame`` (verified, the same rows as one ``FrameTransform`` message per body): a
  relation between named frames, like a ROS TF buffer, not the transform of the entity path it
  is logged on. One message per frame instead of one per body costs one MCAP record instead of
  24; ``read_trace`` still returns one pose per body. One topic per body would give the same
  frame graph spread over 24 entities; one ``/tf`` is the usual ROS/Foxglove layout. The message
  is encoded by ``wire.FrameTransformsEncoder``, every field written, which any protobuf reader
  parses as the library's own encoding (checked by the tests).
- the state and event topics: messages ``gaitregen.<Name>`` generated at import from the JSON
  Schemas in ``TOPIC_SCHEMAS`` (proto3, built with ``google.protobuf.descriptor_pb2``, no
  protoc): number -> ``optional double``, integer -> ``optional int64``, string ->
  ``optional string``, array -> ``repeated double``; field numbers in declaration order, ``t``
  first (``PROTOBUF_NAME`` renames the one property that cannot be a protobuf field:
  /regeneration's ``T`` is ``step_times`` in the file). The schema descriptions (units, frames)
  become comments of the ``.proto`` file stored in the trace. Rerun shows the fields as typed
  numeric columns (verified); Foxglove plots them by message path, ``/com/true.position[1]``.
- the event topics (/step, /regeneration, /push, /fault) are protobuf too, not JSON: they are
  rare, so the encoding costs nothing, and as protobuf their numbers (step durations, solver
  times, push forces) are typed columns in Rerun instead of opaque blobs. The two open-ended
  records (/step and /regeneration mirror summary.json, where keys may be added) carry the
  fields their schema does not list in a string field ``extra``, a JSON object, so a new key
  needs no schema change; ``read_trace`` merges it back.

Frames (README "Units and frames"): every description says which world a position is in. The
*pattern's world* is the controller's: the references, the COM estimate and the measured ZMP,
anchored on the reference foot positions (paper Sec. III-A). *MuJoCo's world* is the
simulator's: ``/com/true``, the measured ankles (``*_measured_in_sim``), the measured footsteps
of ``/step``, the push force and the ``/tf`` poses (parent frame ``"world"``, the name the
Foxglove/ROS frame graph gives its root). The two share their axes; they differ by where the
robot's feet really are. A /feet field renamed to say its frame reads under its new name from
traces written before (``FORMER_NAMES``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap_protobuf.schema import build_file_descriptor_set

TF_TOPIC = "/tf"
"""Topic of the body poses (``foxglove.FrameTransforms``, one ``FrameTransform`` per body)."""

WORLD_FRAME = "world"
"""Parent frame of every body pose: MuJoCo's world (not the pattern's)."""

EXTRA_FIELD = "extra"
"""String field of open-ended records: a JSON object of the fields their schema does not list."""

PROTOBUF_NAME = "x-protobuf-name"
"""JSON Schema keyword: the protobuf field name of a property whose own name cannot be one
(protobuf rejects two fields whose names differ only in case, like ``t`` and ``T``; Rerun then
refuses the whole file)."""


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
    "gaitregen.ComState", "centre of mass in the pattern's world (the controller's frame)",
    position=_vector(3, "COM position [x, y, z] in the pattern's world [m]"),
    velocity=_vector(3, "COM velocity [x, y, z] in the pattern's world [m/s]"),
)
_COM_STATE_IN_SIM = _record(
    "gaitregen.ComStateInSim", "centre of mass in MuJoCo's world (simulator ground truth)",
    position=_vector(3, "COM position [x, y, z] in MuJoCo's world [m]"),
    velocity=_vector(3, "COM velocity [x, y, z] in MuJoCo's world [m/s]"),
)
_ZMP = _record(
    "gaitregen.Zmp", "zero-moment point on the floor, the pattern's world",
    position=_vector(2, "ZMP [x, y] in the pattern's world [m]"),
)

TOPIC_SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "/com/reference": _COM_STATE,  # the pattern
    "/com/estimate": _COM_STATE,  # the state estimator (paper Sec. III-A)
    "/com/true": _COM_STATE_IN_SIM,  # simulator ground truth
    "/zmp/reference": _ZMP,
    # from the foot contact wrenches: each foot's centre of pressure placed at its reference
    "/zmp/measured": _ZMP,
    "/feet": _record(
        "gaitregen.Feet", "ankle positions (reference: the pattern's world; measured: MuJoCo's "
        "world) and support",
        left_reference=_vector(3, "left ankle position, pattern, in the pattern's world [m]"),
        left_measured_in_sim=_vector(3, "left ankle position, simulator, in MuJoCo's world [m]"),
        right_reference=_vector(3, "right ankle position, pattern, in the pattern's world [m]"),
        right_measured_in_sim=_vector(3, "right ankle position, simulator, in MuJoCo's world "
                                         "[m]"),
        support=_choice("left", "right", "double"),
        left_force=_number("vertical contact force on the left foot [N]"),
        right_force=_number("vertical contact force on the right foot [N]"),
    ),
    "/step": _record(
        "gaitregen.Step", "one foot exchange: the summary.json step record",
        open_ended=True,
        index={"type": "integer", "description": "1-based step index"},
        foot=_choice("left", "right"),
        start=_number("measured start of the step [s]"),
        duration=_number("measured time between foot exchanges [s]"),
        planned_duration=_number("duration the pattern planned [s]"),
        position=_vector(2, "measured footstep: the ankle [x, y] at touchdown in MuJoCo's "
                            "world [m]"),
    ),
    "/regeneration": _record(
        "gaitregen.Regeneration", "one regeneration (paper Sec. II-B, eqs. 1-14)",
        open_ended=True,
        time=_number("when the regeneration was triggered [s]"),
        com_position=_vector(2, "estimated COM [x, y] it started from, the pattern's world "
                                "[m]"),
        com_velocity=_vector(2, "estimated COM velocity [x, y] it started from, the pattern's "
                                "world [m/s]"),
        T=_vector(3, "solution: remaining step time T0 and the next step times T1, T2 [s]")
        | {"x-protobuf-name": "step_times"},  # 'T' clashes with 't' in protobuf (JSON names)
        step_length=_number("solution: present step length x_SL [m]"),
        status=_text("solver status, 'ok' when solved"),
        iterations={"type": ["integer", "null"], "description": "solver iterations"},
        solve_time_ms=_number("wall time of the optimization [ms]"),
        total_time_ms=_number("wall time of the whole regeneration [ms]"),
    ),
    "/push": _record(
        "gaitregen.Push", "start or end of an external push",
        event=_choice("start", "end"),
        force=_vector(3, "force [x, y, z] in MuJoCo's world [N]; zero at the end"),
        body=_text("body the force acts on, at its COM"),
    ),
    "/controller": _record(
        "gaitregen.Controller", "COM feedback terms (paper Sec. III-B), the pattern's world",
        zmp_modified=_vector(2, "ZMP reference after COM feedback [x, y] in the pattern's world "
                                "[m]"),
        pelvis_shift=_vector(2, "pelvis position shift from the ZMP stage [x, y] [m]"),
        com_error=_vector(2, "COM estimate minus reference [x, y] [m]"),
    ),
    "/joints": _record(
        "gaitregen.Joints",
        "joint states at the sensors' instant (gaitregen.model.Robot.joint_readings); the joint "
        "order is the metadata record 'joints', key 'names' (a JSON array of names)",
        link_position=_vector(None, "link-side joint positions [rad]"),
        motor_position=_vector(None, "motor-side joint positions, reflected to the joint [rad] "
                                     "(robot.actuator 'motor': the rotor's; 'servo': the "
                                     "position actuator's lagged activation)"),
        spring_torque=_vector(None, "spring torques on the links, K (motor - link) [N m]; a "
                                    "joint with the gearbox only ('motor' model) has its motor "
                                    "torque here"),
        motor_torque=_vector(None, "the actuators' torques [N m] ('motor': the DC motor's on the "
                                   "rotor, reflected to the joint; 'servo': the position "
                                   "actuator's, its damping and 50 N m clamp included)"),
    ),
    "/sensors": _record(
        "gaitregen.Sensors",
        "what the 1 kHz loop read at the reference tick, true (the simulation's) and measured "
        "(with the sensor noise: the estimator's inputs); written only with sensors.noise on",
        imu_quat_true=_vector(4, "pelvis IMU orientation (w, x, y, z), MuJoCo's world"),
        imu_quat_measured=_vector(4, "the same, measured"),
        encoders_true=_vector(None, "link encoders [rad], the /joints order"),
        encoders_measured=_vector(None, "the same, measured (quantised, noisy)"),
        foot_force_true=_vector(2, "vertical ground reaction (left, right) [N]"),
        foot_force_measured=_vector(2, "the same, measured (offset, noisy)"),
    ),
    "/fault": _record(
        "gaitregen.Fault", "a logged fault (solver failure, estimator reset, ...)",
        kind=_text("short machine-readable kind"),
        message=_text("human-readable description"),
    ),
}
"""topic -> (schema name, JSON Schema): the fields, their units and which may be null. The
protobuf message of each schema name is generated from it; topics sharing a schema name share
one schema record."""


# --- protobuf messages generated from TOPIC_SCHEMAS ----------------------------------------------

_Field = descriptor_pb2.FieldDescriptorProto


def _protobuf_type(prop: Mapping[str, Any]) -> int:
    kinds = prop.get("type")
    kinds = {kinds} if isinstance(kinds, str) else set(kinds or ()) - {"null"}
    if kinds == {"array"}:
        return _Field.TYPE_DOUBLE  # repeated; the items are numbers (or null: NaN)
    for kind, protobuf_type in (("number", _Field.TYPE_DOUBLE), ("integer", _Field.TYPE_INT64),
                                ("string", _Field.TYPE_STRING)):
        if kinds == {kind}:
            return protobuf_type
    raise TypeError(f"trace schema: no protobuf type for JSON Schema type {prop.get('type')!r}")


def _file_descriptor(
    schema_name: str, schema: Mapping[str, Any]
) -> descriptor_pb2.FileDescriptorProto:
    """The proto3 file declaring message ``schema_name`` with the fields of ``schema``."""
    package, _, message_name = schema_name.rpartition(".")
    file = descriptor_pb2.FileDescriptorProto(
        name=f"{package.replace('.', '/')}/{message_name}.proto", package=package, syntax="proto3"
    )
    message = file.message_type.add(name=message_name)
    comments = [([4, 0], schema.get("description", ""))]
    fields = dict(schema["properties"])
    if schema["additionalProperties"]:
        fields[EXTRA_FIELD] = _text("the fields the schema does not list, as a JSON object")
    for index, (name, prop) in enumerate(fields.items()):
        field = message.field.add(name=prop.get(PROTOBUF_NAME, name), number=index + 1,
                                  type=_protobuf_type(prop))
        if prop.get("type") == "array":
            field.label = _Field.LABEL_REPEATED
        else:  # proto3 optional: an unset field is null, distinct from 0
            field.label = _Field.LABEL_OPTIONAL
            field.proto3_optional = True
            field.oneof_index = len(message.oneof_decl)
            message.oneof_decl.add(name=f"_{name}")
        comments.append(([4, 0, 2, index], prop.get("description", "")))
    for path, text in comments:
        if text:
            file.source_code_info.location.add(
                path=path, span=[0, 0, 0], leading_comments=f" {text}\n"
            )
    return file


def _build_messages() -> dict[str, tuple[type, bytes]]:
    """schema name -> (message class, serialized FileDescriptorSet) of each TOPIC_SCHEMAS entry."""
    pool = descriptor_pool.DescriptorPool()
    messages = {}
    for schema_name, schema in TOPIC_SCHEMAS.values():
        if schema_name in messages:
            continue
        file = _file_descriptor(schema_name, schema)
        pool.Add(file)
        message_class = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
        descriptor_set = descriptor_pb2.FileDescriptorSet(file=[file])
        messages[schema_name] = (
            message_class, descriptor_set.SerializeToString(deterministic=True)
        )
    return messages


MESSAGES = _build_messages()
"""schema name -> (generated message class, serialized FileDescriptorSet)."""
RENAMED: dict[str, dict[str, str]] = {
    schema_name: {key: prop[PROTOBUF_NAME] for key, prop in schema["properties"].items()
                  if PROTOBUF_NAME in prop}
    for schema_name, schema in TOPIC_SCHEMAS.values()
}
"""schema name -> {message key: protobuf field name} where they differ."""

FORMER_NAMES: dict[str, dict[str, str]] = {
    "gaitregen.Feet": {"left_measured": "left_measured_in_sim",
                       "right_measured": "right_measured_in_sim"},
}
"""schema name -> {field name in traces written before a rename: its name now}. ``read_trace``
gives the present name, so the tools read those traces too (the renames make the names say
their frame)."""

"""The ``/tf`` schema record's data: the FileDescriptorSet of ``foxglove.FrameTransforms``."""
FRAME_TRANSFORMS_SCHEMA = build_file_descriptor_set(FrameTransforms).SerializeToString(
    deterministic=True
)
