"""An on-disk memo of two deterministic set-up steps every run repeats (start-up time):

* the scene's MJCF compile (~35 ms): the compiled model is saved as MJB, keyed by the content of
  every file in the scene's folder, the actuator variant and the source of the module that
  builds it (gaitregen/actuation.py), and MuJoCo's version; loading it takes ~7 ms;
* the settle (:meth:`gaitregen.simulation.ClosedLoop.settle`, 1.5 s of heavily damped physics,
  ~50 ms): the MuJoCo integration state it ends in (``mjSTATE_INTEGRATION``: time, qpos, qvel,
  act, the constraint solver's warm start, ctrl, applied forces, ... -- what MuJoCo needs to
  continue bit for bit) is saved, keyed by the whole model's bytes (so a model error or any
  changed parameter is a different key), the start state and the settle's own parameters.

Both are pure memos: a hit gives the floats a miss computes (tests/test_setupcache.py checks
it). The files live in :func:`gaitregen.cbuild.cache_directory` (``GAITREGEN_CACHE_DIR``, else
``~/.cache/gaitregen``), are written atomically, and any unreadable or mismatching file is
ignored and rewritten. ``GAITREGEN_SETUP_CACHE=0`` switches both off.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np

from gaitregen import cbuild

log = logging.getLogger("gaitregen")

STATE = mujoco.mjtState.mjSTATE_INTEGRATION
_VERSION = b"gaitregen setup cache 1"


def enabled() -> bool:
    return os.environ.get("GAITREGEN_SETUP_CACHE", "1").strip() not in ("0", "false", "off")


def _directory() -> Path:
    return cbuild.cache_directory() / "setup"


def model_bytes(m: mujoco.MjModel) -> bytes:
    """The model as MJB bytes (every array of it)."""
    buffer = np.empty(mujoco.mj_sizeModel(m), dtype=np.uint8)
    mujoco.mj_saveModel(m, None, buffer)
    return buffer.tobytes()


def compiled_scene(scene: Path, variant: bytes, builder: Path,
                   build: Callable[[], mujoco.MjModel]) -> mujoco.MjModel:
    """``build()``, the scene's model in the actuator ``variant``, from the MJB memo when its key
    matches: the files of the scene's folder, ``variant`` and the text of ``builder``, the
    module ``build`` comes from."""
    if not enabled():
        return build()
    digest = hashlib.sha256(_VERSION + mujoco.__version__.encode() + str(scene).encode())
    for file in sorted(f for f in scene.parent.iterdir() if f.is_file()):
        digest.update(file.name.encode() + b"\0" + file.read_bytes())
    digest.update(b"\0variant\0" + variant + b"\0" + builder.read_bytes())
    path = _directory() / f"scene_{digest.hexdigest()[:24]}.mjb"
    if path.exists():
        try:
            return mujoco.MjModel.from_binary_path(str(path))
        except Exception as error:  # noqa: BLE001 -- any unreadable MJB: compile, rewrite
            log.debug("setup cache: %s unreadable (%s); compiling", path, error)
    model = build()
    cbuild.write_atomically(path, lambda p: mujoco.mj_saveModel(model, str(p), None))
    return model


def settle(m: mujoco.MjModel, d: mujoco.MjData, parameters: bytes,
           run: Callable[[], None]) -> None:
    """Leave ``d`` in the integration state ``run()`` leaves it in, from the memo when its key
    matches (the derived quantities are not restored: call ``mj_forward`` after).

    ``d`` holds the start state; ``parameters``: the bytes of everything else ``run`` depends
    on (its duration, damping scale, ...). The key is the model's bytes, the start's
    integration state and ``parameters``."""
    if not enabled():
        run()
        return
    size = mujoco.mj_stateSize(m, STATE)
    start = np.empty(size)
    mujoco.mj_getState(m, d, start, STATE)
    digest = hashlib.sha256(_VERSION + mujoco.__version__.encode())
    for part in (model_bytes(m), start.tobytes(), parameters):
        digest.update(len(part).to_bytes(8, "little") + part)
    path = _directory() / f"settle_{digest.hexdigest()[:24]}.npy"
    if path.exists():
        try:
            state = np.load(path, allow_pickle=False)
            if state.shape == (size,) and state.dtype == np.float64:
                mujoco.mj_setState(m, d, state, STATE)
                return
        except (OSError, ValueError) as error:
            log.debug("setup cache: %s unreadable (%s); settling", path, error)
    run()
    state = np.empty(size)
    mujoco.mj_getState(m, d, state, STATE)
    cbuild.write_atomically(path, lambda p: np.save(p, state))
