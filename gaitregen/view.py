"""A trace in Rerun (``gaitregen view``): 3D robot playback, COM/ZMP/ankle plots, step times,
regeneration and push events (the Rerun 0.41 API, rerun-sdk >= 0.41, < 0.42).

One timeline, ``sim_time`` (simulated time, a duration); the step-duration series is also on the
``step`` sequence timeline (step index), so switching the time panel to ``step`` plots
duration against step index as in the paper's Figs. 7 and 8.

Entities:

| path | what |
|---|---|
| ``/world/robot/<body>`` | ``Transform3D`` per ``/tf`` frame, resampled to ``POSE_RATE`` |
| ``/world/robot/<body>/<shape>`` | the body's MuJoCo geoms, logged once (static), body frame |
| ``/world/com/{reference,estimate,true}``, ``/world/zmp/{reference,measured}`` | points, ``POSE_RATE`` |
| ``/world/footsteps/{planned,measured}`` | sole boxes on the floor, all so far at each touchdown |
| ``/world/push`` | arrow ending at the pushed body while a push is on |
| ``/plots/coronal/*``, ``/plots/sagittal/*`` | COM reference, estimate, true; ankles (ref., measured) |
| ``/plots/zmp/*`` | ZMP y: pattern reference, present reference (after COM feedback), measured |
| ``/plots/step_duration/{measured,planned}`` | one point per step, at its touchdown |
| ``/plots/regeneration/{solve_time_ms,total_time_ms}`` | one point per regeneration |
| ``/events`` | text log: pushes, regenerations, steps, faults |

``/world`` holds both worlds of the trace in one space (they share their axes and coincide at
the start, README "Units and frames"): the robot, the true COM, the measured footsteps and the
push in MuJoCo's world; the references, the COM estimate and the ZMP in the pattern's.

A trace without ``/tf`` (written before it existed) is shown without the 3D robot, with a
warning. Series are sent with ``send_columns`` (whole trace at once); the few events with
``log``. The ``.rrd`` content is a function of the trace (recording id from its hash; no
wall-clock timelines), though Rerun's row ids make the file bytes differ between runs.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import sys
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from gaitregen.errors import GaitregenError
from gaitregen.model import Robot, model_hash
from gaitregen.trace.data import Footprint, Poses, Series, TraceData
from gaitregen.pushes import body_name

logger = logging.getLogger("gaitregen")

APPLICATION_ID = "gaitregen"
TIMELINE = "sim_time"
STEP_TIMELINE = "step"

POSE_RATE = 50.0
"""[Hz] 3D poses and points (assumed: smooth playback at a fraction of the 100 Hz trace; Rerun
costs ~1 ms per 12-body frame)."""

PUSH_ARROW_SCALE = 0.01
"""[m/N] push arrow length per newton (display only, assumed: a 60 N push draws 0.6 m)."""

VIEWER_TIMEOUT = 30.0
"""[s] to wait for a spawned viewer to take the recording (assumed: a viewer that started takes
a 20 s trace in well under a second here)."""

FOOTSTEP_THICKNESS = 0.004  # [m] of the footstep boxes on the floor (display only)

COLORS = {  # RGB, display only
    "reference": (150, 150, 150), "estimate": (31, 119, 180), "true": (44, 160, 44),
    "measured": (214, 39, 40), "left": (255, 127, 14), "right": (148, 103, 189),
    "planned": (120, 120, 120), "push": (230, 20, 20), "solve": (31, 119, 180),
    "total": (255, 127, 14),
}


# ---- public API ---------------------------------------------------------------------------------
def save(trace_path: str | os.PathLike[str], rrd_path: str | os.PathLike[str]) -> Path:
    """Write the recording of a trace to ``rrd_path`` (headless; parent directories created).

    Raises:
        TraceError: the trace is missing, unreadable, or not a run trace (nothing written).
    """
    data = TraceData.load(trace_path)
    rrd_path = Path(rrd_path)
    rrd_path.parent.mkdir(parents=True, exist_ok=True)
    rec = _recording(data)
    rec.save(rrd_path)
    _log_everything(rec, data)
    return rrd_path


def show(trace_path: str | os.PathLike[str]) -> None:
    """Spawn a Rerun viewer and stream the recording of a trace to it.

    Raises:
        TraceError: as ``save``. ViewerError: no display, no ``rerun`` executable, or the
            viewer did not take the recording within ``VIEWER_TIMEOUT``.
    """
    data = TraceData.load(trace_path)
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerError("no display for the Rerun viewer (DISPLAY and WAYLAND_DISPLAY are "
                          "unset): write the recording with --save FILE.rrd and open it with "
                          "`rerun FILE.rrd` on a machine with one")
    rec = _recording(data)
    _spawn_viewer(rec)
    _log_everything(rec, data, flush_timeout=VIEWER_TIMEOUT)


class ViewerError(GaitregenError):
    """The Rerun viewer cannot be started or does not take the recording."""


def blueprint() -> rrb.Blueprint:
    """3D robot and events on the left, the paper's time series on the right."""
    def series(origin: str, name: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="/world", name="robot"),
                         rrb.TextLogView(origin="/events", name="events"), row_shares=[4, 1]),
            rrb.Vertical(
                series("/plots/coronal", "coronal: COM and ankles y [m] (Figs. 9, 10)"),
                series("/plots/zmp", "ZMP y [m] (Fig. 6)"),
                series("/plots/sagittal", "sagittal: COM and ankles x [m]"),
                series("/plots/step_duration", "step duration [s] (Figs. 7, 8)"),
                series("/plots/regeneration", "regeneration wall time [ms]"),
            ),
            column_shares=[1, 1],
        ),
        rrb.TimePanel(timeline=TIMELINE, state="expanded"),
    )


# ---- recording ----------------------------------------------------------------------------------
def _recording(data: TraceData) -> rr.RecordingStream:
    digest = hashlib.sha256(data.path.read_bytes()).hexdigest()[:16]
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{data.name}-{digest}",
                             send_properties=False)
    rec.set_log_time_enabled(False)   # no wall-clock timelines: the content follows the trace
    rec.set_log_tick_enabled(False)
    return rec


def _spawn_viewer(rec: rr.RecordingStream) -> None:
    """Start the ``rerun`` viewer of this environment (the venv's, else the one on PATH)."""
    beside_python = Path(sys.executable).with_name("rerun")
    executable = str(beside_python) if beside_python.exists() else shutil.which("rerun")
    if executable is None:
        raise ViewerError("no 'rerun' executable next to Python or on PATH "
                          "(pip install rerun-sdk); or use --save FILE.rrd")
    rr.spawn(executable_path=executable, recording=rec, default_blueprint=blueprint())


def _log_everything(rec: rr.RecordingStream, data: TraceData,
                    flush_timeout: float | None = None) -> None:
    """Log the whole trace; ``flush_timeout`` [s]: give up waiting for the sink after it."""
    robot = Robot.load()
    data.check_model(model_hash())
    rec.send_recording_name(data.name)
    rec.send_blueprint(blueprint())
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    poses = data.poses()
    if poses:
        _log_robot(rec, robot.mj_model, poses)
    else:
        logger.warning("%s: no /tf topic (trace written before body poses were recorded): "
                       "the 3D view shows COM, ZMP and footsteps but no robot", data.path)
    _log_points(rec, data)
    _log_footsteps(rec, data, Footprint.of_model())
    _log_pushes(rec, data, poses)
    _log_plots(rec, data)
    _log_events(rec, data)
    if flush_timeout is None:
        rec.flush()
    else:
        try:
            rec.flush(timeout_sec=flush_timeout)
        except Exception as error:  # whatever the SDK raises, the viewer did not take it
            raise ViewerError(f"the Rerun viewer did not take the recording within "
                              f"{flush_timeout:g} s ({type(error).__name__}: {error}); use "
                              "--save FILE.rrd") from error
    rec.disconnect()


def _columns(times: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE, duration=times)]


def _resample(time: np.ndarray, rate: float) -> np.ndarray:
    """Indices of the samples that start each 1/rate period (keeps the first sample)."""
    if len(time) == 0:
        return np.zeros(0, dtype=int)
    slot = np.floor((time - time[0]) * rate + 1e-6).astype(int)
    return np.flatnonzero(np.r_[True, slot[1:] != slot[:-1]])


# ---- 3D -----------------------------------------------------------------------------------------
def geom_archetypes(m: mujoco.MjModel, body_id: int) -> dict[str, object]:
    """The geoms of one body as Rerun archetypes in the body frame: {entity name: archetype}.

    Boxes, spheres and ellipsoids (``Ellipsoids3D``), capsules (MuJoCo's are centred on the geom
    frame, Rerun's start there: shifted by -R [0, 0, half length]), cylinders (centred in both)
    and meshes (vertices moved into the body frame). Planes and other types are skipped.
    """
    shapes: dict[str, dict[str, list]] = {}
    meshes: dict[str, object] = {}

    def add(kind: str, **fields) -> None:
        for key, value in fields.items():
            shapes.setdefault(kind, {}).setdefault(key, []).append(value)

    for g in np.flatnonzero(m.geom_bodyid == body_id):
        kind = mujoco.mjtGeom(m.geom_type[g])
        size, pos = m.geom_size[g], m.geom_pos[g]
        quat_wxyz = m.geom_quat[g]
        quat_xyzw = np.r_[quat_wxyz[1:], quat_wxyz[0]]
        rgba = np.clip(np.round(m.geom_rgba[g] * 255), 0, 255).astype(np.uint8)
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            add("boxes", half_sizes=size.copy(), centers=pos.copy(), quaternions=quat_xyzw,
                colors=rgba)
        elif kind in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
            half = np.full(3, size[0]) if kind == mujoco.mjtGeom.mjGEOM_SPHERE else size.copy()
            add("ellipsoids", half_sizes=half, centers=pos.copy(), quaternions=quat_xyzw,
                colors=rgba)
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            rotation = np.zeros(9)
            mujoco.mju_quat2Mat(rotation, quat_wxyz)
            end = pos - rotation.reshape(3, 3) @ np.array([0.0, 0.0, size[1]])
            add("capsules", lengths=2.0 * size[1], radii=size[0], translations=end,
                quaternions=quat_xyzw, colors=rgba)
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            add("cylinders", lengths=2.0 * size[1], radii=size[0], centers=pos.copy(),
                quaternions=quat_xyzw, colors=rgba)
        elif kind == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = m.geom_dataid[g]
            start, count = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            faces = m.mesh_face[m.mesh_faceadr[mesh]:m.mesh_faceadr[mesh] + m.mesh_facenum[mesh]]
            rotation = np.zeros(9)
            mujoco.mju_quat2Mat(rotation, quat_wxyz)
            vertices = m.mesh_vert[start:start + count] @ rotation.reshape(3, 3).T + pos
            meshes[f"mesh_{m.geom(g).name or g}"] = rr.Mesh3D(
                vertex_positions=vertices, triangle_indices=faces, albedo_factor=rgba)
    archetypes: dict[str, object] = {}
    constructors = {"boxes": rr.Boxes3D, "ellipsoids": rr.Ellipsoids3D,
                    "capsules": rr.Capsules3D, "cylinders": rr.Cylinders3D}
    for kind, fields in shapes.items():
        extra = {"fill_mode": "solid"}
        archetypes[kind] = constructors[kind](**{k: np.array(v) for k, v in fields.items()},
                                              **extra)
    archetypes.update(meshes)
    return archetypes


def _log_robot(rec: rr.RecordingStream, m: mujoco.MjModel, poses: dict[str, Poses]) -> None:
    unknown = []
    for body, pose in poses.items():
        body_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
        entity = f"/world/robot/{body}"
        if body_id < 0:
            unknown.append(body)
        else:
            for name, archetype in geom_archetypes(m, body_id).items():
                rec.log(f"{entity}/{name}", archetype, static=True)
        keep = _resample(pose.time, POSE_RATE)
        rec.send_columns(entity, indexes=_columns(pose.time[keep]),
                         columns=rr.Transform3D.columns(translation=pose.translation[keep],
                                                        quaternion=pose.quaternion[keep]))
    if unknown:
        logger.warning("/tf bodies not in the model (no geometry shown): %s", ", ".join(unknown))


def _log_points(rec: rr.RecordingStream, data: TraceData) -> None:
    points = [("/world/com/reference", "/com/reference", "reference", 0.015),
              ("/world/com/estimate", "/com/estimate", "estimate", 0.015),
              ("/world/com/true", "/com/true", "true", 0.02),
              ("/world/zmp/reference", "/zmp/reference", "reference", 0.01),
              ("/world/zmp/measured", "/zmp/measured", "measured", 0.012)]
    for entity, topic, color, radius in points:
        series = data.series(topic, "position")
        if not len(series):
            continue
        keep = _resample(series.time, POSE_RATE)
        positions = series.values[keep]
        if positions.shape[1] == 2:  # ZMP: on the floor
            positions = np.c_[positions, np.zeros(len(positions))]
        rec.log(entity, rr.Points3D.from_fields(radii=radius, colors=COLORS[color]), static=True)
        rec.send_columns(entity, indexes=_columns(series.time[keep]),
                         columns=rr.Points3D.columns(positions=positions))


def _log_footsteps(rec: rr.RecordingStream, data: TraceData, footprint: Footprint) -> None:
    """All footsteps so far, at each touchdown (planned: wireframe; measured: solid)."""
    for kind, footsteps, fill in [("planned", data.planned_footsteps, "majorwireframe"),
                                  ("measured", data.steps, "solid")]:
        centers: list[np.ndarray] = []
        for footstep in footsteps:
            centers.append(np.r_[footstep.position[:2] + footprint.offset,
                                 FOOTSTEP_THICKNESS / 2])
            rec.set_time(TIMELINE, duration=footstep.time)
            rec.log(f"/world/footsteps/{kind}", rr.Boxes3D(
                centers=centers, half_sizes=[[*footprint.half_size, FOOTSTEP_THICKNESS / 2]],
                colors=COLORS[kind], fill_mode=fill,
                labels=[str(f.index) for f in footsteps[:len(centers)]], show_labels=False))


def _log_pushes(rec: rr.RecordingStream, data: TraceData, poses: dict[str, Poses]) -> None:
    """An arrow ending at the pushed body, every pose frame while the push is on."""
    com = data.series("/com/true", "position")
    for push in data.pushes:
        body = _model_body(push.body)
        pose = poses.get(body)
        if pose is not None:
            at_body = Series(pose.time, pose.translation)
        else:  # no /tf: the COM is the closest thing to the pelvis the trace has
            at_body = com
        end = push.end if push.end is not None else at_body.time[-1] + 1e-9
        times = at_body.time[_resample(at_body.time, POSE_RATE)]
        times = np.r_[push.start, times[(times > push.start) & (times < end)]]
        vector = push.force * PUSH_ARROW_SCALE
        for time in times:
            rec.set_time(TIMELINE, duration=time)
            target = at_body.at(time)
            rec.log("/world/push", rr.Arrows3D(
                origins=[target - vector], vectors=[vector], colors=COLORS["push"], radii=0.01,
                labels=[f"{np.linalg.norm(push.force):.0f} N"], show_labels=True))
        if push.end is not None:
            rec.set_time(TIMELINE, duration=push.end)
            rec.log("/world/push", rr.Clear(recursive=False))


def _model_body(scenario_body: str) -> str:
    try:
        return body_name(scenario_body)
    except KeyError:  # already a MuJoCo body name
        return scenario_body


# ---- plots --------------------------------------------------------------------------------------
def _send_series(rec: rr.RecordingStream, entity: str, series: Series, column: int,
                 name: str, color: str, width: float = 1.5) -> None:
    if not len(series):
        return
    rec.log(entity, rr.SeriesLines(names=name, colors=COLORS[color], widths=width), static=True)
    rec.send_columns(entity, indexes=_columns(series.time),
                     columns=rr.Scalars.columns(scalars=series.values[:, column]))


def _log_plots(rec: rr.RecordingStream, data: TraceData) -> None:
    for plane, axis in (("coronal", 1), ("sagittal", 0)):
        for source in ("reference", "estimate", "true"):
            _send_series(rec, f"/plots/{plane}/com_{source}", data.series(f"/com/{source}",
                         "position"), axis, f"COM {source}", source)
        for side in ("left", "right"):
            # reference: the pattern's world; measured: MuJoCo's (the feet's drift shows)
            for kind, field, width in (("reference", "reference", 3.0),
                                       ("measured", "measured_in_sim", 1.0)):
                _send_series(rec, f"/plots/{plane}/{side}_ankle_{kind}",
                             data.series("/feet", f"{side}_{field}"), axis,
                             f"{side} ankle {kind}", side, width)
    _send_series(rec, "/plots/zmp/pattern_reference", data.series("/zmp/reference", "position"),
                 1, "ZMP pattern reference", "reference", 1.0)
    if data.topics.get("/controller"):
        _send_series(rec, "/plots/zmp/reference", data.zmp_present_reference, 1,
                     "ZMP reference (after COM feedback)", "estimate")
    _send_series(rec, "/plots/zmp/measured", data.series("/zmp/measured", "position"), 1,
                 "ZMP measured", "measured")

    steps = data.steps
    if steps:
        indexes = [rr.TimeColumn(TIMELINE, duration=[s.time for s in steps]),
                   rr.TimeColumn(STEP_TIMELINE, sequence=[s.index for s in steps])]
        for kind, values in (("measured", [s.duration for s in steps]),
                             ("planned", [s.planned_duration for s in steps])):
            entity = f"/plots/step_duration/{kind}"
            rec.log(entity, rr.SeriesPoints(names=f"{kind} duration", colors=COLORS[kind],
                                            markers="circle" if kind == "measured" else "cross",
                                            marker_sizes=4.0), static=True)
            rec.send_columns(entity, indexes=indexes,
                             columns=rr.Scalars.columns(scalars=np.array(values, dtype=float)))

    regenerations = data.regenerations
    if regenerations:
        times = [_number(m.get("time"), t) for t, m in regenerations]
        for key, color in (("solve_time_ms", "solve"), ("total_time_ms", "total")):
            entity = f"/plots/regeneration/{key}"
            rec.log(entity, rr.SeriesPoints(names=key, colors=COLORS[color], marker_sizes=4.0),
                    static=True)
            rec.send_columns(entity, indexes=_columns(np.array(times)), columns=rr.Scalars.columns(
                scalars=np.array([_number(m.get(key)) for _, m in regenerations])))


def _number(value: object, default: float = float("nan")) -> float:
    return float(value) if isinstance(value, (int, float)) else default


# ---- events -------------------------------------------------------------------------------------
def _log_events(rec: rr.RecordingStream, data: TraceData) -> None:
    events: list[tuple[float, str, str]] = []
    for push in data.pushes:
        force = ", ".join(f"{f:.0f}" for f in push.force)
        until = f" until {push.end:.3f} s" if push.end is not None else " (still on at the end)"
        events.append((push.start, rr.TextLogLevel.WARN, f"push [{force}] N on {push.body}{until}"))
    for time, m in data.regenerations:
        periods = ", ".join(f"{_number(v):.3f}" for v in (m.get("T") or []))
        text = (f"regeneration {m.get('status')}: T = [{periods}] s, step length "
                f"{_number(m.get('step_length')):.3f} m, solve "
                f"{_number(m.get('solve_time_ms')):.2f} ms, total "
                f"{_number(m.get('total_time_ms')):.2f} ms")
        events.append((_number(m.get("time"), time), rr.TextLogLevel.INFO, text))
    for step in data.steps:
        text = (f"step {step.index} ({step.foot}): {step.duration:.3f} s, planned "
                f"{step.planned_duration:.3f} s, at [{step.position[0]:.3f}, "
                f"{step.position[1]:.3f}] m")
        events.append((step.time, rr.TextLogLevel.DEBUG, text))
    for time, m in data.faults:
        events.append((time, rr.TextLogLevel.ERROR, f"{m.get('kind')}: {m.get('message')}"))
    for time, level, text in sorted(events, key=lambda e: e[0]):
        rec.set_time(TIMELINE, duration=time)
        rec.log("/events", rr.TextLog(text, level=level))
