"""NaN and inf are gaps, not errors: a replay or a live monitor of a recording with one NaN sample (ROS 2)
or one JSON null goes to the end; the windows that held it are NaN, skipped by the tests and counted."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from svfdi_stream.cli import main
from svfdi_stream.io.output import read_output
from svfdi_stream.io.source import Recording
from svfdi_stream.io.writer import write_recording

ROOT = Path(__file__).resolve().parents[1]
REC = ROOT / "recordings" / "paper-coupled-k3-drop.mcap"
SIG = ROOT / "recordings" / "paper-coupled.signature.json"


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    if not (REC.is_file() and SIG.is_file()):
        pytest.skip("the bundled paper-coupled recording is missing")
    t, y, _ = Recording(REC).read_all()
    return t, y, Recording(REC).channels


def _replay(capsys, path: Path, *extra: str) -> tuple[int, dict, str]:
    capsys.readouterr()
    rc = main(["replay", str(path), "--signature", str(SIG), "--json", *extra])
    out = capsys.readouterr()
    return rc, (json.loads(out.out) if out.out.strip() else {}), out.err


@pytest.mark.parametrize("encoding", ["ros2-jointstate", "json"])
def test_replay_of_a_recording_with_one_nan_goes_to_the_end(clean, tmp_path, capsys, encoding):
    t, y, channels = clean
    ref_path = tmp_path / f"clean.{encoding}.mcap"
    write_recording(ref_path, t, y, channels, encoding=encoding)
    rc, ref, _ = _replay(capsys, ref_path)
    assert rc == 0 and ref["nan_windows"] == 0
    bad = y.copy()
    bad[len(y) // 4, 1] = np.nan  # one sample of one channel (JSON writes it as null)
    path = tmp_path / f"nan.{encoding}.mcap"
    write_recording(path, t, bad, channels, encoding=encoding)
    if encoding == "json":
        _, y_back, _ = Recording(path).read_all()
        assert np.isnan(y_back).sum() == 1
    rc, got, err = _replay(capsys, path, "-o", str(tmp_path / "out.mcap"))
    assert rc == 0, err
    assert "Traceback" not in err
    assert got["samples"] == ref["samples"] == len(y)
    assert got["windows"] == ref["windows"]
    # the windows that held the bad sample: about one window span's worth (span / hop), no more
    cfg = got["config"]
    assert 1 <= got["nan_windows"] <= int(np.ceil(cfg["window_s"] / cfg["hop_s"])) + 2
    # the k3 drop is still found, and the stream went on past the NaN to the end
    assert got["alarms"] and got["alarms"][0]["isolation_at_raise"][0]["parameter"] == \
        ref["alarms"][0]["isolation_at_raise"][0]["parameter"]
    out = read_output(tmp_path / "out.mcap")
    assert out.metadata["svfdi.status"]["status"] == "completed"
    assert out.metadata["svfdi.status"]["nan_windows"] == str(got["nan_windows"])
    nan_rows = ~np.isfinite(out.windows.statistic)
    assert nan_rows.sum() == got["nan_windows"]
    assert np.isnan(out.windows.hankel_sigma[nan_rows]).all()
    assert np.isfinite(out.windows.hankel_sigma[~nan_rows]).all()


def test_monitor_stdin_of_a_ros2_stream_with_one_nan_goes_to_the_end(clean, tmp_path, capsys, monkeypatch):
    t, y, channels = clean
    bad = y.copy()
    bad[len(y) // 3, 0] = np.nan
    bad[len(y) // 3 + 40, 2] = np.inf
    path = tmp_path / "nan.mcap"
    write_recording(path, t, bad, channels, encoding="ros2-jointstate")
    rc, ref, _ = _replay(capsys, path)
    assert rc == 0
    monkeypatch.setattr(sys, "stdin", SimpleNamespace(buffer=io.BytesIO(path.read_bytes())))
    capsys.readouterr()
    rc = main(["monitor", "-", "--signature", str(SIG), "--json-lines"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    lines = [json.loads(line) for line in out.out.splitlines() if line.strip()]
    summary = lines[-1]
    assert summary["event"] == "summary"
    assert summary["samples"] == len(y) and summary["windows"] == ref["windows"]
    assert summary["nan_windows"] == ref["nan_windows"] >= 1
    assert [a["raised_s"] for a in summary["alarms"]] == [a["raised_s"] for a in ref["alarms"]]
