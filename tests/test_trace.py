"""Trace writer: MCAP layout, schemas, metadata, NaN handling, determinism."""

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from gaitregen.trace import (
    CHUNK_SIZE,
    TOPIC_SCHEMAS,
    TraceWriter,
    read_metadata,
    read_trace,
)

SPEC_TOPICS = ["/com/reference", "/com/estimate", "/com/true", "/zmp/reference",
               "/zmp/measured", "/feet", "/step", "/regeneration", "/push", "/controller",
               "/joints"]
METADATA = {"scenario": {"toml": 'name = "demo"\n'},
            "gaitregen": {"version": "0.1.0", "model_sha256": "ab" * 32}}


def com(x):
    return {"position": [x, 0.0, 0.5], "velocity": [0.1, -0.2, 0.0]}


def feet():
    return {"left_reference": [0.0, 0.07, 0.1], "left_measured": [0.0, 0.07, 0.1],
            "right_reference": [0.0, -0.07, 0.1], "right_measured": [0, -0.07, 0.1],
            "support": "double", "left_force": 196.2, "right_force": 196.2}


def write_sample(path):
    with TraceWriter(path, METADATA) as trace:
        for i in range(200):
            t = i * 0.001
            trace.write("/com/true", t, com(0.001 * i))
            trace.write("/com/reference", t, com(0.0))
            trace.write("/feet", t, feet())
        trace.write("/push", 0.1, {"event": "start", "force": [0.0, -80.0, 0.0],
                                   "body": "pelvis"})
        trace.write("/step", 0.15, {"index": 1, "foot": "left", "start": 0.05, "duration": 0.1,
                                    "planned_duration": 0.1, "position": [0.0, 0.0725]})


def test_read_back_with_mcap_reader(tmp_path):
    path = tmp_path / "trace.mcap"
    write_sample(path)
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == ""
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(SPEC_TOPICS) | {"/fault"} <= set(topics)
        for channel in topics.values():
            assert channel.message_encoding == "json"
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            assert schema.name == TOPIC_SCHEMAS[channel.topic][0]
            assert json.loads(schema.data) == TOPIC_SCHEMAS[channel.topic][1]
        assert summary.statistics.message_count == 602
        assert len(summary.chunk_indexes) >= 1
        messages = list(reader.iter_messages(topics=["/com/true"]))
    assert [m.sequence for _, _, m in messages] == list(range(200))
    _, _, last = messages[-1]
    assert last.log_time == last.publish_time == 199_000_000  # sim time [ns]
    decoded = json.loads(last.data)
    assert decoded["t"] == pytest.approx(0.199)
    assert decoded["position"][0] == pytest.approx(0.199)


def test_read_trace_and_metadata(tmp_path):
    path = tmp_path / "trace.mcap"
    write_sample(path)
    trace = read_trace(path)
    assert len(trace["/com/true"]) == 200 and len(trace["/feet"]) == 200
    assert trace["/regeneration"] == []  # registered, no messages
    time_s, push = trace["/push"][0]
    assert time_s == pytest.approx(0.1)
    assert push == {"t": 0.1, "event": "start", "force": [0.0, -80.0, 0.0], "body": "pelvis"}
    assert trace["/step"][0][1]["position"] == [0.0, 0.0725]
    assert read_metadata(path) == METADATA


def test_every_schema_lists_t_and_required_fields():
    for topic, (_, schema) in TOPIC_SCHEMAS.items():
        assert schema["type"] == "object", topic
        assert "t" in schema["required"]
        assert set(schema["required"]) <= set(schema["properties"])


def test_non_finite_values_become_null(tmp_path):
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}) as trace:
        trace.write("/com/estimate", 1.0, {"position": [math.nan, 1.0, math.inf],
                                           "velocity": np.array([0.0, -np.inf, 2.0])})
        trace.write("/zmp/measured", 1.0, {"position": np.array([np.nan, 0.5], np.float32)})
    (_, estimate), = read_trace(path)["/com/estimate"]
    assert estimate["position"] == [None, 1.0, None]
    assert estimate["velocity"] == [0.0, None, 2.0]
    (_, zmp), = read_trace(path)["/zmp/measured"]
    assert zmp["position"] == [None, 0.5]


def test_numpy_values_are_written(tmp_path):
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}) as trace:
        trace.write("/joints", np.float64(0.5), {"link_position": np.arange(3.0),
                                                 "motor_position": np.zeros(3, np.float32),
                                                 "spring_torque": [np.float32(1.5)] * 3})
        trace.write("/regeneration", 0.5, {
            "time": 0.5, "com_position": [0.0, 0.01], "com_velocity": [0.0, 0.1],
            "T": np.array([0.4, 0.9, 1.0]), "step_length": 0.0, "status": "ok",
            "iterations": np.int64(5), "solve_time_ms": 0.05, "total_time_ms": 1.9})
    trace = read_trace(path)
    assert trace["/joints"][0][1]["link_position"] == [0.0, 1.0, 2.0]
    assert trace["/joints"][0][1]["spring_torque"] == [1.5] * 3
    assert trace["/regeneration"][0][1]["iterations"] == 5


def test_identical_messages_give_identical_bytes(tmp_path):
    write_sample(tmp_path / "a.mcap")
    write_sample(tmp_path / "b.mcap")
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_small_chunks(tmp_path):
    path = tmp_path / "trace.mcap"
    with TraceWriter(path, {}) as trace:
        for i in range(5000):
            trace.write("/com/true", i * 0.001, com(i * 1e-4))
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert all(c.uncompressed_size <= CHUNK_SIZE + 1024 for c in summary.chunk_indexes)
    assert len(summary.chunk_indexes) > 5


def test_step_and_regeneration_records_may_grow(tmp_path):
    with TraceWriter(tmp_path / "trace.mcap", {}) as trace:
        trace.write("/step", 1.0, {"index": 1, "foot": "left", "start": 0.6, "duration": 1.0,
                                   "planned_duration": 1.0, "position": [0.0, 0.07],
                                   "touchdown_force": 300.0})


@pytest.mark.parametrize("topic, message, error", [
    ("/com/trueish", com(0.0), KeyError),
    ("/com/true", {"position": [0.0, 0.0, 0.5]}, ValueError),  # velocity missing
    ("/com/true", {**com(0.0), "accel": [0, 0, 0]}, ValueError),  # not in the schema
    ("/com/true", {**com(0.0), "t": 1.0}, ValueError),  # the writer adds t
    ("/step", {"index": 1, "foot": "left", "start": 0.6, "duration": 1.0,
               "planned_duration": 1.0, "position": [0.0, 0.07], "t": 1.0}, ValueError),
])
def test_programming_errors_are_raised(tmp_path, topic, message, error):
    with TraceWriter(tmp_path / "trace.mcap", {}) as trace, pytest.raises(error):
        trace.write(topic, 1.0, message)


@pytest.mark.parametrize("time_s", [-0.001, math.nan, math.inf])
def test_bad_time_is_rejected(tmp_path, time_s):
    with TraceWriter(tmp_path / "trace.mcap", {}) as trace, pytest.raises(ValueError):
        trace.write("/com/true", time_s, com(0.0))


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
    assert len(read_trace(path)["/com/true"]) == 1


def test_context_manager_finishes_the_file_on_error(tmp_path):
    path = tmp_path / "trace.mcap"
    with pytest.raises(KeyboardInterrupt), TraceWriter(path, METADATA) as trace:
        trace.write("/com/true", 0.0, com(0.0))
        raise KeyboardInterrupt
    assert len(read_trace(path)["/com/true"]) == 1
    assert read_metadata(path) == METADATA
