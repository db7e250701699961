"""Scripted pushes: an external force on the pelvis or torso COM for a given time.

A push is scheduled by simulated time, or by step and phase (start = planned start of that step +
phase x its planned duration). Its direction is resolved when it starts: "stance" points
laterally from the COM toward the foot that supports the robot then, "swing" the other way,
"forward"/"backward" along +-x, or a given [x, y] in the world frame.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from gaitregen.model import SIDES

_BODY = {"pelvis": "Waist", "torso": "DWYTorso"}


@dataclass
class ActivePush:
    index: int
    start: float                # [s]
    duration: float             # [s]
    force_magnitude: float      # [N]
    direction: object           # scenario direction
    body: str                   # "pelvis" | "torso"
    step: int | None
    phase: float | None = None  # [-] fraction of the step's planned duration (step pushes)
    force_in_world: np.ndarray | None = None   # [N] (3,), resolved at start
    started: bool = False
    ended: bool = False

    def as_dict(self) -> dict:
        f = self.force_in_world if self.force_in_world is not None else np.zeros(3)
        return {"start": round(self.start, 6), "duration": self.duration,
                "force": [round(float(v), 6) for v in f],
                "impulse": round(self.force_magnitude * self.duration, 6),
                "step": self.step, "body": self.body}


def schedule_pushes(pushes, footsteps) -> list[ActivePush]:
    """Push start times from the scenario's [[push]] entries and the pattern's footsteps."""
    out = []
    for i, p in enumerate(pushes):
        if p.time is not None:
            start, step = p.time, None
        elif p.step <= len(footsteps):
            footstep = footsteps[p.step - 1]
            start, step = footstep.start_time + p.phase * footstep.duration, p.step
        else:   # the plan has fewer steps (the scenario check is an estimate): never happens
            logging.getLogger("gaitregen").warning(
                "push %d: step %d is not in the plan (%d steps): it is not applied",
                i, p.step, len(footsteps))
            start, step = math.inf, p.step
        out.append(ActivePush(i, float(start), p.duration, p.force, p.direction, p.body, step,
                              p.phase))
    return out


def resolve_direction(direction, stance_foot: str, com_in_world: np.ndarray,
                      ankles_in_world: dict[str, np.ndarray]) -> np.ndarray:
    """Unit horizontal direction (3,) in the world for a scenario direction."""
    if isinstance(direction, str):
        if direction in ("stance", "swing"):
            foot = stance_foot if direction == "stance" else SIDES[1 - SIDES.index(stance_foot)]
            lateral = ankles_in_world[foot][1] - com_in_world[1]
            return np.array([0.0, 1.0 if lateral >= 0.0 else -1.0, 0.0])
        return np.array([1.0 if direction == "forward" else -1.0, 0.0, 0.0])
    v = np.array([direction[0], direction[1], 0.0], dtype=float)
    return v / np.linalg.norm(v)


def body_name(body: str) -> str:
    return _BODY[body]
