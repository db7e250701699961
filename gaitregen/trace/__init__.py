"""Trace files: one MCAP file per run, protobuf messages that Foxglove and Rerun both read.

Topics: README.md, "Units and frames"; the poses are Foxglove's well-known
``foxglove.FrameTransform``, which Rerun imports natively. One module per job:

- ``schema``: the topics, their JSON Schemas (fields, units, frames) and the protobuf
  messages generated from them;
- ``wire``: protobuf wire encoding of the messages, the per-tick ones written directly;
- ``mcap_writer``: the MCAP records (chunks, indexes, summary), byte for byte what
  ``mcap.writer.Writer`` writes;
- ``writer``: ``TraceWriter`` (checks and writes messages, closes chunks by simulated time,
  holds signals back while writing a record) and ``StateFrame`` (one time's state messages in
  one pass);
- ``reader``: ``read_trace``, ``read_metadata``;
- ``recover``: ``gaitregen recover``, a finished trace from a killed run's;
- ``data``: ``TraceData``, a trace as numpy arrays and events, for ``view``, ``plot`` and
  ``render``.

The names below are the package's public interface; ``data`` (which loads the MuJoCo model for
footprints) is imported on its own: ``from gaitregen.trace.data import TraceData``. The reader's
and recovery's names are loaded on first use (:func:`__getattr__`): a run writes a trace and
never reads one, and their protobuf and MCAP reading imports cost ~30 ms of every start-up.
"""

import importlib

from gaitregen.trace.schema import (
    EXTRA_FIELD,
    PROTOBUF_NAME,
    TF_TOPIC,
    TOPIC_SCHEMAS,
    WORLD_FRAME,
)
from gaitregen.trace.writer import CHUNK_SIZE, MAX_CHUNK_INTERVAL, StateFrame, TraceWriter

__all__ = [
    "CHUNK_SIZE",
    "EXTRA_FIELD",
    "MAX_CHUNK_INTERVAL",
    "PROTOBUF_NAME",
    "TF_TOPIC",
    "TOPIC_SCHEMAS",
    "WORLD_FRAME",
    "Recovery",
    "RecoveryError",
    "StateFrame",
    "TraceError",
    "TraceWriter",
    "default_output",
    "read_metadata",
    "read_trace",
    "recover_trace",
]

_LAZY = {
    "TraceError": "reader", "read_metadata": "reader", "read_trace": "reader",
    "Recovery": "recover", "RecoveryError": "recover", "default_output": "recover",
    "recover_trace": "recover",
}


def __getattr__(name: str):
    """The reader's and recovery's names, imported when first asked for (module docstring)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
