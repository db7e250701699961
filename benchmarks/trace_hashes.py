"""SHA-256 of the traces of the paper's three experiments, each with its controller on and off.

Pure code moves must leave these byte-identical. Run before and after a change and
compare:

    python benchmarks/trace_hashes.py > before.txt
    ... change ...
    python benchmarks/trace_hashes.py | diff before.txt -

``--messages`` hashes the messages only (topic, log time, bytes), not the metadata: the
scenario text as run and its file's path are in the metadata, so a new scenario key, or a
checkout at another path, changes the file but not the messages. ``--topics`` prints one
message hash per topic (a change that should move one topic shows which ones it moved).
``--set KEY=VALUE`` (repeatable) adds a scenario override to every run.

Runs from any working directory; about 10 s on the compiled loop.
"""

from __future__ import annotations

import hashlib
import sys
import tempfile
from pathlib import Path

from gaitregen.experiment import run_experiment
from gaitregen.scenario import load_scenario

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"
RUNS = [
    ("com_feedback", []),
    ("com_feedback", ["controller.feedback=false"]),
    ("push_stepping", []),
    ("push_stepping", ["controller.regeneration=false"]),
    ("push_walking", []),
    ("push_walking", ["controller.regeneration=false"]),
]


def _message_digests(path: Path) -> dict[str, str]:
    """SHA-256 of the messages of each topic, and of all of them ("*"), in file order."""
    from mcap.reader import make_reader

    digests = {"*": hashlib.sha256()}
    with open(path, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            record = (channel.topic.encode() + message.log_time.to_bytes(8, "little")
                      + len(message.data).to_bytes(8, "little") + message.data)
            digests["*"].update(record)
            digests.setdefault(channel.topic, hashlib.sha256()).update(record)
    return {topic: digest.hexdigest() for topic, digest in digests.items()}


def main() -> int:
    args = sys.argv[1:]
    per_topic = "--topics" in args
    messages_only = per_topic or "--messages" in args
    extra = [args[i + 1] for i, a in enumerate(args) if a == "--set"]
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, overrides) in enumerate(RUNS):
            out = Path(tmp) / str(k)
            overrides = [*overrides, *extra]
            summary = run_experiment(load_scenario(EXPERIMENTS / f"{name}.toml", overrides), out)
            trace = out / "trace.mcap"
            label = " ".join([name, *overrides])
            if per_topic:
                for topic, digest in sorted(_message_digests(trace).items()):
                    print(f"{digest}  {topic:15}  {label}", flush=True)
                continue
            digest = (_message_digests(trace)["*"] if messages_only
                      else hashlib.sha256(trace.read_bytes()).hexdigest())
            print(f"{digest}  fell={summary['fell']!s:5}  {label}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
