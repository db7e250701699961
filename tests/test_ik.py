"""Closed-form leg IK: forward-kinematics round trip through Pinocchio."""

import numpy as np
import pinocchio as pin
import pytest

from gaitregen.ik import leg_ik, legs_ik
from gaitregen.model import SIDES, Robot, leg_joint_names

# Joint ranges sampled [rad]: hip pitch, roll, yaw, knee, ankle roll, pitch (within the URDF limits).
RANGES = [(-1.2, 0.3), (-0.3, 0.3), (-0.5, 0.5), (0.1, 1.8), (-0.4, 0.4), (-0.8, 0.8)]


@pytest.fixture(scope="module")
def robot():
    return Robot.load()


def test_fk_round_trip(robot):
    pm = robot.pin_model
    pd = pm.createData()
    rng = np.random.default_rng(1)
    qidx = {s: [pm.joints[pm.getJointId(j)].idx_q for j in leg_joint_names(s)] for s in SIDES}
    for _ in range(300):
        q = pin.neutral(pm)
        q[:3] = rng.normal(size=3) * 0.1
        q[3:7] = pin.Quaternion(pin.SE3.Random().rotation).coeffs()
        for s in SIDES:
            q[qidx[s]] = [rng.uniform(lo, hi) for lo, hi in RANGES]
        pin.forwardKinematics(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        pelvis = pd.oMi[1]
        ankles = [pd.oMf[robot.pin_ankle_frame[s]] for s in SIDES]
        for s, ankle in zip(SIDES, ankles):
            angles, ok = leg_ik(s, pelvis.translation, pelvis.rotation, ankle.translation, ankle.rotation)
            assert ok
            np.testing.assert_allclose(angles, q[qidx[s]], atol=1e-9)
        both, ok = legs_ik(pelvis.translation, pelvis.rotation, np.stack([a.translation for a in ankles]),
                           np.stack([a.rotation for a in ankles]))
        assert ok.all()
        np.testing.assert_allclose(both, np.stack([q[qidx[s]] for s in SIDES]), atol=1e-9)


def test_out_of_reach_is_flagged_not_raised():
    angles, ok = leg_ik("left", np.zeros(3), np.eye(3), np.array([0.0, 0.0726, -0.6]), np.eye(3))
    assert not ok
    assert np.isfinite(angles).all()
    assert angles[3] == pytest.approx(0.0)   # knee clamped straight
