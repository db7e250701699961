"""Step detection from vertical foot forces."""

import numpy as np

from gaitregen.contacts import StepDetector

ANKLES = {"left": np.array([0.0, 0.07, 0.09]), "right": np.array([0.0, -0.07, 0.09])}


def feed(detector, schedule):
    """schedule: list of (time, left N, right N)."""
    return [r for t, fl, fr in schedule
            if (r := detector.update(t, {"left": fl, "right": fr}, ANKLES, 1.0)) is not None]


def test_alternating_steps_are_timed_between_exchanges():
    d = StepDetector(last_exchange=0.0)
    records = feed(d, [(0.1, 0, 330), (0.6, 200, 130), (1.1, 330, 0), (1.6, 150, 180)])
    assert [(r.foot, r.start, r.duration) for r in records] == [("left", 0.0, 0.6), ("right", 0.6, 1.0)]


def test_hysteresis_ignores_light_chatter():
    d = StepDetector(last_exchange=0.0)
    records = feed(d, [(0.1, 5, 330), (0.2, 20, 310), (0.3, 5, 330), (0.6, 200, 130)])
    assert len(records) == 1     # 20 N is below the touchdown threshold


def test_a_bounce_after_touchdown_is_not_a_step():
    d = StepDetector(last_exchange=0.0)
    records = feed(d, [(0.1, 0, 330), (0.6, 200, 130), (0.7, 2, 330), (0.8, 150, 180)])
    assert len(records) == 1
    assert d.bounces == 1
