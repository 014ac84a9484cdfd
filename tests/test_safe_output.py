"""Inputs are sacred: no command writes over one of its inputs or over another of its outputs, outputs
appear only finished (temporary name, then rename), and a file the package did not write needs --force.

Each data-loss case is run through the CLI on a fresh recording and checked byte for byte afterwards."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from svfdi_stream.cli import main
from svfdi_stream.io import safe_output
from svfdi_stream.io.output import read_output
from svfdi_stream.io.writer import write_recording

ROOT = Path(__file__).resolve().parents[1]
SIG = ROOT / "recordings" / "chain4.signature.json"


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture()
def rec(tmp_path) -> Path:
    """A small chain4 recording (4 channels, as the bundled signature expects), written by the package."""
    rng = np.random.default_rng(16)
    path = tmp_path / "in.mcap"
    write_recording(path, np.arange(3000, dtype=np.int64) * 10_000_000, rng.standard_normal((3000, 4)),
                    ["q1", "q2", "q3", "q4"])
    return path


@pytest.fixture()
def sig(tmp_path) -> Path:
    path = tmp_path / "sig.json"
    path.write_bytes(SIG.read_bytes())
    return path


def run_cli(capsys, *argv) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def refused(capsys, *argv, names=()) -> str:
    rc, err = run_cli(capsys, *argv)
    assert rc == 2, err
    line = err.strip()
    assert "\n" not in line and "Traceback" not in line
    for name in names:
        assert str(name) in line, line
    return line


# ---------------------------------------------------------------------------------- outputs that are inputs


@pytest.mark.parametrize("command", ["replay", "monitor"])
def test_output_onto_the_recording_is_refused_and_the_recording_kept(capsys, rec, sig, command):
    before = digest(rec)
    line = refused(capsys, command, rec, "--signature", sig, "-o", rec, names=[rec, "input"])
    assert "-o" in line
    assert digest(rec) == before


def test_output_through_a_symlink_or_a_hard_link_is_refused(capsys, rec, sig, tmp_path):
    before = digest(rec)
    (tmp_path / "link.mcap").symlink_to(rec)
    os.link(rec, tmp_path / "hard.mcap")
    for other in ("link.mcap", "hard.mcap"):
        refused(capsys, "replay", rec, "--signature", sig, "-o", tmp_path / other, names=[other, rec])
    assert digest(rec) == before


def test_rerun_save_onto_the_recording_is_refused(capsys, rec, sig):
    before = digest(rec)
    refused(capsys, "replay", rec, "--signature", sig, "--rerun-save", rec, names=["--rerun-save", rec])
    assert digest(rec) == before


def test_output_onto_the_signature_is_refused(capsys, rec, sig):
    before = digest(sig)
    refused(capsys, "replay", rec, "--signature", sig, "-o", sig, names=[sig, "--signature"])
    assert digest(sig) == before


def test_monitor_stdin_that_is_the_output_file_is_refused(rec, sig):
    before = digest(rec)
    with open(rec, "rb") as stdin:
        proc = subprocess.run([sys.executable, "-m", "svfdi_stream", "monitor", "-", "--signature", str(sig),
                               "-o", str(rec)], stdin=stdin, capture_output=True, text=True, timeout=120,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 2, proc.stderr
    assert "stdin" in proc.stderr and "Traceback" not in proc.stderr
    assert digest(rec) == before


def test_learn_onto_its_recording_is_refused(capsys, rec):
    before = digest(rec)
    refused(capsys, "learn", rec, "-o", rec, names=[rec, "NOMINAL"])
    assert digest(rec) == before


def test_two_outputs_on_one_path_are_refused_and_nothing_written(capsys, rec, sig, tmp_path):
    out = tmp_path / "x.mcap"
    refused(capsys, "replay", rec, "--signature", sig, "-o", out, "--rerun-save", out, names=["-o", "--rerun-save"])
    assert not out.exists()
    assert list(tmp_path.glob("*.partial")) == []


def test_simulate_onto_its_plant_file_is_refused(capsys, tmp_path):
    plant = tmp_path / "p.toml"
    plant.write_text("not read: the output check comes first\n")
    refused(capsys, "simulate", "--plant", plant, "--duration", "1", "-o", plant, names=[plant, "--plant"])
    assert plant.read_text() == "not read: the output check comes first\n"


def test_replay_many_refuses_a_foreign_file_in_outdir(capsys, rec, sig, tmp_path):
    outdir = tmp_path / "out"
    outdir.mkdir()
    foreign = outdir / "in.replay.mcap"
    foreign.write_bytes(b"somebody's notes")
    refused(capsys, "replay-many", rec, "--signature", sig, "-o", outdir, names=[foreign, "--force"])
    assert foreign.read_bytes() == b"somebody's notes"


# ---------------------------------------------------------------------------------- whose file it is


def test_a_file_not_ours_needs_force(capsys, rec, sig, tmp_path):
    out = tmp_path / "notes.mcap"
    out.write_text("field notes\n")
    refused(capsys, "replay", rec, "--signature", sig, "-o", out, names=[out, "--force"])
    assert out.read_text() == "field notes\n"
    rc, err = run_cli(capsys, "replay", rec, "--signature", sig, "-o", out, "--force")
    assert rc == 0, err
    assert read_output(out).metadata["svfdi.status"]["status"] == "completed"


def test_our_own_outputs_are_replaced_without_force(capsys, rec, sig, tmp_path):
    out, rrd = tmp_path / "out.mcap", tmp_path / "out.rrd"
    for _ in range(2):
        rc, err = run_cli(capsys, "replay", rec, "--signature", sig, "-o", out, "--rerun-save", rrd)
        assert rc == 0, err
    assert safe_output.is_ours(out) and safe_output.is_ours(rrd)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap", "out.mcap", "out.rrd", "sig.json"]


def test_which_files_are_ours(tmp_path, rec, sig):
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="rosbag2")
        w.finish()
    empty = tmp_path / "empty"
    empty.touch()
    report = tmp_path / "bench.json"
    report.write_text(json.dumps({"machine": {}, "results": []}))
    text = tmp_path / "x.json"
    text.write_text('{"format": "other"}')
    assert safe_output.is_ours(rec) and safe_output.is_ours(sig) and safe_output.is_ours(empty)
    assert safe_output.is_ours(report)
    assert not safe_output.is_ours(other) and not safe_output.is_ours(text)


def test_an_output_symlink_is_written_through(capsys, rec, sig, tmp_path):
    target = tmp_path / "real.mcap"
    link = tmp_path / "link.mcap"
    link.symlink_to(target)
    rc, err = run_cli(capsys, "replay", rec, "--signature", sig, "-o", link)
    assert rc == 0, err
    assert link.is_symlink() and target.is_file() and safe_output.is_ours(target)


# ---------------------------------------------------------------------------------- never a torn file


def test_interrupted_simulate_keeps_the_old_file(capsys, tmp_path, monkeypatch):
    from svfdi_stream.io import writer

    out = tmp_path / "rec.mcap"
    rc, err = run_cli(capsys, "simulate", "--plant", "chain4", "--duration", "20", "-o", out)
    assert rc == 0, err
    before = digest(out)

    def cut(w, topic, t_ns, y, channels, period, batch_size):  # Ctrl-C half way through the messages
        real(w, topic, t_ns[: len(t_ns) // 2], y[: len(t_ns) // 2], channels, period, batch_size)
        raise KeyboardInterrupt

    real = writer._write_batches
    monkeypatch.setattr(writer, "_write_batches", cut)
    rc, err = run_cli(capsys, "simulate", "--plant", "chain4", "--duration", "20", "--seed", "3", "-o", out)
    assert rc == 130, err
    assert digest(out) == before
    assert list(tmp_path.glob("*.partial")) == []


def test_sigterm_during_simulate_writing_keeps_the_old_file(tmp_path):
    out = tmp_path / "rec.mcap"
    out.write_bytes(b"")  # ours (empty), replaced by the first run
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "svfdi_stream", "simulate", "--plant", "chain4", "--encoding", "ros2-jointstate",
           "--rate", "200", "-o", str(out)]
    subprocess.run([*cmd, "--duration", "5"], check=True, env=env, capture_output=True, timeout=120)
    before = digest(out)
    proc = subprocess.Popen([*cmd, "--duration", "3000", "--seed", "1"], env=env, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob("*.partial")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert list(tmp_path.glob("*.partial")), "simulate wrote no temporary file (or finished too fast)"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert digest(out) == before
    assert list(tmp_path.glob("*.partial")) == []


def test_interrupted_replay_output_is_finished_in_place(rec, sig, tmp_path, monkeypatch, capsys):
    """Outputs with a status are renamed into place on Ctrl-C too: nothing computed is lost."""
    from svfdi_stream import replay as rp

    out = tmp_path / "out.mcap"

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(rp, "run_monitor", interrupted)
    rc, err = run_cli(capsys, "replay", rec, "--signature", sig, "-o", out)
    assert rc == 130, err
    assert read_output(out).metadata["svfdi.status"]["status"] == "interrupted"
    assert list(tmp_path.glob("*.partial")) == []


def test_replacing_removes_the_temporary_file_on_error(tmp_path):
    out = tmp_path / "a.bin"
    out.write_bytes(b"old")
    with pytest.raises(RuntimeError), safe_output.replacing(out) as tmp:
        Path(tmp).write_bytes(b"new, half")
        raise RuntimeError("boom")
    assert out.read_bytes() == b"old" and list(tmp_path.iterdir()) == [out]
    with safe_output.replacing(out) as tmp:
        Path(tmp).write_bytes(b"new")
    assert out.read_bytes() == b"new" and list(tmp_path.iterdir()) == [out]
