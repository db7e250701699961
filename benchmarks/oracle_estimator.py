"""A diagnostic "estimator" that reads the simulator's true COM: not an estimator a robot could
run, but the bound every real one is measured against. ``benchmarks/estimators.py`` runs it with
the sensor noise on, to tell the falls the estimate causes from those it does not.

    estimator.method = "oracle_estimator:Oracle"   (benchmarks/ on PYTHONPATH)

It returns, each tick, MuJoCo's whole-body COM and its velocity, the COM moved into the
estimator's frame (the pattern's world) as the paper's estimator places it: minus the true
ankles, plus their references, each weighted by the feet's shares of the load. The rest of the
loop (the swing-foot placement, the ZMP feedback) still reads the noisy sensors. A plug-in, so
it runs on the Python loop; it reaches the simulation through the loop that builds it, which
this module hooks (gaitregen.simulation.ClosedLoop): importing it changes nothing else.
"""

from __future__ import annotations

import mujoco

from gaitregen import simulation
from gaitregen.estimator import Estimator

_build = simulation.ClosedLoop.__init__


def _hooked(self, *args, **kwargs):
    _build(self, *args, **kwargs)
    if isinstance(self.estimator, Oracle):
        self.estimator.loop = self


simulation.ClosedLoop.__init__ = _hooked


class Oracle(Estimator):
    """The true COM state (module docstring)."""

    name = "oracle"
    loop = None   # the ClosedLoop this estimator runs in (set when the loop is built)

    def measure(self, imu_quat_wxyz, link_positions, f_left, f_right, reference_left,
                reference_right):
        self._references = (reference_left, reference_right)
        return super().measure(imu_quat_wxyz, link_positions, f_left, f_right, reference_left,
                               reference_right)

    def filter(self, position, zmp):
        loop = self.loop
        d, robot = loop.d, loop.robot
        mujoco.mj_subtreeVel(loop.m, d)
        com = d.subtree_com[robot.pelvis_body_id].tolist()
        velocity = d.subtree_linvel[robot.pelvis_body_id].tolist()
        true = [com[0], com[1], position[2]]
        for share, side, reference in zip(self.weights, ("left", "right"), self._references):
            ankle = d.xpos[robot.foot_body_id[side]]
            true[0] += share * (reference[0] - ankle[0])
            true[1] += share * (reference[1] - ankle[1])
        return tuple(true), tuple(velocity)

