"""Foot contact: touchdown detection from measured ground reaction forces, and fall detection.

Touchdown and lift-off use two thresholds (hysteresis) on each foot's vertical ground reaction, so
contact-solver chatter at light load does not count as steps. A foot exchange is the touchdown of a
foot that had lifted off while the other foot carried the robot; a foot that lifts and lands again
with no exchange in between (a bounce after touchdown) is not a step, and neither is a touchdown
less than ``MIN_AIR_TIME`` after the lift-off (the sole rocking off its heel or toe). The measured step duration is
the time between foot exchanges.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from gaitregen.model import SIDES, Robot

# Hysteresis thresholds on vertical force [N] (assumed: 10 % and 3 % of COMAN's 333 N weight, well
# above solver noise on an unloaded foot, well below single-support load).
TOUCHDOWN_FORCE = 33.0
LIFTOFF_FORCE = 10.0
# A foot must have been off the floor this long for its next touchdown to count [s] (assumed: a
# swing lasts ~0.9 s; a sole rocking off heel or toe at lift-off unloads it for a few ms only).
MIN_AIR_TIME = 0.05


@dataclass
class StepRecord:
    """One measured step, as in summary.json ``steps`` (README.md, "summary.json")."""

    index: int                       # 1-based count of foot exchanges
    foot: str                        # the foot that touched down
    start: float                     # [s] previous foot exchange (first step: its lift-off)
    duration: float                  # [s] measured time between foot exchanges
    planned_duration: float | None   # [s] what the pattern planned for this step
    position: list[float]            # [m] ankle x, y at touchdown, MuJoCo's world (truth)

    def as_dict(self) -> dict:
        return {"index": self.index, "foot": self.foot, "start": round(self.start, 6),
                "duration": round(self.duration, 6),
                "planned_duration": None if self.planned_duration is None else round(self.planned_duration, 6),
                "position": [round(v, 6) for v in self.position]}


@dataclass
class StepDetector:
    """Feeds on (time, vertical force per foot) every tick; returns a StepRecord at each exchange."""

    in_contact: dict[str, bool] = field(default_factory=lambda: {s: True for s in SIDES})
    liftoff_time: dict[str, float | None] = field(default_factory=lambda: {s: None for s in SIDES})
    last_exchange: float | None = None
    last_foot: str | None = None
    count: int = 0
    bounces: int = 0
    chatter: int = 0

    def update(self, time: float, vertical_force: dict[str, float],
               ankle_in_sim: dict[str, np.ndarray],
               planned_duration: float | None = None) -> StepRecord | None:
        """vertical_force [N] and ankle_in_sim (the true ankles, MuJoCo's world [m]) by side."""
        record = None
        for side in SIDES:
            force = vertical_force[side]
            if self.in_contact[side] and force < LIFTOFF_FORCE:
                self.in_contact[side] = False
                self.liftoff_time[side] = time
            elif not self.in_contact[side] and force > TOUCHDOWN_FORCE:
                self.in_contact[side] = True
                lifted = self.liftoff_time[side]
                if lifted is not None and time - lifted < MIN_AIR_TIME:
                    self.chatter += 1        # lift-off chatter, not a step
                    continue
                if side == self.last_foot:
                    self.bounces += 1
                    continue
                start = self.last_exchange if self.last_exchange is not None else self.liftoff_time[side]
                self.count += 1
                record = StepRecord(self.count, side, start, time - start, planned_duration,
                                    [float(ankle_in_sim[side][0]), float(ankle_in_sim[side][1])])
                self.last_exchange = time
                self.last_foot = side
        return record


class FallDetector:
    """The robot has fallen when the pelvis is too low, the torso tilts too far, or anything but a
    sole touches the floor."""

    def __init__(self, robot: Robot, pelvis_min_height: float, max_tilt_deg: float):
        """pelvis_min_height [m] above the floor; max_tilt_deg [deg] torso z axis from vertical."""
        self.robot = robot
        self.pelvis_min_height = pelvis_min_height
        self.min_cos_tilt = float(np.cos(np.deg2rad(max_tilt_deg)))
        self.max_tilt_deg = max_tilt_deg
        m = robot.mj_model
        self._allowed = {robot.sole_geom_id[s] for s in SIDES}
        self._floor = robot.floor_geom_id
        self._geom_names = [m.geom(i).name or f"geom {i} of body {m.body(m.geom_bodyid[i]).name}"
                            for i in range(m.ngeom)]

    def check(self, d: mujoco.MjData) -> str | None:
        """Reason string if fallen, else None."""
        r = self.robot
        if d.xpos[r.pelvis_body_id, 2] < self.pelvis_min_height:
            return f"pelvis below {self.pelvis_min_height:g} m"
        if d.xmat[r.torso_body_id, 8] < self.min_cos_tilt:
            return f"torso tilt above {self.max_tilt_deg:g} deg"
        floor = self._floor
        if d.ncon:
            # the (ncon, 2) geom pairs at once: one array read, not one struct wrapper per contact
            for g1, g2 in d.contact.geom.tolist():
                if g1 == floor or g2 == floor:
                    other = g2 if g1 == floor else g1
                    if other not in self._allowed:
                        return f"non-foot contact with floor ({self._geom_names[other]})"
        return None
