"""The set-up memo (gaitregen.setupcache): a hit gives exactly the floats a miss
computes, a changed model or parameter is a miss, a bad file is ignored."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from gaitregen import actuation, setupcache
from gaitregen.model import SCENE_XML


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GAITREGEN_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("GAITREGEN_SETUP_CACHE", raising=False)


def _files(tmp_path, pattern):
    return sorted((tmp_path / "cache" / "setup").glob(pattern))


def _scene(actuator="servo", springs="free"):
    """The scene in one actuator variant, through the memo (as gaitregen.model loads it)."""
    return setupcache.compiled_scene(
        SCENE_XML, f"{actuator} {springs}".encode(), Path(actuation.__file__),
        lambda: actuation.build_spec(SCENE_XML, actuator, springs).compile())


def test_the_scene_from_the_memo_is_the_compiled_scene(tmp_path):
    compiled = _scene()
    assert len(_files(tmp_path, "scene_*.mjb")) == 1
    loaded = _scene()
    assert setupcache.model_bytes(loaded) == setupcache.model_bytes(compiled)
    assert loaded is not compiled
    motor = _scene("motor", "locked")            # another variant: its own memo file
    assert len(_files(tmp_path, "scene_*.mjb")) == 2 and motor.nv > compiled.nv
    assert setupcache.model_bytes(_scene("motor", "locked")) == setupcache.model_bytes(motor)


def _settled(m, steps, calls):
    d = mujoco.MjData(m)
    d.qpos[2] += 0.02   # a drop, so the state after differs from the start
    mujoco.mj_forward(m, d)

    def run():
        calls.append(steps)
        for _ in range(steps):
            mujoco.mj_step(m, d)

    setupcache.settle(m, d, np.array([float(steps)]).tobytes(), run)
    state = np.empty(mujoco.mj_stateSize(m, setupcache.STATE))
    mujoco.mj_getState(m, d, state, setupcache.STATE)
    return state


def test_a_settle_from_the_memo_continues_bit_for_bit(tmp_path):
    m = mujoco.MjModel.from_xml_path(str(SCENE_XML))
    calls = []
    first = _settled(m, 200, calls)
    again = _settled(m, 200, calls)
    assert calls == [200]                       # the second came from the memo
    assert np.array_equal(first, again)
    longer = _settled(m, 250, calls)            # another parameter: computed
    assert calls == [200, 250] and not np.array_equal(first, longer)
    m.body_mass[1] += 1.0                       # another model: computed
    heavier = _settled(m, 200, calls)
    assert calls == [200, 250, 200] and not np.array_equal(first, heavier)
    assert len(_files(tmp_path, "settle_*.npy")) == 3


def test_a_bad_memo_file_is_recomputed_and_rewritten(tmp_path):
    m = mujoco.MjModel.from_xml_path(str(SCENE_XML))
    calls = []
    first = _settled(m, 100, calls)
    (path,) = _files(tmp_path, "settle_*.npy")
    path.write_bytes(b"not a numpy file")
    assert np.array_equal(_settled(m, 100, calls), first) and calls == [100, 100]
    assert np.array_equal(np.load(path), first)
    _scene()
    (scene,) = _files(tmp_path, "scene_*.mjb")
    scene.write_bytes(b"truncated")
    assert setupcache.model_bytes(_scene()) == \
        setupcache.model_bytes(mujoco.MjModel.from_xml_path(str(SCENE_XML)))


def test_switched_off_it_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("GAITREGEN_SETUP_CACHE", "0")
    m = mujoco.MjModel.from_xml_path(str(SCENE_XML))
    calls = []
    _settled(m, 50, calls)
    _settled(m, 50, calls)
    _scene()
    assert calls == [50, 50] and not (tmp_path / "cache" / "setup").exists()
