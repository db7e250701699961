"""The results that ship as data (results/) and the README sections generated from them."""

from __future__ import annotations

import importlib.util
import json

from conftest import EXPERIMENTS

ROOT = EXPERIMENTS.parent


def _pages():
    spec = importlib.util.spec_from_file_location("results_pages",
                                                  ROOT / "benchmarks" / "results_pages.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_pages_results_are_those_of_the_data():
    pages = _pages()
    for name, (page, _) in pages.SECTIONS.items():   # every generator has its section
        text = page.read_text(encoding="utf-8")
        assert f"<!-- results:{name} -->" in text and f"<!-- /results:{name} -->" in text, (
            page, name)
    for page in pages.PAGES:
        text = page.read_text(encoding="utf-8")
        assert pages.rendered(text, page) == text, (
            f"{page.relative_to(ROOT)}: a results section is out of date; run: python "
            "benchmarks/results_pages.py")


def test_every_result_names_the_commit_that_made_it():
    from gaitregen.sweep.results import read_results

    commits = [json.loads((ROOT / "results" / name).read_text())["commit"]
               for name in ("drives.json", "unpushed.json")]
    sweeps = sorted(p.parent for p in (ROOT / "results").glob("*/results.parquet"))
    assert sweeps, "no sweep results under results/"
    for directory in sweeps:
        _, meta = read_results(directory)
        commits += meta["commits"]
    for commit in commits:   # 40 hex digits, committed code
        assert commit is not None and len(commit) == 40 and not commit.endswith("-dirty"), commit
