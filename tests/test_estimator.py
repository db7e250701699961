"""COM estimator (paper Sec. III-A) against MuJoCo's own kinematics: the estimator's Pinocchio
model, IMU-to-pelvis rotation and support blending checked against an independent computation of
the same quantities (the simulator's subtree COM and foot bodies), and its velocity against the
closed form of a backward difference averaged over the window."""

import mujoco
import numpy as np
import pytest

from gaitregen.estimator import MIN_SUPPORT_FORCE, ComEstimator
from gaitregen.model import SIDES

# (left, right) vertical forces [N]: both feet loaded (two shares), one, the other
LOADS = ((300.0, 40.0), (120.0, 220.0), (330.0, 2.0), (1.0, 310.0))


def mujoco_truth(robot, rng):
    """A random posture of the free-floating robot, put through MuJoCo: returns (IMU quaternion
    (w, x, y, z) in the world, joint angles [rad] in actuator order, MuJoCo's whole-body COM (3,)
    [m], its two ankles (foot body origins) (2, 3) [m], the pelvis origin (3,) [m])."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    qpos = robot.standing_qpos().copy()
    joints = robot.link_qpos_adr
    qpos[joints] += rng.normal(size=joints.size) * 0.05               # [rad]
    adr = m.jnt_qposadr[m.body_jntadr[robot.pelvis_body_id]]
    quat = np.array([1.0, 0.0, 0.0, 0.0]) + rng.normal(size=4) * 0.08
    qpos[adr:adr + 3] = rng.uniform(-0.5, 0.5, size=3) + [0.0, 0.0, 0.6]   # [m] anywhere
    qpos[adr + 3:adr + 7] = quat / np.linalg.norm(quat)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    imu = np.zeros(4)
    mujoco.mju_mat2Quat(imu, (d.xmat[robot.pelvis_body_id].reshape(3, 3)
                              @ robot.imu_in_pelvis).ravel())
    ankles = np.array([d.xpos[robot.foot_body_id[s]] for s in SIDES])
    return (imu, qpos[joints].copy(), d.subtree_com[robot.pelvis_body_id].copy(), ankles,
            d.xpos[robot.pelvis_body_id].copy())


def test_with_the_true_feet_as_reference_the_estimate_is_mujocos_com(robot):
    """Reference ankles at the simulator's ankles: whatever the load split, the estimate is the
    simulator's whole-body COM (rounding only), and ankles_from_pelvis its ankles relative to the
    pelvis."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        imu, joints, com, ankles, pelvis = mujoco_truth(robot, rng)
        for forces in LOADS:
            estimator = ComEstimator(robot, 0.001)
            estimate = estimator.update(imu, joints, np.array(forces), ankles)
            np.testing.assert_allclose(estimate.position_in_world, com, atol=1e-9)
            np.testing.assert_allclose(estimator.ankles_from_pelvis, ankles - pelvis, atol=1e-9)


def test_a_reference_foot_off_the_true_one_moves_the_estimate_by_its_load_share(robot):
    """The estimate is the load-weighted blend of 'reference ankle + COM from that ankle': a
    reference ankle displaced by delta moves it by delta times the foot's share of the vertical
    force; with one foot loaded only that foot counts (paper: the stance ankle); with no foot
    loaded the last shares hold."""
    rng = np.random.default_rng(8)
    imu, joints, com, ankles, _ = mujoco_truth(robot, rng)
    delta = np.array([[0.01, -0.02, 0.003], [-0.03, 0.005, -0.002]])   # [m]
    estimator = ComEstimator(robot, 0.001)
    for f_left, f_right in LOADS:
        position = estimator.update(imu, joints, np.array([f_left, f_right]), ankles + delta)[0]
        shares = np.array([f_left > MIN_SUPPORT_FORCE, f_right > MIN_SUPPORT_FORCE]) \
            * np.array([f_left, f_right])
        shares = shares / shares.sum()
        np.testing.assert_allclose(position, com + shares @ delta, atol=1e-9)
    unloaded = estimator.update(imu, joints, np.array([3.0, 1.0]), ankles + delta)[0]
    np.testing.assert_allclose(unloaded, com + delta[1], atol=1e-9)   # the last: right only


def test_velocity_is_the_windowed_backward_difference(robot):
    """Feet moving at a constant velocity v (the reference ankles, the posture fixed): the
    first derivative is 0 (no previous sample), so after n <= window samples the average is
    v (n - 1) / n, and v once the window holds only motion."""
    rng = np.random.default_rng(9)
    imu, joints, _, ankles, _ = mujoco_truth(robot, rng)
    window, dt = 30, 0.001                                            # [samples], [s]
    v = np.array([0.12, -0.05, 0.01])                                 # [m/s]
    estimator = ComEstimator(robot, dt, velocity_window=window)
    for n in range(1, 2 * window):
        estimate = estimator.update(imu, joints, np.array([200.0, 150.0]),
                                    ankles + v * dt * (n - 1))
        expected = v * (n - 1) / n if n <= window else v
        np.testing.assert_allclose(estimate.velocity_in_world, expected, atol=1e-9, err_msg=n)


def test_ankles_from_pelvis_is_none_before_the_first_update(robot):
    assert ComEstimator(robot, 0.001).ankles_from_pelvis is None


def test_public_configuration_is_what_the_estimator_uses(robot):
    """velocity_window and imu_to_pelvis (read by the compiled loop): the window averages that
    many derivatives, and the IMU quaternion composed with imu_to_pelvis gives the pelvis's."""
    import pinocchio as pin

    estimator = ComEstimator(robot, 0.001, velocity_window=7)
    assert estimator.velocity_window == 7
    w, x, y, z = estimator.imu_to_pelvis
    imu_to_pelvis = pin.Quaternion(w, x, y, z).toRotationMatrix()
    assert np.allclose(robot.imu_in_pelvis @ imu_to_pelvis, np.eye(3), atol=1e-12)
    # the window: a step in position enters the average as one derivative over 7 samples
    quat, joints = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(len(robot.actuator_names))
    forces = np.array([300.0, 300.0])
    ankles = np.array([[0.0, 0.07, 0.0], [0.0, -0.07, 0.0]])
    for _ in range(10):
        estimator.update(quat, joints, forces, ankles)
    moved = estimator.update(quat, joints, forces, ankles + [0.001, 0.0, 0.0])
    assert moved.velocity_in_world[0] == pytest.approx(0.001 / 0.001 / 7)
