"""What made a result: the package version and the git commit of the checkout it ran from.

Results that ship as data (``gaitregen sweep``'s ``results.parquet``, the files under
``results/``) carry these, so a table can always be traced to the code that measured it.
"""

from __future__ import annotations

import json
import subprocess
from functools import cache
from pathlib import Path

import gaitregen

ROOT = Path(__file__).resolve().parent.parent


@cache
def commit() -> str | None:
    """The checkout's commit (40 hex digits), with ``-dirty`` when tracked files differ from
    it, or None outside a git checkout (an installed package)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ROOT, capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}-dirty" if dirty else head


def stamp() -> dict:
    """{"gaitregen": version, "commit": commit() or None}."""
    return {"gaitregen": gaitregen.__version__, "commit": commit()}


def write_result(path: Path, what: str, made_by: str, runs: list[dict]) -> None:
    """A result file of ``results/``: ``{"what", "made_by", "gaitregen", "commit", "runs"}``,
    written as indented JSON (its directory made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"what": what, "made_by": made_by, **stamp(), "runs": runs},
                               indent=1) + "\n")
