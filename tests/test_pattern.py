"""Initial gait pattern: footsteps, ZMP reference, swing feet, preview COM, two-stage preview."""

import dataclasses

import numpy as np
import pytest

from gaitregen.errors import GaitregenError
from gaitregen.lip import GRAVITY
from gaitregen.model import ANKLE_HEIGHT
from gaitregen.pattern import (
    SETTLE_TIME,
    SUPPORT_DOUBLE,
    SUPPORT_LEFT,
    SUPPORT_RIGHT,
    GaitParameters,
    GaitPattern,
    generate_pattern,
    plan_footsteps,
)
from gaitregen.preview import PreviewController
from gaitregen.scenario import GaitConfig

DT = 0.01  # [s] the paper's 10 ms reference period
COM_HEIGHT = 0.5  # [m] close to COMAN's (models/coman_mjcf/README.md)
PELVIS_HEIGHT = 0.45  # [m] assumed for the toy model


class PointMassModel:
    """Toy multi-body model: a trunk point mass fixed to the pelvis, a point-mass leg per ankle.

    Masses of the URDF (models/coman_mjcf/README.md): 6.4 kg per leg, the rest (18.6 kg) trunk.
    """

    def __init__(self, trunk_mass=18.6, leg_mass=6.4, trunk_in_pelvis=(0.02, 0.0, 0.1)):
        self.trunk_mass = trunk_mass  # [kg]
        self.leg_mass = leg_mass  # [kg]
        self.trunk_in_pelvis = np.array(trunk_in_pelvis)  # [m]

    def _point_masses(self, pelvis, l_ankle, r_ankle):
        return ((self.trunk_mass, pelvis + self.trunk_in_pelvis), (self.leg_mass, l_ankle),
                (self.leg_mass, r_ankle))

    def com_in_world(self, pelvis_in_world, l_ankle_in_world, r_ankle_in_world):
        masses = self._point_masses(pelvis_in_world, l_ankle_in_world, r_ankle_in_world)
        return sum(m * p for m, p in masses) / sum(m for m, _ in masses)

    def zmp_in_world(self, dt, pelvis_in_world, l_ankle_in_world, r_ankle_in_world):
        numerator, denominator = 0.0, 0.0
        for mass, position in self._point_masses(pelvis_in_world, l_ankle_in_world,
                                                 r_ankle_in_world):
            acceleration = np.gradient(np.gradient(position, dt, axis=0, edge_order=2), dt,
                                       axis=0, edge_order=2)
            vertical = mass * (acceleration[:, 2:3] + GRAVITY)
            numerator = (numerator + vertical * position[:, :2]
                         - mass * position[:, 2:3] * acceleration[:, :2])
            denominator = denominator + vertical
        return numerator / denominator


# the scenario schema's gait (its defaults, 0.145 m step width as in the paper's experiments);
# the first swing foot is the right one here (the schema's default is the left one)
GAIT = GaitConfig(velocity=0.1, step_time=1.0, step_width=0.145, first_swing_foot="right")


def walking_parameters(**changes):
    """GaitParameters of GAIT over 12 s for the toy model, with ``changes``."""
    params = GaitParameters.from_config(GAIT, duration=12.0, com_height=COM_HEIGHT,
                                        pelvis_height=PELVIS_HEIGHT, ankle_height=ANKLE_HEIGHT)
    return dataclasses.replace(params, **changes)


@pytest.fixture(scope="module")
def preview():
    return PreviewController(DT, COM_HEIGHT)


@pytest.fixture(scope="module")
def walking(preview):
    return generate_pattern(walking_parameters(), preview=preview)


def sample_index(time):
    return round(time / DT)


def steady_mask(pattern):
    """From the 3rd lift-off to the last-but-one: the steady part of the walk."""
    return ((pattern.time >= pattern.footsteps[2].start_time)
            & (pattern.time < pattern.footsteps[-2].start_time))


def test_footsteps(walking):
    params = walking.parameters
    steps = walking.footsteps
    # 12 s: 1 s standing, 0.5 s shift, n steps, 0.5 s final shift, >= 1 s settling
    assert len(steps) == 9
    assert [s.index for s in steps] == list(range(1, 10))
    assert [s.foot for s in steps] == ["right", "left"] * 4 + ["right"]
    np.testing.assert_allclose([s.start_time for s in steps], 1.5 + np.arange(9) * 1.0)
    assert all(s.duration == params.step_time for s in steps)
    assert steps[-1].touchdown_time + params.weight_shift_time + params.settle_time <= 12.0
    for step in steps:
        assert step.landing_in_world[1] == pytest.approx(
            0.0725 if step.foot == "left" else -0.0725)
    x = np.array([0.0] + [s.landing_in_world[0] for s in steps])
    advances = np.diff(x)
    assert advances[0] == pytest.approx(0.05)  # first: half a step length
    np.testing.assert_allclose(advances[1:-2], 0.1)  # L = velocity * step_time
    assert advances[-2] == pytest.approx(0.05)
    assert steps[-1].landing_in_world[0] == steps[-2].landing_in_world[0]  # side by side
    # the feet start and end side by side
    for ankle in (walking.l_ankle_in_world, walking.r_ankle_in_world):
        assert ankle[0, 0] == 0.0 and ankle[-1, 0] == pytest.approx(x[-1])
    np.testing.assert_allclose(walking.l_ankle_in_world[[0, -1], 1], 0.0725)
    np.testing.assert_allclose(walking.r_ankle_in_world[[0, -1], 1], -0.0725)


def test_first_swing_foot_and_short_patterns():
    steps = plan_footsteps(walking_parameters(first_swing_foot="left"))
    assert [s.foot for s in steps[:3]] == ["left", "right", "left"]
    assert steps[0].landing_in_world == pytest.approx((0.05, 0.0725))
    one = plan_footsteps(walking_parameters(duration=4.9))  # 1 + 0.5 + 0.9 + 0.5 + 1 = 3.9 s
    assert len(one) == 2 and one[0].landing_in_world[0] == pytest.approx(0.05)
    assert one[1].landing_in_world[0] == pytest.approx(0.05)
    assert plan_footsteps(walking_parameters(duration=3.8)) == ()
    standing = generate_pattern(walking_parameters(duration=3.0))
    assert np.all(standing.support == SUPPORT_DOUBLE)
    np.testing.assert_allclose(standing.com_in_world[:, :2], 0.0, atol=1e-12)


def test_zmp_reference_piecewise(walking):
    params = walking.parameters
    zmp = walking.zmp_reference_in_world
    steps = walking.footsteps
    # standing: midpoint of the feet
    np.testing.assert_allclose(zmp[: sample_index(params.standing_time) + 1], 0.0)
    # weight shift: linear from the midpoint to the first stance ankle (left)
    shift = slice(sample_index(1.0), sample_index(1.5) + 1)
    np.testing.assert_allclose(zmp[shift, 1], np.linspace(0.0, 0.0725, 51), atol=1e-12)
    feet = {"left": (0.0, 0.0725), "right": (0.0, -0.0725)}
    for step in steps:
        single = slice(sample_index(step.start_time), sample_index(step.touchdown_time) + 1)
        np.testing.assert_allclose(zmp[single], np.tile(feet[step.stance_foot], (91, 1)),
                                   atol=1e-12)
        old_stance = np.array(feet[step.stance_foot])
        feet[step.foot] = step.landing_in_world
        if step is not steps[-1]:
            double = slice(sample_index(step.touchdown_time),
                           sample_index(step.start_time + step.duration) + 1)
            expected = old_stance + np.linspace(0.0, 1.0, 11)[:, None] * (
                np.array(step.landing_in_world) - old_stance)
            np.testing.assert_allclose(zmp[double], expected, atol=1e-12)
        assert np.all(walking.support[single][:-1] == (
            SUPPORT_LEFT if step.stance_foot == "left" else SUPPORT_RIGHT))
        assert walking.support[single][-1] == SUPPORT_DOUBLE  # touchdown sample
    # final shift and standing: midpoint of the final feet
    final = sample_index(steps[-1].touchdown_time + params.weight_shift_time)
    np.testing.assert_allclose(zmp[final:], np.tile([steps[-1].landing_in_world[0], 0.0],
                                                    (len(zmp) - final, 1)), atol=1e-12)


def test_swing_ankle(walking):
    params = walking.parameters
    for step in walking.footsteps:
        swing = walking.l_ankle_in_world if step.foot == "left" else walking.r_ankle_in_world
        stance = walking.r_ankle_in_world if step.foot == "left" else walking.l_ankle_in_world
        lift_off, touchdown = sample_index(step.start_time), sample_index(step.touchdown_time)
        # the stance foot stays on the ground, fixed, during the whole step
        window = stance[lift_off:sample_index(step.start_time + step.duration)]
        assert np.ptp(window, axis=0) == pytest.approx(np.zeros(3), abs=1e-12)
        assert np.all(window[:, 2] == params.ankle_height)
        # lands where planned, apex at mid swing
        np.testing.assert_allclose(swing[touchdown, :2], step.landing_in_world, atol=1e-12)
        assert swing[touchdown, 2] == params.ankle_height
        middle = sample_index(step.start_time + 0.5 * step.single_support_time)
        assert swing[middle, 2] == pytest.approx(params.ankle_height + params.swing_height)
        # zero velocity at lift-off and touchdown (quintic: velocity ~ u^2 near the ends)
        velocity = np.diff(swing, axis=0) / DT
        assert np.abs(velocity[lift_off]).max() < 0.005  # [m/s]
        assert np.abs(velocity[touchdown - 1]).max() < 0.005
    for ankle in (walking.l_ankle_in_world, walking.r_ankle_in_world):
        # continuity: no sample-to-sample jump beyond 0.5 m/s * dt (the peak quintic speed,
        # 1.875 * 0.2 m / 0.9 s = 0.42 m/s, is in x at mid swing)
        assert np.abs(np.diff(ankle, axis=0)).max() < 0.5 * DT
        assert np.all(ankle[:, 2] >= params.ankle_height)


def test_preview_com_tracks_zmp_reference(walking):
    com = walking.com_in_world
    assert np.all(com[:, 2] == COM_HEIGHT)
    np.testing.assert_allclose(walking.com_velocity_in_world[:, 2], 0.0)
    acceleration = np.gradient(walking.com_velocity_in_world[:, :2], DT, axis=0)
    cart_table_zmp = com[:, :2] - COM_HEIGHT / GRAVITY * acceleration
    error = np.abs(cart_table_zmp - walking.zmp_reference_in_world)
    # single support, 0.2 s away from the double supports: < 1 mm (measured 0.2 mm)
    quiet = np.zeros(len(walking.time), dtype=bool)
    for step in walking.footsteps:
        quiet[sample_index(step.start_time + 0.2):sample_index(step.touchdown_time - 0.2)] = True
    assert error[quiet].max() < 1e-3
    # everywhere (the 0.1 s ZMP transfers are the worst): < 1 cm (measured 7.6 mm)
    assert error[5:].max() < 1e-2
    # without a multi-body model, the pattern's check ZMP is the (exact) cart-table ZMP
    assert np.abs(walking.multibody_zmp_in_world - walking.zmp_reference_in_world).max() < 1e-2
    # comes to rest at the midpoint of the final feet
    assert com[-1, 0] == pytest.approx(walking.footsteps[-1].landing_in_world[0], abs=1e-3)
    assert com[-1, 1] == pytest.approx(0.0, abs=1e-3)


def test_steady_steps_follow_lip_limit_cycle(walking):
    lip = walking.steady_lip_com_in_world
    defined = ~np.isnan(lip[:, 0])
    # steps 3 .. n-2 (here 3..7), one step time each
    assert defined.sum() == pytest.approx(5 * 100, abs=5)
    difference = np.abs(lip[defined] - walking.com_in_world[defined, :2])
    assert difference.max() < 2e-3  # [m] measured 0.5 mm: the 0.1 s double support hardly shows


def test_multibody_two_stage_preview(preview):
    params = walking_parameters(duration=16.0)
    model = PointMassModel()
    first_stage_only = generate_pattern(params, multibody=model, preview=preview,
                                        multibody_passes=0)
    corrected = generate_pattern(params, multibody=model, preview=preview)
    steady = steady_mask(corrected)

    def zmp_error(pattern):
        return (pattern.multibody_zmp_in_world - pattern.zmp_reference_in_world)[steady]

    rms_corrected = np.sqrt(np.mean(zmp_error(corrected) ** 2, axis=0))
    rms_first = np.sqrt(np.mean(zmp_error(first_stage_only) ** 2, axis=0))
    # measured: [0.6, 0.8] mm RMS and [3.4, 4.6] mm max with two passes, against
    # [9.8, 3.2] mm RMS with the first stage only
    assert np.all(rms_corrected < 2e-3)
    assert np.abs(zmp_error(corrected)).max() < 7e-3
    assert np.all(rms_first > 3.0 * rms_corrected)
    # the first stage matches the multi-body COM to the preview COM
    np.testing.assert_allclose(first_stage_only.multibody_com_in_world[:, :2],
                               first_stage_only.com_in_world[:, :2], atol=1e-6)
    np.testing.assert_allclose(corrected.pelvis_in_world[:, 2], PELVIS_HEIGHT)
    # the correction moves the pelvis by millimetres, not centimetres
    shift = corrected.pelvis_in_world - first_stage_only.pelvis_in_world
    assert 1e-3 < np.abs(shift).max() < 2e-2


@pytest.mark.parametrize("multibody", [None, PointMassModel()])
def test_stepping_in_place_keeps_x_constant(multibody, preview):
    pattern = generate_pattern(walking_parameters(velocity=0.0), multibody=multibody,
                               preview=preview)
    assert len(pattern.footsteps) > 3
    for name in ("com_in_world", "com_velocity_in_world", "zmp_reference_in_world",
                 "pelvis_in_world", "l_ankle_in_world", "r_ankle_in_world",
                 "multibody_zmp_in_world", "multibody_com_in_world"):
        x = getattr(pattern, name)[:, 0]
        assert np.ptp(x) < 1e-12, name
    assert all(s.landing_in_world[0] == 0.0 for s in pattern.footsteps)
    # but the COM sways laterally between the feet
    assert 0.03 < np.ptp(pattern.com_in_world[:, 1]) < 0.145


def test_sample_interpolates(walking):
    index = 437
    on_grid = walking.sample(walking.time[index])
    np.testing.assert_allclose(on_grid.com_in_world, walking.com_in_world[index])
    np.testing.assert_allclose(on_grid.r_ankle_in_world, walking.r_ankle_in_world[index])
    assert on_grid.support == walking.support[index]
    between = walking.sample(walking.time[index] + 0.25 * DT)
    for name in ("com_in_world", "com_velocity_in_world", "zmp_reference_in_world",
                 "pelvis_in_world", "l_ankle_in_world", "r_ankle_in_world"):
        array = getattr(walking, name)
        np.testing.assert_allclose(getattr(between, name),
                                   0.75 * array[index] + 0.25 * array[index + 1], atol=1e-12)
    # support from the earlier sample: just before touchdown it is still single support
    touchdown = walking.footsteps[0].touchdown_time
    assert walking.sample(touchdown - 0.001).support == SUPPORT_LEFT
    assert walking.sample(touchdown).support == SUPPORT_DOUBLE
    # held constant outside the grid
    np.testing.assert_allclose(walking.sample(-1.0).com_in_world, walking.com_in_world[0])
    np.testing.assert_allclose(walking.sample(99.0).com_in_world, walking.com_in_world[-1])
    assert walking.sample(99.0).support == walking.support[-1]


def test_pattern_arrays_are_copied_and_read_only(walking):
    with pytest.raises(ValueError):
        walking.com_in_world[0, 0] = 1.0
    time = walking.time.copy()
    fields = {name: getattr(walking, name) for name in (
        "com_in_world", "com_velocity_in_world", "zmp_reference_in_world", "pelvis_in_world",
        "l_ankle_in_world", "r_ankle_in_world", "support", "multibody_zmp_in_world",
        "multibody_com_in_world", "steady_lip_com_in_world")}
    copy = GaitPattern(time=time, footsteps=walking.footsteps, **fields)
    time[:] = 0.0
    assert copy.time[-1] == walking.time[-1]
    assert copy.dt == pytest.approx(DT)
    with pytest.raises(GaitregenError, match="pelvis_in_world"):
        GaitPattern(time=walking.time, footsteps=(), **{**fields, "pelvis_in_world": np.zeros(3)})


def test_bad_parameters(preview):
    with pytest.raises(GaitregenError, match="double_support_time"):
        walking_parameters(double_support_time=1.0)
    with pytest.raises(GaitregenError, match="step_width"):
        walking_parameters(step_width=-0.1)
    with pytest.raises(GaitregenError, match="first_swing_foot"):
        walking_parameters(first_swing_foot="middle")
    with pytest.raises(GaitregenError, match="preview controller"):
        generate_pattern(walking_parameters(com_height=0.6), preview=preview)


def test_sample_cache_gives_the_interpolation_in_any_order(walking):
    """sample() keeps the last grid interval: times in random order, on and off the grid, before
    and after it, give exactly the interpolation of the two neighbouring rows."""
    rng = np.random.default_rng(5)
    times = np.concatenate([rng.uniform(-0.5, walking.time[-1] + 0.5, 300),
                            walking.time[rng.integers(0, len(walking.time), 50)],
                            [walking.time[-1], walking.time[-1] - 0.001, 0.0]])
    names = ("com_in_world", "com_velocity_in_world", "zmp_reference_in_world",
             "pelvis_in_world", "l_ankle_in_world", "r_ankle_in_world")
    last = len(walking.time) - 1
    per_second = 1.0 / ((walking.time[-1] - walking.time[0]) / last)   # as GaitPattern has it
    for t in np.repeat(times, 2):   # each time twice: once loading the interval, once cached
        position = (t - walking.time[0]) * per_second
        grid = min(int(position + 1e-9), last) if position > 0.0 else 0
        index = min(grid, last - 1)
        weight = min(max(position - index, 0.0), 1.0)
        sample = walking.sample(float(t))
        assert sample.support == walking.support[grid]
        for name in names:
            array = getattr(walking, name)
            expected = array[index] + weight * (array[index + 1] - array[index])
            np.testing.assert_array_equal(getattr(sample, name), expected)   # the same floats


def test_samples_are_immutable_and_own_their_arrays(walking):
    t = walking.footsteps[1].start_time + 0.003
    first = walking.sample(t)
    with pytest.raises(AttributeError):
        first.com_in_world = np.zeros(3)
    first.com_in_world[:] = 99.0      # the caller's own array, not the pattern's or the cache's
    second = walking.sample(t)
    assert np.all(second.com_in_world != 99.0)
    np.testing.assert_array_equal(walking.sample(t + 0.001).com_in_world,
                                  walking.sample(t + 0.001).com_in_world)
    assert isinstance(second.support, int) and isinstance(second.time, float)


def test_parameters_have_no_defaults_of_their_own():
    """The scenario schema holds the gait defaults once; GaitParameters takes every one of its
    keys from a GaitConfig (a default here could silently differ from the schema's)."""
    assert all(f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
               for f in dataclasses.fields(GaitParameters))
    for gait in (GaitConfig(velocity=0.0, step_time=1.0, step_width=0.145),
                 GaitConfig(velocity=0.05, step_time=0.8, step_width=0.16,
                            double_support_time=0.2, swing_height=0.06, standing_time=0.5,
                            first_swing_foot="right")):
        params = GaitParameters.from_config(gait, duration=9.0, com_height=COM_HEIGHT,
                                            pelvis_height=PELVIS_HEIGHT, ankle_height=0.08)
        for f in dataclasses.fields(gait):
            assert getattr(params, f.name) == getattr(gait, f.name), f.name
        assert (params.duration, params.com_height, params.pelvis_height, params.ankle_height,
                params.settle_time) == (9.0, COM_HEIGHT, PELVIS_HEIGHT, 0.08, SETTLE_TIME)
