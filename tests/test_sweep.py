"""``gaitregen sweep``: grid parsing, cells, bad input, the results file, resume after a kill,
the Ray backend, the envelope.

The closed-loop tests use push_stepping cut to 5 s with one 0.1 s push in step 2 (one cell is
~1 s of wall time on a quiet machine), 2 forces x 2 variants.
"""

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from gaitregen import sweep
from gaitregen.cli import main
from gaitregen.sweep import SweepError, make_cells, parse_grid, parse_variant

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = str(ROOT / "experiments" / "push_stepping.toml")
SETS = ["--set", "duration=5",
        "--set", 'push=[{step=2, phase=0.3, force=60.0, duration=0.1, direction="stance"}]']
GRID = ["--grid", "push.0.force=50,150"]
VARIANTS = ["--variant", "off=controller.regeneration=false",
            "--variant", "on=controller.regeneration=true"]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


# --- grids and cells -----------------------------------------------------------------------


def test_grid_list_and_inclusive_ranges():
    assert parse_grid("push.0.force=40:60:5").texts == ("40", "45", "50", "55", "60")
    phases = parse_grid("push.0.phase=0.1:0.7:0.1").texts
    # decimal arithmetic: 0.1 * 3 is 0.3, not 0.30000000000000004; the stop is included
    assert phases == ("0.1", "0.2", "0.3", "0.4", "0.5", "0.6", "0.7")
    assert [float(p) for p in phases] == [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
    assert parse_grid("gait.step_time=1.5:2.5:0.5").texts == ("1.5", "2.0", "2.5")
    assert parse_grid("x=3:1:-1").texts == ("3", "2", "1")
    axis = parse_grid(" push.0.direction = stance, swing ,[1, 0]")
    assert axis.key == "push.0.direction"
    assert axis.texts == ("stance", "swing", "[1, 0]")
    # one colon is a string value (a plugin "module:Class"), not a range
    assert parse_grid("regeneration.method=pkg.mod:Cls").texts == ("pkg.mod:Cls",)


@pytest.mark.parametrize("text", ["push.0.force", "=1,2", "x=", "x=1,,2", "x=1:2:0", "x=3:1:1",
                                  "x=1:2:y", "x=1,1.0", "fell=1,2", "x=0:1e9:1"])
def test_grid_bad_syntax(text):
    with pytest.raises(SweepError, match=r"^--grid "):
        parse_grid(text)


def test_variant_parsing():
    v = parse_variant("paper=controller.regeneration=true,regeneration.timing=false")
    assert v.name == "paper"
    assert v.overrides == (("controller.regeneration", "true"), ("regeneration.timing", "false"))
    for bad in ["noequals", "=a=1", "x=a", "x=a=1,a=2", "bad name=a=1"]:
        with pytest.raises(SweepError, match=r"^--variant "):
            parse_variant(bad)


def test_cells_are_the_product_times_the_variants():
    axes = [parse_grid("push.0.force=40:60:10"), parse_grid("push.0.phase=0.1,0.3")]
    variants = [parse_variant("off=controller.regeneration=false"),
                parse_variant("on=controller.regeneration=true")]
    cells = make_cells(axes, variants, ["duration=5"])
    assert len(cells) == 3 * 2 * 2
    assert len({c.id for c in cells}) == len(cells)
    combos = {(c.variant, c.values[0][1], c.values[1][1]) for c in cells}
    assert combos == {(v, f, p) for v in ("off", "on") for f in ("40", "50", "60")
                      for p in ("0.1", "0.3")}
    first = cells[0]
    assert first.overrides == ("duration=5", "push.0.force=40", "push.0.phase=0.1",
                               "controller.regeneration=false")
    plain = make_cells(axes, [])
    assert len(plain) == 6 and {c.variant for c in plain} == {""}
    # the same value written differently is the same cell (resume matches it)
    assert make_cells([parse_grid("push.0.force=40")], [])[0].id == \
        make_cells([parse_grid("push.0.force=40.0")], [])[0].id
    with pytest.raises(SweepError, match="also a --grid key"):
        make_cells(axes, [parse_variant("x=push.0.force=70")])


# --- bad input: exit 2, one line, nothing written ------------------------------------------


@pytest.mark.parametrize("args, names", [
    (["--grid", "push.0.forse=50,60"], "push.0.forse"),
    (["--grid", "push.0.phase=0.5,1.5"], "push.0.phase"),        # only the second cell is bad
    (["--grid", "push.0.force=50", "--variant", "x=controller.regeneration=maybe"],
     "controller.regeneration"),
    (["--grid", "push.0.force=50", "--set", "duration=-1"], "duration"),
    (["--grid", "push.0.force=50:40:5"], "push.0.force"),
    (["--grid", "push.0.force=50", "--backend", "local", "--address", "x:1"], "--address"),
    # a well-formed plug-in name whose module does not import: found by loading it
    (["--grid", "regeneration.method=kryczka2015,no_such_package.mod:Cls"],
     "regeneration.method: cannot import"),
])
def test_bad_input_refused_before_anything_is_written(tmp_path, capsys, args, names):
    out = tmp_path / "sweep"
    code = main(["sweep", SCENARIO, *SETS, *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert names in err
    assert not out.exists()


def test_ray_missing_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)   # import ray -> ImportError
    code = main(["sweep", SCENARIO, *SETS, *GRID, "--backend", "ray", "--out",
                 str(tmp_path / "s")])
    assert code == 2
    assert "gaitregen[cluster]" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


# --- a real sweep --------------------------------------------------------------------------


def _rows(out: Path) -> list[dict]:
    return sorted(pq.read_table(out / "results.parquet").to_pylist(), key=lambda r: r["cell"])


@pytest.fixture(scope="module")
def local_sweep():
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "sweep"
        code = main(["sweep", SCENARIO, *SETS, *GRID, *VARIANTS, "--jobs", "2",
                     "--keep-runs", "--out", str(out)])
        assert code == 0
        yield out


def test_results_columns_types_and_values(local_sweep):
    table = pq.read_table(local_sweep / "results.parquet")
    schema = table.schema
    assert schema.names == ["push.0.force", "controller.regeneration", *sweep.RESULT_COLUMNS]
    from gaitregen.sweep.workers import planned_width

    types = {"push.0.force": pa.int64(), "controller.regeneration": pa.bool_(),
             "cell": pa.string(), "variant": pa.string(), "fell": pa.bool_(),
             "fall_time": pa.float64(), "fall_reason": pa.string(), "impulse": pa.float64(),
             "delta_v": pa.float64(), "steps": pa.int64(), "regenerations": pa.int64(),
             "failed_regenerations": pa.int64(), "max_com_error": pa.float64(),
             "narrowest_step": pa.float64(), "wall_time": pa.float64()}
    assert {n: schema.field(n).type for n in schema.names} == types
    rows = table.to_pylist()
    assert sorted((r["variant"], r["push.0.force"], r["controller.regeneration"]) for r in rows) \
        == [("off", 50, False), ("off", 150, False), ("on", 50, True), ("on", 150, True)]
    from gaitregen.model import Robot
    mass = Robot.load().total_mass
    for r in rows:
        assert r["impulse"] == pytest.approx(r["push.0.force"] * 0.1)
        assert r["delta_v"] == pytest.approx(r["impulse"] / mass)
        assert (r["fall_time"] is None) == (not r["fell"]) == (r["fall_reason"] is None)
        assert r["wall_time"] > 0 and r["steps"] >= 0
        # the row is the kept run's summary
        summary = json.loads((local_sweep / "runs" / r["cell"] / "summary.json").read_text())
        assert r["fell"] == summary["fell"] and r["steps"] == len(summary["steps"])
        assert r["max_com_error"] == summary["max_com_error"]
        assert r["regenerations"] == sum(str(g["status"]).startswith("ok")
                                         for g in summary["regenerations"])
        assert r["failed_regenerations"] == sum(
            not str(g["status"]).startswith("ok") for g in summary["regenerations"])
        widths = [planned_width(g) for g in summary["regenerations"]
                  if g.get("planned_footsteps_in_world")]
        assert r["narrowest_step"] == (min(widths) if widths else None)
        if r["variant"] == "off":
            assert r["regenerations"] == 0 and summary["method"] == "off"
        else:
            assert summary["method"] == "kryczka2015"


def test_results_name_the_code_that_made_them(local_sweep):
    import gaitregen
    from gaitregen import provenance
    from gaitregen.sweep.results import read_results

    _, meta = read_results(local_sweep)
    assert meta["gaitregen"] == gaitregen.__version__
    assert meta["commit"] == provenance.commit() and meta["commits"] == [meta["commit"]]
    if meta["commit"] is not None:   # a git checkout: 40 hex digits, maybe "-dirty"
        assert len(meta["commit"].removesuffix("-dirty")) == 40


def test_row_matches_a_plain_run(local_sweep, tmp_path):
    from gaitregen.experiment import run_experiment
    from gaitregen.scenario import load_scenario

    row = next(r for r in _rows(local_sweep) if r["variant"] == "on" and r["push.0.force"] == 150)
    overrides = [s for s in SETS if s != "--set"] + ["push.0.force=150",
                                                     "controller.regeneration=true"]
    summary = run_experiment(load_scenario(SCENARIO, overrides), tmp_path / "run")
    assert (row["fell"], row["fall_time"], row["steps"], row["max_com_error"]) == (
        summary["fell"], summary["fall_time"], len(summary["steps"]), summary["max_com_error"])


def test_envelope_written_and_redrawn(local_sweep, capsys):
    png, md = local_sweep / "envelope.png", local_sweep / "envelope.md"
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"
    text = md.read_text()
    rows = _rows(local_sweep)
    for variant in ("off", "on"):
        ok = [r["push.0.force"] for r in rows if r["variant"] == variant and not r["fell"]]
        assert variant in text
        assert (f"{max(ok)} N" if ok else "none survived") in text
    png.unlink()
    md.unlink()
    assert main(["sweep", "--envelope-only", "--out", str(local_sweep)]) == 0
    assert png.exists() and md.read_text() == text


def test_other_columns_on_the_same_dir_refused(local_sweep, capsys):
    before = (local_sweep / "results.parquet").read_bytes()
    code = main(["sweep", SCENARIO, *SETS, "--grid", "push.0.phase=0.3", *VARIANTS,
                 "--out", str(local_sweep)])
    err = capsys.readouterr().err
    assert code == 2 and "columns" in err and "push.0.phase" in err
    assert (local_sweep / "results.parquet").read_bytes() == before


def test_finished_sweep_resumes_with_nothing_to_run(local_sweep, capsys):
    before = _rows(local_sweep)
    assert main(["sweep", SCENARIO, *SETS, *GRID, *VARIANTS, "--out", str(local_sweep)]) == 0
    assert "4 already done, 0 run now" in capsys.readouterr().out
    assert _rows(local_sweep) == before
    # the same cells written as floats are the same cells (the column would widen to float)
    assert main(["sweep", SCENARIO, *SETS, "--grid", "push.0.force=50.0,150.0", *VARIANTS,
                 "--out", str(local_sweep)]) == 0
    assert "4 already done, 0 run now" in capsys.readouterr().out


def test_missing_scenario_file(tmp_path, capsys):
    code = main(["sweep", str(tmp_path / "nope.toml"), *GRID, "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2 and "nope.toml" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()


def test_resume_after_a_kill_runs_only_the_missing_cells(tmp_path):
    out = tmp_path / "sweep"
    command = [sys.executable, "-m", "gaitregen.cli", "sweep", SCENARIO, *SETS, *GRID,
               *VARIANTS, "--jobs", "1", "--out", str(out)]
    first = subprocess.Popen(command, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not (out / "results.parquet").exists():
        assert first.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    first.send_signal(signal.SIGKILL)   # as a killed job would be: no clean-up
    first.wait()
    kept = _rows(out)
    assert 1 <= len(kept) < 4
    second = subprocess.run(command, env=ENV, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr
    assert f"{len(kept)} already done, {4 - len(kept)} run now" in second.stdout
    rows = _rows(out)
    assert len(rows) == 4 and len({r["cell"] for r in rows}) == 4
    by_cell = {r["cell"]: r for r in rows}
    for r in kept:   # not run again: the same row, wall time included
        assert by_cell[r["cell"]] == r


def test_ray_backend_gives_the_same_rows(local_sweep, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    code = main(["sweep", SCENARIO, *SETS, *GRID, *VARIANTS, "--backend", "ray", "--jobs", "2",
                 "--out", str(out)])
    assert code == 0

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]
    ray_rows, local_rows = _rows(out), _rows(local_sweep)
    assert strip(ray_rows) == strip(local_rows)
    assert all(math.isfinite(r["wall_time"]) and r["wall_time"] > 0 for r in ray_rows)


def test_a_ray_started_here_binds_to_the_loopback_address():
    pytest.importorskip("ray")
    import ray

    from gaitregen.sweep import workers

    seen = []
    assert list(workers.run_ray([], 1, None, False,
                                lambda: seen.extend(n["NodeManagerAddress"] for n in ray.nodes())
                                )) == []
    assert seen == ["127.0.0.1"]
    assert not ray.is_initialized()
    assert os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER") is None   # restored


@pytest.mark.slow
def test_a_node_lost_mid_sweep_costs_nothing_but_time(tmp_path, capsys):
    """A head and worker nodes (ray.cluster_utils.Cluster, on the loopback address): the one
    worker node there is at first killed while it runs a cell, two others added: every cell is
    in the results once, the sweep exits 0, and none of Ray's log lines reach the console."""
    pytest.importorskip("ray")
    import threading

    import ray
    from ray.cluster_utils import Cluster

    from gaitregen.sweep.workers import loopback_ray

    with loopback_ray():   # the whole test: the driver, too, finds its raylet on 127.0.0.1
        local = {"node_ip_address": "127.0.0.1"}
        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, **local},
                          enable_token_auth=False)
        doomed = cluster.add_node(num_cpus=1, **local)
        try:
            assert {n.node_ip_address for n in cluster.list_all_nodes()} == {"127.0.0.1"}
            out = tmp_path / "sweep"
            forces = ",".join(str(f) for f in range(40, 160, 10))   # 12 cells
            result = {}

            def sweep_it():
                result["code"] = main(["sweep", SCENARIO, *SETS, "--set", "duration=15",
                                       "--grid", f"push.0.force={forces}", "--backend", "ray",
                                       "--address", cluster.address, "--out", str(out)])
            runner = threading.Thread(target=sweep_it)
            runner.start()
            deadline = time.monotonic() + 120.0
            # the doomed node (the only one with a CPU yet) is running a cell: its CPU is taken
            # (Ray leaves a resource none of which is free out of available_resources)
            while not (ray.is_initialized() and ray.available_resources().get("CPU", 0.0) == 0.0
                       and ray.cluster_resources().get("CPU", 0.0) == 1.0):
                assert time.monotonic() < deadline and runner.is_alive()
                time.sleep(0.05)
            cluster.add_node(num_cpus=1, **local)
            cluster.add_node(num_cpus=1, **local)
            cluster.remove_node(doomed, allow_graceful=False)
            runner.join(timeout=600)
            assert not runner.is_alive()
            assert result["code"] == 0
            rows = _rows(out)
            assert len(rows) == 12 and len({r["cell"] for r in rows}) == 12
            printed = capsys.readouterr()
            assert "(raylet)" not in printed.out + printed.err
        finally:
            ray.shutdown()
            cluster.shutdown()
