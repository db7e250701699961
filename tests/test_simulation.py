"""The 1 kHz closed loop: the tick, written on plain floats for speed, computes what the paper's
loop (Fig. 2) written on numpy arrays and the components' array APIs computes, float for float."""

import mujoco
import numpy as np
import pytest

from gaitregen.estimator import MIN_SUPPORT_FORCE, ComEstimator
from gaitregen.experiment import build_pattern
from gaitregen.feedback import FeedbackGains
from gaitregen.ik import legs_ik
from gaitregen.model import SIDES
from gaitregen.scenario import ControllerConfig, SimConfig, load_scenario
from gaitregen.simulation import ClosedLoop, LoopTiming, TickState
from conftest import EXPERIMENTS

_FLAT = np.stack([np.eye(3), np.eye(3)])


class ArrayTick:
    """ClosedLoop.tick on numpy arrays (the loop as it was first written): sensors, pattern
    sample, estimator.update, the ZMP from the foot frames, feedback.update, legs_ik, and the
    swing-leg placement from the IMU's pelvis orientation."""

    def __init__(self, loop: ClosedLoop):
        self.loop = loop
        self.support = self.swing_side = self.landed_at = None
        self.swing_since = 0.0

    def __call__(self):
        loop = self.loop
        d, r = loop.d, loop.robot
        t = d.time
        ref = loop.pattern.sample(t)
        s = d.sensordata
        wrench = [r.foot_wrench_slice[side] for side in SIDES]
        foot_force = np.array([s[w.start + 3] for w in wrench])
        ankles_ref = np.stack([ref.l_ankle_in_world, ref.r_ankle_in_world])
        estimate = loop.estimator.update(s[r.imu_quat_slice], s[r.link_encoder_adr], foot_force,
                                         ankles_ref)
        total, zmp, zmp_world = 0.0, np.zeros(2), np.zeros(2)
        for i, (w, f) in enumerate(zip(wrench, foot_force)):
            if f > MIN_SUPPORT_FORCE:
                cop_world = s[w.start + 7:w.start + 10]
                foot = r.foot_body_id[SIDES[i]]
                cop_in_foot = d.xmat[foot].reshape(3, 3).T @ (cop_world - d.xpos[foot])
                zmp += f * (ankles_ref[i, :2] + cop_in_foot[:2])
                zmp_world += f * cop_world[:2]
                total += f
        zmp, zmp_world = (None, None) if total == 0.0 else (zmp / total, zmp_world / total)
        pelvis = np.array(ref.pelvis_in_world, dtype=float)
        fb = None
        if loop.feedback_enabled:
            fb = loop.feedback.update(ref.com_in_world, ref.com_velocity_in_world,
                                      estimate.position_in_world, estimate.velocity_in_world,
                                      ref.zmp_reference_in_world, zmp)
            pelvis[:2] += fb.pelvis_shift
        angles, _ = legs_ik(pelvis, np.eye(3), ankles_ref, _FLAT)
        ctrl = loop.nominal_joints.copy()
        ctrl[np.concatenate([r.leg_actuator_index[side] for side in SIDES])] = angles.reshape(-1)
        if loop.swing_foot_feedback:
            self.correct_swing_leg(t, ref.support, ctrl, ankles_ref, s)
        d.ctrl[:] = ctrl
        mujoco.mj_step(loop.m, d)
        return estimate, fb, zmp, zmp_world, foot_force, pelvis

    def correct_swing_leg(self, t, support, ctrl, ankles_ref, s):
        loop, r = self.loop, self.loop.robot
        if support != self.support:
            if support != 0:
                self.swing_side, self.swing_since, self.landed_at = (1 if support == 1 else 0), t, None
            elif self.swing_side is not None:
                self.landed_at = t
            self.support = support
        side = self.swing_side
        if side is None:
            return
        if self.landed_at is None:
            weight = min(1.0, (t - self.swing_since) / loop.swing_blend_time)
        else:
            weight = 1.0 - (t - self.landed_at) / loop.swing_blend_time
            if weight <= 0.0:
                self.swing_side = None
                return
        _, ankles = loop.estimator.kinematics(s[r.imu_quat_slice], s[r.link_encoder_adr])
        stance = 1 - side
        w, x, y, z = s[r.imu_quat_slice]
        imu = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        pelvis_rotation = imu @ r.imu_in_pelvis.T
        pelvis = ankles_ref[stance] - ankles[stance]
        angles, reachable = legs_ik(pelvis, pelvis_rotation, ankles_ref, _FLAT)
        if not reachable[side]:
            return
        index = r.leg_actuator_index[SIDES[side]]
        ctrl[index] = (1.0 - weight) * ctrl[index] + weight * angles[side]


@pytest.fixture(scope="module")
def stepping(robot):
    return build_pattern(robot, load_scenario(EXPERIMENTS / "com_feedback.toml", ["duration=6"]))


def loops(robot, pattern, feedback):
    made = []
    for _ in range(2):
        controller = ControllerConfig(feedback=True, regeneration=False)
        timing = LoopTiming.from_config(SimConfig())
        loop = ClosedLoop(robot, pattern, timing, feedback, FeedbackGains.from_config(controller),
                          ComEstimator(robot, timing.control_period), swing_foot_feedback=True)
        loop.settle()
        made.append(loop)
    return made


def same(a, b) -> bool:
    if a is None or b is None:
        return a is b
    return np.array_equal(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("feedback", [True, False])
def test_the_tick_is_the_array_formulation_float_for_float(robot, stepping, feedback):
    """2.6 s: standing, weight shift, the first swing (lift-off, the swing correction, touchdown,
    its ramp out) and the next lift-off: the same motor commands, the same physics."""
    fast, slow = loops(robot, stepping, feedback)
    reference = ArrayTick(slow)
    swung = 0
    for _ in range(2600):
        state = fast.tick()
        estimate, fb, zmp, zmp_world, foot_force, pelvis = reference()
        assert isinstance(state, TickState)
        assert np.array_equal(fast.d.ctrl, slow.d.ctrl)
        assert np.array_equal(fast.d.qpos, slow.d.qpos) and np.array_equal(fast.d.qvel, slow.d.qvel)
        assert np.array_equal(state.estimate.position_in_world, estimate.position_in_world)
        assert np.array_equal(state.estimate.velocity_in_world, estimate.velocity_in_world)
        assert same(state.zmp_measured_in_world, zmp) and same(state.zmp_in_sim, zmp_world)
        assert np.array_equal(state.foot_force, foot_force)
        assert np.array_equal(state.pelvis_command_in_world, pelvis)
        # the tick's COM error: estimate - reference (the one every reader takes)
        assert np.array_equal(state.com_error, estimate.position_in_world[:2]
                              - slow.pattern.sample(state.time).com_in_world[:2])
        assert (state.feedback is None) == (fb is None)
        if fb is not None:
            for a, b in zip(state.feedback, fb):
                assert np.array_equal(a, b)
        swung += fast._swing_side is not None
    # the swing correction ran from the first lift-off (1.5 s) on: the swing, its ramp out and
    # the next lift-off (2.5 s)
    assert 1000 < swung <= 1100
    assert fast.ik_unreachable_ticks == 0
