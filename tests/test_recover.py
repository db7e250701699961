"""Crash safety: `gaitregen recover` on cut and corrupt traces, what a kill leaves on disk, and
real SIGINT / SIGKILL of a running `gaitregen run`."""

import json
import math
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from gaitregen.cli import main
from gaitregen.trace.recover import RecoveryError, default_output, recover_trace
from gaitregen.trace import (
    MAX_CHUNK_INTERVAL,
    TF_TOPIC,
    TraceError,
    TraceWriter,
    read_metadata,
    read_trace,
)

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "experiments" / "com_feedback.toml"
METADATA = {"scenario": {"toml": 'name = "demo"\n'}, "gaitregen": {"version": "0.1.0"}}
BODIES = ["Waist", "LFoot", "RFoot"]
RUN_BUDGET = 0.1  # [s] of simulated time a killed run may lose


def write_frame(trace, i):
    """One 100 Hz frame, like experiment._write_state: state topics and body poses."""
    t = i * 0.01
    trace.write("/com/true", t, {"position": [0.001 * i, 0.0, 0.5], "velocity": [0.1, 0.0, 0.0]})
    trace.write("/joints", t, {"link_position": [0.01 * i] * 12, "motor_position": [0.0] * 12,
                               "spring_torque": [1.0] * 12, "motor_torque": [1.0] * 12})
    trace.write_body_poses(t, BODIES, np.full((3, 3), 0.001 * i), np.tile([1.0, 0, 0, 0], (3, 1)))


def write_sample(path, frames=300):
    with TraceWriter(path, METADATA) as trace:
        for i in range(frames):
            write_frame(trace, i)
            if i % 50 == 25:
                trace.write("/step", i * 0.01, {"index": i // 50, "foot": "left", "start": 0.0,
                                                "duration": 0.5, "planned_duration": 0.5,
                                                "position": [0.0, 0.07]})


def raw_messages(path):
    """(topic, log time [ns], sequence, data) of every message, in file order."""
    with open(path, "rb") as stream:
        return [(c.topic, m.log_time, m.sequence, m.data)
                for _, c, m in make_reader(stream).iter_messages(log_time_order=False)]


@dataclass
class ChunkLayout:
    start: int  # [bytes] offset of the chunk record
    end: int  # [bytes] offset just after it
    messages: int  # in this and every earlier chunk


def chunk_layout(path):
    """Where the chunks of a finished file are, from its chunk index and mcap's own parser."""
    with open(path, "rb") as stream:
        indexes = make_reader(stream).get_summary().chunk_indexes
        layout, messages = [], 0
        for index in indexes:
            stream.seek(index.chunk_start_offset + 9)  # past opcode and record length
            chunk = Chunk.read(ReadDataStream(stream))
            messages += sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            layout.append(ChunkLayout(index.chunk_start_offset,
                                      index.chunk_start_offset + index.chunk_length, messages))
    return layout


@pytest.fixture
def sample(tmp_path):
    path = tmp_path / "full.mcap"
    write_sample(path)
    return path


def cut(source, size, path):
    path.write_bytes(source.read_bytes()[:size])
    return path


@pytest.mark.parametrize("where, chunks, dropped", [
    # (cut the file at, complete chunks left, bytes of the torn tail)
    (lambda c: c[3].end - 1, 3, lambda c, size: size - c[3].start),  # inside chunk 4
    (lambda c: c[3].end, 4, lambda c, size: 0),  # just after it
    (lambda c: c[3].end + 5, 4, lambda c, size: 5),  # inside its message index
    (lambda c: (c[7].start + c[7].end) // 2, 7, lambda c, size: size - c[7].start),
    (lambda c: 20, 0, lambda c, size: 20 - 8),  # inside the header
], ids=["in chunk", "after chunk", "in message index", "in chunk 8", "in header"])
def test_every_complete_chunk_is_recovered_and_nothing_else(sample, tmp_path, where, chunks,
                                                            dropped):
    layout = chunk_layout(sample)
    assert len(layout) > 10
    size = where(layout)
    cut_file = cut(sample, size, tmp_path / "cut.mcap")
    with pytest.raises(TraceError):
        read_trace(cut_file)  # what a killed run leaves: MCAP readers refuse it
    recovery = recover_trace(cut_file)
    kept = layout[chunks - 1].messages if chunks else 0
    everything = raw_messages(sample)
    assert raw_messages(recovery.output) == everything[:kept]
    assert (recovery.chunks, recovery.messages) == (chunks, kept)
    assert recovery.end_time == (everything[kept - 1][1] / 1e9 if kept else None)
    assert not recovery.finished and recovery.dropped_bytes == dropped(layout, size)
    if chunks:
        assert read_metadata(recovery.output) == METADATA
        assert set(read_trace(recovery.output)) == set(read_trace(sample))  # every channel


def test_a_finished_trace_is_copied_whole(sample):
    recovery = recover_trace(sample)
    assert recovery.output == sample.with_name("full.recovered.mcap")
    assert recovery.finished and recovery.dropped_bytes == 0
    assert raw_messages(recovery.output) == raw_messages(sample)
    assert read_trace(recovery.output) == read_trace(sample)
    with open(sample, "rb") as a, open(recovery.output, "rb") as b:
        header_a, header_b = make_reader(a).get_header(), make_reader(b).get_header()
    assert (header_b.profile, header_b.library) == (header_a.profile, header_a.library)


def test_a_corrupt_chunk_ends_the_recovery(sample, tmp_path):
    layout = chunk_layout(sample)
    data = bytearray(sample.read_bytes())
    data[layout[4].end - 20] ^= 0xFF  # inside the compressed data of chunk 5
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    recovery = recover_trace(broken)
    assert raw_messages(recovery.output) == raw_messages(sample)[: layout[3].messages]
    assert recovery.dropped_bytes == len(data) - layout[4].start


def test_recovery_is_deterministic_and_leaves_the_input_alone(sample, tmp_path):
    cut_file = cut(sample, chunk_layout(sample)[5].end + 100, tmp_path / "cut.mcap")
    before = cut_file.read_bytes()
    a = recover_trace(cut_file, tmp_path / "a.mcap").output
    b = recover_trace(cut_file, tmp_path / "b.mcap").output
    assert a.read_bytes() == b.read_bytes()
    assert cut_file.read_bytes() == before
    with pytest.raises(RecoveryError, match="a.mcap: exists"):
        recover_trace(cut_file, a)
    with pytest.raises(RecoveryError, match="exists"):
        recover_trace(cut_file, cut_file)  # never onto the input
    assert cut_file.read_bytes() == before


def test_a_live_writer_keeps_all_but_the_last_chunk_interval_on_disk(tmp_path):
    """What SIGKILL leaves is what the writer handed to the OS: read the file while it writes."""
    path = tmp_path / "live.mcap"
    losses = []
    with TraceWriter(path, METADATA) as trace:
        for i in range(150):
            write_frame(trace, i)
            if i % 7 == 3:
                snapshot = cut(path, path.stat().st_size, tmp_path / f"snap{i}.mcap")
                end_time = recover_trace(snapshot).end_time
                losses.append(i * 0.01 - (0.0 if end_time is None else end_time))
    assert max(losses) < MAX_CHUNK_INTERVAL
    assert max(losses) > MAX_CHUNK_INTERVAL - 0.02  # chunks are not closed at every frame
    assert MAX_CHUNK_INTERVAL + 0.011 < RUN_BUDGET  # + one frame and the tick it lags d.time


def test_default_output_name():
    assert default_output("runs/a/trace.mcap") == Path("runs/a/trace.recovered.mcap")
    assert default_output("x.bin") == Path("x.bin.recovered.mcap")


# --- gaitregen recover ---------------------------------------------------------------------------

def test_cli_recovers_and_prints_one_line(sample, tmp_path, capsys):
    cut_file = cut(sample, chunk_layout(sample)[5].start + 100, tmp_path / "cut.mcap")
    assert main(["recover", str(cut_file)]) == 0
    out, err = capsys.readouterr()
    assert err == "" and out.count("\n") == 1
    assert out.startswith(f"{tmp_path / 'cut.recovered.mcap'}: ")
    assert "torn tail of 100 bytes dropped" in out
    assert main(["recover", str(cut_file), "--out", str(tmp_path / "x.mcap")]) == 0
    assert len(read_trace(tmp_path / "x.mcap")["/com/true"]) > 0


@pytest.mark.parametrize("case, expected", [
    ("missing", "missing.mcap: no such file"),
    ("empty", "empty.mcap: not an MCAP file (empty)"),
    ("text", "text.mcap: not an MCAP file (does not start with the MCAP magic bytes)"),
    ("directory", "is a directory"),
    ("output exists", "out.mcap: exists"),
    ("output dir missing", "cannot create"),
])
def test_cli_bad_input_exits_2_with_one_line(sample, tmp_path, capsys, case, expected):
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("name = 'demo'\n")
    (tmp_path / "out.mcap").write_text("keep me")
    argv = {"missing": [str(tmp_path / "missing.mcap")],
            "empty": [str(tmp_path / "empty.mcap")],
            "text": [str(tmp_path / "text.mcap")],
            "directory": [str(tmp_path)],
            "output exists": [str(sample), "--out", str(tmp_path / "out.mcap")],
            "output dir missing": [str(sample), "--out", str(tmp_path / "no" / "x.mcap")]}[case]
    files = sorted(p.name for p in tmp_path.iterdir())
    assert main(["recover", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and expected in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == files  # nothing written
    assert (tmp_path / "out.mcap").read_text() == "keep me"


# --- real signals to a running `gaitregen run` ----------------------------------------------------

def gaitregen_command():
    """The venv's ``gaitregen`` console script (same interpreter as the tests)."""
    script = Path(sys.executable).with_name("gaitregen")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from gaitregen.cli import main; sys.exit(main())"]


def wait_for(condition, timeout, what):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_ctrl_c_finishes_the_trace_and_the_summary(tmp_path):
    out = tmp_path / "run"
    trace_path = out / "trace.mcap"
    # As Ctrl-C in a terminal reaches a foreground job: SIGINT at its default disposition (a
    # shell starts background jobs with it ignored, and a child inherits that; Python then
    # raises no KeyboardInterrupt).
    process = subprocess.Popen(
        [*gaitregen_command(), "run", str(SCENARIO), "--set", "duration=300", "--out", str(out)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=_default_sigint)
    try:
        # Past start-up (imports, model, pattern): the trace holds a few chunks.
        wait_for(lambda: trace_path.exists() and trace_path.stat().st_size > 100_000, 60,
                 "the run to write its trace")
        time.sleep(1.0)
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 130, stderr
    assert stdout == "" and "interrupted" in stderr
    with open(trace_path, "rb") as stream:
        summary_section = make_reader(stream).get_summary()  # footer and summary written
    assert summary_section is not None and summary_section.statistics.message_count > 1000
    summary = json.loads((out / "summary.json").read_text())
    assert 1.0 < summary["sim_time"] < 250.0  # stopped by the interrupt, long before the end
    trace = read_trace(trace_path)
    last_time = trace["/com/true"][-1][0]
    # The last frame written: at most one reference period (10 ms) and one tick (1 ms) back.
    assert summary["sim_time"] - 0.012 <= last_time <= summary["sim_time"]
    assert read_metadata(trace_path)["scenario"]["name"] == "com_feedback"


REPORTING_RUN = textwrap.dedent("""
    # `gaitregen run` that writes the simulated time it has reached, d.time [s], after every
    # batch of control ticks (at most one reference period, 10 ms) to REPORT (one fixed-width
    # record at offset 0), so the test knows where the run was when it was killed.
    import os, sys
    from gaitregen import experiment
    from gaitregen.cli import main

    report = os.open(sys.argv[1], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    make_ticker = experiment.make_ticker

    def reporting_ticker(loop, guard):
        ticker = make_ticker(loop, guard)
        advance = ticker.advance

        def reporting_advance(count, next_push):
            ran = advance(count, next_push)
            os.pwrite(report, f"{loop.d.time:20.9f}".encode(), 0)
            return ran
        ticker.advance = reporting_advance
        return ticker

    experiment.make_ticker = reporting_ticker
    sys.exit(main(sys.argv[2:]))
""")


@pytest.mark.slow
def test_sigkill_loses_at_most_the_last_0_1_s(tmp_path):
    """The run reports how far it has simulated after every control tick; after a SIGKILL, the
    recovered trace must reach to within 0.1 s of the last report (and not beyond it)."""
    out = tmp_path / "run"
    report = tmp_path / "reached.txt"
    process = subprocess.Popen(
        [sys.executable, "-c", REPORTING_RUN, str(report), "run", str(SCENARIO),
         "--set", "duration=60", "--out", str(out)],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def reached():
        text = report.read_text() if report.exists() else ""
        return float(text) if text.strip() else 0.0

    try:
        wait_for(lambda: reached() > 2.0, 60, "the run to simulate 2 s")
        process.send_signal(signal.SIGKILL)
        _, stderr = process.communicate(timeout=30)
    finally:
        process.kill()
    assert process.returncode == -signal.SIGKILL, stderr
    reached_s = reached()  # final: the process is gone
    killed = out / "trace.mcap"
    assert not (out / "summary.json").exists()
    with pytest.raises(TraceError, match="gaitregen recover"):
        read_trace(killed)

    recovery = recover_trace(killed)
    trace = read_trace(recovery.output)
    end_time = max(t for messages in trace.values() for t, _ in messages)
    assert end_time == pytest.approx(recovery.end_time)
    assert reached_s - RUN_BUDGET <= end_time <= reached_s + 1e-6
    frames = [t for t, _ in trace["/com/true"]]
    assert np.diff(frames) == pytest.approx(0.01)  # no frame lost before the torn tail
    assert len(trace[TF_TOPIC]) >= (len(frames) - 1) * 24  # every body (a frame may be cut)
    assert read_metadata(recovery.output)["scenario"]["name"] == "com_feedback"
    assert math.isfinite(trace["/com/true"][-1][1]["position"][0])
