"""Trace writer: MCAP layout, protobuf schemas, /tf, metadata, NaN handling, chunking,
determinism, and what Foxglove's and Rerun's readers see."""

import itertools
import json
import math

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from gaitregen.trace import (
    CHUNK_SIZE,
    TF_TOPIC,
    TOPIC_SCHEMAS,
    TraceError,
    TraceWriter,
    read_metadata,
    read_trace,
)

REQUIRED_TOPICS = ["/com/reference", "/com/estimate", "/com/true", "/zmp/reference",
                   "/zmp/measured", "/feet", "/step", "/regeneration", "/push", "/controller",
                   "/joints"]
METADATA = {"scenario": {"toml": 'name = "demo"\n'},
            "gaitregen": {"version": "0.1.0", "model_sha256": "ab" * 32},
            "joints": {"names": '["a", "b", "c"]'}}
BODIES = ["Waist", "LFoot", "RFoot"]
REGENERATION = {"time": 0.5, "com_position": [0.0, 0.01], "com_velocity": [0.0, 0.1],
                "T": [0.4, 0.9, 1.0], "step_length": 0.0, "status": "ok", "iterations": 5,
                "solve_time_ms": 0.05, "total_time_ms": 1.9}


def com(x):
    return {"position": [x, 0.0, 0.5], "velocity": [0.1, -0.2, 0.0]}


def feet():
    return {"left_reference": [0.0, 0.07, 0.1], "left_measured_in_sim": [0.0, 0.07, 0.1],
            "right_reference": [0.0, -0.07, 0.1], "right_measured_in_sim": [0, -0.07, 0.1],
            "support": "double", "left_force": 196.2, "right_force": 196.2}


def body_poses(i):
    """(positions (3, 3), quaternions wxyz (3, 4)) of BODIES in frame i."""
    positions = np.array([[0.001 * i, 0.0, 0.6], [0.0, 0.07, 0.1], [0.0, -0.07, 0.1]])
    half = 0.0005 * i  # half the yaw angle [rad] of the pelvis
    quaternions = np.array([[math.cos(half), 0.0, 0.0, math.sin(half)],
                            [1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]])
    return positions, quaternions


def write_sample(path):
    with TraceWriter(path, METADATA) as trace:
        for i in range(200):
            t = i * 0.001
            trace.write("/com/true", t, com(0.001 * i))
            trace.write("/com/reference", t, com(0.0))
            trace.write("/feet", t, feet())
            if i % 10 == 0:
                trace.write_body_poses(t, BODIES, *body_poses(i))
        trace.write("/push", 0.1, {"event": "start", "force": [0.0, -80.0, 0.0],
                                   "body": "pelvis"})
        trace.write("/step", 0.15, {"index": 1, "foot": "left", "start": 0.05, "duration": 0.1,
                                    "planned_duration": 0.1, "position": [0.0, 0.0725]})
        trace.write("/regeneration", 0.16, REGENERATION)


def test_read_back_with_the_mcap_protobuf_decoders(tmp_path):
    """Every channel is protobuf (no JSON left): mcap's own decoder factory reads them all."""
    path = tmp_path / "trace.mcap"
    write_sample(path)
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == ""
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == set(REQUIRED_TOPICS) | {"/fault", "/sensors", TF_TOPIC}
        for channel in topics.values():
            assert channel.message_encoding == "protobuf"
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "protobuf"
            expected = ("foxglove.FrameTransforms" if channel.topic == TF_TOPIC
                        else TOPIC_SCHEMAS[channel.topic][0])
            assert schema.name == expected
        assert summary.statistics.message_count == 200 * 3 + 20 + 3  # one /tf message a frame
        decoded = {}
        for _, channel, message, proto in reader.iter_decoded_messages():
            decoded.setdefault(channel.topic, []).append((message, proto))
    com_true = decoded["/com/true"]
    assert [m.sequence for m, _ in com_true] == list(range(200))
    last, proto = com_true[-1]
    assert last.log_time == last.publish_time == 199_000_000  # sim time [ns]
    assert proto.t == pytest.approx(0.199)
    assert list(proto.position) == pytest.approx([0.199, 0.0, 0.5])
    _, poses = decoded[TF_TOPIC][-1]
    assert type(poses).DESCRIPTOR.full_name == FrameTransforms.DESCRIPTOR.full_name
    assert [p.child_frame_id for p in poses.transforms] == BODIES
    pose = poses.transforms[-1]
    assert type(pose).DESCRIPTOR.full_name == FrameTransform.DESCRIPTOR.full_name
    assert (pose.parent_frame_id, pose.child_frame_id) == ("world", "RFoot")
    assert pose.timestamp.ToNanoseconds() == 190_000_000
    assert [pose.rotation.x, pose.rotation.y, pose.rotation.z, pose.rotation.w] == [0.5] * 4
    _, regeneration = decoded["/regeneration"][0]
    assert list(regeneration.step_times) == [0.4, 0.9, 1.0]  # 'T' clashes with 't'


def test_read_trace_and_metadata(tmp_path):
    path = tmp_path / "trace.mcap"
    write_sample(path)
    trace = read_trace(path)
    assert set(trace) == set(TOPIC_SCHEMAS) | {TF_TOPIC}
    assert len(trace["/com/true"]) == 200 and len(trace["/feet"]) == 200
    assert trace["/zmp/measured"] == []  # registered, no messages
    time_s, push = trace["/push"][0]
    assert time_s == pytest.approx(0.1)
    assert push == {"t": 0.1, "event": "start", "force": [0.0, -80.0, 0.0], "body": "pelvis"}
    assert trace["/step"][0][1] == {"t": 0.15, "index": 1, "foot": "left", "start": 0.05,
                                    "duration": 0.1, "planned_duration": 0.1,
                                    "position": [0.0, 0.0725]}
    assert trace["/regeneration"][0][1] == {"t": 0.16, **REGENERATION}
    assert trace["/feet"][3][1] == {"t": 0.003, **feet(),
                                    "right_measured_in_sim": [0.0, -0.07, 0.1]}
    assert read_metadata(path) == METADATA


def test_body_poses_read_back_in_the_agreed_shape(tmp_path):
    path = tmp_path / "trace.mcap"
    write_sample(path)
    poses = read_trace(path)[TF_TOPIC]
    assert len(poses) == 20 * len(BODIES)
    times = [t for t, _ in poses]
    assert times == sorted(times)
    assert [m["child_frame_id"] for _, m in poses[:6]] == BODIES * 2
    time_s, waist = poses[-3]
    positions, _ = body_poses(190)
    assert time_s == pytest.approx(0.19)
    assert waist == {"parent_frame_id": "world", "child_frame_id": "Waist",
                     "translation": pytest.approx(list(positions[0])),
                     "rotation": pytest.approx([0.0, 0.0, math.sin(0.095), math.cos(0.095)])}
    assert set(waist) == {"parent_frame_id", "child_frame_id", "translation", "rotation"}


def test_every_schema_lists_t_and_required_fields():
    for topic, (_, schema) in TOPIC_SCHEMAS.items():
        assert schema["type"] == "object", topic
        assert "t" in schema["required"]
        assert set(schema["required"]) <= set(schema["properties"])


def test_non_finite_values_are_kept_in_the_file_and_read_as_none(tmp_path):
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}) as trace:
        trace.write("/com/estimate", 1.0, {"position": [math.nan, 1.0, math.inf],
                                           "velocity": np.array([0.0, -np.inf, 2.0])})
        trace.write("/zmp/measured", 1.0, {"position": np.array([np.nan, 0.5], np.float32)})
        trace.write("/feet", 1.0, {**feet(), "left_force": math.nan, "right_force": None})
        trace.write("/step", 1.0, {"index": 1, "foot": "left", "start": 0.5, "duration": 0.5,
                                   "planned_duration": None, "position": [None, 0.07],
                                   "peak": math.inf})
    trace = read_trace(path)
    (_, estimate), = trace["/com/estimate"]
    assert estimate["position"] == [None, 1.0, None]
    assert estimate["velocity"] == [0.0, None, 2.0]
    assert trace["/zmp/measured"][0][1]["position"] == [None, 0.5]
    assert (trace["/feet"][0][1]["left_force"], trace["/feet"][0][1]["right_force"]) == \
        (None, None)
    step = trace["/step"][0][1]
    assert (step["planned_duration"], step["position"], step["peak"]) == (None, [None, 0.07], None)
    with open(path, "rb") as stream:  # what Foxglove and Rerun see: the values as written
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        (*_, proto), = reader.iter_decoded_messages(topics=["/com/estimate"])
    assert math.isnan(proto.position[0]) and proto.position[2] == math.inf


def test_numpy_values_are_written(tmp_path):
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}) as trace:
        trace.write("/joints", np.float64(0.5), {"link_position": np.arange(3.0),
                                                 "motor_position": np.zeros(3, np.float32),
                                                 "spring_torque": [np.float32(1.5)] * 3,
                                                 "motor_torque": [2.0] * 3})
        trace.write("/regeneration", 0.5, {**REGENERATION, "iterations": np.int64(5),
                                           "T": np.array([0.4, 0.9, 1.0])})
        trace.write_body_poses(0.5, tuple(BODIES), *(a.tolist() for a in body_poses(0)))
    trace = read_trace(path)
    assert trace["/joints"][0][1]["link_position"] == [0.0, 1.0, 2.0]
    assert trace["/joints"][0][1]["spring_torque"] == [1.5] * 3
    assert trace["/regeneration"][0][1]["iterations"] == 5
    assert trace["/regeneration"][0][1]["T"] == [0.4, 0.9, 1.0]
    assert len(trace[TF_TOPIC]) == 3


def test_open_ended_records_keep_their_extra_fields(tmp_path):
    path = tmp_path / "trace.mcap"
    extra = {"reason": "push", "state": {"y0": np.float64(0.01), "stance_side": "left"},
             "lip_footsteps_y": [0.07, np.nan], "cost": 1.5}
    with TraceWriter(path, {}) as trace:
        trace.write("/regeneration", 1.0, {**REGENERATION, **extra, "iterations": None})
    (_, record), = read_trace(path)["/regeneration"]
    assert record == {"t": 1.0, **REGENERATION, "iterations": None, "reason": "push",
                      "state": {"y0": 0.01, "stance_side": "left"},
                      "lip_footsteps_y": [0.07, None], "cost": 1.5}


def test_identical_messages_give_identical_bytes(tmp_path):
    write_sample(tmp_path / "a.mcap")
    write_sample(tmp_path / "b.mcap")
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def chunk_indexes(path):
    with open(path, "rb") as stream:
        return make_reader(stream).get_summary().chunk_indexes


def test_chunks_are_small(tmp_path):
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}, max_chunk_interval=math.inf) as trace:
        for i in range(5000):
            trace.write("/com/true", i * 0.001, com(i * 1e-4))
    chunks = chunk_indexes(path)
    # The first chunk also holds the schemas and channels: up to one message more.
    assert all(c.uncompressed_size <= CHUNK_SIZE + 1024 for c in chunks)
    assert all(c.uncompressed_size <= CHUNK_SIZE for c in chunks[1:])
    assert len(chunks) > 5


@pytest.mark.parametrize("interval", [0.1, 0.035])
def test_chunks_are_closed_by_simulated_time(tmp_path, interval):
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}, max_chunk_interval=interval) as trace:
        for i in range(300):  # 3 s at 100 Hz: a few kB per second, far below CHUNK_SIZE
            trace.write("/com/true", i * 0.01, com(0.0))
    # A chunk closes at the first frame `interval` or more after the last one closed (or after
    # the first message): every `step` here; the last chunk is closed by close().
    step = math.ceil(interval / 0.01 - 1e-9) * 0.01
    ends = [c.message_end_time / 1e9 for c in chunk_indexes(path)]
    assert ends[0] == pytest.approx(step)
    assert np.diff(ends[:-1]) == pytest.approx(step)
    assert ends[-1] == pytest.approx(2.99)


def test_events_may_carry_more_fields_than_the_schema(tmp_path):
    with TraceWriter(tmp_path / "trace.mcap", {}) as trace:
        trace.write("/step", 1.0, {"index": 1, "foot": "left", "start": 0.6, "duration": 1.0,
                                   "planned_duration": 1.0, "position": [0.0, 0.07],
                                   "touchdown_force": 300.0})
    assert read_trace(tmp_path / "trace.mcap")["/step"][0][1]["touchdown_force"] == 300.0


@pytest.mark.parametrize("topic, message, error", [
    ("/com/trueish", com(0.0), KeyError),
    ("/com/true", {"position": [0.0, 0.0, 0.5]}, ValueError),  # velocity missing
    ("/com/true", {**com(0.0), "accel": [0, 0, 0]}, ValueError),  # not in the schema
    ("/com/true", {**com(0.0), "t": 1.0}, ValueError),  # the writer adds t
    ("/step", {"index": 1, "foot": "left", "start": 0.6, "duration": 1.0,
               "planned_duration": 1.0, "position": [0.0, 0.07], "t": 1.0}, ValueError),
    ("/step", {"index": 1, "foot": "left", "start": 0.6, "duration": 1.0,
               "planned_duration": 1.0, "position": [0.0, 0.07], "extra": "{}"}, ValueError),
    ("/com/true", {**com(0.0), "position": "up"}, TypeError),
    ("/step", {"index": 1.5, "foot": "left", "start": 0.6, "duration": 1.0,
               "planned_duration": 1.0, "position": [0.0, 0.07]}, TypeError),
])
def test_programming_errors_are_raised(tmp_path, topic, message, error):
    with TraceWriter(tmp_path / "trace.mcap", {}) as trace, pytest.raises(error) as e:
        trace.write(topic, 1.0, message)
    if error is TypeError:
        assert topic in str(e.value)


@pytest.mark.parametrize("time_s", [-0.001, math.nan, math.inf])
def test_bad_time_is_rejected(tmp_path, time_s):
    with TraceWriter(tmp_path / "trace.mcap", {}) as trace:
        with pytest.raises(ValueError):
            trace.write("/com/true", time_s, com(0.0))
        with pytest.raises(ValueError):
            trace.write_body_poses(time_s, BODIES, *body_poses(0))


def test_signals_held_raises_a_sigint_when_the_block_ends_even_if_another_thread_gets_it():
    # the process's other threads (BLAS workers, say) do not block SIGINT: the kernel may hand it
    # to one of them, and Python then runs the handler in the main thread at its next bytecode
    import os
    import signal
    import threading
    import time

    from gaitregen.trace.writer import signals_held

    stop = threading.Event()
    helper = threading.Thread(target=stop.wait)
    helper.start()
    inside = []
    try:
        with pytest.raises(KeyboardInterrupt), signals_held():
            os.kill(os.getpid(), signal.SIGINT)
            for i in range(1000):   # its jumps and calls: where a pending handler runs
                inside.append(i)  # noqa: PERF402
            time.sleep(0.05)
            inside.append("end of the block")
    finally:
        stop.set()
        helper.join()
    assert inside[-1] == "end of the block"


@pytest.mark.parametrize("interval", [0.0, 1e-10, -1.0, math.nan])
def test_a_chunk_interval_below_a_log_time_step_is_refused(tmp_path, interval):
    with pytest.raises(ValueError, match="max_chunk_interval must be >= 1e-9 s"):
        TraceWriter(tmp_path / "trace.mcap", {}, max_chunk_interval=interval)


def test_body_poses_must_match_the_names(tmp_path):
    positions, quaternions = body_poses(0)
    with TraceWriter(tmp_path / "trace.mcap", {}) as trace:
        with pytest.raises(ValueError, match=r"3 names need positions of shape \(3, 3\)"):
            trace.write_body_poses(0.0, BODIES, positions[:2], quaternions)
        with pytest.raises(ValueError, match="quaternions"):
            trace.write_body_poses(0.0, BODIES, positions, quaternions[:, :3])
        trace.write_body_poses(0.0, BODIES, positions, quaternions)
        trace.write_body_poses(0.01, BODIES[:2], positions[:2], quaternions[:2])  # new names
    poses = read_trace(tmp_path / "trace.mcap")[TF_TOPIC]
    assert [m["child_frame_id"] for _, m in poses] == BODIES + BODIES[:2]


def test_metadata_must_be_strings(tmp_path):
    with pytest.raises(TypeError, match="must be str"):
        TraceWriter(tmp_path / "trace.mcap", {"gaitregen": {"version": 1}})


def test_close_is_idempotent_and_final(tmp_path):
    path = tmp_path / "trace.mcap"
    trace = TraceWriter(path, METADATA)
    trace.write("/com/true", 0.0, com(0.0))
    trace.close()
    size = path.stat().st_size
    trace.close()
    assert path.stat().st_size == size
    with pytest.raises(ValueError, match="closed"):
        trace.write("/com/true", 0.1, com(0.0))
    with pytest.raises(ValueError, match="closed"):
        trace.write_body_poses(0.1, BODIES, *body_poses(0))
    assert len(read_trace(path)["/com/true"]) == 1


def test_context_manager_finishes_the_file_on_error(tmp_path):
    path = tmp_path / "trace.mcap"
    with pytest.raises(KeyboardInterrupt), TraceWriter(path, METADATA) as trace:
        trace.write("/com/true", 0.0, com(0.0))
        raise KeyboardInterrupt
    assert len(read_trace(path)["/com/true"]) == 1
    assert read_metadata(path) == METADATA


def test_an_unfinished_file_is_a_trace_error_that_names_recover(tmp_path):
    path = tmp_path / "trace.mcap"
    write_sample(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(TraceError, match=r"cut.mcap: not a finished MCAP trace .* gaitregen "
                       r"recover"):
        read_trace(cut)
    with pytest.raises(TraceError, match="cut.mcap"):
        read_metadata(cut)


def test_json_traces_written_before_protobuf_still_read(tmp_path):
    from mcap.writer import Writer
    path = tmp_path / "old.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = writer.register_channel("/com/true", "json", writer.register_schema(
            "gaitregen.ComState", "jsonschema", json.dumps(TOPIC_SCHEMAS["/com/true"][1]).encode()))
        writer.add_message(channel, log_time=10**9, publish_time=10**9,
                           data=json.dumps({"t": 1.0, **com(0.2)}).encode())
        writer.finish()
    assert read_trace(path) == {"/com/true": [(1.0, {"t": 1.0, **com(0.2)})]}


def test_feet_fields_of_traces_written_before_they_said_their_frame_read_renamed(tmp_path):
    # /feet's measured ankles were left_measured / right_measured: an old protobuf
    # trace, its schema built from the present one with the old names, reads under the new ones
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.writer import Writer

    from gaitregen.trace.schema import _file_descriptor
    name, schema = TOPIC_SCHEMAS["/feet"]
    old = {"left_measured_in_sim": "left_measured", "right_measured_in_sim": "right_measured"}
    old_schema = {**schema, "properties": {old.get(k, k): v
                                           for k, v in schema["properties"].items()}}
    file = _file_descriptor(name, old_schema)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(file)
    message = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))(
        t=0.5, left_reference=[0.0, 0.07, 0.1], right_reference=[0.0, -0.07, 0.1],
        left_measured=[0.01, 0.07, 0.1], right_measured=[0.02, -0.07, 0.1], support="double",
        left_force=160.0, right_force=170.0)
    path = tmp_path / "old.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = writer.register_channel("/feet", "protobuf", writer.register_schema(
            name, "protobuf", descriptor_pb2.FileDescriptorSet(file=[file]).SerializeToString()))
        writer.add_message(channel, log_time=5 * 10**8, publish_time=5 * 10**8,
                           data=message.SerializeToString())
        writer.finish()
    (time, record), = read_trace(path)["/feet"]
    assert time == 0.5 and "left_measured" not in record
    assert record["left_measured_in_sim"] == [0.01, 0.07, 0.1]
    assert record["right_measured_in_sim"] == [0.02, -0.07, 0.1]
    assert record["left_reference"] == [0.0, 0.07, 0.1]


# --- what Rerun's MCAP importer makes of a trace --------------------------------------------------

def rerun_columns(path):
    """entity path -> {column name: (arrow type, values)} from Rerun's MCAP importer."""
    rr = pytest.importorskip("rerun", reason="rerun-sdk not installed")
    if not hasattr(getattr(rr, "chunk", None), "McapReader"):
        pytest.skip("this rerun-sdk has no rr.chunk.McapReader (MCAP import needs >= 0.41)")
    reader = rr.chunk.McapReader(str(path), timeline_type="duration_ns", recover=True)
    columns = {}
    for chunk in reader.stream().to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            entry = columns.setdefault(chunk.entity_path, {}).setdefault(
                name, (batch.schema.field(name).type, []))
            entry[1].extend(batch.column(name).to_pylist())
    return columns


def test_rerun_imports_poses_as_transforms_and_fields_as_numbers(tmp_path):
    import pyarrow as pa

    path = tmp_path / "trace.mcap"
    with TraceWriter(path, METADATA) as trace:  # one message on every topic
        for topic, (_, schema) in TOPIC_SCHEMAS.items():
            fields = {}
            for name, prop in schema["properties"].items():
                kind = prop["type"] if isinstance(prop["type"], str) else prop["type"][0]
                fields[name] = {"array": [1.0, 2.0], "number": 1.5, "integer": 3,
                                "string": "ok"}[kind]
            del fields["t"]
            trace.write(topic, 0.5, fields)
        trace.write_body_poses(0.5, BODIES, *body_poses(0))
        trace.write_body_poses(0.6, BODIES, *body_poses(200))
    columns = rerun_columns(path)

    tf = columns[TF_TOPIC]
    assert tf["Transform3D:child_frame"][1] == [[b] for b in BODIES] * 2
    assert tf["Transform3D:parent_frame"][1] == [["world"]] * 6
    assert tf["Transform3D:translation"][1][3] == [pytest.approx([0.2, 0.0, 0.6])]
    assert tf["Transform3D:quaternion"][1][3] == [pytest.approx([0, 0, math.sin(0.1),
                                                                 math.cos(0.1)], abs=1e-6)]
    assert tf["message_log_time"][1][3].total_seconds() == pytest.approx(0.6)

    for topic, (schema_name, schema) in TOPIC_SCHEMAS.items():
        arrow_type, values = columns[topic][f"{schema_name}:message"]
        struct = arrow_type.value_type
        for name, prop in schema["properties"].items():
            field = struct.field(prop.get("x-protobuf-name", name))
            if prop["type"] == "array":
                assert field.type.value_type == pa.float64(), (topic, name)
            elif "number" in prop["type"]:
                assert field.type == pa.float64(), (topic, name)
        (message,), = values
        assert message["t"] == 0.5
        for name, prop in schema["properties"].items():
            if prop["type"] == "array":
                assert message[prop.get("x-protobuf-name", name)] == [1.0, 2.0], (topic, name)


# --- the writer's own encodings, against the libraries' ------------------------------------------

def rewrite_with_mcaps_writer(path, out):
    """``path`` written again through ``mcap.writer.Writer``, record by record: the same header,
    metadata, schemas, channels and messages, each chunk closed where ``path`` closes it and
    compressed at the trace's zstd level (``Writer`` calls ``zstandard.compress`` at its default)."""
    import types
    from unittest import mock

    import mcap.writer
    import zstandard
    from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap.writer import CompressionType, Writer

    from gaitregen.trace.mcap_writer import ZSTD_LEVEL

    at_level = types.SimpleNamespace(compress=lambda data: zstandard.compress(data, ZSTD_LEVEL))
    with (open(path, "rb") as source, open(out, "wb") as target,
          mock.patch.object(mcap.writer, "zstandard", at_level)):
        writer = Writer(target, chunk_size=2**40, compression=CompressionType.ZSTD)
        registered = set()

        def copy(record):
            if isinstance(record, Schema) and ("schema", record.id) not in registered:
                assert writer.register_schema(record.name, record.encoding, record.data) == \
                    record.id
                registered.add(("schema", record.id))
            elif isinstance(record, Channel) and ("channel", record.id) not in registered:
                assert writer.register_channel(record.topic, record.message_encoding,
                                               record.schema_id, record.metadata) == record.id
                registered.add(("channel", record.id))
            elif isinstance(record, Message):
                writer.add_message(record.channel_id, log_time=record.log_time,
                                   data=record.data, publish_time=record.publish_time,
                                   sequence=record.sequence)

        for record in StreamReader(source, emit_chunks=True, validate_crcs=True).records:
            if isinstance(record, Header):
                writer.start(profile=record.profile, library=record.library)
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, record.metadata)
            elif isinstance(record, Chunk):
                for inner in breakup_chunk(record, validate_crc=True):
                    copy(inner)
                writer.flush()
            elif isinstance(record, Footer):
                writer.finish()
            else:   # the summary's schemas and channels: those of a file without messages
                copy(record)


@pytest.mark.parametrize("interval", [math.inf, 0.035])
def test_the_file_is_byte_for_byte_what_mcaps_own_writer_writes(tmp_path, interval):
    """The trace's MCAP writer is a fast path of mcap's: same records, same bytes (one chunk, or
    chunks closed by simulated time)."""
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, METADATA, max_chunk_interval=interval) as trace:
        for i in range(300):
            t = i * 0.001
            trace.write("/com/true", t, com(0.001 * i))
            trace.write("/feet", t, feet())
            if i % 10 == 0:
                trace.write_body_poses(t, BODIES, *body_poses(i))
        trace.write("/regeneration", 0.3, REGENERATION)
    rewrite_with_mcaps_writer(path, tmp_path / "mcap.mcap")
    chunks = chunk_indexes(path)
    assert len(chunks) == (2 if interval == math.inf else 9)   # by size, or by time
    assert path.read_bytes() == (tmp_path / "mcap.mcap").read_bytes()


def test_an_empty_trace_is_what_mcaps_own_writer_writes(tmp_path):
    path = tmp_path / "trace.mcap"
    TraceWriter(path, METADATA).close()
    rewrite_with_mcaps_writer(path, tmp_path / "mcap.mcap")
    assert path.read_bytes() == (tmp_path / "mcap.mcap").read_bytes()
    assert read_trace(path)["/com/true"] == [] and read_metadata(path) == METADATA


def library_frame_transforms(time_ns, names, positions, quaternions_wxyz):
    message = FrameTransforms()
    for name, (x, y, z), (qw, qx, qy, qz) in zip(names, positions, quaternions_wxyz):
        pose = message.transforms.add(parent_frame_id="world", child_frame_id=name)
        pose.timestamp.FromNanoseconds(time_ns)
        pose.translation.x, pose.translation.y, pose.translation.z = x, y, z
        pose.rotation.x, pose.rotation.y, pose.rotation.z, pose.rotation.w = qx, qy, qz, qw
    return message


def raw_tf_messages(path):
    with open(path, "rb") as stream:
        return [m.data for _, _, m in make_reader(stream).iter_messages(topics=[TF_TOPIC])]


# times whose varints change length: 0 (fields left out), 1 and 2 byte nanos, whole seconds,
# 5-byte seconds
TIMES_NS = [0, 127, 128, 10_000_000, 999_999_999, 1_000_000_000, 20_010_000_000, 2**40 + 7]


def test_body_poses_are_the_bytes_the_protobuf_library_writes(tmp_path):
    """No zero among the values (the library leaves zeros out): the encodings agree byte for
    byte, over timestamp varints of every length and a 200-character name."""
    rng = np.random.default_rng(3)
    names = ["Waist", "LFoot", "x" * 200]
    path = tmp_path / "trace.mcap"
    frames = []
    with TraceWriter(path, {}) as trace:
        for time_ns in TIMES_NS:
            positions, quaternions = rng.uniform(0.1, 1.0, (3, 3)), rng.uniform(-1.0, -0.1, (3, 4))
            trace.write_body_poses(time_ns / 1e9, names, positions, quaternions)
            frames.append(library_frame_transforms(time_ns, names, positions, quaternions))
    assert raw_tf_messages(path) == [f.SerializeToString() for f in frames]


def test_body_poses_with_zeros_parse_as_the_library_message(tmp_path):
    positions, quaternions = body_poses(0)   # zeros, and -0.0
    quaternions[2, 1] = -0.0
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}) as trace:
        trace.write_body_poses(0.0, BODIES, positions, quaternions)
    (data,) = raw_tf_messages(path)
    assert FrameTransforms.FromString(data) == library_frame_transforms(0, BODIES, positions,
                                                                        quaternions)
    (_, waist), *_ = read_trace(path)[TF_TOPIC]
    assert waist["translation"] == [0.0, 0.0, 0.6] and waist["rotation"] == [0.0, 0.0, 0.0, 1.0]


def test_traces_with_one_frame_transform_per_body_still_read(tmp_path):
    """Traces written before FrameTransforms: one foxglove.FrameTransform message per body."""
    from mcap.writer import Writer
    path = tmp_path / "old.mcap"
    positions, quaternions = body_poses(10)
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = writer.register_channel(TF_TOPIC, "protobuf", writer.register_schema(
            FrameTransform.DESCRIPTOR.full_name, "protobuf",
            build_file_descriptor_set(FrameTransform).SerializeToString()))
        for pose in library_frame_transforms(10**7, BODIES, positions, quaternions).transforms:
            writer.add_message(channel, log_time=10**7, publish_time=10**7,
                               data=pose.SerializeToString())
        writer.finish()
    new = tmp_path / "new.mcap"
    with TraceWriter(new, {}) as trace:
        trace.write_body_poses(0.01, BODIES, positions, quaternions)
    assert read_trace(path)[TF_TOPIC] == read_trace(new)[TF_TOPIC]
    assert [m["child_frame_id"] for _, m in read_trace(path)[TF_TOPIC]] == BODIES


# --- StateFrame: the state topics of one time in one pass --------------------------------------

_FRAME_TOPICS = [
    ("/com/reference", {"position": 3, "velocity": 3}),
    ("/zmp/measured", {"position": 2}),
    ("/feet", {"left_reference": 3, "right_reference": 3, "left_measured_in_sim": 3,
               "right_measured_in_sim": 3, "support": str, "left_force": 0, "right_force": 0}),
    ("/joints", {"link_position": 23, "motor_position": 23, "spring_torque": 23,
                 "motor_torque": 23}),
]


def _frame_messages(rng, present_zmp):
    arrays = {topic: {name: (rng.normal(size=n) if n else float(rng.normal()))
                      for name, n in fields.items() if n is not str}
              for topic, fields in _FRAME_TOPICS}
    arrays["/feet"]["support"] = str(rng.choice(["double", "left", "right"]))
    return [(topic, arrays[topic]) for topic, _ in _FRAME_TOPICS
            if topic != "/zmp/measured" or present_zmp]


@pytest.mark.parametrize("interval", [0.03, math.inf])   # chunks closed by time, by size
def test_state_frame_writes_the_bytes_of_one_write_per_message(tmp_path, interval):
    names = [f"body{i}" for i in range(23)]
    rng = np.random.default_rng(7)
    frames = []
    for i in range(400):   # ~2.5 KB a frame: 64 KB chunks fill up without a time limit
        time_s = 0.01 * i + (1.0 if i > 200 else 0.0)   # the /tf timestamp changes length
        positions, quaternions = rng.normal(size=(23, 3)), rng.normal(size=(23, 4))
        frames.append((time_s, _frame_messages(rng, present_zmp=i % 7 != 3), positions,
                       quaternions))
    one_by_one, framed = tmp_path / "one_by_one.mcap", tmp_path / "framed.mcap"
    with TraceWriter(one_by_one, METADATA, max_chunk_interval=interval) as trace:
        for time_s, messages, positions, quaternions in frames:
            for topic, message in messages:
                trace.write(topic, time_s, message)
            trace.write_body_poses(time_s, names, positions, quaternions)
    with TraceWriter(framed, METADATA, max_chunk_interval=interval) as trace:
        frame = trace.state_frame(_FRAME_TOPICS, names)
        for time_s, messages, positions, quaternions in frames:
            by_topic = dict(messages)
            for topic, fields in _FRAME_TOPICS:
                for name, n in fields.items():
                    if n is not str and topic in by_topic:
                        frame.values[frame.slot(topic, name)] = by_topic[topic][name]
            frame.poses[:, :3] = positions
            frame.poses[:, 3:6] = quaternions[:, 1:]
            frame.poses[:, 6] = quaternions[:, 0]
            frame.write(time_s, [topic in by_topic for topic, _ in _FRAME_TOPICS],
                        [by_topic["/feet"]["support"]])
    assert framed.read_bytes() == one_by_one.read_bytes()
    assert len(read_trace(framed)["/zmp/measured"]) == sum(i % 7 != 3 for i in range(400))


_SIDES = ["double", "left", "right"]


def _rows_and_reference(frame, rng, count):
    """Rows for a RowWriter of ``frame`` (its values, then the time, support and ZMP flag
    columns and two inputs of the ops) and the values each frame must hold (the ops done)."""
    width = frame.values.size
    rows = rng.normal(size=(count, width + 6))   # one column more than read: as captured rows
    rows[:, width] = [0.01 * i + (1.0 if i > 150 else 0.0) for i in range(count)]  # stamps change length
    rows[:, width + 1] = rng.integers(0, 3, size=count)
    rows[:, width + 2] = [float(i % 7 != 3) for i in range(count)]
    motor, link = frame.slot("/joints", "motor_position"), frame.slot("/joints", "link_position")
    spring, torque = frame.slot("/joints", "spring_torque"), frame.slot("/joints", "motor_torque")
    stiffness = rng.uniform(50.0, 500.0, size=23)
    stiffness[[4, 9]] = 0.0                        # joints without a spring: the torque copied
    ops = [("minus_scaled", motor.start, width + 3, width + 4, 0.025)]
    ops += [("scaled_difference", out, a, b, float(k)) for out, a, b, k in zip(
        range(spring.start, spring.stop), range(motor.start, motor.stop),
        range(link.start, link.stop), stiffness)]
    ops += [("copy", spring.start + j, torque.start + j, 0, 0.0) for j in (4, 9)]
    reference = rows.copy()
    reference[:, motor.start] = reference[:, width + 3] - 0.025 * reference[:, width + 4]
    reference[:, spring] = (reference[:, motor] - reference[:, link]) * stiffness
    reference[:, spring.start + np.array([4, 9])] = reference[:, torque.start + np.array([4, 9])]
    layout = {"time": width, "support": width + 1, "flag": width + 2,
              "present": {flag: [True, flag, True, True] for flag in (False, True)},
              "strings": [(side,) for side in _SIDES], "ops": ops}
    return rows, reference, layout


@pytest.mark.parametrize("interval", [0.03, math.inf])   # chunks closed by time, by size
@pytest.mark.parametrize("bodies", [23, 250])   # 250: frames of ~24 KB, the C buffers move
def test_rows_written_by_the_compiled_writer_are_the_frames_written_one_by_one(tmp_path,
                                                                              interval, bodies):
    from gaitregen import loop_library

    names = [f"body{i}" for i in range(bodies)]
    one_by_one, compiled = tmp_path / "one_by_one.mcap", tmp_path / "compiled.mcap"
    push = {"event": "start", "force": [0.0, -80.0, 0.0], "body": "pelvis"}
    with TraceWriter(one_by_one, METADATA, max_chunk_interval=interval) as trace:
        frame = trace.state_frame(_FRAME_TOPICS, names)
        rows, reference, layout = _rows_and_reference(frame, np.random.default_rng(11), 300)
        width = frame.values.size
        for row in reference:
            frame.values[:] = row[:width]
            frame.write(row[width], layout["present"][row[width + 2] != 0.0],
                        layout["strings"][int(row[width + 1])])
        trace.write("/push", 4.0, push)
    with TraceWriter(compiled, METADATA, max_chunk_interval=interval) as trace:
        frame = trace.state_frame(_FRAME_TOPICS, names)
        writer = frame.row_writer(loop_library.load(), **layout)
        start = end = 0
        # a buffer gathered in batches across chunks and shapes, emptied now and then
        for size, emptied in itertools.cycle([(1, False), (7, False), (2, True), (30, False),
                                              (5, True)]):
            end = min(end + size, 300)
            writer.write(rows[start:end])
            assert writer.written == end - start
            if emptied:
                writer.restart()
                start = end
            if end == 300:
                break
        assert frame.frames_written == 300
        trace.write("/push", 4.0, push)   # a message after them: the sequences and chunk as before
    assert np.array_equal(rows, reference)   # the ops done in place
    assert compiled.read_bytes() == one_by_one.read_bytes()


def test_the_compiled_row_writer_refuses_rows_it_cannot_write(tmp_path):
    from gaitregen import loop_library

    with TraceWriter(tmp_path / "t.mcap", METADATA) as trace:
        frame = trace.state_frame(_FRAME_TOPICS)
        rows, _, layout = _rows_and_reference(frame, np.random.default_rng(3), 4)
        writer = frame.row_writer(loop_library.load(), **layout)
        with pytest.raises(ValueError, match="rows of"):
            writer.write(rows[:, :frame.values.size])
        bad = rows.copy()
        bad[2, layout["support"]] = 3.0
        with pytest.raises(ValueError, match="support column of row 2"):
            writer.write(bad)
        assert writer.written == 2 and frame.frames_written == 2
        bad[2, layout["support"]], bad[2, layout["time"]] = 1.0, -0.5
        with pytest.raises(ValueError, match="time must be finite and >= 0 s"):
            writer.write(bad)
        bad[2, layout["time"]] = 1e10   # past an int64 log time in ns
        with pytest.raises(ValueError, match="below 9.2e9 s"):
            writer.write(bad)
        writer.write(rows)
        assert writer.written == 4
        with pytest.raises(ValueError, match="refused"):
            frame.row_writer(loop_library.load(), **{**layout, "strings": [("x",)] * 9})
        with pytest.raises(ValueError, match="refused"):
            frame.row_writer(loop_library.load(), **{**layout, "ops": [("copy", -1, 0, 0, 0.0)]})
    assert [t for t, _ in read_trace(tmp_path / "t.mcap")["/com/reference"]] == pytest.approx(
        rows[:, layout["time"]].tolist())


def test_state_frame_refuses_topics_and_fields_it_cannot_write(tmp_path):
    with TraceWriter(tmp_path / "t.mcap", {}) as trace:
        with pytest.raises(ValueError, match="not a state topic"):
            trace.state_frame([("/step", {"index": 0})])
        with pytest.raises(ValueError, match="every field"):
            trace.state_frame([("/com/reference", {"position": 3})])
