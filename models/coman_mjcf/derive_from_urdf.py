"""Derive models/coman_mjcf/coman.xml from the public COMAN URDF.

Usage (from the repository root; the URDF is iit-coman/model.urdf of corlab/cogimon-gazebo-models,
commit b4b316dc, README.md in this folder):

    python models/coman_mjcf/derive_from_urdf.py path/to/iit-coman/model.urdf

The URDF is read for numbers only (joint origins, axes, limits, link inertials); the MJCF
structure, geometry, actuation and sensors are written here. The URDF itself is not part of this
repository. See README.md in this folder for every assumption.

Derivation steps:
1. Keep the Waist as the floating base and the 23 joints of the walking robot: 3 waist, 2 x 6 leg,
   2 x 4 arm (ShSag, ShLat, ShYaw, Elbj). Drop ForearmPlate and the wrist joints (the xacro
   marks their inertias as placeholders; irrelevant for walking) and every fixed joint.
2. Lump each dropped link (and its fixed children) into the kept link it hangs from, composing
   mass, COM and inertia at q = 0 (parallel-axis theorem with the full rotation of fixed frames).
3. Add the assumed 2.5 kg battery to DWYTorso so the total is the paper's 34 kg.
4. Write bodies with the URDF joint origins (all parallel to the Waist at q = 0), primitive
   geoms (no meshes), the URDF foot sole box, sites, SEA actuators and sensors.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

KEPT_JOINTS = (
    ["WaistLat", "WaistSag", "WaistYaw"]
    + [f"{s}{j}" for s in "RL" for j in ("HipSag", "HipLat", "HipYaw", "KneeSag", "AnkLat", "AnkSag")]
    + [f"{s}{j}" for s in "RL" for j in ("ShSag", "ShLat", "ShYaw", "Elbj")]
)

# Assumed battery / backpack [kg] (the URDF's link masses sum to 31.464 kg; the paper says
# 34 kg). Modelled as a uniform box 0.15 x 0.20 x 0.08 m centred on DWYTorso's URDF COM.
BATTERY_MASS = 2.5
BATTERY_BOX = (0.15, 0.20, 0.08)


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def floats(text: str | None, n: int = 3) -> np.ndarray:
    return np.array([float(v) for v in text.split()]) if text else np.zeros(n)


@dataclass
class Inertial:
    """Mass [kg], COM [m] and inertia about the COM [kg m^2], all in one link frame."""

    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> "Inertial":
        return Inertial(self.mass, rotation @ self.com + translation,
                        rotation @ self.inertia @ rotation.T)

    def __add__(self, other: "Inertial") -> "Inertial":
        mass = self.mass + other.mass
        if mass == 0.0:
            return Inertial()
        com = (self.mass * self.com + other.mass * other.com) / mass
        inertia = np.zeros((3, 3))
        for part in (self, other):
            d = part.com - com
            inertia += part.inertia + part.mass * (d @ d * np.eye(3) - np.outer(d, d))
        return Inertial(mass, com, inertia)


def read_urdf(path: Path):
    root = ET.parse(path).getroot()
    links: dict[str, Inertial] = {}
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            links[link.get("name")] = Inertial()
            continue
        origin = inertial.find("origin")
        xyz = floats(origin.get("xyz") if origin is not None else None)
        rpy = floats(origin.get("rpy") if origin is not None else None)
        i = inertial.find("inertia").attrib
        inertia = np.array([
            [float(i["ixx"]), float(i["ixy"]), float(i["ixz"])],
            [float(i["ixy"]), float(i["iyy"]), float(i["iyz"])],
            [float(i["ixz"]), float(i["iyz"]), float(i["izz"])],
        ])
        rot = rpy_to_matrix(rpy)
        links[link.get("name")] = Inertial(float(inertial.find("mass").get("value")), xyz,
                                           rot @ inertia @ rot.T)
    joints = {}
    for joint in root.findall("joint"):
        origin = joint.find("origin")
        limit = joint.find("limit")
        joints[joint.get("name")] = dict(
            type=joint.get("type"),
            parent=joint.find("parent").get("link"),
            child=joint.find("child").get("link"),
            xyz=floats(origin.get("xyz") if origin is not None else None),
            rpy=floats(origin.get("rpy") if origin is not None else None),
            axis=floats(joint.find("axis").get("xyz")) if joint.find("axis") is not None else None,
            lower=float(limit.get("lower")) if limit is not None and limit.get("lower") else None,
            upper=float(limit.get("upper")) if limit is not None and limit.get("upper") else None,
        )
    return links, joints


def lumped_inertials(links, joints) -> dict[str, Inertial]:
    """Inertial of every kept body: its link plus all links reached through dropped joints."""
    children: dict[str, list[str]] = {}
    for name, j in joints.items():
        children.setdefault(j["parent"], []).append(name)
    kept_links = {"Waist"} | {joints[j]["child"] for j in KEPT_JOINTS}

    def collect(link: str, rotation: np.ndarray, translation: np.ndarray) -> Inertial:
        total = links.get(link, Inertial()).transformed(rotation, translation)
        for jname in children.get(link, []):
            j = joints[jname]
            if j["child"] in kept_links:
                continue
            rot = rotation @ rpy_to_matrix(j["rpy"])
            total = total + collect(j["child"], rot, rotation @ j["xyz"] + translation)
        return total

    return {link: collect(link, np.eye(3), np.zeros(3)) for link in kept_links}


def fmt(values, digits: int = 6) -> str:
    out = []
    for v in np.atleast_1d(values):
        s = f"{v:.{digits}g}"
        out.append("0" if s in ("-0", "0") else s)
    return " ".join(out)


# Primitive geometry per body [m], in the body frame (assumed: sized to the COMAN envelope of
# the URDF's meshes, no meshes). Format: (type, attributes).
def geoms_for(body: str) -> list[str]:
    side = body[0]
    s = -1.0 if side == "R" else 1.0
    g = {
        "Waist": ['<geom name="pelvis" type="box" size="0.06 0.1 0.055" pos="-0.02 0 0.04"/>'],
        "DWL": [],
        "DWS": ['<geom type="cylinder" size="0.045 0.03" zaxis="0 1 0"/>'],
        "DWYTorso": ['<geom name="torso" type="box" size="0.08 0.1 0.1" pos="-0.03 0 0.1"/>',
                     '<geom name="head" type="box" size="0.045 0.06 0.035" pos="-0.02 0 0.225"/>'],
        "HipMot": ['<geom type="cylinder" size="0.04 0.025" zaxis="0 1 0" pos="0 {:.4f} 0"/>'.format(-0.0236 * -s)],
        "ThighUpLeg": ['<geom type="capsule" size="0.045" fromto="0 0 0 0 0 -0.1024"/>'],
        "ThighLowLeg": ['<geom type="capsule" size="0.04" fromto="0 0 0 0 0 -0.1234"/>'],
        "LowLeg": ['<geom type="capsule" size="0.035" fromto="0 0 -0.02 0 0 -0.18"/>'],
        "Footmot": [],
        # URDF collision box: 0.20 x 0.10 x 0.04 centred at (0.03, 0, -0.07) from the ankle.
        "Foot": [f'<geom name="{side.lower()}_sole" class="sole" type="box" size="0.1 0.05 0.02" pos="0.03 0 -0.07"/>'],
        "Shp": ['<geom type="sphere" size="0.04"/>'],
        "Shr": [],
        "Shy": ['<geom type="capsule" size="0.035" fromto="0 0 0 0.015 0 -0.135"/>'],
        "Elb": ['<geom type="capsule" size="0.03" fromto="0 0 0 -0.015 0 -0.26"/>'],
    }
    key = body if body in g else body[1:]
    return g[key]


SITES = {
    "Waist": ['<site name="imu" pos="-0.072 -0.0068 0.044" euler="1.5707963 0 1.5707963"/>',
              '<site name="pelvis" pos="0 0 0"/>'],
    "DWYTorso": ['<site name="torso" pos="-0.014976504 0 0.15770847"/>'],
    "RFoot": ['<site name="r_sole" pos="0 0 -0.09"/>', '<site name="r_ft" pos="0 0 -0.065"/>',
              '<site name="r_toe" pos="0.13 0 -0.09"/>'],
    "LFoot": ['<site name="l_sole" pos="0 0 -0.09"/>', '<site name="l_ft" pos="0 0 -0.065"/>',
              '<site name="l_toe" pos="0.13 0 -0.09"/>'],
}


def sea_class(joint: str) -> str:
    """The groups of the Robotran COMAN actuator model (coman_robotran init_actuator_model.c)."""
    if joint[1:] in ("HipSag", "KneeSag", "AnkSag") or joint in ("WaistSag", "WaistYaw"):
        return "sea_compliant"
    if joint[1:] in ("ShSag", "ShLat", "Elbj"):
        return "sea_arm"
    return "sea_stiff"


def write_mjcf(urdf: Path, out: Path) -> None:
    links, joints = read_urdf(urdf)
    inertials = lumped_inertials(links, joints)
    bx, by, bz = BATTERY_BOX
    battery = Inertial(BATTERY_MASS, inertials["DWYTorso"].com.copy(),
                       BATTERY_MASS / 12 * np.diag([by**2 + bz**2, bx**2 + bz**2, bx**2 + by**2]))
    inertials["DWYTorso"] = inertials["DWYTorso"] + battery

    by_parent: dict[str, list[str]] = {}
    for jname in KEPT_JOINTS:
        by_parent.setdefault(joints[jname]["parent"], []).append(jname)

    # The kept joints' parents are kept links, except the arms whose parent is DWYTorso directly.
    lines: list[str] = []

    def emit_body(link: str, depth: int) -> None:
        pad = "  " * depth
        inert = inertials[link]
        i = inert.inertia
        lines.append(f'{pad}<inertial pos="{fmt(inert.com)}" mass="{inert.mass:.7g}" '
                     f'fullinertia="{fmt([i[0,0], i[1,1], i[2,2], i[0,1], i[0,2], i[1,2]])}"/>')
        for geom in geoms_for(link):
            lines.append(f"{pad}{geom}")
        for site in SITES.get(link, []):
            lines.append(f"{pad}{site}")
        for jname in by_parent.get(link, []):
            j = joints[jname]
            lines.append(f'{pad}<body name="{j["child"]}" pos="{fmt(j["xyz"], 9)}">')
            lines.append(f'{pad}  <joint name="{jname}" class="{sea_class(jname)}" axis="{fmt(j["axis"], 11)}" '
                         f'range="{j["lower"]:.5g} {j["upper"]:.5g}"/>')
            emit_body(j["child"], depth + 1)
            lines.append(f"{pad}</body>")

    emit_body("Waist", 3)
    total_mass = sum(x.mass for x in inertials.values())

    actuators = "\n".join(
        f'    <position name="{j}" joint="{j}" class="{sea_class(j)}"/>' for j in KEPT_JOINTS)
    jointpos = "\n".join(f'    <jointpos name="{j}_link" joint="{j}"/>' for j in KEPT_JOINTS)
    torques = "\n".join(f'    <actuatorfrc name="{j}_spring" actuator="{j}"/>' for j in KEPT_JOINTS)
    body_xml = "\n".join(lines)

    out.write_text(f"""<!-- COMAN humanoid (IIT), robot only. Generated by derive_from_urdf.py from the public
     description corlab/cogimon-gazebo-models iit-coman/model.urdf; see README.md for provenance,
     the derivation and every assumed number. Total mass {total_mass:.3f} kg. -->
<mujoco model="coman">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <default class="coman">
      <geom contype="2" conaffinity="1" group="1" rgba="0.75 0.75 0.78 1" density="0"/>
      <site group="4" size="0.005"/>
      <!-- Series-elastic actuation, the Robotran COMAN actuator model (coman_robotran
           init_actuator_model.c): position actuator = motor side filtered with time constant
           timeconst [s] (assumed motor position-loop bandwidth), kp = spring stiffness [N m/rad],
           kv = spring damping [N m s/rad], forcerange = torque limit [N m] (assumed: the URDF's
           efforts are marked fake). -->
      <position timeconst="0.005" inheritrange="1"/>
      <!-- Link-side viscous damping 3.0 N m s/rad: URDF <dynamics damping="3.0"> of every leg, torso
           and arm joint; gearbox and bearing losses seen at the link. -->
      <joint damping="3.0"/>
      <default class="sea_compliant">
        <!-- HipSag, KneeSag, AnkSag, WaistSag, WaistYaw: K = 395.46 N m/rad, D = 0.198 N m s/rad -->
        <joint armature="0"/>
        <position kp="395.46" kv="0.198" forcerange="-50 50"/>
      </default>
      <default class="sea_stiff">
        <!-- HipLat, HipYaw, AnkLat, WaistLat, ShYaw: K = 8400 N m/rad ("rigid"), D = 4.2 N m s/rad.
             Rigidly coupled, so the reflected rotor inertia J_m = 0.1387 kg m^2 is link armature. -->
        <joint armature="0.1387"/>
        <position kp="8400" kv="4.2" forcerange="-50 50"/>
      </default>
      <default class="sea_arm">
        <!-- ShSag, ShLat, Elbj: K = 120 N m/rad, D = 0.198 N m s/rad; 25 N m limit (assumed). -->
        <joint armature="0"/>
        <position kp="120" kv="0.198" forcerange="-25 25"/>
      </default>
      <default class="sole">
        <!-- Foot soles also collide with each other (contype bit 4) so crossing feet is seen. -->
        <geom contype="6" conaffinity="5" friction="1.0 0.005 0.0001" rgba="0.25 0.25 0.3 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="Waist" childclass="coman" pos="0 0 0.4814">
      <freejoint name="root"/>
{body_xml}
    </body>
  </worldbody>

  <actuator>
{actuators}
  </actuator>

  <sensor>
    <!-- Pelvis IMU (URDF imu_link pose on the Waist). -->
    <framequat name="imu_quat" objtype="site" objname="imu"/>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_acc" site="imu"/>
    <!-- Link-side encoders (after the spring). -->
{jointpos}
    <!-- Spring torque = actuator force [N m]. Motor-side position is mjData.act (one per actuator). -->
{torques}
    <!-- Ankle force/torque sensors (URDF l_leg_ft / r_leg_ft frames): wrench between foot and ankle. -->
    <force name="l_ankle_force" site="l_ft"/>
    <torque name="l_ankle_torque" site="l_ft"/>
    <force name="r_ankle_force" site="r_ft"/>
    <torque name="r_ankle_torque" site="r_ft"/>
  </sensor>
</mujoco>
""")
    print(f"wrote {out}: total mass {total_mass:.4f} kg")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    write_mjcf(Path(sys.argv[1]), Path(__file__).with_name("coman.xml"))
