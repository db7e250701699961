"""COMAN's drive (gaitregen.actuation): one joint in closed form, and the four robot variants.

The single-joint model is a knee (a spring joint) built by ``build_spec`` from a one-joint MJCF
in the servo form, as the robot's are: a link with the knee's hinge and position actuator. The
link is held by a huge inertia (1e9 kg m^2: it moves by ~1e-8 rad here), so the rotor drives
against a fixed link; a light link (0.01 kg m^2) lets it run free for the speed limit.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from gaitregen import actuation
from gaitregen.model import SCENE_XML, Robot
from gaitregen.scenario import RobotConfig
from gaitregen.setupcache import model_bytes

KNEE = "LKneeSag"
ONE_JOINT = """<mujoco>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 0"/>
  <worldbody>
    <body name="link">
      <joint name="{joint}" axis="0 1 0" damping="{damping}"/>
      <inertial pos="0 0 0" mass="1" diaginertia="{inertia} {inertia} {inertia}"/>
    </body>
  </worldbody>
  <actuator>
    <position name="{joint}" joint="{joint}" kp="395.46" kv="0.198" timeconst="0.005"
              forcerange="-50 50"/>
  </actuator>
</mujoco>"""

K = actuation.motor_constant()            # [N m/A] = [V s/rad] at the joint: 4.1
R = actuation.RESISTANCE                  # [ohm]
J = actuation.ROTOR_INERTIA               # [kg m^2] 0.1387
C_ROTOR = actuation.ROTOR_VISCOUS         # [N m s/rad]
V_MAX = actuation.SUPPLY_VOLTAGE          # [V]
TAU_MAX = K * actuation.CURRENT_LIMIT     # [N m] 205


def _one_joint(tmp_path, springs="free", fixed=True, damping=0.0):
    path = tmp_path / "one_joint.xml"
    path.write_text(ONE_JOINT.format(joint=KNEE, damping=damping,
                                     inertia=1e9 if fixed else 0.01))
    m = actuation.build_spec(path, "motor", springs).compile()
    return m, mujoco.MjData(m)


def _rotor(m):
    return m.joint(actuation.rotor_joint(KNEE))


def test_the_sourced_figures():
    assert J == pytest.approx(0.1387, abs=1e-4)               # the .m file and ActuatorStruct.c
    assert K == pytest.approx(4.1) and K**2 / R == pytest.approx(25.32, abs=0.01)
    assert V_MAX / K == pytest.approx(9.76, abs=0.01)         # no-load joint speed [rad/s]
    kp, kd = actuation.controller_gains(KNEE)                 # K_p 10,000, D_p 75 (Robotran)
    assert kp == pytest.approx(K / R * 0.445 * 10000.0)
    assert kd == pytest.approx(K / R * (0.445 * 75.0 + K))


def test_the_rotor_starts_with_its_inertia_and_the_current_limit(tmp_path):
    m, d = _one_joint(tmp_path)
    d.ctrl[0] = 1.0                 # far: the voltage saturates, and the current before it
    mujoco.mj_forward(m, d)
    rotor = _rotor(m)
    # at rest, no deflection: the current limit's torque, all of it accelerating the rotor
    assert d.actuator_force[0] == pytest.approx(TAU_MAX)
    assert d.qacc[rotor.dofadr[0]] == pytest.approx(TAU_MAX / (J + 1e-9), rel=1e-6)


@pytest.mark.parametrize("speed", [2.0, 5.0, 9.0, 11.0])
def test_the_saturated_motor_follows_its_torque_speed_line(tmp_path, speed):
    m, d = _one_joint(tmp_path)
    d.ctrl[0] = 10.0 * np.sign(speed)     # far ahead: the drive at +40 V
    d.qvel[_rotor(m).dofadr[0]] = speed
    mujoco.mj_forward(m, d)
    line = K / R * (V_MAX - K * speed)     # [N m] quasi-static DC motor at full voltage
    assert d.actuator_force[0] == pytest.approx(min(line, TAU_MAX), rel=1e-9)


def test_the_spring_torque_is_stiffness_times_deflection(tmp_path):
    m, d = _one_joint(tmp_path)
    rotor, link = _rotor(m), m.joint(KNEE)
    d.qpos[rotor.qposadr[0]] = 0.02        # [rad] motor ahead of the (fixed) link
    d.ctrl[0] = 0.02                       # the motor holds there
    mujoco.mj_forward(m, d)
    stiffness = actuation.LEG_SPRING_STIFFNESS
    assert d.qfrc_passive[link.dofadr[0]] == pytest.approx(stiffness * 0.02)
    assert d.qfrc_passive[rotor.dofadr[0]] == pytest.approx(-stiffness * 0.02)


@pytest.mark.parametrize("springs", ["free", "locked"])
def test_held_against_the_fixed_link_the_loop_and_spring_share_the_command(tmp_path, springs):
    """At rest, kp (u - motor) = K (motor - link): the motor stops at kp u / (kp + K) (the
    link's creep, under 1e-6 rad, kept in the formula)."""
    m, d = _one_joint(tmp_path, springs)
    u = 0.01                                # [rad] small: no limit reached
    d.ctrl[0] = u
    for _ in range(3000):
        mujoco.mj_step(m, d)
    kp, _ = actuation.controller_gains(KNEE)
    stiffness = actuation.spring(KNEE, springs).stiffness
    motor = d.qpos[_rotor(m).qposadr[0]]
    link = d.qpos[m.joint(KNEE).qposadr[0]]
    assert abs(link) < 1e-6 and abs(d.qvel[_rotor(m).dofadr[0]]) < 1e-6   # at rest
    assert motor == pytest.approx((kp * u + stiffness * link) / (kp + stiffness), rel=1e-6)
    assert d.actuator_force[0] == pytest.approx(stiffness * (motor - link), rel=1e-6)


def test_unloaded_the_joint_runs_at_the_no_load_speed(tmp_path):
    """A light link, the command far ahead: the joint speeds up to where the motor's torque at
    40 V equals the viscous losses, (K/R) V / (K^2/R + c_rotor + c_link)."""
    c_link = 3.0                                       # [N m s/rad] the model's link damping
    m, d = _one_joint(tmp_path, fixed=False, damping=c_link)
    d.ctrl[0] = 1e3
    for _ in range(2000):
        mujoco.mj_step(m, d)
    expected = K / R * V_MAX / (K**2 / R + C_ROTOR + c_link)
    assert d.qvel[m.joint(KNEE).dofadr[0]] == pytest.approx(expected, rel=1e-4)
    assert expected < V_MAX / K


# ---- the robot's variants ------------------------------------------------------------------
def test_the_servo_robot_is_the_mjcf_as_written():
    built = actuation.build_spec(SCENE_XML, "servo", "free").compile()
    assert model_bytes(built) == model_bytes(mujoco.MjModel.from_xml_path(str(SCENE_XML)))


@pytest.mark.parametrize("actuator", ["motor", "servo"])
@pytest.mark.parametrize("springs", ["free", "locked"])
def test_each_variant_has_its_springs_and_the_controller_sees_the_link_side(actuator, springs):
    robot = Robot.load(config=RobotConfig(actuator=actuator, springs=springs))
    m = robot.mj_model
    assert robot.pin_model.nq == 30                  # the link-side robot, whatever the drive
    free = springs == "free"
    for i, name in enumerate(robot.actuator_names):
        spring = actuation.spring(name, springs)
        ending = name[1:] if name[0] in "LR" else name
        if ending in actuation.LOWER_BODY_SPRINGS:
            assert spring.stiffness == (395.46 if free else 8400.0)
        elif ending in actuation.ARM_SPRINGS:
            assert spring.stiffness == 120.0
        else:
            assert spring is None
        if actuator == "motor":
            assert robot.spring_stiffness[i] == (0.0 if spring is None else spring.stiffness)
            if spring is not None:   # a rotor with the reflected inertia, the link none
                rotor = m.joint(actuation.rotor_joint(name))
                assert m.dof_armature[rotor.dofadr[0]] == pytest.approx(J)
                assert m.dof_armature[robot.link_dof_adr[i]] == 0.0
                assert robot.motor_qpos_adr[i] == rotor.qposadr[0]
            else:                    # one degree of freedom: the rotor's inertia at the link
                assert m.dof_armature[robot.link_dof_adr[i]] == pytest.approx(J)
                assert robot.motor_qpos_adr[i] == robot.link_qpos_adr[i]
        elif spring is not None and (free or ending not in actuation.LOWER_BODY_SPRINGS):
            assert robot.spring_stiffness[i] == spring.stiffness
    # the encoders read the link side
    enc = [m.sensor(f"{j}_link") for j in robot.actuator_names]
    assert [m.sensor_objid[s.id] for s in enc] == [m.joint(j).id for j in robot.actuator_names]
    rotors = 14 if actuator == "motor" else 0
    assert (m.nq, m.nv, m.ntendon) == (30 + rotors, 29 + rotors, rotors)
    assert robot.robot_body_count == m.nbody - 1 - rotors


def test_the_joints_read_out_motor_link_spring_and_motor_torque():
    robot = Robot.load(config=RobotConfig(actuator="motor", springs="free"))
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.standing_qpos()
    q = d.qpos[robot.link_qpos_adr].copy()
    robot.set_joint_positions(d, q)
    knee = robot.actuator_index(KNEE)
    d.qpos[robot.motor_qpos_adr[knee]] += 0.01
    mujoco.mj_forward(m, d)
    link, motor, torques, motor_torque = robot.joint_readings(d)
    assert link[knee] == pytest.approx(q[knee]) and motor[knee] == pytest.approx(q[knee] + 0.01)
    assert torques[knee] == pytest.approx(395.46 * 0.01)
    rigid = robot.actuator_index("LHipLat")         # no spring: its motor's torque
    assert motor[rigid] == link[rigid] and torques[rigid] == d.actuator_force[rigid]
    assert not math.isclose(motor_torque[knee], torques[knee])


@pytest.mark.slow
@pytest.mark.parametrize("actuator", ["motor", "servo"])
def test_the_joints_topic_holds_both_sides_the_spring_and_the_motor(tmp_path, actuator):
    from gaitregen.experiment import run_experiment
    from gaitregen.scenario import load_scenario
    from gaitregen.trace import read_trace
    from conftest import EXPERIMENTS

    scenario = load_scenario(EXPERIMENTS / "com_feedback.toml",
                             ["duration=1.5", f"robot.actuator={actuator}"])
    run_experiment(scenario, tmp_path / "run")
    robot = Robot.load(config=scenario.robot)
    stiffness = robot.spring_stiffness
    springs = stiffness > 0.0
    _, last = read_trace(tmp_path / "run" / "trace.mcap")["/joints"][-1]
    link, motor = np.array(last["link_position"]), np.array(last["motor_position"])
    spring, torque = np.array(last["spring_torque"]), np.array(last["motor_torque"])
    np.testing.assert_allclose(spring[springs], (stiffness * (motor - link))[springs],
                               rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(spring[~springs], torque[~springs])   # gearbox only: the motor
    knee = robot.actuator_index(KNEE)
    assert abs(spring[knee]) > 5.0                     # [N m] the standing knee carries load
    assert not np.allclose(spring[springs], torque[springs])   # the motor's torque is its own
