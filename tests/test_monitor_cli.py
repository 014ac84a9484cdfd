"""``svfdi monitor`` as a user runs it: a real logger process writing a file (``--follow``) or a pipe (``-``).

The logger is the one of ``test_live.py`` (mcap's Writer, small zstd chunks, a flush per chunk, optionally
stopping mid-record, jumping in time). The data are seeded: three AR(1) channels at 100 Hz whose amplitude
triples from sample 2000 on, against a signature learned from 300 s of the same process, so an alarm is
raised about 0.3 s after the change. Each monitor run is compared with ``svfdi replay`` of the same samples.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_live import start_logger

from svfdi_stream.detect.autoconfig import Config
from svfdi_stream.cli import main
from svfdi_stream.io.output import read_output
from svfdi_stream.io.writer import write_recording
from svfdi_stream.detect.signature import Signature

CHANNELS = ["y0", "y1", "y2"]
RATE_HZ = 100.0
N = 4000
CHANGE_AT = 2000
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def ar1(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    e = rng.standard_normal((n + 50, len(CHANNELS)))
    y = np.empty_like(e)
    y[0] = e[0]
    for i in range(1, len(e)):
        y[i] = 0.8 * y[i - 1] + e[i]
    return y[50:]


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("monitor_cli")
    cfg = Config(feature="sv", rate_hz=RATE_HZ, decimate=1, rows=4, cols=40, rank=3, hop=10, normalise="raw")
    Signature.learn(ar1(30000, seed=1), rate_hz=RATE_HZ, channels=CHANNELS, config=cfg).save(d / "sig.json")
    y = ar1(N, seed=2)
    y[CHANGE_AT:] *= 3.0
    t = 1_700_000_000_000_000_000 + np.arange(N, dtype=np.int64) * 10_000_000
    np.savez(d / "samples.npz", t_ns=t, y=y, channels=np.array(CHANNELS))
    write_recording(d / "ref.mcap", t, y, CHANNELS, batch_size=10)
    return {"dir": d, "sig": str(d / "sig.json"), "npz": d / "samples.npz", "ref": d / "ref.mcap"}


def replay(path: Path, sig: str, capsys, output: Path | None = None) -> dict:
    argv = ["replay", str(path), "--signature", sig, "--json"] + (["-o", str(output)] if output else [])
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def monitor_cmd(source: str, sig: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "svfdi_stream", "monitor", source, "--signature", sig, "--json-lines", *extra]


def lines_of(stdout: str) -> list[dict]:
    return [json.loads(line) for line in stdout.splitlines() if line.strip()]


def assert_close(a, b, path="summary"):
    """Same structure and strings; floats to 1e-9 relative (blocks arrive split differently)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), path
        for k in a:
            assert_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=1e-9, abs=1e-12), path
    else:
        assert a == b, path


def without_recording(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in ("recording", "event")}


def check_no_traceback(stderr: str) -> None:
    assert "Traceback" not in stderr, stderr
    assert all(line.startswith("svfdi monitor:") for line in stderr.splitlines()), stderr


# ------------------------------------------------------------------------------------------------------
# the same data through monitor (followed file, pipe) and replay


@pytest.mark.parametrize("mode", ["follow", "pipe"])
def test_monitor_gives_the_windows_and_alarms_of_replay(case, tmp_path, capsys, mode):
    out = tmp_path / "out.mcap"
    if mode == "follow":
        rec = tmp_path / "live.mcap"  # not there yet: the monitor waits for the logger to create it
        mon = subprocess.Popen(monitor_cmd(str(rec), case["sig"], "--follow", "-o", str(out)), env=ENV,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        logger = start_logger(tmp_path, rec, npz=case["npz"], sleep_s=0.01)
        stdin = None
    else:
        logger = start_logger(tmp_path, "-", npz=case["npz"], sleep_s=0.01)
        mon = subprocess.Popen(monitor_cmd("-", case["sig"], "-o", str(out)), env=ENV, stdin=logger.stdout,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        stdin = logger.stdout
    try:
        stdout, stderr = mon.communicate(timeout=90)
        assert logger.wait(timeout=30) == 0
    finally:
        mon.kill()
        logger.kill()
        if stdin is not None:
            stdin.close()
    assert mon.returncode == 0, stderr
    check_no_traceback(stderr)
    events = lines_of(stdout)
    summary = events[-1]
    assert summary["event"] == "summary" and [e["event"] for e in events[:-1]] == ["alarm_raised"]

    ref = replay(case["ref"], case["sig"], capsys, tmp_path / "ref_out.mcap")
    assert set(summary) - {"event"} == set(ref)  # exactly the fields of replay --json
    assert summary["samples"] == N and summary["windows"] == ref["windows"] > 0
    assert_close(without_recording(summary), without_recording(ref))
    raised = events[0]
    assert raised["raised_s"] == pytest.approx(ref["alarms"][0]["raised_s"], abs=1e-9)
    assert raised["t_s"] == raised["raised_s"] and raised["cleared_s"] is None
    assert CHANGE_AT / RATE_HZ < raised["t_s"] < CHANGE_AT / RATE_HZ + 2.0
    assert set(ref["alarms"][0]) <= set(raised)

    got, want = read_output(out), read_output(tmp_path / "ref_out.mcap")
    np.testing.assert_array_equal(got.windows.t_ns, want.windows.t_ns)
    np.testing.assert_allclose(got.windows.sigma, want.windows.sigma, rtol=1e-9)
    np.testing.assert_allclose(got.windows.statistic, want.windows.statistic, rtol=1e-9)
    assert [(a.kind, a.t_ns) for a in got.alarms] == [(a.kind, a.t_ns) for a in want.alarms]
    assert got.metadata["svfdi.status"]["status"] == "completed"


def monitor_here(argv: list[str], capsys, monkeypatch, stdin=None) -> tuple[int, str, str]:
    """``svfdi monitor`` in this process (``stdin``: the binary stream it reads for ``-``)."""
    if stdin is not None:
        monkeypatch.setattr(sys, "stdin", SimpleNamespace(buffer=stdin))
    capsys.readouterr()
    rc = main(["monitor", *argv, "--json-lines"])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize(("jump_ns", "says"), [(5_000_000_000, "gap of"), (-5_000_000_000, "backwards")])
def test_time_jump_is_a_gap_line_and_windows_restart(case, tmp_path, capsys, monkeypatch, jump_ns, says):
    rec = tmp_path / "live.mcap"
    logger = start_logger(tmp_path, rec, npz=case["npz"], jump_at=1000, jump_ns=jump_ns, sleep_s=0.01)
    try:
        rc, stdout, stderr = monitor_here([str(rec), "--signature", case["sig"], "--follow"], capsys, monkeypatch)
        assert logger.wait(timeout=30) == 0
    finally:
        logger.kill()
    assert rc == 0, stderr
    check_no_traceback(stderr)
    events = lines_of(stdout)
    gaps = [e for e in events if e["event"] == "gap"]
    assert len(gaps) == 1 and says in gaps[0]["message"]
    assert gaps[0]["t_s"] == pytest.approx(1000 / RATE_HZ + jump_ns / 1e9)
    ref = replay(rec, case["sig"], capsys)  # the logger's finished file
    assert_close(without_recording(events[-1]), without_recording(ref))


# ------------------------------------------------------------------------------------------------------
# inputs that end badly: one line, the summary of what was processed, no traceback, no hang


def test_stream_cut_in_the_middle(case, tmp_path, capsys, monkeypatch):
    logger = start_logger(tmp_path, "-", npz=case["npz"], cut_after=30, cut_mode="exit", sleep_s=0.0)
    try:
        rc, stdout, stderr = monitor_here(["-", "--signature", case["sig"]], capsys, monkeypatch, stdin=logger.stdout)
    finally:
        logger.stdout.close()
        logger.wait(timeout=30)
    assert rc == 2
    check_no_traceback(stderr)
    err = stderr.strip().splitlines()
    assert len(err) == 1 and "the stream ended at byte" in err[0] and "before the recording was finished" in err[0]
    summary = lines_of(stdout)[-1]
    assert summary["event"] == "summary" and summary["samples"] == 30 * 5 * 10
    assert summary["error"] in err[0]


def test_logger_stopped_mid_record_is_waited_for_then_idle_timeout(case, tmp_path, capsys, monkeypatch):
    rec = tmp_path / "live.mcap"
    logger = start_logger(tmp_path, rec, npz=case["npz"], cut_after=30, cut_mode="hang", sleep_s=0.0)
    try:
        # readiness, not a race: a loaded machine can take over 1 s (the idle timeout) to start the logger
        deadline = time.monotonic() + 600
        while not rec.exists() and logger.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        rc, stdout, stderr = monitor_here([str(rec), "--signature", case["sig"], "--follow", "--idle-timeout", "1"],
                                          capsys, monkeypatch)
    finally:
        logger.kill()
        logger.wait()
    assert rc == 2
    check_no_traceback(stderr)
    err = stderr.strip().splitlines()
    assert len(err) == 1 and "no data for 1 seconds" in err[0]
    events = lines_of(stdout)
    assert not [e for e in events if e["event"] in ("gap", "warning")]  # the half record is not damage
    assert events[-1]["samples"] == 30 * 5 * 10


def test_logger_stopped_mid_record_then_restarted_on_a_new_file(case, tmp_path, capsys, monkeypatch):
    rec = tmp_path / "live.mcap"
    out = tmp_path / "out.mcap"
    first = start_logger(tmp_path, rec, npz=case["npz"], cut_after=20, cut_mode="exit", sleep_s=0.0)
    assert first.wait(timeout=30) == 0

    def restart() -> None:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob("out.mcap.*.partial")) and time.monotonic() < deadline:  # output opened
            time.sleep(0.02)  # the monitor has read what is complete and waits at the half record
        time.sleep(0.1)
        d = np.load(case["npz"])
        write_recording(tmp_path / "new.mcap", d["t_ns"][:500], d["y"][:500], CHANNELS)
        os.replace(tmp_path / "new.mcap", rec)  # the restarted logger's new file

    th = threading.Thread(target=restart)
    th.start()
    try:
        rc, stdout, stderr = monitor_here([str(rec), "--signature", case["sig"], "--follow", "-o", str(out),
                                           "--idle-timeout", "60"], capsys, monkeypatch)
    finally:
        th.join()
    assert rc == 0, stderr
    check_no_traceback(stderr)
    err = stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("svfdi monitor: warning:") and "replaced by a new one" in err[0]
    events = lines_of(stdout)
    assert [e["event"] for e in events][-2:] == ["warning", "summary"]
    assert events[-1]["samples"] == 20 * 5 * 10
    assert read_output(out).metadata["svfdi.status"]["status"] == "completed"


def test_sigterm_while_following_finishes_the_outputs(case, tmp_path):
    rec = tmp_path / "live.mcap"
    out = tmp_path / "out.mcap"
    logger = start_logger(tmp_path, rec, npz=case["npz"], cut_after=10, cut_mode="hang", sleep_s=0.0)
    mon = subprocess.Popen(monitor_cmd(str(rec), case["sig"], "--follow", "-o", str(out)), env=ENV,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Ready when the monitor says it has read everything and waits for more (its idle line on stderr):
    # an explicit condition, not a sleep that a loaded machine can outrun.
    err_lines: list[str] = []
    waiting = threading.Event()

    def read_stderr() -> None:
        for line in mon.stderr:
            err_lines.append(line)
            if "still waiting" in line:
                waiting.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        assert waiting.wait(timeout=180), "".join(err_lines)
        mon.send_signal(signal.SIGTERM)
        stdout = mon.stdout.read()
        mon.wait(timeout=60)
        reader.join(timeout=60)
        stderr = "".join(err_lines)
    finally:
        mon.kill()
        logger.kill()
        logger.wait()
    assert mon.returncode == 130
    check_no_traceback(stderr)
    summary = lines_of(stdout)[-1]
    assert summary["event"] == "summary" and summary["interrupted"] is True and summary["samples"] == 10 * 5 * 10
    output = read_output(out)
    assert output.metadata["svfdi.status"]["status"] == "interrupted"
    assert len(output.windows) == summary["windows"]


def test_not_an_mcap_on_stdin_is_one_line(case, capsys, monkeypatch):
    rc, stdout, stderr = monitor_here(["-", "--signature", case["sig"]], capsys, monkeypatch,
                                      stdin=io.BytesIO(b"hello, not an mcap\n" * 10))
    assert rc == 2
    err = stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("svfdi monitor: error: <stdin>"), err
    check_no_traceback(stderr)
    summary = lines_of(stdout)[-1]  # scripts reading the lines still get their last one
    assert summary["event"] == "summary" and summary["samples"] == 0 and summary["error"] in err[0]


def test_rerun_output_from_a_stream(case, tmp_path, capsys, monkeypatch):
    rrd = tmp_path / "live.rrd"
    rc, stdout, stderr = monitor_here(["-", "--signature", case["sig"], "--rerun-save", str(rrd)], capsys,
                                      monkeypatch, stdin=io.BytesIO(case["ref"].read_bytes()))
    assert rc == 0, stderr
    assert lines_of(stdout)[-1]["samples"] == N
    assert rrd.stat().st_size > 1000


def test_usage_errors(case, tmp_path, capsys):
    assert main(["monitor", "-", "--signature", case["sig"], "--follow"]) == 2
    assert "--follow needs a file" in capsys.readouterr().err
    assert main(["monitor", str(case["ref"]), "--signature", case["sig"], "--json", "--json-lines"]) == 2
    assert "choose one of --json and --json-lines" in capsys.readouterr().err
    bad = tmp_path / "other.mcap"
    write_recording(bad, np.arange(100) * 10_000_000, np.zeros((100, 2)), ["a", "b"])
    assert main(["monitor", str(bad), "--signature", case["sig"], "--follow"]) == 2
    out = capsys.readouterr()
    assert "differ from the signature's" in out.err and "0 samples" in out.out


def test_a_finished_file_without_follow_is_a_replay(case, capsys):
    assert main(["monitor", str(case["ref"]), "--signature", case["sig"], "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert_close(got, replay(case["ref"], case["sig"], capsys))


# ------------------------------------------------------------------------------------------------------
# --foxglove-server: a WebSocket client on loopback sees σ and the alarm as foxglove.Log


def mcap_parts(npz: Path, per_flush: int = 5, batch: int = 10) -> list[bytes]:
    """The recording as the byte pieces a logger ships: header, then one chunk per flush, then the footer."""
    from mcap.writer import CompressionType, Writer

    from svfdi_stream.io.schema import SAMPLE_BATCH, encode_sample_batch, schema_data

    d = np.load(npz)
    t, y = d["t_ns"].astype(np.int64), d["y"]
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.ZSTD)
    w.start(library="test")
    cid = w.register_channel("/plant/outputs", "protobuf", w.register_schema(SAMPLE_BATCH, "protobuf",
                                                                           schema_data(SAMPLE_BATCH)))
    parts, pos = [], 0
    for k, a in enumerate(range(0, len(t), batch)):
        w.add_message(channel_id=cid, log_time=int(t[a]), publish_time=int(t[a]), sequence=k,
                      data=encode_sample_batch(int(t[a]), 10_000_000, CHANNELS, y[a:a + batch], None))
        if (k + 1) % per_flush == 0:
            w.flush()
            parts.append(buf.getvalue()[pos:])
            pos = len(buf.getvalue())
    w.finish()
    parts.append(buf.getvalue()[pos:])
    return parts


def test_foxglove_server_from_the_command_line(case):
    from test_foxglove_sink import FoxgloveClient

    from svfdi_stream.sinks.foxglove import LOG_TOPIC, WINDOWS_TOPIC

    parts = mcap_parts(case["npz"])
    mon = subprocess.Popen(monitor_cmd("-", case["sig"], "--foxglove-server", "--port", "0"), env=ENV,
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stderr: list[str] = []
    url = threading.Event()
    reader = threading.Thread(target=lambda: [stderr.append(line.decode()) or ("ws://" in line.decode() and url.set())
                                              for line in mon.stderr], daemon=True)
    reader.start()
    client = None
    try:
        head = 1 + -(-300 // 50)  # header, then the chunks (50 samples each) the source peeks at to open
        mon.stdin.write(b"".join(parts[:head]))  # the source opens, then the server starts
        mon.stdin.flush()
        assert url.wait(60), stderr
        line = next(s for s in stderr if "ws://" in s)
        assert "ws://127.0.0.1:" in line  # loopback unless told otherwise
        address = line.split("server at ")[1].split()[0]
        client = FoxgloveClient(address)
        assert client.subscribed.wait(20)
        client.wait_for(lambda: {c["topic"] for c in client.channels.values()} >= {WINDOWS_TOPIC, LOG_TOPIC})
        time.sleep(0.2)  # the subscription reaches the server
        for part in parts[head:-1]:
            mon.stdin.write(part)
        mon.stdin.flush()
        client.wait_for(lambda: len(client.messages.get(LOG_TOPIC, [])) >= 1, timeout_s=60)
        client.wait_for(lambda: len(client.messages.get(WINDOWS_TOPIC, [])) >= 100, timeout_s=60)
        mon.stdin.write(parts[-1])
        mon.stdin.close()
        stdout = mon.stdout.read().decode()
        assert mon.wait(timeout=60) == 0
    finally:
        if client is not None:
            client.close()
        mon.kill()
    windows = [m for _, m in client.messages[WINDOWS_TOPIC]]
    assert len(windows[0]["sigma"]) == 3 and windows[0]["threshold"] == 1.0
    assert all(isinstance(w["statistic"], float) for w in windows)
    assert any(w["alarm"] for w in windows)
    log = [m for _, m in client.messages[LOG_TOPIC]]
    assert "alarm raised" in log[0].message
    events = lines_of(stdout)
    assert events[0]["event"] == "alarm_raised" and events[-1]["event"] == "summary"
    raised_ns = client.messages[LOG_TOPIC][0][0]
    assert raised_ns == events[0]["t_ns"]


# ------------------------------------------------------------------------------------------------------
# the set-up of docs/live.md (shortened): svfdi simulate --realtime as the logger


@pytest.mark.parametrize("mode", ["pipe", "follow"])
def test_simulate_realtime_as_the_logger(tmp_path, capsys, monkeypatch, mode):
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.models.simulate import simulate

    nominal = simulate(get_plant("paper-uncoupled"), duration_s=120, seed=1)
    cfg = Config(feature="sv", rate_hz=nominal.rate_hz, decimate=1, rows=6, cols=60, rank=4, hop=20)
    sig = str(tmp_path / "sig.json")
    Signature.learn(nominal.y, rate_hz=nominal.rate_hz, channels=nominal.channels, config=cfg).save(sig)
    sim_args = ["--plant", "paper-uncoupled", "--duration", "20", "--seed", "3", "--fault", "k1:-50%@10s"]
    live = ["--realtime", "--speed", "20", "--flush-s", "0.5"]
    rec = tmp_path / "live.mcap"
    out = "-" if mode == "pipe" else str(rec)
    logger = subprocess.Popen([sys.executable, "-m", "svfdi_stream", "simulate", *sim_args, *live, "-o", out],
                              env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        if mode == "pipe":
            rc, stdout, stderr = monitor_here(["-", "--signature", sig], capsys, monkeypatch, stdin=logger.stdout)
        else:
            rc, stdout, stderr = monitor_here([str(rec), "--signature", sig, "--follow"], capsys, monkeypatch)
        assert logger.wait(timeout=60) == 0, logger.stderr.read()
    finally:
        logger.kill()
        logger.stdout.close()
        logger.stderr.close()
    assert rc == 0, stderr
    check_no_traceback(stderr)
    assert main(["simulate", *sim_args, "-o", str(tmp_path / "ref.mcap")]) == 0
    capsys.readouterr()
    ref = replay(tmp_path / "ref.mcap", sig, capsys)
    summary = lines_of(stdout)[-1]
    assert summary["samples"] == 2000
    assert_close(without_recording(summary), without_recording(ref))


def test_latency_benchmark_smoke(tmp_path):
    out = tmp_path / "latency.json"
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "live_latency.py"
    run = subprocess.run([sys.executable, str(script), "--quick", "-o", str(out)], env=ENV, capture_output=True,
                         text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    doc = json.loads(out.read_text())
    assert doc["latency_s"]["n"] == 1 and len(doc["runs"]) == 1 and doc["runs"][0]["alarms"]
    assert set(doc["runs"][0]["alarms"][0]) >= {"latency_s", "flush_wait_s", "flush_to_line_s"}
    assert "| alarm latency" in out.with_suffix(".md").read_text()


def test_the_commands_of_docs_live_md_parse():
    """Every ``svfdi`` command in docs/live.md is accepted by the parser (the set-up itself runs above)."""
    import re
    import shlex

    from svfdi_stream.cli import build_parser

    text = (Path(__file__).resolve().parents[1] / "docs" / "live.md").read_text()
    blocks = re.findall(r"```\n(.*?)```", text, flags=re.S)
    commands = [part.strip().rstrip("&").strip() for block in blocks for line in block.splitlines()
                for part in re.split(r"\|(?!\s*-)|&&", line) if part.strip().startswith("svfdi ")]
    assert len(commands) >= 6
    parser = build_parser()
    for command in commands:
        if "[" in command:  # the synopsis
            continue
        args = parser.parse_args(shlex.split(command)[1:])
        assert args.command in ("simulate", "learn", "monitor")
