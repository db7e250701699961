"""The 1 kHz closed loop of paper Fig. 2 on the MuJoCo COMAN.

Per control tick (``control_period``, 1 ms):
1. read the sensors: pelvis IMU orientation, link-side encoders, foot contact wrenches;
2. take the reference from the gait pattern (stored every ``reference_period``, 10 ms, and
   interpolated linearly in between);
3. estimate the COM (estimator.py) and, if feedback is on, run the two-stage COM feedback
   (feedback.py), giving a horizontal pelvis shift;
4. leg IK from the (shifted) pelvis and the ankle references -> joint position commands to the SEA
   motors (waist and arms hold their nominal posture);
5. advance the physics by control_period / timestep substeps.

The sensors read in step 1 are MuJoCo's sensordata after the previous mj_step, i.e. the state at
the start of the previous physics step: the loop has one physics step (1 ms) of sensing latency.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from gaitregen.estimator import MIN_SUPPORT_FORCE, ComEstimate, ComEstimator
from gaitregen.feedback import ComFeedback, FeedbackGains, FeedbackOutput
from gaitregen.ik import legs_ik
from gaitregen.model import SIDES, Robot

_FLAT = np.stack([np.eye(3), np.eye(3)])
_UPRIGHT = np.eye(3)


@dataclass(frozen=True)
class LoopTiming:
    """Physics step, control tick and reference period [s]; the latter two are whole multiples."""

    physics_timestep: float = 0.001     # [s] MuJoCo timestep (ecosystem notes: implicitfast, 1 ms)
    control_period: float = 0.001       # [s] paper Sec. III: 1 kHz joint and feedback control
    reference_period: float = 0.01      # [s] paper Sec. II-A: reference pulled every 10 ms

    def __post_init__(self):
        for name, period in (("control_period", self.control_period),
                             ("reference_period", self.reference_period)):
            ratio = period / self.physics_timestep
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(f"{name} {period} s is not a whole multiple of the physics timestep")
        ratio = self.reference_period / self.control_period
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("reference_period is not a whole multiple of control_period")

    @property
    def substeps(self) -> int:
        return round(self.control_period / self.physics_timestep)

    @property
    def ticks_per_reference(self) -> int:
        return round(self.reference_period / self.control_period)


@dataclass
class TickState:
    """What one tick saw and decided (for the recorder)."""

    time: float
    reference: object                    # pattern sample
    estimate: ComEstimate
    feedback: FeedbackOutput | None
    zmp_measured: np.ndarray | None      # [m] (2,) in the estimator's frame (reference feet)
    zmp_measured_in_world: np.ndarray | None   # [m] (2,) simulator world frame
    foot_force: np.ndarray               # [N] vertical, (left, right)
    pelvis_command: np.ndarray           # [m] (3,)


class ClosedLoop:
    """Owns the MuJoCo data, the estimator and the feedback; steps the closed loop."""

    def __init__(self, robot: Robot, pattern, timing: LoopTiming, feedback_enabled: bool,
                 gains: FeedbackGains, velocity_window: int = 30,
                 swing_foot_feedback: bool = False, swing_blend_time: float = 0.1):
        self.robot = robot
        self.m = robot.mj_model
        self.m.opt.timestep = timing.physics_timestep
        self.d = mujoco.MjData(self.m)
        self.pattern = pattern
        self.timing = timing
        self.feedback_enabled = feedback_enabled
        self.estimator = ComEstimator(robot, timing.control_period, velocity_window)
        self.feedback = ComFeedback(gains)
        self.nominal_joints = np.zeros(self.m.nu)      # waist and arms [rad], actuator order
        self._leg_act = np.concatenate([robot.leg_actuator_index[s] for s in SIDES])
        self._enc = robot.link_encoder_adr
        self._quat = robot.imu_quat_slice
        self._wrench = [robot.foot_wrench_slice[s] for s in SIDES]
        self._foot_ids = [robot.foot_body_id[s] for s in SIDES]
        self.ik_unreachable_ticks = 0
        # Swing-foot placement from the measured pelvis orientation (see tick()).
        self.swing_foot_feedback = swing_foot_feedback
        self.swing_blend_time = swing_blend_time   # [s] ramp in after lift-off, out after touchdown
        self._support = None
        self._swing_side = None       # index into SIDES of the leg being corrected
        self._swing_since = 0.0       # [s] lift-off time of that leg
        self._landed_at = None        # [s] its touchdown (reference), or None while swinging

    # ---- set-up ------------------------------------------------------------------------------
    def joint_commands(self, pelvis_in_world: np.ndarray, ankles_in_world: np.ndarray) -> np.ndarray:
        """Motor position commands [rad], actuator order, for upright pelvis and flat feet."""
        angles, reachable = legs_ik(pelvis_in_world, _UPRIGHT, ankles_in_world, _FLAT)
        if not reachable.all():
            self.ik_unreachable_ticks += 1
        ctrl = self.nominal_joints.copy()
        ctrl[self._leg_act] = angles.reshape(-1)
        return ctrl

    def settle(self, duration: float = 1.5, damping_scale: float = 20.0) -> None:
        """Put the robot in the pattern's initial pose and let it settle to static equilibrium.

        The springs deflect under gravity; to start from rest instead of a drop, the settle runs
        ``duration`` [s] with the joint damping scaled by ``damping_scale``, then restores the
        damping and resets the clock to 0. Deterministic.
        """
        m, d = self.m, self.d
        first = self.pattern.sample(0.0)
        ankles = np.stack([first.l_ankle_in_world, first.r_ankle_in_world])
        ctrl = self.joint_commands(first.pelvis_in_world, ankles)
        mujoco.mj_resetData(m, d)
        d.qpos[:3] = first.pelvis_in_world
        d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
        d.qpos[self.robot.actuator_qpos_adr] = ctrl
        d.ctrl[:] = ctrl
        d.act[:] = ctrl
        mujoco.mj_forward(m, d)
        # The soles start exactly on the floor (ankle z = ankle height in the pattern).
        damping = m.dof_damping.copy()
        try:
            m.dof_damping[:] = damping * damping_scale
            for _ in range(round(duration / m.opt.timestep)):
                mujoco.mj_step(m, d)
        finally:
            m.dof_damping[:] = damping
        d.time = 0.0
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)

    # ---- the tick ----------------------------------------------------------------------------
    def measured_foot_forces(self) -> np.ndarray:
        s = self.d.sensordata
        return np.array([s[w.start + 3] for w in self._wrench])

    def measured_zmp(self, foot_force: np.ndarray, reference_ankles_in_world: np.ndarray):
        """Measured ZMP [m] (x, y) in the estimator's frame, and in the simulator's world.

        Each loaded foot's centre of pressure is taken in that foot's frame (what an ankle F/T
        sensor measures) and placed at the foot's *reference* position, as the estimator places
        the COM (paper Sec. III-A); the two feet are blended by vertical force. Using the world CoP
        instead would mix frames as soon as the real feet drift from their references.
        Returns (None, None) when no foot is loaded.
        """
        d = self.d
        s = d.sensordata
        total = 0.0
        zmp = np.zeros(2)
        zmp_world = np.zeros(2)
        for i, (w, f) in enumerate(zip(self._wrench, foot_force)):
            if f > MIN_SUPPORT_FORCE:
                cop_world = s[w.start + 7:w.start + 10]
                foot = self._foot_ids[i]
                cop_in_foot = d.xmat[foot].reshape(3, 3).T @ (cop_world - d.xpos[foot])
                zmp += f * (reference_ankles_in_world[i, :2] + cop_in_foot[:2])
                zmp_world += f * cop_world[:2]
                total += f
        if total == 0.0:
            return None, None
        return zmp / total, zmp_world / total

    def _correct_swing_leg(self, t, support, ctrl, ankles_ref, s) -> None:
        """Place the swing foot relative to the stance foot as the pattern says, in the world.

        The plain loop (paper Fig. 2) solves the IK for an upright pelvis. On the compliant robot
        the stance leg tilts the pelvis (5-7 deg of pitch in single support), and the swing foot,
        hanging from it, lands that tilt x leg length (~4 cm) away from its reference, so the
        feet creep and the estimator's assumption (feet where the pattern put them) breaks.
        Here the swing leg's IK uses the IMU's pelvis orientation and puts the pelvis where the
        link encoders say it is relative to the stance ankle, so the swing ankle reaches
        ``swing_ref - stance_ref`` relative to the real stance ankle, sole level. The correction
        ramps in over ``swing_blend_time`` after lift-off and out over the same time after
        touchdown (the foot is then on the ground: only the spring loads change).
        """
        if support != self._support:
            if support != 0:                      # lift-off: the other leg swings
                self._swing_side = 1 if support == 1 else 0
                self._swing_since = t
                self._landed_at = None
            elif self._swing_side is not None:    # touchdown
                self._landed_at = t
            self._support = support
        side = self._swing_side
        if side is None:
            return
        if self._landed_at is None:
            weight = min(1.0, (t - self._swing_since) / self.swing_blend_time)
        else:
            weight = 1.0 - (t - self._landed_at) / self.swing_blend_time
            if weight <= 0.0:
                self._swing_side = None
                return
        _, ankles = self.estimator.kinematics(s[self._quat], s[self._enc])
        stance = 1 - side
        w, x, y, z = s[self._quat]
        imu = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        pelvis_rotation = imu @ self.robot.imu_in_pelvis.T
        # pelvis placed so that the measured stance ankle sits on its reference
        pelvis = ankles_ref[stance] - ankles[stance]
        angles, reachable = legs_ik(pelvis, pelvis_rotation, ankles_ref, _FLAT)
        if not reachable[side]:
            return
        index = self.robot.leg_actuator_index[SIDES[side]]
        ctrl[index] = (1.0 - weight) * ctrl[index] + weight * angles[side]

    def tick(self) -> TickState:
        d = self.d
        t = d.time
        ref = self.pattern.sample(t)
        s = d.sensordata
        foot_force = self.measured_foot_forces()
        ankles_ref = np.stack([ref.l_ankle_in_world, ref.r_ankle_in_world])
        estimate = self.estimator.update(s[self._quat], s[self._enc], foot_force, ankles_ref)
        zmp_measured, zmp_measured_in_world = self.measured_zmp(foot_force, ankles_ref)
        pelvis = np.array(ref.pelvis_in_world, dtype=float)
        fb = None
        if self.feedback_enabled:
            fb = self.feedback.update(ref.com_in_world, ref.com_velocity_in_world,
                                      estimate.position_in_world, estimate.velocity_in_world,
                                      ref.zmp_reference_in_world, zmp_measured)
            pelvis[:2] += fb.pelvis_shift
        ctrl = self.joint_commands(pelvis, ankles_ref)
        if self.swing_foot_feedback:
            self._correct_swing_leg(t, ref.support, ctrl, ankles_ref, s)
        d.ctrl[:] = ctrl
        for _ in range(self.timing.substeps):
            mujoco.mj_step(self.m, d)
        return TickState(t, ref, estimate, fb, zmp_measured, zmp_measured_in_world, foot_force, pelvis)
