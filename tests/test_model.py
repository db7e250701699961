"""The COMAN MJCF: compiles, mass and height, MuJoCo/Pinocchio agreement, SEA static deflection."""

import dataclasses

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from gaitregen.model import (
    COMAN,
    HIP_OFFSET_Y,
    ROBOT_XML,
    SHANK_LENGTH,
    SIDES,
    THIGH_LENGTH,
    Robot,
    RobotDescription,
    apply_model_error,
)
from gaitregen.scenario import SOLE_WIDTH, ModelErrorConfig, RobotConfig


def test_scene_steps_two_seconds_without_warnings(robot):
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.standing_qpos()
    robot.set_joint_positions(d, d.qpos[robot.link_qpos_adr])
    for _ in range(round(2.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    assert all(w.number == 0 for w in d.warning), [(i, w.number) for i, w in enumerate(d.warning)]
    assert np.isfinite(d.qpos).all()
    assert d.xpos[robot.pelvis_body_id, 2] > 0.4     # still standing


def test_mass_and_height(robot):
    # Paper Sec. IV: 34 kg and 0.95 m.
    assert robot.total_mass == pytest.approx(34.0, abs=0.5)
    m = robot.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)             # q = 0: straight legs
    # At q = 0 every box is axis-aligned, so its top is centre z + half height; the head box is
    # the highest geom.
    head = m.geom("head")
    top = d.geom("head").xpos[2] + head.size[2]
    sole = min(d.site(f"{s[0]}_sole").xpos[2] for s in SIDES)
    assert top - sole == pytest.approx(0.95, abs=0.03)


def _body(description):
    """A description without its sensors (the scene adds the foot contact sensors, the motor
    model its rotors' encoders)."""
    return dataclasses.replace(description, sensors=())


def test_the_description_is_the_models_documented_figures(robot):
    """Robot.description, read from the MJCF, is models/coman_mjcf/README.md's COMAN exactly
    (the controller's, the regenerator's and the methods' figures; the IK's leg)."""
    d = robot.description
    assert _body(d) == _body(COMAN)   # the scene's robot is coman.xml's
    assert d.mass == pytest.approx(33.96, abs=0.005)   # README: 31.464 kg URDF + 2.5 kg battery
    assert d.mass == robot.total_mass
    assert d.mass == pytest.approx(pin.computeTotalMass(robot.pin_model), rel=1e-12)
    assert (d.sole_toe, d.sole_heel, d.sole_half_width, d.sole_length) == (0.13, 0.07, 0.05, 0.20)
    assert (d.hip_offset, d.thigh, d.shank) == (0.0726, 0.2258, 0.201)
    assert (HIP_OFFSET_Y, THIGH_LENGTH, SHANK_LENGTH) == (d.hip_offset, d.thigh, d.shank)
    assert {"imu_quat", "imu_gyro", "l_foot_wrench", "r_foot_wrench"} <= set(d.sensors)


def test_the_schemas_sole_width_is_the_models():
    """SOLE_WIDTH, a bound of the scenario schema (no model loaded there), is the sole's width."""
    assert SOLE_WIDTH == 2.0 * COMAN.sole_half_width


@pytest.mark.parametrize("actuator,springs", [("servo", "free"), ("motor", "locked")])
def test_the_description_is_read_before_the_model_error_and_without_the_rotors(actuator, springs):
    robot = Robot.load(config=RobotConfig(actuator=actuator, springs=springs))
    apply_model_error(robot, ModelErrorConfig(mass_scale=1.1, torso_mass_offset=2.0))
    assert robot.total_mass > COMAN.mass + 5.0       # the simulated robot is heavier
    assert _body(robot.description) == _body(COMAN)   # the controller's figures are not
    assert RobotDescription.from_model(robot.mj_model).mass == pytest.approx(robot.total_mass)


def test_pinocchio_matches_mujoco_on_random_configurations(robot):
    m, pm = robot.mj_model, robot.pin_model
    d, pd = mujoco.MjData(m), pm.createData()
    rng = np.random.default_rng(0)
    sole_frames = {s: pm.getFrameId(f"{s[0]}_sole") for s in SIDES}
    for _ in range(50):
        d.qpos[:3] = rng.normal(size=3)
        quat = rng.normal(size=4)
        d.qpos[3:7] = quat / np.linalg.norm(quat)
        for j in range(1, m.njnt):
            lo, hi = m.jnt_range[j]
            d.qpos[m.jnt_qposadr[j]] = rng.uniform(lo, hi)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        q = robot.mj_to_pin_q(d.qpos)
        com = pin.centerOfMass(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        np.testing.assert_allclose(com, d.subtree_com[robot.pelvis_body_id], atol=1e-6)
        for side, fid in sole_frames.items():
            np.testing.assert_allclose(pd.oMf[fid].translation, d.site(f"{side[0]}_sole").xpos, atol=1e-6)
            np.testing.assert_allclose(pd.oMf[fid].rotation.ravel(), d.site(f"{side[0]}_sole").xmat, atol=1e-6)


def test_static_spring_deflection_is_gravity_torque_over_stiffness(tmp_path):
    """Robot hung by its pelvis (free joint removed): at rest, every spring deflects by the
    gravity torque Pinocchio computes for the settled configuration, divided by its stiffness."""
    xml = ROBOT_XML.read_text().replace('<freejoint name="root"/>', "")
    fixed = tmp_path / "coman_fixed.xml"
    fixed.write_text(xml)
    m = mujoco.MjModel.from_xml_path(str(fixed))
    d = mujoco.MjData(m)
    command = np.zeros(m.nu)
    for i in range(m.nu):
        if m.actuator(i).name.endswith("KneeSag"):
            command[i] = 0.6                       # bent knees load the sagittal springs
        if m.actuator(i).name.endswith("HipSag"):
            command[i] = -0.4
    d.ctrl[:] = d.act[:] = command
    qadr = np.array([m.jnt_qposadr[m.actuator_trnid[i, 0]] for i in range(m.nu)])
    d.qpos[qadr] = command
    for _ in range(6000):
        mujoco.mj_step(m, d)
    assert np.abs(d.qvel).max() < 1e-4
    pm = pin.buildModelFromMJCF(str(fixed))
    q = d.qpos.copy()
    gravity = pin.computeGeneralizedGravity(pm, pm.createData(), q)
    vadr = np.array([m.jnt_dofadr[m.actuator_trnid[i, 0]] for i in range(m.nu)])
    stiffness = m.actuator_gainprm[:, 0]
    deflection = d.act - d.qpos[qadr]
    np.testing.assert_allclose(deflection, gravity[vadr] / stiffness, atol=2e-5)
    knee = next(i for i in range(m.nu) if m.actuator(i).name == "LKneeSag")
    assert stiffness[knee] == pytest.approx(395.46)        # Robotran's, models/coman_mjcf/README.md
    assert abs(deflection[knee]) > 1e-3                     # the knee spring really carries load
