"""Real logger timing: dropped samples bridged by interpolation, longer gaps split, streaming equals batch."""

from __future__ import annotations

import json

import numpy as np
import pytest

from svfdi_stream.cli import main
from svfdi_stream.detect.autoconfig import _spectrum
from svfdi_stream.errors import ConfigError
from svfdi_stream.io.output import read_output
from svfdi_stream.io.source import DEFAULT_MAX_GAP_PERIODS, Recording, SampleBlock, max_gap_limit
from svfdi_stream.io.writer import write_recording

SEC = 1_000_000_000


def _read(rec: Recording) -> tuple[np.ndarray, np.ndarray, list]:
    ts, ys, ev = [], [], []
    for item in rec.blocks(block_size=7):
        if isinstance(item, SampleBlock):
            ts.append(item.t_ns)
            ys.append(item.y)
        else:
            ev.append(item)
    return np.concatenate(ts), np.concatenate(ys), ev


def _twin(n: int = 600, p: int = 3, drop: float = 0.05, seed: int = 0):
    """A smooth 1 Hz signal and the same with ``drop`` of its samples lost singly (never two in a row)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.int64) * SEC + 5 * SEC
    y = np.cumsum(rng.standard_normal((n, p)), axis=0) * 0.1 + np.array([1.0, 100.0, -3.0])[:p]
    lost = np.zeros(n, bool)
    cand = rng.permutation(np.arange(1, n - 1))[: int(drop * n) * 2]
    for i in cand:
        if lost.sum() >= int(drop * n):
            break
        if not lost[i - 1] and not lost[i + 1]:
            lost[i] = True
    return t, y, lost


@pytest.mark.parametrize("encoding", ["ros2-array", "batch"])
def test_single_dropped_samples_are_bridged_to_the_twin_times(tmp_path, encoding):
    t, y, lost = _twin()
    path = tmp_path / "gappy.mcap"
    write_recording(path, t[~lost], y[~lost], ["a", "b", "c"], encoding=encoding, batch_size=13)
    rec = Recording(path)
    tb, yb, events = _read(rec)
    assert np.array_equal(tb, t), "the bridged stream has the gap-free twin's sample times"
    assert rec.bridged_samples == int(lost.sum()) == rec.bridged_intervals
    assert not [e for e in events if e.kind == "gap"]
    assert any("bridged" in e.message for e in events if e.kind == "warning")
    np.testing.assert_array_equal(yb[~lost], y[~lost])  # recorded samples untouched
    mid = 0.5 * (y[np.flatnonzero(lost) - 1] + y[np.flatnonzero(lost) + 1])
    np.testing.assert_allclose(yb[lost], mid, rtol=0, atol=1e-12)  # linear interpolation between neighbours


def test_streaming_equals_batch_with_gaps(tmp_path):
    """One sample a message and 50 a message give the same samples and the same events."""
    t, y, lost = _twin(drop=0.08, seed=3)
    keep = ~lost
    keep[200:215] = False  # a 16 s gap: split, not bridged
    out = []
    for enc in ("ros2-array", "batch"):
        path = tmp_path / f"{enc}.mcap"
        write_recording(path, t[keep], y[keep], ["a", "b", "c"], encoding=enc, batch_size=50)
        out.append(_read(Recording(path)))
    (t1, y1, e1), (t2, y2, e2) = out
    assert np.array_equal(t1, t2) and np.array_equal(y1, y2)
    assert [e.kind for e in e1 if e.kind == "gap"] == [e.kind for e in e2 if e.kind == "gap"] == ["gap"]


def test_longer_gaps_split_and_max_gap_sets_the_limit(tmp_path):
    t = np.arange(100, dtype=np.int64) * SEC
    keep = np.ones(100, bool)
    keep[50:54] = False  # a 5 s interval: 4 samples missing
    path = tmp_path / "g.mcap"
    write_recording(path, t[keep], np.ones((keep.sum(), 1)), ["a"], encoding="batch")
    default = Recording(path)
    assert default.max_gap_ns == DEFAULT_MAX_GAP_PERIODS * SEC
    _, _, ev = _read(default)
    assert [e.kind for e in ev] == ["gap"] and default.bridged_samples == 0
    wide = Recording(path, max_gap_s=5.0)
    tb, _, ev = _read(wide)
    assert not ev or all(e.kind == "warning" for e in ev)
    assert wide.bridged_samples == 4 and np.array_equal(tb, t)
    none = Recording(path, max_gap_s=0)
    _read(none)
    assert none.gaps == 1
    with pytest.raises(ConfigError, match="max-gap"):
        Recording(path, max_gap_s=-1.0)


def test_default_limit_is_a_few_periods_and_never_over_a_fraction_of_the_window():
    assert max_gap_limit(SEC, 100.0) == DEFAULT_MAX_GAP_PERIODS
    assert max_gap_limit(SEC, 16.0) == 2.0  # an eighth of a 16 s window
    assert max_gap_limit(SEC, 16.0, 6.0) == 6.0
    with pytest.raises(ConfigError, match="half"):
        max_gap_limit(SEC, 16.0, 9.0)


def test_spectrum_of_pieces_of_different_lengths():
    """Gappy data split into pieces of many lengths (the crash: shapes (11,) and (10,))."""
    rng = np.random.default_rng(1)
    pieces = [rng.standard_normal((n, 4)) for n in (20, 21, 37, 16, 400)]
    f, P = _spectrum(pieces, 1.0)
    assert f.shape == P.shape and np.all(np.isfinite(P))


def test_learn_and_replay_gappy_recording_as_its_twin(tmp_path, capsys):
    """5 % dropped samples: learn and replay give the twin's windows, at the twin's times."""
    t, y, lost = _twin(n=900, p=3, drop=0.05, seed=5)
    names = ["a", "b", "c"]
    twin, gappy = tmp_path / "twin.mcap", tmp_path / "gappy.mcap"
    write_recording(twin, t, y, names, encoding="ros2-array")
    write_recording(gappy, t[~lost], y[~lost], names, encoding="ros2-array")
    opts = ["--feature", "sv", "--rows", "4", "--cols", "40", "--rank", "3", "--hop", "5"]
    outs = []
    for rec in (twin, gappy):
        sig = tmp_path / f"{rec.stem}.sig.json"
        assert main(["learn", str(rec), "-o", str(sig), *opts]) == 0
        capsys.readouterr()
        out = tmp_path / f"{rec.stem}.out.mcap"
        assert main(["replay", str(rec), "--signature", str(sig), "--json", "-o", str(out)]) == 0
        outs.append((json.loads(capsys.readouterr().out), read_output(out), json.loads(sig.read_text())))
    (s_twin, o_twin, g_twin), (s_gap, o_gap, g_gap) = outs
    assert g_gap["provenance"]["sources"][0]["segments"] == 1
    assert g_gap["provenance"]["sources"][0]["bridged_samples"] == int(lost.sum())
    assert s_gap["windows"] == s_twin["windows"] and s_gap["samples"] == s_twin["samples"] == len(t)
    assert s_gap["bridged_samples"] == int(lost.sum()) and s_twin["bridged_samples"] == 0
    assert np.array_equal(o_gap.windows.t_ns, o_twin.windows.t_ns)
    # the same windows, to the bridged samples
    np.testing.assert_allclose(o_gap.windows.sigma, o_twin.windows.sigma, rtol=0.05, atol=0.01)
    status = o_gap.metadata["svfdi.status"]
    assert status["bridged_samples"] == str(int(lost.sum()))


def test_timing_that_cannot_support_the_window_is_one_line(tmp_path, capsys):
    t = np.arange(0, 400, dtype=np.int64) * SEC
    keep = (np.arange(400) % 20) < 12  # 12 samples, then 8 lost: a 9 s gap every 20 s
    path = tmp_path / "sparse.mcap"
    write_recording(path, t[keep], np.random.default_rng(0).standard_normal((keep.sum(), 2)), ["a", "b"])
    assert main(["learn", str(path), "-o", str(tmp_path / "s.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err
    assert "at most 12 samples (12 s) without a gap" in err and "at least 16" in err


def test_replay_of_a_recording_too_gappy_for_the_window_says_so(tmp_path, capsys):
    t, y, _ = _twin(n=600, p=3, drop=0.0)
    names = ["a", "b", "c"]
    good, sparse = tmp_path / "good.mcap", tmp_path / "sparse.mcap"
    write_recording(good, t, y, names)
    keep = (np.arange(600) % 30) < 20  # 20 s pieces between 10 s gaps
    write_recording(sparse, t[keep], y[keep], names)
    sig = tmp_path / "s.json"
    assert main(["learn", str(good), "-o", str(sig), "--feature", "sv", "--rows", "4", "--cols", "40",
                 "--rank", "3", "--hop", "5"]) == 0
    capsys.readouterr()
    assert main(["replay", str(sparse), "--signature", str(sig), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["windows"] == 0 and doc["gaps"] == 19
    assert "at most 20 s without a gap" in doc["note"] and "needs 43 s" in doc["note"]


def test_monitor_over_a_gappy_logger_is_the_same_in_any_blocks(tmp_path):
    """Bridged drops and long gaps (windows restart) give the same windows and alarms for any block size."""
    from svfdi_stream.detect.monitor import Monitor
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.process import simulate_process

    run = simulate_process(seed=8, duration_s=1200)
    path = tmp_path / "p.mcap"
    write_recording(path, run.t_ns, run.y, run.channels, encoding="ros2-array")
    sig = Signature.learn([run.y[:400]], rate_hz=1.0, channels=run.channels)
    limit = max_gap_limit(Recording(path).period_ns, sig.config.window_s)
    outs = []
    for bs in (5, 8192):
        rec = Recording(path, max_gap_s=limit)
        mon = Monitor(sig)
        stats, times, events = [], [], []
        for item in rec.blocks(block_size=bs):
            if isinstance(item, SampleBlock):
                up = mon.update(item.y, item.t_ns)
                stats.append(up.windows.statistic)
                times.append(up.windows.t_ns)
                events += [(e.kind, e.t_ns) for e in up.events]
            elif item.kind == "gap":
                mon.reset()
        assert rec.gaps >= 2 and rec.bridged_samples > 0
        outs.append((np.concatenate(times), np.concatenate(stats), events))
    assert np.array_equal(outs[0][0], outs[1][0]) and outs[0][2] == outs[1][2]
    np.testing.assert_allclose(outs[0][1], outs[1][1], rtol=1e-9)
