"""Headless MP4 of a run (``gaitregen render``): MuJoCo offscreen rendering, written with imageio
and the ffmpeg that imageio-ffmpeg bundles (no system ffmpeg needed).

From a trace, each frame's ``qpos`` is rebuilt, then ``mj_forward``:

- the pelvis free joint from the pelvis body's pose in ``/tf`` (position + quaternion; a free
  joint's qpos is its body's world pose);
- the actuated joints from ``/joints`` ``link_position``, matched to the model by the names in
  the trace's metadata record "joints" (else in actuator order).

A trace without ``/tf`` (written before it existed) gets the pelvis pose fitted instead: with the
joints set, the COM and both ankles are fixed points of the pelvis frame, so the rigid transform
that puts them on ``/com/true`` and the measured ankles of ``/feet`` (``*_measured_in_sim``; all
in MuJoCo's world; least squares, Kabsch) is the pelvis pose (a warning says so; on a run trace
that has both, the fit matches ``/tf`` to 1e-15 m and 5e-6 deg).

A scenario is run first (``run_experiment`` into a temporary directory), then its trace is
rendered. Frames are taken every 1/fps s of simulated time, each showing the latest trace sample
at or before it (traces are 100 Hz). The camera looks at the pelvis from the front left at a
fixed height and distance; a push is drawn as a red arrow ending at the pushed body.

OpenGL: ``MUJOCO_GL`` (default ``egl``, set here if unset) picks the context; the context is
created here rather than by ``mujoco.Renderer``, because ``import mujoco`` fixes the latter's
choice and the package has imported mujoco long before a render starts.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Self

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported, for any later Renderer

import imageio.v2 as imageio
import mujoco
import numpy as np

from gaitregen.errors import GaitregenError, ModelError
from gaitregen.model import SIDES, Robot, model_hash
from gaitregen.trace.data import TraceData
from gaitregen.pushes import body_name
from gaitregen.scenario import load_scenario
from gaitregen.trace import TraceError

logger = logging.getLogger("gaitregen")

# Camera (display only, assumed: the whole 0.95 m robot and both feet in view).
CAMERA_DISTANCE = 2.0      # [m] from the look-at point
CAMERA_AZIMUTH = 180.0     # [deg] looking at the robot's front (it faces +x): lateral sway and pushes
                           # in the image plane
CAMERA_ELEVATION = -12.0   # [deg] looking slightly down
LOOKAT_HEIGHT = 0.45       # [m] fixed, so the floor does not bob with the pelvis

PUSH_ARROW_SCALE = 0.01    # [m/N] arrow length per newton (display only: 60 N -> 0.6 m, past the arms)
PUSH_ARROW_WIDTH = 0.02    # [m]
PUSH_RGBA = np.array([0.9, 0.1, 0.1, 1.0], dtype=np.float32)

RENDER_FLAGS_OFF = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION)
"""Off for speed: on this CPU-only machine (Mesa llvmpipe) a 640x480 frame takes ~110 ms with
shadows and the mirrored floor, ~27 ms without (median of 25 frames, 2-core box)."""

MAX_SIZE = 4096            # [px] per side (assumed: far above any video we need)


class RenderError(GaitregenError):
    """Offscreen OpenGL is unavailable, or the video cannot be written."""


@dataclass(frozen=True)
class VideoSettings:
    """``fps`` [1/s] of simulated time; ``width``, ``height`` [px], even (H.264 with yuv420p)."""

    fps: float = 30.0
    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        if not 0.0 < self.fps <= 1000.0:
            raise ValueError(f"fps must be in (0, 1000], got {self.fps!r}")
        for name in ("width", "height"):
            size = getattr(self, name)
            if not (isinstance(size, int) and 16 <= size <= MAX_SIZE and size % 2 == 0):
                raise ValueError(f"{name} must be an even number of pixels in [16, {MAX_SIZE}], "
                                 f"got {size!r}")


# ---- public API ---------------------------------------------------------------------------------
def render_trace(trace_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
                 settings: VideoSettings = VideoSettings()) -> int:
    """Render a trace to an MP4 file; returns the number of frames.

    Raises:
        TraceError: the trace is missing, unreadable or lacks poses and joints.
        RenderError: no offscreen OpenGL, or the video cannot be written.
    """
    data = TraceData.load(trace_path, required=("/joints", "/com/true", "/feet"))
    robot = Robot.load()
    data.check_model(model_hash())
    playback = Playback(data, robot)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    times = frame_times(playback.start, playback.end, settings.fps)
    pushes = [(p, robot.mj_model.body(_model_body(p.body)).id) for p in data.pushes]
    with OffscreenRenderer(robot.mj_model, settings.width, settings.height) as renderer:
        try:
            _write_frames(renderer, playback, data.name, pushes, times, out_path, settings.fps)
        except BaseException:
            out_path.unlink(missing_ok=True)  # no half-written video
            raise
    return len(times)


def _write_frames(renderer: OffscreenRenderer, playback: Playback, name: str, pushes,
                  times: np.ndarray, out_path: Path, fps: float) -> None:
    robot = playback.robot
    m = robot.mj_model
    d = mujoco.MjData(m)
    with _video_writer(out_path, fps) as video:
        for time in times:
            d.qpos[:] = playback.qpos(time)
            mujoco.mj_forward(m, d)
            arrows = []
            for push, body in pushes:
                if push.active(time):
                    target = d.xpos[body].copy()
                    arrows.append((target - push.force * PUSH_ARROW_SCALE, target))
            pelvis = d.xpos[robot.pelvis_body_id]
            lookat = np.array([pelvis[0], pelvis[1], LOOKAT_HEIGHT])
            label = f"{name}  t = {time:5.2f} s" + ("  push" if arrows else "")
            video.append_data(renderer.render(d, lookat, arrows, label))


def render_scenario(scenario_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
                    overrides: Sequence[str] = (), settings: VideoSettings = VideoSettings(),
                    progress: Callable[[float, float], None] | None = None) -> int:
    """Run a scenario (``overrides`` as ``--set``) and render its trace; returns the frames.

    Raises:
        ScenarioError: bad scenario or override. RenderError: as ``render_trace``.
    """
    from gaitregen.experiment import run_experiment  # the closed loop only when needed

    scenario = load_scenario(scenario_path, overrides)
    with tempfile.TemporaryDirectory(prefix="gaitregen-render-") as run_dir:
        run_experiment(scenario, Path(run_dir), progress=progress)
        return render_trace(Path(run_dir) / "trace.mcap", out_path, settings)


def frame_times(start: float, end: float, fps: float) -> np.ndarray:
    """[s] every 1/fps from ``start`` up to ``end`` inclusive: floor((end-start) fps) + 1 frames."""
    count = int(np.floor((end - start) * fps + 1e-9)) + 1
    return start + np.arange(count) / fps


# ---- qpos from a trace --------------------------------------------------------------------------
class Playback:
    """qpos of the robot at any time of a trace (latest sample at or before it)."""

    def __init__(self, data: TraceData, robot: Robot):
        m = robot.mj_model
        self.robot = robot
        self._joints = data.series("/joints", "link_position")
        names = data.joint_names or list(robot.actuator_names)
        if self._joints.values.shape[1] != len(names):
            raise TraceError(f"{data.path}: /joints: {self._joints.values.shape[1]} link "
                                 f"positions for {len(names)} joint names")
        unknown = [n for n in names if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) < 0]
        if unknown:
            raise TraceError(f"{data.path}: metadata joints.names: not in the model: "
                                 f"{', '.join(unknown)}")
        self._joint_qpos_adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in names])
        # the motor model's rotors (not drawn) from the motor positions, for a complete qpos
        self._motors = None
        if robot.motor_qpos_adr is not None and list(names) == list(robot.actuator_names):
            self._motors = data.series("/joints", "motor_position")
        pelvis = robot.pelvis_body_id
        free = m.body_jntadr[pelvis]
        if free < 0 or m.jnt_type[free] != mujoco.mjtJoint.mjJNT_FREE:
            raise ModelError("the pelvis body has no free joint")
        self._free_qpos_adr = m.jnt_qposadr[free]
        self._pose = data.poses().get(m.body(pelvis).name)
        if self._pose is None:
            logger.warning("%s: no /tf pelvis pose (trace written before body poses were "
                           "recorded): fitting it to the true COM and measured ankles", data.path)
            self._fit_points = [data.series("/com/true", "position")] + \
                [data.series("/feet", f"{side}_measured_in_sim") for side in SIDES]
        self._scratch = mujoco.MjData(m)
        times = self._joints.time if self._pose is None else self._pose.time
        self.start = float(max(times[0], self._joints.time[0]))
        self.end = float(min(times[-1], self._joints.time[-1]))

    def qpos(self, time: float) -> np.ndarray:
        qpos = self.robot.mj_model.qpos0.copy()
        qpos[self._joint_qpos_adr] = self._joints.values[_latest(self._joints.time, time)]
        if self._motors is not None:
            qpos[self.robot.motor_qpos_adr] = self._motors.values[_latest(self._motors.time,
                                                                          time)]
        free = slice(self._free_qpos_adr, self._free_qpos_adr + 7)
        if self._pose is not None:
            i = _latest(self._pose.time, time)
            x, y, z, w = self._pose.quaternion[i]
            qpos[free] = np.r_[self._pose.translation[i], w, x, y, z]
        else:
            i = _latest(self._joints.time, time)
            points = np.array([s.at(self._joints.time[i]) for s in self._fit_points])
            qpos[free] = fit_pelvis_pose(self.robot, qpos, points, self._scratch)
        return qpos


def _latest(times: np.ndarray, time: float) -> int:
    return max(int(np.searchsorted(times, time + 1e-9, side="right")) - 1, 0)


def fit_pelvis_pose(robot: Robot, qpos: np.ndarray, points_in_sim: np.ndarray,
                    scratch: mujoco.MjData | None = None) -> np.ndarray:
    """Pelvis free-joint qpos [x y z, qw qx qy qz] that puts the robot's COM, left and right
    ankle (``points_in_sim`` rows, MuJoCo's world [m]) where they were, given the joints in
    ``qpos``.

    Least-squares rigid fit (Kabsch) of the three points computed with the pelvis at the origin.
    """
    m = robot.mj_model
    d = scratch if scratch is not None else mujoco.MjData(m)
    adr = m.jnt_qposadr[m.body_jntadr[robot.pelvis_body_id]]
    d.qpos[:] = qpos
    d.qpos[adr:adr + 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    in_pelvis = np.array([d.subtree_com[robot.pelvis_body_id],
                          *(d.xpos[robot.foot_body_id[side]] for side in SIDES)])
    centre_pelvis, centre_sim = in_pelvis.mean(axis=0), points_in_sim.mean(axis=0)
    covariance = (in_pelvis - centre_pelvis).T @ (points_in_sim - centre_sim)
    u, _, vt = np.linalg.svd(covariance)
    reflection = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    rotation = vt.T @ reflection @ u.T
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rotation.ravel())
    return np.r_[centre_sim - rotation @ centre_pelvis, quat]


def _model_body(scenario_body: str) -> str:
    try:
        return body_name(scenario_body)
    except KeyError:  # already a MuJoCo body name
        return scenario_body


# ---- OpenGL -------------------------------------------------------------------------------------
def _opengl(m: mujoco.MjModel, width: int, height: int):
    """(GL context, MjrContext) of the ``MUJOCO_GL`` backend, current, rendering offscreen."""
    backend = os.environ.get("MUJOCO_GL", "egl").strip().lower()
    gl = None
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            from mujoco.glfw import GLContext
        gl = GLContext(width, height)
        gl.make_current()
        context = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
    except Exception as error:  # any backend failure means "no OpenGL here"
        if gl is not None:
            gl.free()
        detail = (str(error).splitlines() or [""])[0]
        raise RenderError(f"offscreen OpenGL unavailable (MUJOCO_GL={backend}: "
                          f"{type(error).__name__}: {detail}); on Linux without a display use "
                          "MUJOCO_GL=egl, or MUJOCO_GL=osmesa with libosmesa6") from error
    mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
    return gl, context


class OffscreenRenderer:
    """Renders a model's scene to RGB arrays; a context manager (``close()`` frees OpenGL)."""

    def __init__(self, m: mujoco.MjModel, width: int, height: int):
        self._m = m
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, height)
        self._gl, self._context = _opengl(m, width, height)
        self._scene = mujoco.MjvScene(m, maxgeom=m.ngeom + 64)
        for flag in RENDER_FLAGS_OFF:
            self._scene.flags[flag] = 0
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._camera.distance = CAMERA_DISTANCE
        self._camera.azimuth = CAMERA_AZIMUTH
        self._camera.elevation = CAMERA_ELEVATION
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.zeros((height, width, 3), dtype=np.uint8)

    def render(self, d: mujoco.MjData, lookat: np.ndarray,
               arrows: Sequence[tuple[np.ndarray, np.ndarray]] = (), text: str = "") -> np.ndarray:
        """One RGB frame (height, width, 3) of ``d``, camera aimed at ``lookat`` [m], with an
        arrow from each (tail, tip) [m] pair and ``text`` in the top-left corner."""
        self._camera.lookat[:] = lookat
        mujoco.mjv_updateScene(self._m, d, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        for tail, tip in arrows:
            if self._scene.ngeom >= self._scene.maxgeom:
                break
            geom = self._scene.geoms[self._scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3),
                                np.eye(3).ravel(), PUSH_RGBA)
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, PUSH_ARROW_WIDTH,
                                 np.asarray(tail, dtype=float), np.asarray(tip, dtype=float))
            self._scene.ngeom += 1
        mujoco.mjr_render(self._rect, self._scene, self._context)
        if text:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT,
                               self._rect, text, "", self._context)
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._context)
        return np.flipud(self._pixels).copy()

    def close(self) -> None:
        if self._context is not None:
            self._context.free()
            self._context = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _video_writer(path: Path, fps: float):
    try:
        return imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                  pixelformat="yuv420p", macro_block_size=2,
                                  ffmpeg_log_level="error")
    except (OSError, RuntimeError, ValueError) as error:
        raise RenderError(f"{path}: cannot write video ({type(error).__name__}: {error})"
                          ) from error
