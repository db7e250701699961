"""The COMAN model: MuJoCo scene, Pinocchio model from the same MJCF, and name lookups.

All ids and addresses are resolved by name once, here; the rest of the package never indexes
``qpos`` or ``sensordata`` with bare numbers.
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from gaitregen import setupcache
from gaitregen.errors import ModelError

MODEL_DIR = Path(__file__).resolve().parent.parent / "models" / "coman_mjcf"
ROBOT_XML = MODEL_DIR / "coman.xml"
SCENE_XML = MODEL_DIR / "scene.xml"

SIDES = ("left", "right")
# MuJoCo body a scenario push acts on ([[push]] body, at its COM): the pelvis link and the torso.
PUSH_BODY_NAMES = {"pelvis": "Waist", "torso": "DWYTorso"}
_PREFIX = {"left": "L", "right": "R"}
LEG_JOINT_SUFFIXES = ("HipSag", "HipLat", "HipYaw", "KneeSag", "AnkLat", "AnkSag")

# Ankle axis above the sole [m]: URDF l_sole / r_sole frame at z = -0.09 in the foot
# (models/coman_mjcf/README.md).
ANKLE_HEIGHT = 0.09
# The bodies RobotDescription.from_model reads the leg from, pelvis to foot (coman.xml): the hip
# centre is ThighUpLeg's origin (HipSag's and HipLat's bodies), the knee LowLeg's, the ankle Foot's.
_HIP_BODIES = ("HipMot", "ThighUpLeg")
_THIGH_BODIES = ("ThighLowLeg", "LowLeg")
_SHANK_BODIES = ("Footmot", "Foot")

# Standing / walking posture of public ADVR/XBot test code [rad].
STANDING_POSTURE = {"HipSag": np.deg2rad(-25.0), "KneeSag": np.deg2rad(50.0),
                    "AnkSag": np.deg2rad(-25.0)}


def apply_model_error(robot: Robot, error) -> None:
    """Make the simulated robot differ from the controller's model (scenario ``[model_error]``,
    a gaitregen.scenario.ModelErrorConfig): changes ``robot.mj_model`` only (the run's own
    copy); Pinocchio's model, which the estimator and the pattern use, stays the MJCF's.

    In this order: every body's mass and inertia times ``mass_scale``; the torso's mass plus
    ``torso_mass_offset`` [kg] (its inertia scaled with it) and its centre of mass moved by
    ``torso_com_offset`` [m] (body frame); the springs' stiffness times ``stiffness_scale``
    (the servo model's position actuators' kp; the motor model's spring tendons, locked ones
    included: gaitregen.actuation); the floor's and soles' sliding friction set to
    ``friction``. Then MuJoCo's derived constants are recomputed (mj_setConst). Nothing is
    touched when ``error`` is the default. Raises ModelError if the torso's mass would not be
    positive."""
    if error.nominal:
        return
    m = robot.mj_model
    if error.mass_scale != 1.0:
        m.body_mass[1:] *= error.mass_scale
        m.body_inertia[1:] *= error.mass_scale
    torso = robot.torso_body_id
    if error.torso_mass_offset != 0.0:
        mass = float(m.body_mass[torso])
        new = mass + error.torso_mass_offset
        if not new > 0.0:
            raise ModelError(f"model_error.torso_mass_offset {error.torso_mass_offset} kg leaves "
                             f"the torso ({mass:.3f} kg) without mass")
        m.body_inertia[torso] *= new / mass
        m.body_mass[torso] = new
    m.body_ipos[torso] += np.asarray(error.torso_com_offset, dtype=float)
    if error.stiffness_scale != 1.0:
        position = m.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE
        m.actuator_gainprm[position, 0] *= error.stiffness_scale    # kp
        m.actuator_biasprm[position, 1] *= error.stiffness_scale    # -kp
        m.tendon_stiffness[:] *= error.stiffness_scale              # the rotors' springs
    if error.friction != float(m.geom_friction[robot.floor_geom_id, 0]) or any(
            error.friction != float(m.geom_friction[robot.sole_geom_id[s], 0]) for s in SIDES):
        for geom in (robot.floor_geom_id, *robot.sole_geom_id.values()):
            m.geom_friction[geom, 0] = error.friction
    mujoco.mj_setConst(m, mujoco.MjData(m))


LUMPED_GROUPS = (("HipSag", "HipLat", "HipYaw"), ("KneeSag",), ("AnkLat", "AnkSag"))
"""Each leg's lumped masses (thigh, shank, foot), the joints whose bodies each holds; the last
joint's body carries it. Everything else (pelvis, waist, torso, arms) is the trunk's mass, on the
pelvis (the free flyer): 7 masses, as the paper's Fig. 1 (the grouping assumed: the figure
was not at hand)."""


def lumped_robot(robot: Robot) -> Robot:
    """``robot`` with a 7-mass Pinocchio model (``estimator.model = "lumped"``): the same tree
    and the same MuJoCo model (the same object), but each group's mass (:data:`LUMPED_GROUPS`,
    the trunk) a point mass at the group's centre of mass in the standing posture
    (:data:`STANDING_POSTURE`, arms and waist at 0), fixed to its carrier body; every other
    body massless. What the estimator, the pattern's multi-body stage and the compiled tick read
    from ``pin_model`` is then the lumped model."""
    import dataclasses

    nominal = robot.pin_model
    model = pin.Model(nominal)
    data = model.createData()
    q = pin.neutral(model)
    for side in SIDES:
        for suffix, angle in STANDING_POSTURE.items():
            q[nominal.joints[nominal.getJointId(_PREFIX[side] + suffix)].idx_q] = angle
    pin.forwardKinematics(model, data, q)
    carriers = {}
    for side in SIDES:
        for group in LUMPED_GROUPS:
            ids = [nominal.getJointId(_PREFIX[side] + j) for j in group]
            for i in ids:
                carriers[i] = ids[-1]
    root = 1   # the free flyer: the pelvis
    groups: dict[int, list[int]] = {}
    for j in range(1, model.njoints):
        groups.setdefault(carriers.get(j, root), []).append(j)
    for j in range(1, model.njoints):
        model.inertias[j] = pin.Inertia.Zero()
    for carrier, members in groups.items():
        mass = sum(nominal.inertias[j].mass for j in members)
        com = sum(nominal.inertias[j].mass * data.oMi[j].act(nominal.inertias[j].lever)
                  for j in members) / mass
        lever = data.oMi[carrier].actInv(com)
        model.inertias[carrier] = pin.Inertia(mass, lever, np.zeros((3, 3)))
    return dataclasses.replace(robot, pin_model=model)


def model_hash() -> str:
    """SHA-256 of the robot and scene MJCF files, so a trace names the model it ran on (the
    actuator variant it ran with is the scenario's ``[robot]``, in the trace's metadata)."""
    digest = hashlib.sha256()
    for path in (ROBOT_XML, SCENE_XML):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def leg_joint_names(side: str) -> tuple[str, ...]:
    """The six joints of one leg, pelvis to foot: hip pitch, roll, yaw, knee, ankle roll, pitch."""
    return tuple(_PREFIX[side] + s for s in LEG_JOINT_SUFFIXES)


def _sensor_slice(m: mujoco.MjModel, name: str) -> slice:
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if sid < 0:
        raise ModelError(f"sensor {name!r} not in the model")
    adr = m.sensor_adr[sid]
    return slice(adr, adr + m.sensor_dim[sid])


def _id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise ModelError(f"{kind.name[6:].lower()} {name!r} not in the model")
    return i


@dataclass(frozen=True)
class RobotDescription:
    """The robot's physical figures, read from its MJCF once (:meth:`from_model`): what the
    controller, the regenerator and the step-adjustment methods use of the robot's body.

    Attributes:
        mass: [kg] total mass, the sum of the robot's body masses (COMAN: 33.964 kg, the
            URDF's 31.464 kg and the assumed 2.5 kg battery, models/coman_mjcf/README.md).
        sole_toe: [m] stance ankle to the sole's front edge, along the foot (the foot collision
            box ``l_sole`` / ``r_sole``, 0.20 x 0.10 m centred 0.03 m ahead of the ankle:
            0.13 m).
        sole_heel: [m] stance ankle to the sole's back edge (the same box: 0.07 m).
        sole_half_width: [m] half the sole's width, the ankle centred across it (the same box:
            0.05 m).
        thigh: [m] hip centre to knee (the KneeSag body's origin: 0.1024 + 0.1234 = 0.2258 m,
            the URDF's joint origins).
        shank: [m] knee to ankle (the ankle joints' body origin: 0.201 m).
        hip_offset: [m] lateral offset of each hip centre from the pelvis (Waist) origin, where
            the three hip axes intersect (HipSag origin 0.023 + HipLat origin 0.0496 = 0.0726 m).
        ankle_height: [m] the ankle axis above the sole (the sole box's bottom face below the
            foot's origin: 0.07 + 0.02 = 0.09 m, the URDF's l_sole frame).
        sensors: names of the sensors the MJCF declares, in its order.
    """

    mass: float
    sole_toe: float
    sole_heel: float
    sole_half_width: float
    thigh: float
    shank: float
    hip_offset: float
    ankle_height: float
    sensors: tuple[str, ...] = ()

    @property
    def sole_length(self) -> float:
        """[m] the sole's length, heel to toe."""
        return self.sole_toe + self.sole_heel

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> RobotDescription:
        """The description of the robot in ``m`` (``coman.xml``, or a scene including it, the
        motor model's rotors left out): body masses, the sole boxes and the leg's body origins
        as compiled. Raises ModelError if the two legs or soles are not mirror images, a sole is
        not an axis-aligned box, or a leg does not hang straight at q = 0 (the IK assumes all
        three)."""
        pelvis = _id(m, mujoco.mjtObj.mjOBJ_BODY, "Waist")
        mass = float(np.sum(m.body_mass[m.body_rootid == pelvis]))
        soles, legs = [], []
        for side in SIDES:
            geom = _id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{side[0]}_sole")
            foot = _id(m, mujoco.mjtObj.mjOBJ_BODY, f"{_PREFIX[side]}Foot")
            centre, size = m.geom_pos[geom], m.geom_size[geom]
            if (m.geom_type[geom] != mujoco.mjtGeom.mjGEOM_BOX or m.geom_bodyid[geom] != foot
                    or tuple(m.geom_quat[geom]) != (1.0, 0.0, 0.0, 0.0) or centre[1] != 0.0):
                raise ModelError(f"geom {side[0]}_sole: not an axis-aligned box centred across "
                                 f"the {side} foot")
            # toe: the box's centre ahead of the ankle plus its half length; heel: the other way
            soles.append((float(centre[0] + size[0]), float(size[0] - centre[0]), float(size[1]),
                          float(size[2] - centre[2])))
            hip, knee, ankle = (
                sum(m.body_pos[_id(m, mujoco.mjtObj.mjOBJ_BODY, _PREFIX[side] + b)] for b in bodies)
                for bodies in (_HIP_BODIES, _THIGH_BODIES, _SHANK_BODIES))
            if hip[0] != 0.0 or hip[2] != 0.0 or any(v[0] != 0.0 or v[1] != 0.0
                                                    for v in (knee, ankle)):
                raise ModelError(f"the {side} leg does not hang straight below the hip at q = 0")
            legs.append((abs(float(hip[1])), float(-knee[2]), float(-ankle[2])))
        if soles[0] != soles[1] or legs[0] != legs[1]:
            raise ModelError("the left and right legs or soles are not mirror images")
        (toe, heel, half_width, ankle_height), (hip_offset, thigh, shank) = soles[0], legs[0]
        return cls(mass=mass, sole_toe=toe, sole_heel=heel, sole_half_width=half_width,
                   thigh=thigh, shank=shank, hip_offset=hip_offset, ankle_height=ankle_height,
                   sensors=tuple(m.sensor(i).name for i in range(m.nsensor)))


COMAN = RobotDescription.from_model(mujoco.MjModel.from_xml_path(str(ROBOT_XML)))
"""``coman.xml``'s :class:`RobotDescription`, read at import (the MJCF compiled once, ~5 ms). The
leg's three figures below are its, as the IK (gaitregen.ik, the compiled loop) takes them as
constants; :meth:`Robot.load` refuses a model whose leg differs."""
HIP_OFFSET_Y = COMAN.hip_offset   # [m] hip centre from the pelvis origin, laterally (0.0726)
THIGH_LENGTH = COMAN.thigh        # [m] hip centre to knee (0.2258)
SHANK_LENGTH = COMAN.shank        # [m] knee to ankle (0.201)


_SCENES: dict[tuple, mujoco.MjModel] = {}   # (path, files' mtime and size, variant) -> model


def _compiled_scene(scene: Path, actuator: str, springs: str) -> mujoco.MjModel:
    """A copy of the scene's compiled MjModel with the actuator variant (gaitregen.actuation),
    compiled once a process per version of the files in its folder (a sweep's worker runs many
    cells: the MJCF compile is ~0.06 s, the copy ~0.01 s). Each caller gets its own copy, so
    changing one changes no other run."""
    from gaitregen import actuation

    scene = scene.resolve()
    stats = ((f.name, f.stat()) for f in scene.parent.iterdir() if f.is_file())
    key = (str(scene), tuple(sorted((name, st.st_mtime_ns, st.st_size) for name, st in stats)),
           actuator, springs)
    if key not in _SCENES:
        if len(_SCENES) >= 4:   # the variants of one version of the files
            _SCENES.clear()
        # from an MJB memo on disk if any
        _SCENES[key] = setupcache.compiled_scene(
            scene, f"{actuator} {springs}".encode(), Path(actuation.__file__),
            lambda: actuation.build_spec(scene, actuator, springs).compile())
    return copy.deepcopy(_SCENES[key])


@dataclass(frozen=True)
class Robot:
    """The MuJoCo scene and the Pinocchio robot model with every index the stack needs.

    Index arrays are in actuator order (``actuator_names``): one series-elastic actuator per
    actuated joint, named as its (link-side) joint. ``actuator`` and ``springs`` are the MuJoCo
    model's variant (scenario ``[robot]``, gaitregen.actuation); the Pinocchio model is the
    link-side robot of ``coman.xml`` whatever they are. ``description`` is the robot's mass,
    sole and leg as the MJCF gives them (:class:`RobotDescription`), read once at
    :meth:`load`, before any ``[model_error]`` changes the simulated robot: the controller's
    figures.
    """

    mj_model: mujoco.MjModel
    pin_model: pin.Model
    description: RobotDescription
    actuator: str = "servo"
    springs: str = "free"

    @classmethod
    def load(cls, scene: Path = SCENE_XML, robot: Path = ROBOT_XML, config=None) -> Robot:
        """The scene and the robot model; ``config``: the scenario's ``[robot]``
        (gaitregen.scenario.RobotConfig), its defaults if None. Raises ModelError for a robot
        whose leg is not the one the IK is built for (:data:`COMAN`)."""
        if config is None:
            from gaitregen.scenario import RobotConfig

            config = RobotConfig()
        mj_model = _compiled_scene(Path(scene), config.actuator, config.springs)
        description = RobotDescription.from_model(mj_model)
        leg = (description.hip_offset, description.thigh, description.shank)
        if leg != (HIP_OFFSET_Y, THIGH_LENGTH, SHANK_LENGTH):
            raise ModelError(f"the leg of {scene} (hip offset, thigh, shank {leg} m) is not the "
                             f"IK's, coman.xml's ({HIP_OFFSET_Y}, {THIGH_LENGTH}, {SHANK_LENGTH})")
        return cls(mj_model, pin.buildModelFromMJCF(str(robot)), description, config.actuator,
                   config.springs)

    # ---- MuJoCo lookups ----------------------------------------------------------------------
    @cached_property
    def actuator_names(self) -> tuple[str, ...]:
        m = self.mj_model
        return tuple(m.actuator(i).name for i in range(m.nu))

    @cached_property
    def link_qpos_adr(self) -> np.ndarray:
        """qpos address of each actuator's (link-side) joint."""
        m = self.mj_model
        return np.array([m.jnt_qposadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
                         for j in self.actuator_names])

    @cached_property
    def link_dof_adr(self) -> np.ndarray:
        m = self.mj_model
        return np.array([m.jnt_dofadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
                         for j in self.actuator_names])

    @cached_property
    def motor_qpos_adr(self) -> np.ndarray | None:
        """qpos address of the joint each actuator drives: the rotor's of a joint with a spring
        in the motor model, else the link's; None in the servo model, whose motor position is
        its activation (``mjData.act``)."""
        m = self.mj_model
        if self.actuator == "servo":
            return None
        return np.array([m.jnt_qposadr[m.actuator_trnid[i, 0]] for i in range(m.nu)])

    @cached_property
    def spring_stiffness(self) -> np.ndarray:
        """[N m/rad] each actuator's spring between motor and link (the servo model's kp, the
        motor model's tendon); 0 for a joint with the gearbox only in the motor model."""
        m = self.mj_model
        if self.actuator == "servo":
            return np.array(m.actuator_gainprm[:, 0])
        stiffness = np.zeros(m.nu)
        for i, joint in enumerate(self.actuator_names):
            tendon = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, f"{joint}_spring")
            if tendon >= 0:
                stiffness[i] = m.tendon_stiffness[tendon]
        return stiffness

    @cached_property
    def motor_encoder_adr(self) -> np.ndarray | None:
        """sensordata addresses of the motor side's encoders, actuator order: the rotors'
        (``<joint>_motor``) in the motor model, the link's for a joint with the gearbox only;
        None in the servo model (no motor encoder: its motor position is the activation)."""
        if self.actuator == "servo":
            return None
        m = self.mj_model
        return np.array([_sensor_slice(m, f"{j}_motor").start
                         if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{j}_motor") >= 0
                         else _sensor_slice(m, f"{j}_link").start for j in self.actuator_names])

    def joint_readings(self, d: mujoco.MjData) -> tuple[np.ndarray, ...]:
        """(link position [rad], motor position [rad], spring torque [N m], motor torque [N m])
        of every joint, actuator order, all at the instant of ``d.sensordata`` (the start of the
        last physics step): the link encoders; the motor side (the rotors' encoders; in the servo
        model its activation then, ``ctrl - timeconst act_dot``, which its exact first-order
        filter makes the activation the step started from); the springs' torques on the links,
        ``K (motor - link)``, a joint with the gearbox only (the motor model's rigid joints)
        with its motor's torque; and the actuators' torques (``actuator_force``)."""
        s = d.sensordata
        link = s[self.link_encoder_adr]
        if self.motor_encoder_adr is not None:
            motor = s[self.motor_encoder_adr]
        else:
            motor = d.ctrl - self.mj_model.actuator_dynprm[:, 0] * d.act_dot
        torque = np.array(d.actuator_force)
        stiffness = self.spring_stiffness
        spring = np.where(stiffness > 0.0, stiffness * (motor - link), torque)
        return link, motor, spring, torque

    def set_joint_positions(self, d: mujoco.MjData, q: np.ndarray) -> None:
        """Put every joint, motor side and link side, at ``q`` [rad] (actuator order), springs
        relaxed, and the commands there too (``ctrl``; the servo model's activation)."""
        d.qpos[self.link_qpos_adr] = q
        if self.motor_qpos_adr is not None:
            d.qpos[self.motor_qpos_adr] = q
        d.ctrl[:] = q
        if self.mj_model.na:
            d.act[:] = q

    @cached_property
    def robot_body_count(self) -> int:
        """The robot's bodies are 1 .. this (MuJoCo ids): the motor model's rotors come after
        them (gaitregen.actuation)."""
        m = self.mj_model
        return int(np.count_nonzero(m.body_rootid[1:] == self.pelvis_body_id))

    def actuator_index(self, joint: str) -> int:
        return self.actuator_names.index(joint)

    @cached_property
    def leg_actuator_index(self) -> dict[str, np.ndarray]:
        """Actuator indices of each leg's six joints, pelvis to foot."""
        return {s: np.array([self.actuator_index(j) for j in leg_joint_names(s)]) for s in SIDES}

    @cached_property
    def link_encoder_adr(self) -> np.ndarray:
        """sensordata addresses of the link-side encoders, actuator order."""
        return np.array([_sensor_slice(self.mj_model, f"{j}_link").start for j in self.actuator_names])

    @cached_property
    def imu_quat_slice(self) -> slice:
        return _sensor_slice(self.mj_model, "imu_quat")

    @cached_property
    def imu_gyro_slice(self) -> slice:
        return _sensor_slice(self.mj_model, "imu_gyro")

    @cached_property
    def foot_wrench_slice(self) -> dict[str, slice]:
        """Contact sensor per foot: [found, force(3), torque(3), centre of pressure(3)], MuJoCo's
        world."""
        return {s: _sensor_slice(self.mj_model, f"{s[0]}_foot_wrench") for s in SIDES}

    @cached_property
    def pelvis_body_id(self) -> int:
        return _id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "Waist")

    @cached_property
    def torso_body_id(self) -> int:
        return _id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "DWYTorso")

    @cached_property
    def push_body_id(self) -> dict[str, int]:
        """MuJoCo body id of each push body ([[push]] body: "pelvis", "torso")."""
        return {body: _id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, name)
                for body, name in PUSH_BODY_NAMES.items()}

    @cached_property
    def foot_body_id(self) -> dict[str, int]:
        return {s: _id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, f"{_PREFIX[s]}Foot") for s in SIDES}

    @cached_property
    def sole_geom_id(self) -> dict[str, int]:
        return {s: _id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, f"{s[0]}_sole") for s in SIDES}

    @cached_property
    def floor_geom_id(self) -> int:
        return _id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "floor")

    @cached_property
    def imu_site_id(self) -> int:
        return _id(self.mj_model, mujoco.mjtObj.mjOBJ_SITE, "imu")

    @cached_property
    def imu_in_pelvis(self) -> np.ndarray:
        """Rotation of the IMU site frame in the pelvis frame (fixed by the MJCF)."""
        m = self.mj_model
        quat = m.site_quat[self.imu_site_id]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        return rot.reshape(3, 3)

    @cached_property
    def total_mass(self) -> float:
        return float(self.mj_model.body_subtreemass[self.pelvis_body_id])

    # ---- Pinocchio lookups -------------------------------------------------------------------
    @cached_property
    def pin_ankle_frame(self) -> dict[str, int]:
        """Pinocchio frame of each foot body (origin on the ankle axes)."""
        return {s: self.pin_model.getFrameId(f"{_PREFIX[s]}Foot") for s in SIDES}

    @cached_property
    def pin_joint_qidx(self) -> np.ndarray:
        """Pinocchio q index of each actuated joint, actuator order."""
        pm = self.pin_model
        return np.array([pm.joints[pm.getJointId(j)].idx_q for j in self.actuator_names])

    def mj_to_pin_q(self, qpos: np.ndarray) -> np.ndarray:
        """MuJoCo qpos [x y z, qw qx qy qz, joints, (the motor model's rotors)] -> Pinocchio q
        [x y z, qx qy qz qw, joints]: the link-side robot's, the rotors left out."""
        q = np.array(qpos[:self.pin_model.nq], dtype=float)
        q[3:7] = qpos[[4, 5, 6, 3]]
        return q

    # ---- configurations ----------------------------------------------------------------------
    def standing_qpos(self, posture: dict[str, float] = STANDING_POSTURE) -> np.ndarray:
        """qpos with the given leg posture (both legs), feet flat and soles touching z = 0.

        The pelvis is placed above the midpoint of the ankles.
        """
        m = self.mj_model
        d = mujoco.MjData(m)
        qpos = m.qpos0.copy()
        for side in SIDES:
            for suffix, angle in posture.items():
                qpos[self.link_qpos_adr[self.actuator_index(_PREFIX[side] + suffix)]] = angle
        if self.motor_qpos_adr is not None:   # the rotors with their links: springs relaxed
            qpos[self.motor_qpos_adr] = qpos[self.link_qpos_adr]
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        soles = [d.site(f"{s[0]}_sole").xpos for s in SIDES]
        qpos[0] -= np.mean([p[0] for p in soles])
        qpos[2] -= min(p[2] for p in soles)
        return qpos
