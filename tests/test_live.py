"""Live sources against a real logger process: a growing file (follow) and a pipe (stream).

The logger is a small script run as a subprocess: mcap's Writer with small zstd chunks, one chunk per
flush, sleeping between flushes, optionally stopping mid-record, restarting a new file, or jumping in time.
Every test compares what the live source yields with the finished recording read by ``Recording``.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from svfdi_stream.io.live import FollowInput, LiveSourceError, PipeInput, follow, open_stream
from svfdi_stream.io.source import Recording, SampleBlock
from svfdi_stream.results import StreamEvent

# The logger: samples from an .npz (t_ns, y, channels), one svfdi.SampleBatch of `batch` samples per
# message, a chunk (and a flush) every `per_flush` messages, `sleep_s` between flushes. Options:
#   cut_after: after that many flushes write only the first half of the next chunk, then `cut_mode`:
#              "exit" (stop, file unfinished) or "hang" (keep the process alive, writing nothing)
#   restart_after: after that many flushes replace the file by a new recording (os.replace)
#   jump_at / jump_ns: add jump_ns to every time stamp from sample jump_at on
#   ready_file: touched once the header is written (the follower can start)
LOGGER = r'''
import io, json, os, sys, time
import numpy as np
from mcap.writer import CompressionType, Writer
from svfdi_stream.io.schema import SAMPLE_BATCH, encode_sample_batch, schema_data

opt = json.loads(sys.argv[1])
data = np.load(opt["npz"])
t_ns, y, channels = data["t_ns"].astype(np.int64), data["y"], [str(c) for c in data["channels"]]
if opt.get("jump_at") is not None:
    t_ns = t_ns.copy()
    t_ns[opt["jump_at"]:] += int(opt["jump_ns"])
period = int(t_ns[1] - t_ns[0])
out = sys.stdout.buffer if opt["out"] == "-" else open(opt["out"], "wb")
stamps = open(opt["stamps"], "w") if opt.get("stamps") else None

def start():
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=opt.get("chunk_size", 1 << 20), compression=CompressionType.ZSTD)
    w.start(library="test-logger")
    sid = w.register_schema(SAMPLE_BATCH, "protobuf", schema_data(SAMPLE_BATCH))
    cid = w.register_channel(opt.get("topic", "/plant/outputs"), "protobuf", sid)
    return buf, w, cid

def ship(buf, pos, upto=None):
    raw = buf.getvalue()
    end = len(raw) if upto is None else upto
    out.write(raw[pos:end])
    out.flush()
    return end

buf, w, cid = start()
pos = ship(buf, 0)
if opt.get("ready_file"):
    open(opt["ready_file"], "w").close()
batch, per_flush = opt.get("batch", 10), opt.get("per_flush", 5)
flushes = 0
n = len(t_ns)
k = 0
for a in range(0, n, batch):
    b = min(a + batch, n)
    even = bool((np.diff(t_ns[a:b]) == period).all())
    msg = encode_sample_batch(int(t_ns[a]), period, channels, y[a:b], None if even else t_ns[a:b])
    w.add_message(channel_id=cid, log_time=int(t_ns[a]), publish_time=int(t_ns[a]), data=msg, sequence=k)
    k += 1
    if k % per_flush and b < n:
        continue
    w.flush()
    if opt.get("cut_after") is not None and flushes == opt["cut_after"]:
        half = pos + (len(buf.getvalue()) - pos) // 2
        ship(buf, pos, half)
        if opt.get("cut_mode", "exit") == "hang":
            time.sleep(600)
        os._exit(0)
    pos = ship(buf, pos)
    if stamps is not None:
        stamps.write(json.dumps({"t_ns": int(t_ns[b - 1]), "wall": time.time()}) + "\n")
        stamps.flush()
    flushes += 1
    if opt.get("restart_after") is not None and flushes == opt["restart_after"]:
        tmp = opt["out"] + ".new"
        out.close()
        out = open(tmp, "wb")
        buf, w, cid = start()
        pos = ship(buf, 0)
        os.replace(tmp, opt["out"])
        opt["restart_after"] = None
    time.sleep(opt.get("sleep_s", 0.02))
w.finish()
ship(buf, pos)
if out is not sys.stdout.buffer:
    out.close()
'''


def write_logger(tmp_path: Path) -> Path:
    script = tmp_path / "logger.py"
    script.write_text(LOGGER)
    return script


def sample_data(tmp_path: Path, *, n: int = 2000, p: int = 3, period_ns: int = 10_000_000, seed: int = 0) -> Path:
    """Seeded samples saved for the logger; returns the .npz path."""
    rng = np.random.default_rng(seed)
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * period_ns
    y = rng.standard_normal((n, p))
    path = tmp_path / "samples.npz"
    np.savez(path, t_ns=t, y=y, channels=np.array([f"y{i}" for i in range(p)]))
    return path


def start_logger(tmp_path: Path, out: str | Path, **opt) -> subprocess.Popen:
    opt = {"npz": str(opt.pop("npz", None) or sample_data(tmp_path)), "out": str(out), **opt}
    stdout = subprocess.PIPE if str(out) == "-" else subprocess.DEVNULL
    return subprocess.Popen([sys.executable, str(write_logger(tmp_path)), json.dumps(opt)], stdout=stdout)


def wait_for(path: Path, timeout: float = 20.0) -> None:
    t_end = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > t_end:
            raise AssertionError(f"{path} did not appear")
        time.sleep(0.01)


def collect(items) -> tuple[np.ndarray, np.ndarray, list[StreamEvent], BaseException | None]:
    ts, ys, events, error = [], [], [], None
    try:
        for item in items:
            if isinstance(item, SampleBlock):
                ts.append(item.t_ns)
                ys.append(item.y)
            else:
                events.append(item)
    except LiveSourceError as err:
        error = err
    t = np.concatenate(ts) if ts else np.empty(0, np.int64)
    return t, (np.concatenate(ys) if ys else np.empty((0, 0))), events, error


def expected(npz: Path) -> tuple[np.ndarray, np.ndarray]:
    d = np.load(npz)
    return d["t_ns"], d["y"]


# ------------------------------------------------------------------------------------------------------
# follow: a growing file


def test_follow_reads_chunks_as_they_are_flushed(tmp_path):
    npz = sample_data(tmp_path, n=1500)
    out = tmp_path / "rec.mcap"
    ready = tmp_path / "ready"
    proc = start_logger(tmp_path, out, npz=npz, ready_file=str(ready), sleep_s=0.05, stamps=str(tmp_path / "s"))
    try:
        wait_for(ready)
        rec = follow(out, poll_s=0.01)
        arrivals = []  # (last sample time, wall clock when the block came out)
        blocks = []
        for item in rec.blocks():
            if isinstance(item, SampleBlock):
                arrivals.append((int(item.t_ns[-1]), time.time()))
                blocks.append(item)
        assert proc.wait(timeout=30) == 0
    finally:
        proc.kill()
    t = np.concatenate([b.t_ns for b in blocks])
    y = np.concatenate([b.y for b in blocks])
    t_ref, y_ref = expected(npz)
    np.testing.assert_array_equal(t, t_ref)
    np.testing.assert_array_equal(y, y_ref)
    # processed while being written: blocks came out before the logger finished, flush by flush
    stamps = [json.loads(line) for line in (tmp_path / "s").read_text().splitlines()]
    assert len(blocks) >= len(stamps) // 2
    flushed_at = {s["t_ns"]: s["wall"] for s in stamps}
    delays = [wall - flushed_at[t_last] for t_last, wall in arrivals if t_last in flushed_at]
    assert len(delays) >= len(stamps) // 2
    assert arrivals[0][1] < stamps[-1]["wall"]  # the first block long before the last flush


def test_follow_a_finished_file_equals_recording(tmp_path):
    npz = sample_data(tmp_path, n=700)
    out = tmp_path / "rec.mcap"
    proc = start_logger(tmp_path, out, npz=npz, sleep_s=0.0)
    assert proc.wait(timeout=30) == 0
    t, y, events, error = collect(follow(out).blocks())
    t_ref, y_ref, ev_ref = Recording(out).read_all()
    assert error is None and events == ev_ref
    np.testing.assert_array_equal(t, t_ref)
    np.testing.assert_array_equal(y, y_ref)


def test_follow_waits_for_a_half_written_record_then_times_out(tmp_path):
    """A logger that stops mid-record: the complete chunks are processed, the half record waited for."""
    npz = sample_data(tmp_path, n=1000)
    out = tmp_path / "rec.mcap"
    proc = start_logger(tmp_path, out, npz=npz, cut_after=6, cut_mode="hang", sleep_s=0.0)
    try:
        ready_t = time.monotonic() + 20
        while (not out.exists() or out.stat().st_size < 2000) and time.monotonic() < ready_t:
            time.sleep(0.01)
        t0 = time.monotonic()
        t, _, events, error = collect(follow(out, idle_timeout_s=1.0, poll_s=0.01).blocks())
        waited = time.monotonic() - t0
    finally:
        proc.kill()
        proc.wait()
    assert isinstance(error, LiveSourceError) and error.reason == "idle" and not error.warning
    assert "no data for 1 seconds" in str(error) and str(error).startswith(str(out))
    assert "\n" not in str(error)
    assert len(t) == 6 * 5 * 10  # six complete chunks of five 10-sample messages
    assert not [e for e in events if e.kind == "gap"]  # the half record is not reported as damage
    assert 0.9 < waited < 10


def test_follow_stops_with_a_warning_when_the_logger_restarts_a_new_file(tmp_path):
    npz = sample_data(tmp_path, n=1000)
    out = tmp_path / "rec.mcap"
    ready = tmp_path / "ready"
    proc = start_logger(tmp_path, out, npz=npz, ready_file=str(ready), restart_after=4, sleep_s=0.1)
    try:
        wait_for(ready)
        t, _, _, error = collect(follow(out, idle_timeout_s=20, poll_s=0.01).blocks())
    finally:
        proc.wait(timeout=30)
    assert isinstance(error, LiveSourceError) and error.reason == "replaced" and error.warning
    assert "replaced by a new one" in str(error)
    assert len(t) == 4 * 5 * 10


def test_follow_stops_when_the_file_is_truncated(tmp_path):
    npz = sample_data(tmp_path, n=300)
    out = tmp_path / "rec.mcap"
    proc = start_logger(tmp_path, out, npz=npz, cut_after=3, cut_mode="exit", sleep_s=0.0)
    proc.wait(timeout=30)
    src = FollowInput(out, poll_s=0.01)
    head = src.read(8)
    assert len(head) == 8
    src.read(out.stat().st_size - 8)
    with open(out, "r+b") as f:  # a logger reopening its file with O_TRUNC
        f.truncate(100)
    assert src.read(10) == b"" and src.ended == "truncated"


def test_follow_reports_time_jumps_as_gaps(tmp_path):
    npz = sample_data(tmp_path, n=600)
    out = tmp_path / "rec.mcap"
    proc = start_logger(tmp_path, out, npz=npz, jump_at=333, jump_ns=5_000_000_000, sleep_s=0.0)
    assert proc.wait(timeout=30) == 0
    t, _, events, error = collect(follow(out).blocks())
    assert error is None and len(t) == 600
    gaps = [e for e in events if e.kind == "gap"]
    assert len(gaps) == 1 and "gap of" in gaps[0].message and gaps[0].t_ns == int(t[333])


def test_follow_missing_file_is_one_line_error(tmp_path):
    with pytest.raises(Exception, match="cannot open") as info:
        follow(tmp_path / "nope.mcap")
    assert "\n" not in str(info.value)


def test_follow_waits_for_the_file_to_appear(tmp_path):
    out = tmp_path / "later.mcap"
    with pytest.raises(LiveSourceError, match="no file appeared in 0.3 seconds") as info:
        follow(out, wait=True, idle_timeout_s=0.3, poll_s=0.01)
    assert info.value.reason == "idle"
    npz = sample_data(tmp_path, n=300)
    timer = threading.Timer(0.3, lambda: start_logger(tmp_path, out, npz=npz, sleep_s=0.0).wait())
    timer.start()
    try:
        t, _, _, error = collect(follow(out, wait=True, idle_timeout_s=20, poll_s=0.01).blocks())
    finally:
        timer.join()
    assert error is None
    np.testing.assert_array_equal(t, expected(npz)[0])


# ------------------------------------------------------------------------------------------------------
# a stream on a pipe


def test_pipe_stream_processes_samples_as_they_arrive(tmp_path):
    npz = sample_data(tmp_path, n=1500)
    proc = start_logger(tmp_path, "-", npz=npz, sleep_s=0.05)
    try:
        rec = open_stream(proc.stdout, idle_timeout_s=20)
        first_wall = None
        t, y, events, error = [], [], [], None
        for item in rec.blocks():
            if isinstance(item, SampleBlock):
                first_wall = first_wall or time.monotonic()
                t.append(item.t_ns)
                y.append(item.y)
        end_wall = time.monotonic()
        assert proc.wait(timeout=30) == 0
    finally:
        proc.kill()
    t_ref, y_ref = expected(npz)
    np.testing.assert_array_equal(np.concatenate(t), t_ref)
    np.testing.assert_array_equal(np.concatenate(y), y_ref)
    # 30 flushes 50 ms apart: the first block came well before the stream ended
    assert end_wall - first_wall > 0.5
    assert not events and error is None


def test_pipe_cut_in_the_middle_reports_one_line_after_the_data(tmp_path):
    npz = sample_data(tmp_path, n=1000)
    proc = start_logger(tmp_path, "-", npz=npz, cut_after=5, cut_mode="exit", sleep_s=0.0)
    t, _, events, error = collect(open_stream(proc.stdout, idle_timeout_s=20).blocks())
    proc.wait(timeout=30)
    assert isinstance(error, LiveSourceError) and error.reason == "cut"
    assert str(error).startswith("<stdin>: topic /plant/outputs: the stream ended at byte ")
    assert "before the recording was finished" in str(error) and "\n" not in str(error)
    assert len(t) == 5 * 5 * 10
    assert not [e for e in events if e.kind == "gap"]


def test_pipe_idle_timeout(tmp_path):
    r, w = os.pipe()
    npz = sample_data(tmp_path, n=300)
    proc = start_logger(tmp_path, "-", npz=npz, cut_after=2, cut_mode="exit", sleep_s=0.0)
    data = proc.stdout.read()
    proc.wait()
    os.write(w, data)  # the writer end stays open: the pipe goes quiet instead of ending
    notices = []
    t0 = time.monotonic()
    rec = open_stream(r, idle_timeout_s=0.5, on_idle=notices.append)
    t, _, _, error = collect(rec.blocks())
    os.close(w)
    os.close(r)
    assert time.monotonic() - t0 < 10
    assert isinstance(error, LiveSourceError) and error.reason == "idle"
    assert "no data for 0.5 seconds" in str(error)
    assert len(t) == 2 * 5 * 10


@pytest.mark.parametrize("kind", ["pipe", "follow"])
def test_unchunked_messages_go_out_when_the_input_waits(tmp_path, kind):
    """A logger writing messages outside chunks: what has arrived is yielded without waiting for more."""
    from mcap.writer import Writer

    from svfdi_stream.io.schema import SAMPLE_BATCH, encode_sample_batch, schema_data

    buf = io.BytesIO()
    w = Writer(buf, use_chunking=False)
    w.start(library="test")
    cid = w.register_channel("/plant/outputs", "protobuf", w.register_schema(SAMPLE_BATCH, "protobuf",
                                                                           schema_data(SAMPLE_BATCH)))
    y = np.random.default_rng(3).standard_normal((300, 2))
    for k in range(30):
        t0 = 10**9 + k * 10 * 10_000_000
        w.add_message(channel_id=cid, log_time=t0, publish_time=t0, sequence=k,
                      data=encode_sample_batch(t0, 10_000_000, ["a", "b"], y[10 * k:10 * k + 10], None))
    data = buf.getvalue()  # no footer: the logger is still running
    r, wfd = os.pipe()
    path = tmp_path / "unchunked.mcap"
    if kind == "pipe":
        os.write(wfd, data)  # the write end stays open
    else:
        path.write_bytes(data)
    got: list = []
    opened: list = []

    def consume() -> None:
        rec = open_stream(r) if kind == "pipe" else follow(path, poll_s=0.01)
        opened.append(rec)
        try:
            for item in rec.blocks():
                got.append(item)
        except LiveSourceError:
            pass

    th = threading.Thread(target=consume, daemon=True)
    th.start()
    deadline = time.monotonic() + 20  # without the hand-on, nothing comes while the input stays open
    while sum(len(b.t_ns) for b in got if isinstance(b, SampleBlock)) < 300 and time.monotonic() < deadline:
        time.sleep(0.01)
    n = sum(len(b.t_ns) for b in got if isinstance(b, SampleBlock))
    os.close(wfd)  # the pipe ends
    for rec in opened:
        rec.input.ended = "eof"  # the follower stops at its next poll
    th.join(timeout=30)
    os.close(r)
    assert n == 300


def test_a_quiet_input_says_it_is_still_waiting():
    """Never a silent hang: one notice per quiet spell, before (and without) any idle timeout."""
    r, w = os.pipe()
    notices: list[float] = []
    src = PipeInput(r, idle_timeout_s=0.6, on_idle=notices.append, notice_s=0.2)
    assert src.read(1) == b"" and src.ended == "idle"
    assert len(notices) == 1 and notices[0] >= 0.2
    os.close(w)
    os.close(r)


def test_pipe_input_without_descriptor_and_empty_stream():
    src = PipeInput(io.BytesIO(b"abc"))
    assert src.read(2) == b"ab" and src.read(5) == b"c" and src.ended == "eof"
    with pytest.raises(LiveSourceError, match="ended before any data"):
        open_stream(io.BytesIO(b""))


def test_pipe_reads_do_not_wait_for_a_full_buffer():
    r, w = os.pipe()
    src = PipeInput(r, idle_timeout_s=5)
    got = []
    th = threading.Thread(target=lambda: got.append(src.read(4)))
    th.start()
    os.write(w, b"ab")
    time.sleep(0.05)
    os.write(w, b"cd")
    th.join(timeout=5)
    assert got == [b"abcd"]
    os.close(w)
    assert src.read(1) == b"" and src.ended == "eof"
    os.close(r)
