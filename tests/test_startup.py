"""Start-up of a run: what a run imports, and the bench's first-tick probe."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from gaitregen import bench

ROOT = Path(__file__).resolve().parents[1]

# run com_feedback for 0.2 s in this process, then list the heavy modules it imported
_PROBE = """
import sys
from gaitregen.cli import main
code = main(["run", "experiments/com_feedback.toml", "--set", "duration=0.2", "--out", sys.argv[1]])
heavy = ("scipy", "scipy.linalg", "scipy.signal", "casadi", "mcap.reader",
         "gaitregen.trace.reader", "gaitregen.trace.recover", "glfw")
print(code, *[name for name in heavy if name in sys.modules])
"""


def _probe(tmp_path: Path, out: str) -> str:
    env = {**os.environ, "GAITREGEN_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("MUJOCO_GL", None)   # the run itself chooses to import MuJoCo headless
    done = subprocess.run([sys.executable, "-c", _PROBE, str(tmp_path / out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, check=True, timeout=300)
    return done.stdout.strip().splitlines()[-1]


def test_a_run_without_regeneration_imports_no_scipy_casadi_trace_reader_or_glfw(tmp_path):
    # the first run solves the preview's Riccati equation with scipy and keeps the solution
    assert _probe(tmp_path, "a").split()[0] == "0"
    assert _probe(tmp_path, "b") == "0"


def test_the_startup_bench_times_the_first_tick():
    result = bench.bench_startup(repeats=1)
    assert result["repeats"] == 1 and len(result["times_s"]) == 1
    assert 0.0 < result["median_s"] < 60.0 and 0.0 < result["cpu_median_s"] < 60.0
    assert result["floor_s"] > 0.0   # its size against median_s is timing: gaitregen bench's
    assert "startup com_feedback (command to first tick" in bench.format_table(
        {"startup": result})
