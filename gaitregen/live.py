"""``gaitregen run --viewer``: the closed loop in real time in MuJoCo's passive viewer.

A push given with the mouse (double-click a body, Ctrl + right-drag; MuJoCo's perturbation)
is written by ``viewer.sync()`` into ``mjData.xfrc_applied`` like the scripted pushes, so it
reaches the robot and the controller as any other disturbance does. :class:`LiveViewer` is the
run's ``state_hook``: every reference period (10 ms) it syncs the viewer, paces the run to
simulated time, and reports each mouse push's start and end so that it is recorded on ``/push``
and in the summary (``"source": "viewer"``). Closing the window stops the run like Ctrl-C (the
trace is finished).
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

PUSH_THRESHOLD = 1.0  # [N] a body force from the viewer above this counts as a push (assumed)


class LiveViewer:
    """state_hook(tick_state, loop) for run_experiment; ``launch`` opens the viewer (injectable
    for tests: it takes (model, data) and returns an object with ``sync()``, ``is_running()``
    and ``close()``)."""

    def __init__(self, realtime: float = 1.0, launch=None, clock=time.perf_counter,
                 sleep=time.sleep):
        self.realtime = realtime
        self._launch = launch
        self._clock, self._sleep = clock, sleep
        self.viewer = None
        self._wall_start = 0.0
        self._sim_start = 0.0
        self._pushing: dict[int, np.ndarray] = {}   # body id -> force at the push start

    def __call__(self, state, loop):
        m, d = loop.m, loop.d
        if self.viewer is None:
            launch = self._launch
            if launch is None:
                import mujoco.viewer

                launch = mujoco.viewer.launch_passive
            self.viewer = launch(m, d)
            self._wall_start, self._sim_start = self._clock(), d.time
        if not self.viewer.is_running():
            raise KeyboardInterrupt   # the window was closed
        before = d.xfrc_applied[:, :3].copy()
        self.viewer.sync()
        events = self._mouse_pushes(m, d, before)
        ahead = (d.time - self._sim_start) / self.realtime - (self._clock() - self._wall_start)
        if ahead > 0.0:
            self._sleep(ahead)
        return events

    def _mouse_pushes(self, m, d, before):
        """Start/end events of the forces sync() changed (scripted pushes are not touched)."""
        events = []
        changed = np.nonzero(np.any(d.xfrc_applied[:, :3] != before, axis=1))[0]
        for body in changed.tolist():
            force = d.xfrc_applied[body, :3].copy()
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, body) or str(body)
            strong = float(np.linalg.norm(force)) > PUSH_THRESHOLD
            if strong and body not in self._pushing:
                self._pushing[body] = force
                events.append(("start", force.tolist(), name))
            elif not strong and body in self._pushing:
                del self._pushing[body]
                events.append(("end", [0.0, 0.0, 0.0], name))
        return events

    def close(self):
        if self.viewer is not None:
            self.viewer.close()
