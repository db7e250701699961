"""A trace as numpy arrays and events: the layer ``gaitregen view``, ``plot`` and ``render``
share.

``TraceData.load(path)`` reads a trace only through ``read_trace`` and ``read_metadata`` and
turns it into time-stamped numpy arrays and event lists:

- ``series(topic, field)``: one field of a state topic over time (null, i.e. non-finite, values
  become NaN);
- ``planned_footsteps``: the pattern's footsteps, i.e. the reference ankle position of the swing
  foot at each reference touchdown (``/feet`` support going from single to double);
- ``steps`` (measured, ``/step``), ``regenerations``, ``pushes`` (start and end paired), ``faults``;
- ``poses()``: the body poses of ``/tf`` (empty for traces written before ``/tf`` existed).

``Footprint`` is the sole box drawn at each footstep, read from the MJCF.

Frames as the trace's (gaitregen.trace.schema): the planned footsteps, the references, the COM
estimate and the measured ZMP are in the pattern's world; ``/com/true``, the ``*_measured_in_sim``
ankles, the measured ``steps``, the push forces and the poses in MuJoCo's world.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from mcap.exceptions import McapError

from gaitregen.errors import ModelError
from gaitregen.model import SCENE_XML
from gaitregen.trace.reader import TraceError, read_metadata, read_trace

logger = logging.getLogger("gaitregen")

TRACE_NAME = "trace.mcap"
"""A run directory given instead of a trace means DIR/trace.mcap (what ``gaitregen run`` writes)."""

REQUIRED_TOPICS = ("/com/reference", "/com/estimate", "/com/true", "/zmp/reference", "/feet")
"""State topics every figure and view needs; a trace without messages on one is refused."""


def _unreadable_errors() -> tuple[type[BaseException], ...]:
    """What reading a damaged or foreign file raises (mcap, struct, zstd, protobuf, json)."""
    errors: list[type[BaseException]] = [OSError, McapError, struct.error, ValueError, EOFError]
    try:
        from zstandard import ZstdError
        errors.append(ZstdError)
    except ImportError:  # mcap 1.6 depends on zstandard; guard anyway
        pass
    try:
        from google.protobuf.message import DecodeError
        errors.append(DecodeError)
    except ImportError:
        pass
    return tuple(errors)


@dataclass(frozen=True)
class Series:
    """One field of a topic over time: ``time`` [s] (N,), ``values`` (N, K), NaN where null."""

    time: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.time)

    def at(self, time_s: float) -> np.ndarray:
        """Values linearly interpolated at ``time_s`` [s] (held at the ends)."""
        return np.array([np.interp(time_s, self.time, column) for column in self.values.T])


@dataclass(frozen=True)
class Footstep:
    """A planned footstep: ankle ``position`` [x, y] in the pattern's world [m] of ``foot`` at
    touchdown ``time`` [s]."""

    index: int
    foot: str
    time: float
    position: np.ndarray


@dataclass(frozen=True)
class MeasuredStep:
    """A ``/step`` record (summary.json ``steps``); ``time`` [s] = its touchdown,
    ``position`` [x, y] [m] the ankle there in MuJoCo's world."""

    index: int
    foot: str
    time: float
    start: float
    duration: float
    planned_duration: float
    position: np.ndarray


@dataclass(frozen=True)
class Push:
    """A push from its ``/push`` start to its end (``end`` None: still on when the trace ends)."""

    start: float
    end: float | None
    force: np.ndarray   # [N] MuJoCo's world
    body: str           # scenario name of the body ("pelvis", "torso")

    def active(self, time_s: float) -> bool:
        return self.start <= time_s and (self.end is None or time_s < self.end)


@dataclass(frozen=True)
class Poses:
    """World poses of one body: ``time`` [s] (N,), ``translation`` [m] (N, 3), ``quaternion``
    (N, 4) in [x, y, z, w] order (as in ``/tf``)."""

    time: np.ndarray
    translation: np.ndarray
    quaternion: np.ndarray


class TraceData:
    """A trace as arrays and events; build it with ``TraceData.load``."""

    def __init__(self, path: Path, topics: dict[str, list[tuple[float, dict[str, Any]]]],
                 metadata: dict[str, dict[str, str]]):
        self.path = path
        self.topics = topics
        self.metadata = metadata
        self._series: dict[tuple[str, str], Series] = {}

    @classmethod
    def load(cls, path: str | os.PathLike[str],
             required: Sequence[str] = REQUIRED_TOPICS) -> TraceData:
        """Read a finished trace (or the ``trace.mcap`` of a run directory).

        Raises:
            TraceError: the file is missing, not a readable MCAP file, or has no messages
                on one of the ``required`` topics.
        """
        path = Path(path)
        if path.is_dir():
            if not (path / TRACE_NAME).is_file():
                raise TraceError(f"{path}: a directory without {TRACE_NAME}")
            path = path / TRACE_NAME
        if not path.exists():
            raise TraceError(f"{path}: no such file")
        try:
            topics = read_trace(path)
            metadata = read_metadata(path)
        except TraceError:
            raise
        except _unreadable_errors() as error:  # what read_trace does not turn into TraceError
            kind = "struct.error" if isinstance(error, struct.error) else type(error).__name__
            detail = (str(error).splitlines() or [""])[0][:120]
            raise TraceError(f"{path}: not a readable MCAP trace ({kind}"
                             f"{': ' + detail if detail else ''})") from error
        for topic in required:
            if not topics.get(topic):
                raise TraceError(f"{path}: topic {topic}: no messages "
                                 "(not a gaitregen run trace?)")
        return cls(path, topics, metadata)

    # ---- provenance ---------------------------------------------------------------------------
    @cached_property
    def scenario(self) -> dict[str, Any]:
        """The scenario as run (metadata record "scenario", key "toml"); {} if absent or bad."""
        text = self.metadata.get("scenario", {}).get("toml")
        if text is None:
            return {}
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            logger.warning("%s: metadata scenario.toml is not valid TOML (%s)", self.path, error)
            return {}

    @property
    def name(self) -> str:
        """The scenario name, or the trace's directory name."""
        return str(self.scenario.get("name") or self.path.parent.name or self.path.stem)

    @property
    def reference_step_time(self) -> float | None:
        """T_ref [s]: the scenario's ``gait.step_time``, if the trace records it."""
        value = self.scenario.get("gait", {}).get("step_time")
        return float(value) if isinstance(value, (int, float)) else None

    @property
    def joint_names(self) -> list[str] | None:
        """Names of the ``/joints`` entries (metadata record "joints", key "names")."""
        text = self.metadata.get("joints", {}).get("names")
        if text is None:
            return None
        try:
            names = json.loads(text)
        except ValueError as error:
            raise TraceError(f"{self.path}: metadata joints.names: not a JSON array "
                                 f"({error})") from error
        if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
            raise TraceError(f"{self.path}: metadata joints.names: not a JSON array of names")
        return names

    def check_model(self, expected_sha256: str) -> None:
        """Warn if the trace was recorded on another model than ``expected_sha256``."""
        recorded = self.metadata.get("gaitregen", {}).get("model_sha256")
        if recorded is None:
            logger.warning("%s: the trace does not name its model (no gaitregen.model_sha256); "
                           "showing it on the current model", self.path)
        elif recorded != expected_sha256:
            logger.warning("%s: recorded on another model (sha256 %s..., current %s...); "
                           "the robot shown may not match", self.path, recorded[:12],
                           expected_sha256[:12])

    # ---- state topics -------------------------------------------------------------------------
    def series(self, topic: str, field: str) -> Series:
        """``field`` of every ``topic`` message; a scalar field gives K = 1 column.

        Raises:
            TraceError: a message lacks the field or its value is not numeric.
        """
        key = (topic, field)
        if key not in self._series:
            messages = self.topics.get(topic, [])
            time = np.array([t for t, _ in messages], dtype=float)
            try:
                rows = [message[field] for _, message in messages]
                values = np.array([np.atleast_1d(np.array(r, dtype=float)) for r in rows],
                                  dtype=float).reshape(len(messages), -1)
            except KeyError as error:
                raise TraceError(f"{self.path}: {topic}: message without field {field!r}"
                                     ) from error
            except (TypeError, ValueError) as error:
                raise TraceError(f"{self.path}: {topic}.{field}: not numbers of one shape "
                                     f"({error})") from error
            self._series[key] = Series(time, values)
        return self._series[key]

    @property
    def zmp_present_reference(self) -> Series:
        """The ZMP reference the robot tracked: after COM feedback (``/controller``) when the
        trace has it, else the pattern's (``/zmp/reference``)."""
        if self.topics.get("/controller"):
            return self.series("/controller", "zmp_modified")
        return self.series("/zmp/reference", "position")

    # ---- events -------------------------------------------------------------------------------
    @cached_property
    def planned_footsteps(self) -> list[Footstep]:
        """The pattern's footsteps: at each reference touchdown (support single -> double), the
        reference ankle [x, y] of the foot that was swinging, numbered 1, 2, ... like ``/step``.

        The pattern is the one being executed at the time, so a regenerated footstep shows
        where the regeneration put it.
        """
        footsteps: list[Footstep] = []
        previous = None
        for time, message in self.topics.get("/feet", []):
            support = message.get("support")
            if previous in ("left", "right") and support == "double":
                swing = "right" if previous == "left" else "left"
                ankle = np.array(message[f"{swing}_reference"][:2], dtype=float)
                footsteps.append(Footstep(len(footsteps) + 1, swing, time, ankle))
            previous = support
        return footsteps

    @cached_property
    def steps(self) -> list[MeasuredStep]:
        steps = []
        for time, m in self.topics.get("/step", []):
            try:
                steps.append(MeasuredStep(
                    int(m["index"]), str(m["foot"]), time, _float(m["start"]),
                    _float(m["duration"]), _float(m.get("planned_duration")),
                    np.array(m["position"], dtype=float)))
            except (KeyError, TypeError, ValueError) as error:
                raise TraceError(f"{self.path}: /step at t={time:.3f} s: malformed "
                                     f"({type(error).__name__}: {error})") from error
        return steps

    @property
    def regenerations(self) -> list[tuple[float, dict[str, Any]]]:
        """``/regeneration`` messages as (log time [s], message).

        The trace leaves the wall-clock fields (``solve_time_ms``, ``total_time_ms``) unset so
        that it is deterministic; they are filled from the run's ``summary.json`` beside it when
        that has the same regenerations.
        """
        messages = [(t, dict(m)) for t, m in self.topics.get("/regeneration", [])]
        summary_path = self.path.with_name("summary.json")
        try:
            records = json.loads(summary_path.read_text()).get("regenerations", [])
        except (OSError, ValueError, AttributeError):
            return messages
        if len(records) == len(messages):
            for (_, m), record in zip(messages, records):
                for key in ("solve_time_ms", "total_time_ms"):
                    if m.get(key) is None and isinstance(record.get(key), (int, float)):
                        m[key] = record[key]
        return messages

    @cached_property
    def pushes(self) -> list[Push]:
        """Pushes, each start paired with the next end on the same body."""
        pushes: list[Push] = []
        open_: dict[str, tuple[float, np.ndarray]] = {}
        for time, m in self.topics.get("/push", []):
            body = str(m.get("body", "pelvis"))
            if m.get("event") == "start":
                if body in open_:  # a start without an end: close the earlier one here
                    pushes.append(Push(open_[body][0], time, open_[body][1], body))
                open_[body] = (time, np.array(m.get("force", [0.0, 0.0, 0.0]), dtype=float))
            elif m.get("event") == "end" and body in open_:
                start, force = open_.pop(body)
                pushes.append(Push(start, time, force, body))
        pushes += [Push(start, None, force, body) for body, (start, force) in open_.items()]
        return sorted(pushes, key=lambda p: p.start)

    @property
    def faults(self) -> list[tuple[float, dict[str, Any]]]:
        return list(self.topics.get("/fault", []))

    def poses(self) -> dict[str, Poses]:
        """``/tf`` as poses in MuJoCo's world per body (MuJoCo body name); {} if the trace has no
        ``/tf``."""
        rows: dict[str, tuple[list[float], list[Any], list[Any]]] = {}
        for time, m in self.topics.get("/tf", []):
            try:
                body = str(m["child_frame_id"])
                translation, rotation = m["translation"], m["rotation"]
                parent = m.get("parent_frame_id", "world")
            except KeyError as error:
                raise TraceError(f"{self.path}: /tf at t={time:.3f} s: message without "
                                     f"{error}") from error
            if parent != "world":
                raise TraceError(f"{self.path}: /tf at t={time:.3f} s: parent frame "
                                     f"{parent!r}; only 'world' is supported")
            times, translations, rotations = rows.setdefault(body, ([], [], []))
            times.append(time)
            translations.append(translation)
            rotations.append(rotation)
        poses = {}
        for body, (times, translations, rotations) in rows.items():
            try:
                poses[body] = Poses(np.array(times, dtype=float),
                                    np.array(translations, dtype=float).reshape(-1, 3),
                                    np.array(rotations, dtype=float).reshape(-1, 4))
            except (TypeError, ValueError) as error:
                raise TraceError(f"{self.path}: /tf {body}: translation must be 3 numbers "
                                     f"and rotation 4 ({error})") from error
        return poses


def _float(value: Any) -> float:
    return float("nan") if value is None else float(value)



@dataclass(frozen=True)
class Footprint:
    """The sole box around an ankle, foot aligned with world x: ``half_size`` [x, y] [m] and
    ``offset`` [x, y] of its centre from the ankle [m]."""

    half_size: np.ndarray
    offset: np.ndarray

    @classmethod
    def of_model(cls, scene: Path = SCENE_XML) -> Footprint:
        """From the left sole geom (``l_sole``) of the MJCF (the right one mirrors it)."""
        m = mujoco.MjModel.from_xml_path(str(scene))
        geom = m.geom("l_sole")
        if m.geom_type[geom.id] != mujoco.mjtGeom.mjGEOM_BOX:
            raise ModelError("geom 'l_sole' must be a box to draw footprints")
        return cls(np.array(geom.size[:2]), np.array(geom.pos[:2]))

