"""The process-plant feature, its auto-choice, channel isolation, the pump-loop simulator and the scorers."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from svfdi_stream.cli import main
from svfdi_stream.detect.autoconfig import auto_configure
from svfdi_stream.detect.monitor import Monitor
from svfdi_stream.detect.process import ProcessFeature, fit_process_reference
from svfdi_stream.detect.signature import Signature
from svfdi_stream.io.writer import write_recording
from svfdi_stream.models.process import CHANNELS, Anomaly, simulate_process

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "process.py"


def _bench():
    spec = importlib.util.spec_from_file_location("process_bench", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["process_bench"] = mod
    spec.loader.exec_module(mod)
    return mod


def _naive(x: np.ndarray, ref, L: int) -> np.ndarray:
    """The feature straight from the definition: stacked samples, PCA T² and SPE, window means."""
    z = (x - ref.mean) / ref.scale
    rows = [np.concatenate([z[t - j] for j in range(L)]) for t in range(L - 1, len(z))]
    H = np.array(rows)
    P, lam = ref.components, ref.eigenvalues
    t2 = np.array([np.sum((P.T @ h) ** 2 / lam) for h in H])
    spe = np.array([np.sum((h - P @ (P.T @ h)) ** 2) for h in H])
    return np.log([t2.mean() / ref.t2_mean, spe.mean() / ref.spe_mean])


def test_feature_matches_the_definition_and_streaming_equals_batch():
    rng = np.random.default_rng(4)
    nominal = rng.standard_normal((300, 3)) * [1.0, 10.0, 0.01] + [5.0, 200.0, -1.0]
    ref = fit_process_reference([nominal], rows=3)
    y = rng.standard_normal((120, 3)) * [1.0, 10.0, 0.01] + [5.0, 200.0, -1.0]
    batch = ProcessFeature(channels=3, rows=3, cols=18, hop=4, reference=ref)
    fb = batch.update(y)
    ends = batch.end_index.copy()
    stream = ProcessFeature(channels=3, rows=3, cols=18, hop=4, reference=ref)
    fs = np.vstack([stream.update(y[i:i + 7]) for i in range(0, len(y), 7)])
    np.testing.assert_allclose(fs, fb, rtol=1e-12, atol=1e-12)
    for k in (0, len(fb) - 1):
        e = int(ends[k])
        np.testing.assert_allclose(fb[k], _naive(y[e - 19:e + 1], ref, 3), rtol=1e-9)


def test_auto_chooses_process_on_a_process_plant_and_subspace_on_vibration():
    run = simulate_process(seed=11)
    cfg = auto_configure([run.y[:400]], rate_hz=1.0)
    assert cfg.feature == "process" and "operating levels" in cfg.reason
    rng = np.random.default_rng(0)
    # a lightly damped oscillation about zero (a structure's vibration)
    a1, a2 = 2 * 0.99 * np.cos(2 * np.pi * 0.05), -0.99 ** 2
    x = np.zeros((4000, 2))
    e = rng.standard_normal((4000, 2))
    for k in range(2, 4000):
        x[k] = a1 * x[k - 1] + a2 * x[k - 2] + e[k]
    cfg = auto_configure([x], rate_hz=10.0)
    assert cfg.feature == "subspace" and "swing about zero" in cfg.reason


def test_an_alarm_names_the_channels_that_moved_in_their_units():
    valve = Anomaly("valve", 600.0, 900.0, 1.0)
    run = simulate_process(seed=2, anomalies=[valve], drop_rate=0.0, long_gaps=0, duration_s=1000)
    sig = Signature.learn([run.y[:400]], rate_hz=1.0, channels=run.channels)
    assert sig.config.feature == "process"
    mon = Monitor(sig)
    mon.update(run.y, run.t_ns)
    alarms = mon.summary(int(run.t_ns[0]))["alarms"]
    assert alarms and 600 <= alarms[0]["raised_s"] <= 660
    moved = {c["channel"]: c for c in alarms[0]["channels"]}
    assert set(moved) == set(CHANNELS)
    top = alarms[0]["channels"][0]
    assert top["channel"] in ("flow", "p_valve", "current", "p_out")
    # the valve closed by 60 %: the flow fell by tens of L/min (nominal ~85 L/min, noise 0.6)
    assert moved["flow"]["shift"] < -20.0 and moved["flow"]["score"] > 10


def test_signature_of_the_process_feature_round_trips(tmp_path):
    run = simulate_process(seed=3)
    sig = Signature.learn([run.y[:400]], rate_hz=1.0, channels=run.channels)
    sig.save(tmp_path / "s.json")
    back = Signature.load(tmp_path / "s.json")
    f1, f2 = sig.make_feature().update(run.y[400:600]), back.make_feature().update(run.y[400:600])
    np.testing.assert_array_equal(f1, f2)
    assert back.thresholds["tests"]["cusum"]["cap"] == pytest.approx(back.thresholds["tests"]["cusum"]["threshold"])


def test_replay_json_has_channels_and_bridged_counts(tmp_path, capsys):
    run = simulate_process(seed=6, anomalies=[Anomaly("valve", 600.0, 800.0, 1.0)], duration_s=900)
    rec, first = tmp_path / "r.mcap", tmp_path / "f.mcap"
    write_recording(rec, run.t_ns, run.y, run.channels, encoding="ros2-array")
    write_recording(first, run.t_ns[:400], run.y[:400], run.channels, encoding="ros2-array")
    assert main(["learn", str(first), "-o", str(tmp_path / "s.json")]) == 0
    assert "feature process" in capsys.readouterr().out
    assert main(["replay", str(rec), "--signature", str(tmp_path / "s.json"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["bridged_samples"] > 0
    alarm = doc["alarms"][0]
    assert {"channel", "shift", "score"} <= set(alarm["channels"][0]) and alarm["channels_at_raise"]


def test_nab_scorer_follows_the_rules():
    b = _bench()
    cp = np.array([100.0, 300.0])
    # detections at each window's start: the perfect score
    perfect = b.nab_raw(cp, np.array([70.0, 270.0]), 0.0, 1000.0)
    assert b.nab_normalised([perfect]) == pytest.approx(100.0)
    assert b.nab_normalised([b.nab_raw(cp, np.array([]), 0.0, 1000.0)]) == pytest.approx(0.0)
    # a detection at a window's end scores sigma(0) = 0; later ones in the same window do not count
    end = b.nab_raw(cp[:1], np.array([130.0]), 0.0, 1000.0)
    assert end["score"] == pytest.approx(0.0) and end["tp"] == 1
    # a false positive long after a window costs A_FP; before any window, A_FP as well
    late = b.nab_raw(cp[:1], np.array([70.0, 900.0]), 0.0, 1000.0)
    assert late["score"] == pytest.approx(1.0 - 0.11)
    early = b.nab_raw(cp[:1], np.array([10.0, 70.0]), 0.0, 1000.0)
    assert early["score"] == pytest.approx(1.0 - 0.11)
    c = b.outlier_counts(np.array([1, 1, 0, 0], bool), np.array([1, 0, 1, 0], bool))
    assert b.outlier_scores(c)["f1"] == pytest.approx(0.5)


def test_process_benchmark_quick_subset(tmp_path):
    b = _bench()
    assert b.main(["--quick", "-o", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "process.json").read_text())
    row = doc["table"]["auto"]
    assert doc["quick"] and row["experiments"] == 4 and row["errors"] == 0
    # the quick subset measured NAB ~35, F1 ~0.74; far below that means the detector broke
    assert row["f1"] > 0.5 and row["nab"] > 15
    assert "| NAB | F1 |" in (tmp_path / "process.md").read_text()


@pytest.mark.parametrize("field, value, words", [
    ("eigenvalues", lambda v: [-1.0] + v[1:], "reference.eigenvalues"),
    ("components", lambda v: [row[:-1] for row in v], "reference.components"),
    ("spe_mean", lambda v: 0.0, "reference.spe_mean"),
])
def test_a_damaged_process_signature_is_one_line(tmp_path, field, value, words):
    from svfdi_stream.detect import signature_schema
    from svfdi_stream.errors import SignatureError

    run = simulate_process(seed=3)
    sig = Signature.learn([run.y[:400]], rate_hz=1.0, channels=run.channels)
    doc = sig.to_json()
    signature_schema.validate(json.loads(json.dumps(doc)))  # as learned: passes
    doc["reference"][field] = value(doc["reference"][field])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(SignatureError) as err:
        Signature.load(bad)
    assert str(bad) in str(err.value) and words in str(err.value)
