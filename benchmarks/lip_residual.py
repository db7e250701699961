"""The acceleration the LIP leaves out on the simulated COMAN: the figure behind
``estimator.kalman_model_noise`` (the Kalman estimator's white acceleration noise).

Runs ``push_stepping`` and ``push_walking`` without sensor noise on the Python loop, tick by
tick, and takes the true COM ``c`` (MuJoCo's ``subtree_com``) and the centre of pressure ``p``
(the foot sensors' ZMP, MuJoCo's world). The residual ``c'' - w^2 (c - p)``, ``w = sqrt(g / z_c)``
with the pattern's LIP height, is what the multi-body (its angular momentum, the swing leg) and
the pushes add to the LIP. ``c''`` is the second difference of ``c`` smoothed over a window
(20, 50 and 100 ms, so the contact impacts do not dominate); for each window: the residual's
rms per axis, its correlation time (where its autocorrelation falls below 1/e) and the white
noise of the same low-frequency power, ``2 sigma^2 tau``. Writes ``results/lip_residual.json``.

    python benchmarks/lip_residual.py [--out results/lip_residual.json]

Two runs of 20 s simulated on the Python loop: ~2 min.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WINDOWS = (0.02, 0.05, 0.1)   # [s] smoothing of the second difference
GRAVITY = 9.81                # [m/s^2] as gaitregen.estimator


def _samples(name: str):
    """Per tick: time [s], true COM (x, y) [m], ZMP (x, y) [m] in MuJoCo's world (NaN: none)."""
    import numpy as np

    from gaitregen import simulation
    from gaitregen.experiment import run_experiment
    from gaitregen.scenario import load_scenario

    rows, original = [], simulation.ClosedLoop.tick

    def tick(loop):
        com = loop.d.subtree_com[loop.robot.pelvis_body_id][:2].tolist()
        state = original(loop)
        zmp = state.zmp_in_sim.tolist() if state.zmp_in_sim is not None else [np.nan, np.nan]
        rows.append([state.time, *com, *zmp])
        return state

    simulation.ClosedLoop.tick = tick
    try:
        scenario = load_scenario(ROOT / "experiments" / f"{name}.toml")
        with tempfile.TemporaryDirectory() as out:
            summary = run_experiment(scenario, Path(out) / "run")
    finally:
        simulation.ClosedLoop.tick = original
    from gaitregen.experiment import build_pattern
    from gaitregen.model import Robot

    height = build_pattern(Robot.load(config=scenario.robot), scenario).parameters.com_height
    return np.array(rows), height, summary["fell"]


def _statistics(rows, height: float, window: float, dt: float) -> dict:
    import numpy as np

    t, com, zmp = rows[:, 0], rows[:, 1:3], rows[:, 3:5]
    k = max(1, round(window / dt))
    kernel = np.ones(k) / k
    smooth = np.stack([np.convolve(np.nan_to_num(x), kernel, "same") for x in com.T], 1)
    zmp_smooth = np.stack([np.convolve(np.nan_to_num(x), kernel, "same") for x in zmp.T], 1)
    acceleration = np.gradient(np.gradient(smooth, dt, axis=0), dt, axis=0)
    residual = acceleration - GRAVITY / height * (smooth - zmp_smooth)
    keep = (t > 1.5) & (t < t[-1] - 1.0) & np.isfinite(zmp).all(axis=1)
    out = {}
    for axis, column in (("x", 0), ("y", 1)):
        r = residual[keep, column] - residual[keep, column].mean()
        sigma = float(np.sqrt(np.mean(r * r)))
        correlation = np.correlate(r, r, "full")[len(r) - 1:]
        tau = float(np.argmax(correlation / correlation[0] < np.exp(-1.0)) * dt)
        out[axis] = {"rms": round(sigma, 4), "correlation_time": round(tau, 4),
                     "white_equivalent": round(2.0 * sigma * sigma * tau, 5)}
    return out


def main() -> int:
    os.environ["GAITREGEN_BACKEND"] = "python"   # every tick seen
    from gaitregen import provenance

    args = sys.argv[1:]
    out = (Path(args[args.index("--out") + 1]) if "--out" in args
           else ROOT / "results" / "lip_residual.json")
    runs = []
    for name in ("push_stepping", "push_walking"):
        rows, height, fell = _samples(name)
        dt = float(rows[1, 0] - rows[0, 0])
        for window in WINDOWS:
            stats = _statistics(rows, height, window, dt)
            runs.append({"experiment": name, "fell": fell, "com_height": round(height, 4),
                         "window": window, **stats})
            print(f"{name:13} window {window * 1e3:3.0f} ms  "
                  + "  ".join(f"{a}: rms {s['rms']:.3f} m/s^2, tau {s['correlation_time']:.3f} s,"
                              f" 2 s^2 tau {s['white_equivalent']:.4f} m^2/s^3"
                              for a, s in ((a, stats[a]) for a in ("x", "y"))))
    provenance.write_result(out, "the LIP's acceleration residual on the simulated robot, "
                            "sensor noise off", "benchmarks/lip_residual.py", runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
