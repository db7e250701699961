"""COMAN's actuators: the drive as built, and the four variants a scenario's ``[robot]`` picks.

``models/coman_mjcf/coman.xml`` is the link-side robot with today's simple series-elastic
actuator on every joint (``robot.actuator = "servo"``): a MuJoCo ``position`` actuator whose
first-order-lagged activation is the motor position and whose ``kp`` is the spring. The other
variants are built from it here, with MuJoCo's model editor (:func:`build_spec`), so the MJCF
stays the one description of the robot's links, masses and sensors:

``robot.actuator = "motor"``: the drive of every joint as COMAN's (a Kollmorgen RBE-1211 frameless
motor with a Harmonic Drive CSD-17-2A, 100:1):

* a joint with a spring (:data:`SPRING_JOINTS`) gets a **rotor** degree of freedom with the
  motor's and wave generator's inertia reflected through the gearbox (MuJoCo ``armature``) and
  the motor's viscous friction, and the **spring** between rotor and link as a fixed tendon
  (+1 rotor, -1 link) with the spring's stiffness and damping: its torque on the link is
  ``K (motor - link)``;
* the **motor** is MuJoCo's ``dcmotor`` actuator on the rotor (on the link joint itself for a
  joint with the gearbox only, which keeps one degree of freedom with the reflected inertia as
  its armature): torque constant and resistance reflected to the joint, the 40 V supply as the
  drive's voltage limit, the current limit, and a position loop on the motor position with the
  gains of the COMAN Robotran model's motor controller (:data:`POSITION_GAINS`, voltage mode:
  the back-EMF is a damping of ``K^2 / R`` = 25.3 N m s/rad at the joint until the voltage
  saturates, then the torque falls with speed along the motor's line).

The rotors hang from the world body, not from the link before the joint: MuJoCo's armature is the
rotor's inertia about its own axis only (no coupling to the parent's motion), which is all a rotor
body in the parent would add with a negligible mass; the spring acts between the rotor's and the
link's joint coordinates either way, and the parent feels the spring's reaction through the link
joint. So the robot's own bodies, joints and their ``qpos`` come first and unchanged, and the
rotors' come after them. The controller never sees the rotors: the estimator, the pattern's
multi-body model and the IK use the link-side Pinocchio model of ``coman.xml``, and the encoders
(``<joint>_link``) read the link side, as on COMAN.

``robot.springs = "locked"``: the paper's experiments (Sec. IV: "we partially locked the elastic
elements of the lower body actuators. Locking of the elastic elements does not completely
eliminate the compliance of the joints"): the springs of the lower body (legs and waist) become
the gearbox's own stiffness (:data:`GEARBOX_STIFFNESS`), the compliance locking leaves; the arms'
springs stay. ``"free"``: every spring as designed.

Every number here has its source next to it: the COMAN Robotran simulators of the authors' lab,
HDallali/CoManRobotranSimulator (``workR/RBE1211_CSD17_CoMan_drive.m``,
``Standalone/src/project/project_files/ActuatorStruct.c``) and TimotheeHabra/coman_robotran
(``StandaloneC/src/project/simulation_files/init_actuator_model.c``, ``impedance_controller.c``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco

from gaitregen.scenario.schema import ACTUATOR_CHOICES as ACTUATORS
from gaitregen.scenario.schema import SPRING_CHOICES as SPRINGS

# ---- the drive (RBE-1211 + CSD-17-2A), CoManRobotranSimulator workR/RBE1211_CSD17_CoMan_drive.m
GEAR_RATIO = 100.0
"""[-] Harmonic Drive CSD-17-2A reduction (the .m file, line 50: ``N=100``)."""
ROTOR_INERTIA = (5.4e-6 + 8.47e-6) * GEAR_RATIO**2
"""[kg m^2] wave generator + motor rotor inertia reflected to the joint, 0.1387 (the .m file,
line 52: ``Jm=(5.4e-6+8.47e-6)*(N^2)``; ActuatorStruct.c line 66: ``Inertia= 0.1387``)."""
ROTOR_VISCOUS = 1.9958e-5 * GEAR_RATIO**2
"""[N m s/rad] the motor's viscous friction reflected to the joint, 0.19958 (the .m file, line 61:
``cm=1.9958e-5*(N^2)``); the back-EMF part of its ``cm`` (line 62) is the motor model's own."""
TORQUE_CONSTANT = 4.10e-2
"""[N m/A] motor torque constant Kt (the .m file, line 59: ``Ktor=4.10e-2``)."""
BACK_EMF_CONSTANT = 4.10e-2
"""[V s/rad] motor back-EMF constant Ke (the .m file, line 60: ``Kbemf=4.10e-2``)."""
RESISTANCE = 0.664
"""[ohm] motor terminal resistance (the .m file, line 58: ``Rm=0.664``; ActuatorStruct.c line 62)."""
SUPPLY_VOLTAGE = 40.0
"""[V] the drive's voltage limit (ActuatorStruct.c line 72: ``Vsaturation=40``). With the back-EMF
constant reflected to the joint (N Ke = 4.1 V s/rad), the no-load joint speed is 40 / 4.1 =
9.76 rad/s."""
CURRENT_LIMIT = 50.0
"""[A] the drive's current limit (ActuatorStruct.c line 71: ``Isaturation=50``; the file names no
unit, amperes assumed): N Kt 50 = 205 N m at the joint."""
GEARBOX_STIFFNESS = 0.84e4
"""[N m/rad] the Harmonic Drive's torsional stiffness, its minimum (the .m file, line 54:
``Km=0.84e4``; the maximum 1.30e4 is line 55): the joint's stiffness with its spring locked, and
the "rigid" joints' of the servo model."""
GEARBOX_DAMPING = 4.2
"""[N m s/rad] damping of a gearbox-stiff joint (coman_robotran init_actuator_model.c line 103:
``Actuator_DDs[R_HIP_LAT] = 4.2``, with ``Actuator_KKs = 8400``)."""

# ---- the springs, coman_robotran StandaloneC/src/project/simulation_files/init_actuator_model.c
LEG_SPRING_STIFFNESS = 395.46
"""[N m/rad] the sagittal leg and waist springs, 415 N m/rad in series with the gearbox's
8,400 (init_actuator_model.c line 39: ``Actuator_KKs[R_HIP_SAG] = 395.46``; the .m file, lines
68-71: ``Kcompjoint=415``, ``Kme=inv(1/Km+1/Kcompjoint)``)."""
LEG_SPRING_DAMPING = 0.198
"""[N m s/rad] their damping (init_actuator_model.c line 102: ``Actuator_DDs[R_HIP_SAG] = 0.198``)."""
ARM_SPRING_STIFFNESS = 120.0
"""[N m/rad] the arms' springs, shoulder pitch and roll and elbow (init_actuator_model.c line 68:
``Actuator_KKs[R_SH_SAG] = 120``)."""
ARM_SPRING_DAMPING = 0.198
"""[N m s/rad] their damping (init_actuator_model.c line 131:
``Actuator_DDs[R_SH_SAG] = 0.198``)."""

LOWER_BODY_SPRINGS = ("HipSag", "KneeSag", "AnkSag", "WaistSag", "WaistYaw")
"""Joint name endings of the lower body's springs: hip, knee and ankle pitch of each leg and the
waist's pitch and yaw (the .m file's header, lines 15-46: option 1, "Harmonic drive and
compliance"); the others of the lower body (HipLat, HipYaw, AnkLat, WaistLat) have the gearbox
only."""
ARM_SPRINGS = ("ShSag", "ShLat", "Elbj")
"""Joint name endings of the arms' springs (init_actuator_model.c: 120 N m/rad); ShYaw has the
gearbox only (8400)."""

# ---- the motor's position loop, coman_robotran impedance_controller.c
TORQUE_LOOP_GAIN = 445.0 / 1000.0
"""[V/(N m)] the proportional gain from torque error to voltage (impedance_controller.c: every
joint's ``torque_PID[0] = 445.0``, divided by 1000 at line 109, times 1.0 for position tracking at
line 122; its integral gain is 0 there, line 123)."""


def _position_gain(position_pid_p: float, position_pid_d: float) -> tuple[float, float]:
    """(K_p [N m/rad], D_p [N m s/rad]) of impedance_controller.c from its table entries: divided
    by 1000 (lines 107-108), times 50 and 15 for position tracking (lines 120-121)."""
    return position_pid_p / 1000.0 * 50.0, position_pid_d / 1000.0 * 15.0


POSITION_GAINS = {
    "HipSag": _position_gain(200000.0, 5000.0),    # get_IC_gains, case 4 (R hip pitch)
    "KneeSag": _position_gain(200000.0, 5000.0),   # case 8 (R knee)
    "AnkSag": _position_gain(400000.0, 5000.0),    # case 9 (R ankle pitch)
    "AnkLat": _position_gain(200000.0, 5000.0),    # case 10 (R ankle roll)
    "HipLat": _position_gain(150000.0, 5000.0),    # case 6 (R hip roll)
    "HipYaw": _position_gain(60000.0, 5000.0),     # case 7 (R hip yaw)
    "WaistYaw": _position_gain(150000.0, 3000.0),  # case 1 (waist yaw)
    "WaistSag": _position_gain(150000.0, 3000.0),  # case 2 (waist pitch)
    "WaistLat": _position_gain(150000.0, 3000.0),  # case 3 (waist roll)
    "ShSag": _position_gain(3000.0, 1000.0),       # case 16 (R shoulder pitch)
    "ShLat": _position_gain(3000.0, 1000.0),       # case 17
    "ShYaw": _position_gain(3000.0, 1000.0),       # case 18
    "Elbj": _position_gain(3000.0, 1000.0),        # case 19 (R elbow)
}
"""(K_p, D_p) of each joint's motor position loop, by joint name ending: the torque it asks for is
``K_p (q_ref - motor) - D_p motor_velocity`` (impedance_controller.c line 161); the voltage is
:data:`TORQUE_LOOP_GAIN` times that (line 178), here without that controller's subtraction of
the measured joint torque (its torque loop): the motor position loop alone, which is what a
position-controlled joint of the paper's robot runs on the motor board."""


def motor_constant() -> float:
    """[N m/A] = [V s/rad] the motor constant reflected to the joint, N sqrt(Kt Ke) = 4.1."""
    return GEAR_RATIO * (TORQUE_CONSTANT * BACK_EMF_CONSTANT) ** 0.5


def controller_gains(joint: str) -> tuple[float, float]:
    """The dcmotor controller's (kp [N m/rad], kd [N m s/rad]) that reproduce the voltage law
    ``v = g (K_p (q_ref - motor) - D_p motor_velocity)`` (g = :data:`TORQUE_LOOP_GAIN`) on
    MuJoCo's dcmotor, whose controller drives ``v = (R/K) tau + K motor_velocity`` from its torque
    command ``tau = kp (q_ref - motor) - kd motor_velocity``: kp = (K/R) g K_p,
    kd = (K/R) (g D_p + K). Below the voltage limit the motor's torque is then
    ``(K/R) (v - K motor_velocity)`` = the loop's torque with the back-EMF's damping K^2/R."""
    k_p, d_p = POSITION_GAINS[_ending(joint)]
    k = motor_constant()
    return k / RESISTANCE * TORQUE_LOOP_GAIN * k_p, k / RESISTANCE * (TORQUE_LOOP_GAIN * d_p + k)


def _ending(joint: str) -> str:
    for ending in POSITION_GAINS:
        if joint.endswith(ending):
            return ending
    raise KeyError(f"no drive figures for joint {joint!r}")


@dataclass(frozen=True)
class Spring:
    """One joint's spring: stiffness [N m/rad] and damping [N m s/rad]; None for a joint with
    the gearbox only (rigid in the motor model)."""

    stiffness: float
    damping: float


def spring(joint: str, springs: str) -> Spring | None:
    """The spring between motor and link of ``joint`` with ``springs`` ("free" or "locked"), or
    None if the joint has the gearbox only."""
    ending = _ending(joint)
    if ending in LOWER_BODY_SPRINGS:
        return (Spring(LEG_SPRING_STIFFNESS, LEG_SPRING_DAMPING) if springs == "free"
                else Spring(GEARBOX_STIFFNESS, GEARBOX_DAMPING))
    if ending in ARM_SPRINGS:
        return Spring(ARM_SPRING_STIFFNESS, ARM_SPRING_DAMPING)
    return None


def rotor_joint(joint: str) -> str:
    """The name of a spring joint's rotor hinge in the motor model."""
    return f"{joint}_motor"


def build_spec(scene: Path, actuator: str, springs: str) -> mujoco.MjSpec:
    """The scene (``models/coman_mjcf/scene.xml``) with the robot's actuators as ``actuator``
    and its springs as ``springs`` (module docstring); ``"servo"``, ``"free"`` is the file as
    it is. Raises ValueError for an unknown value."""
    if actuator not in ACTUATORS:
        raise ValueError(f"robot.actuator must be one of {ACTUATORS}, got {actuator!r}")
    if springs not in SPRINGS:
        raise ValueError(f"robot.springs must be one of {SPRINGS}, got {springs!r}")
    spec = mujoco.MjSpec.from_file(str(scene))
    actuators = list(spec.actuators)
    if actuator == "servo":
        if springs == "locked":
            for act in actuators:
                if _ending(act.name) in LOWER_BODY_SPRINGS:
                    _servo_spring(spec, act, spring(act.name, springs), ROTOR_INERTIA)
        return spec
    for sensor in list(spec.sensors):   # servo's actuatorfrc "spring torque": not the motor's
        if sensor.type == mujoco.mjtSensor.mjSENS_ACTUATORFRC:
            spec.delete(sensor)
    for act in actuators:
        name = act.name
        link = spec.joint(name)
        kp, kd = controller_gains(name)
        target = name
        sp = spring(name, springs)
        if sp is not None:
            target = rotor_joint(name)
            body = spec.worldbody.add_body(name=f"{name}_rotor")
            body.add_joint(name=target, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 0.0, 1.0],
                           armature=ROTOR_INERTIA, damping=[ROTOR_VISCOUS, 0.0, 0.0],
                           limited=mujoco.mjtLimited.mjLIMITED_FALSE)
            # an inertial is required; negligible beside the armature (assumed: 1 g, 1e-9 kg m^2)
            body.mass = 1e-3
            body.inertia = [1e-9, 1e-9, 1e-9]
            body.explicitinertial = True
            tendon = spec.add_tendon(name=f"{name}_spring", stiffness=[sp.stiffness, 0.0, 0.0],
                                     damping=[sp.damping, 0.0, 0.0], springlength=[0.0, 0.0])
            tendon.wrap_joint(target, 1.0)
            tendon.wrap_joint(name, -1.0)
            link.armature = 0.0
            spec.add_sensor(name=f"{name}_motor", type=mujoco.mjtSensor.mjSENS_JOINTPOS,
                            objtype=mujoco.mjtObj.mjOBJ_JOINT, objname=target)
        else:
            link.armature = ROTOR_INERTIA
            link.damping = [link.damping[0] + ROTOR_VISCOUS, 0.0, 0.0]
        spec.delete(act)
        motor = spec.add_actuator(name=name, target=target, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        k = motor_constant()
        motor.set_to_dcmotor(motorconst=[k, k], resistance=RESISTANCE,
                             saturation=[0.0, CURRENT_LIMIT, 0.0],
                             controller=[kp, 0.0, kd, 0.0, 0.0, SUPPLY_VOLTAGE],
                             ctrlspec=int(mujoco.mjtCtrlInput.mjINPUT_POS))
    return spec


def _servo_spring(spec, act, sp: Spring, armature: float) -> None:
    """A servo-model position actuator with the spring ``sp`` (kp = K, kv = D), its joint's
    armature ``armature`` (the rotor, rigidly coupled through a stiff spring)."""
    act.gainprm[0] = sp.stiffness
    act.biasprm[1] = -sp.stiffness
    act.biasprm[2] = -sp.damping
    spec.joint(act.name).armature = armature
