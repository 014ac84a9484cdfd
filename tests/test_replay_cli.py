"""`svfdi replay` end to end on the bundled recordings: the README's main job, its JSON contract, outputs
that agree with it, recordings written by other tools, and bad input that keeps what was computed."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.writer import Writer as Ros2Writer

from svfdi_stream.cli import main
from svfdi_stream.io import cdr
from svfdi_stream.io.output import read_output
from svfdi_stream.io.source import Recording

ROOT = Path(__file__).resolve().parents[1]
REC = ROOT / "recordings"
K2 = REC / "chain4-k2-drop.mcap"
NOMINAL = REC / "chain4-nominal.mcap"
SIG = REC / "chain4.signature.json"
ALARM_FIELDS = {"raised_s", "cleared_s", "onset_s", "statistic", "isolation_at_raise", "isolation"}


def replay_json(capsys, *args: str) -> tuple[int, dict, str]:
    rc = main(["replay", *map(str, args), "--json"])
    out, err = capsys.readouterr()
    return rc, json.loads(out), err


@pytest.fixture(scope="module")
def k2_summary(tmp_path_factory):
    """The README's main job, as JSON, with an output recording."""
    out = tmp_path_factory.mktemp("replay") / "out.mcap"
    proc = subprocess.run([sys.executable, "-m", "svfdi_stream", "replay", str(K2), "--signature", str(SIG),
                           "--json", "-o", str(out)], capture_output=True, text=True, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # no progress bar when stderr is not a terminal, no warnings
    return json.loads(proc.stdout), out


def test_manifest_describes_every_bundled_file():
    manifest = json.loads((REC / "manifest.json").read_text())
    listed = {Path(e["file"]).name for e in manifest["recordings"] + manifest["signatures"]}
    bundled = {p.name for p in REC.iterdir() if p.suffix in (".mcap", ".json") and p.name != "manifest.json"}
    assert listed == bundled
    encodings = {e["encoding"] for e in manifest["recordings"]}
    assert {"batch", "ros2-jointstate"} <= encodings


def test_bundled_recording_remakes_from_its_manifest_command(tmp_path):
    """The manifest's command, rerun, gives the same samples as the bundled file (seeded simulator)."""
    sys.path.insert(0, str(REC))
    try:
        import remake
    finally:
        sys.path.pop(0)
    entry = next(e for e in remake.load_manifest()["recordings"] if e["file"].endswith("chain4-nominal.mcap"))
    argv = remake.argv_of(entry["command"].replace(entry["file"], str(tmp_path / "again.mcap")))
    subprocess.run(argv, cwd=ROOT, check=True, capture_output=True)
    t0, y0, _ = Recording(NOMINAL).read_all()
    t1, y1, _ = Recording(tmp_path / "again.mcap").read_all()
    np.testing.assert_array_equal(t0, t1)
    # Same seed, same draws: equal to the round-off of the linear algebra (LAPACK/BLAS builds differ
    # in the last bits); a different seed or configuration differs by the signal's own size.
    np.testing.assert_allclose(y1, y0, rtol=0, atol=1e-12 * np.abs(y0).max())


def test_main_job_detects_and_isolates_the_k2_drop(k2_summary):
    summary, _ = k2_summary
    assert {"samples", "windows", "first_alarm_s", "config", "alarms"} <= set(summary)
    assert summary["samples"] == 60_000
    assert summary["config"]["rows"] >= 1 and summary["config"]["rank"] >= 1
    assert len(summary["alarms"]) == 1, summary["alarms"]
    alarm = summary["alarms"][0]
    assert set(alarm) == ALARM_FIELDS
    onset = json.loads((REC / "manifest.json").read_text())["recordings"][1]["onset_s"]
    assert onset < alarm["raised_s"] <= onset + 120  # within two minutes of the drop
    assert summary["first_alarm_s"] == alarm["raised_s"]
    assert alarm["cleared_s"] is None  # the drop persists to the end
    best = alarm["isolation"][0]
    assert set(best) == {"parameter", "score", "drift"}
    assert best["parameter"] == "k2"
    assert -0.065 <= best["drift"] <= -0.035
    scores = [h["score"] for h in alarm["isolation"]]
    assert scores == sorted(scores, reverse=True)


def test_output_recording_agrees_with_the_json(k2_summary):
    summary, out = k2_summary
    got = read_output(out)
    assert len(got.windows.t_ns) == summary["windows"]
    assert got.windows.sigma.shape == (summary["windows"], summary["config"]["rank"])
    assert np.all(np.diff(got.windows.t_ns) > 0)
    raised = [a for a in got.alarms if a.kind == "raised"]
    assert len(raised) == 1
    assert raised[0].isolation[0].parameter == summary["alarms"][0]["isolation_at_raise"][0]["parameter"]
    assert any("k2" in entry["message"] for entry in got.log)  # the foxglove.Log copy of the alarm
    assert got.metadata["svfdi.status"]["status"] == "completed"
    meta = got.metadata["svfdi"]
    assert "signature_sha256" in json.dumps(meta) or any("sha" in k for k in meta)


def test_a_replay_without_window_outputs_skips_the_hankel_sigma_and_says_the_same(k2_summary, monkeypatch,
                                                                                   capsys):
    """No output records windows (no -o, Rerun or Foxglove): the data-Hankel σ of every window is not
    computed, and the summary is that of the replay with an output MCAP, whose windows carry it."""
    from svfdi_stream.detect.monitor import Monitor

    skipped = []
    real = Monitor.skip_hankel_sigma
    monkeypatch.setattr(Monitor, "skip_hankel_sigma", lambda self: (skipped.append(self), real(self))[1])
    rc, summary, _ = replay_json(capsys, K2, "--signature", SIG)
    assert rc == 0 and len(skipped) == 1 and skipped[0].hankel_rank == 0
    assert summary == k2_summary[0]
    hs = read_output(k2_summary[1]).windows.hankel_sigma
    assert hs.shape == (summary["windows"], summary["config"]["rank"]) and np.isfinite(hs).all()


def test_nominal_recording_raises_no_alarm(capsys):
    rc, summary, _ = replay_json(capsys, NOMINAL, "--signature", SIG)
    assert rc == 0
    assert summary["alarms"] == [] and summary["first_alarm_s"] is None
    assert summary["windows"] > 10


def test_human_summary_names_the_parameter(capsys):
    assert main(["replay", str(K2), "--signature", str(SIG)]) == 0
    out = capsys.readouterr().out
    assert "1 alarm(s)" in out and "k2" in out


def _robot_recording(path: Path, t_ns: np.ndarray, y: np.ndarray, names: tuple[str, ...]) -> None:
    """JointState as a robot's logger writes it: mcap_ros2's writer, one message per sample."""
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/JointState", cdr.JOINT_STATE_DEF)
        for k in range(len(t_ns)):
            s = int(t_ns[k])
            w.write_message("/joint_states", schema, {
                "header": {"stamp": {"sec": s // 10**9, "nanosec": s % 10**9}, "frame_id": "base"},
                "name": list(names), "position": y[k].tolist(), "velocity": [], "effort": []},
                log_time=s + 120_000, publish_time=s, sequence=k)
        w.finish()


def test_ros2_jointstate_from_another_writer_replays_like_the_batch_file(tmp_path, capsys):
    rec = Recording(K2)
    t, y, _ = rec.read_all()
    robot = tmp_path / "robot.mcap"
    epoch = 1_765_800_000 * 10**9  # a robot's clock (a zero header stamp means "unset" in ROS)
    _robot_recording(robot, t + epoch, y, rec.channels)
    rc_a, a, _ = replay_json(capsys, K2, "--signature", SIG, "-o", tmp_path / "a.mcap")
    rc_b, b, _ = replay_json(capsys, robot, "--signature", SIG, "-o", tmp_path / "b.mcap")
    assert rc_a == rc_b == 0
    a.pop("recording", None), b.pop("recording", None)
    assert a == b
    sa, sb = read_output(tmp_path / "a.mcap").windows, read_output(tmp_path / "b.mcap").windows
    np.testing.assert_array_equal(sa.sigma, sb.sigma)
    np.testing.assert_array_equal(sa.t_ns + epoch, sb.t_ns)


def _finished(path: Path) -> bool:
    """An MCAP with its footer and summary: readers see it complete."""
    with open(path, "rb") as f:
        return make_reader(f).get_summary() is not None


def test_truncated_recording_replays_what_is_readable_and_finishes_the_output(tmp_path, capsys):
    bad = tmp_path / "cut.mcap"
    data = K2.read_bytes()
    bad.write_bytes(data[: int(len(data) * 0.7)])
    out = tmp_path / "out.mcap"
    rc = main(["replay", str(bad), "--signature", str(SIG), "--json", "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 2
    summary = json.loads(captured.out)
    assert 0 < summary["samples"] < 60_000
    assert summary["alarms"], "the alarm raised before the damage is kept"
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "damaged from byte" in err[0]
    assert "Traceback" not in captured.err
    assert _finished(out)
    got = read_output(out)
    assert len(got.windows.t_ns) == summary["windows"]
    assert got.metadata["svfdi.status"]["status"] == "failed"
    assert "damaged from byte" in got.metadata["svfdi.status"]["detail"]


def test_channels_differing_from_the_signature_are_refused(capsys):
    rc = main(["replay", str(REC / "paper-coupled-k3-drop.mcap"), "--signature", str(SIG)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "paper-coupled-k3-drop.mcap" in err[0] and "channels" in err[0]


@pytest.mark.parametrize("text", ['{"format": "something-else"}', "not json", '[1, 2]'])
def test_a_file_that_is_not_a_signature_is_refused(tmp_path, capsys, text):
    sig = tmp_path / "sig.json"
    sig.write_text(text)
    rc = main(["replay", str(K2), "--signature", str(sig)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(sig) in err[0]


def test_a_signature_of_a_newer_version_is_refused(tmp_path, capsys):
    doc = json.loads(SIG.read_text())
    from svfdi_stream.detect.signature import VERSION

    doc["version"] = VERSION + 1
    sig = tmp_path / "newer.json"
    sig.write_text(json.dumps(doc))
    rc = main(["replay", str(K2), "--signature", str(sig)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(sig) in err[0] and "version" in err[0]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_realtime_replay_finishes_its_output(tmp_path, sig):
    out = tmp_path / "out.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "svfdi_stream", "replay", str(K2), "--signature", str(SIG),
                             "--realtime", "--speed", "40", "--json", "-o", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    # the output opens (under its temporary name, renamed when finished) once the replay runs
    while not list(tmp_path.glob("out.mcap.*.partial")) and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(2.0)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    summary = json.loads(stdout)
    assert 0 < summary["samples"] < 60_000  # stopped part-way, at 40x real time
    assert _finished(out)
    got = read_output(out)
    assert len(got.windows.t_ns) == summary["windows"]
    assert got.metadata["svfdi.status"]["status"] == "interrupted"


def _unnamed_array_recording(path: Path, t_ns: np.ndarray, y: np.ndarray) -> None:
    """Float64MultiArray without channel names (no metadata, an empty dimension label)."""
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef("std_msgs/msg/Float64MultiArray", cdr.FLOAT64_MULTI_ARRAY_DEF)
        p = y.shape[1]
        for k in range(len(t_ns)):
            msg = {"layout": {"dim": [{"label": "", "size": p, "stride": p}], "data_offset": 0},
                   "data": y[k].tolist()}
            w.write_message("/arr", schema, msg, log_time=int(t_ns[k]))
        w.finish()


def test_channels_option_names_an_unnamed_array_recording(tmp_path, capsys):
    rec = Recording(NOMINAL)
    t, y, _ = rec.read_all()
    path = tmp_path / "unnamed.mcap"
    _unnamed_array_recording(path, t + 10**18, y)
    rc = main(["replay", str(path), "--signature", str(SIG)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "unnamed.mcap" in err[0]  # no names: refused, not guessed
    rc_a, a, _ = replay_json(capsys, NOMINAL, "--signature", SIG)
    rc_b, b, _ = replay_json(capsys, path, "--signature", SIG, "--channels", ",".join(rec.channels))
    assert rc_a == rc_b == 0
    a.pop("recording"), b.pop("recording")
    assert a == b


def test_field_option_reads_another_jointstate_array(tmp_path, capsys):
    rec = Recording(NOMINAL)
    t, y, _ = rec.read_all()
    path = tmp_path / "velocity.mcap"
    epoch = 1_765_800_000 * 10**9
    with open(path, "wb") as f:  # the plant outputs in JointState.velocity, noise in position
        w = Ros2Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/JointState", cdr.JOINT_STATE_DEF)
        noise = np.random.default_rng(5).standard_normal(y.shape)
        for k in range(len(t)):
            s = int(t[k]) + epoch
            w.write_message("/joint_states", schema, {
                "header": {"stamp": {"sec": s // 10**9, "nanosec": s % 10**9}, "frame_id": ""},
                "name": list(rec.channels), "position": noise[k].tolist(), "velocity": y[k].tolist(),
                "effort": []}, log_time=s)
        w.finish()
    rc_a, a, _ = replay_json(capsys, NOMINAL, "--signature", SIG)
    rc_b, b, _ = replay_json(capsys, path, "--signature", SIG, "--field", "velocity")
    assert rc_a == rc_b == 0
    a.pop("recording"), b.pop("recording")
    assert a == b
