"""``svfdi learn`` end to end on small seeded chain4 recordings made by ``svfdi simulate``.

Seeds: nominal 11 and 12 (20 min each), labelled k2/k3 -5 % recordings 13/14 (15 min), test run 15.
"""

from __future__ import annotations

import hashlib
import json

import pytest

from svfdi_stream.cli import main
from svfdi_stream.commands.learn import parse_fault_recording
from svfdi_stream.errors import ConfigError
from svfdi_stream.detect.signature import VERSION, Signature


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    d = tmp_path_factory.mktemp("learn")
    made = {}
    for name, extra in {"nom1": ["--seed", "11", "--duration", "1200"],
                        "nom2": ["--seed", "12", "--duration", "1200"],
                        "k3": ["--seed", "13", "--duration", "900", "--fault", "k3:-5%@0s"],
                        "k2": ["--seed", "14", "--duration", "900", "--fault", "k2:-5%@0s"],
                        "test_k2": ["--seed", "15", "--duration", "600", "--fault", "k2:-5%@200s"],
                        "coupled": ["--plant", "paper-coupled", "--seed", "1", "--duration", "200"]}.items():
        path = d / f"{name}.mcap"
        plant = [] if "--plant" in extra else ["--plant", "chain4"]
        assert main(["simulate", *plant, *extra, "-o", str(path)]) == 0
        made[name] = str(path)
    made["dir"] = d
    return made


def test_learn_without_options_prints_the_choice_and_writes_a_signature(recs, capsys):
    out = recs["dir"] / "sig.json"
    assert main(["learn", recs["nom1"], recs["nom2"], "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "feature=subspace" in text and "why:" in text and "decimate 10" in text
    sig = Signature.load(out)
    assert sig.channels == ("q1", "q2", "q3", "q4")
    assert sig.config.feature == "subspace" and sig.config.decimate == 10
    assert sig.directions is None
    src = sig.provenance["sources"]
    assert [s["file"] for s in src] == [recs["nom1"], recs["nom2"]]
    with open(recs["nom1"], "rb") as f:
        assert src[0]["sha256"] == hashlib.sha256(f.read()).hexdigest()
    doc = json.loads(out.read_text())
    assert doc["format"] == "svfdi-signature" and doc["version"] == VERSION
    assert doc["thresholds"]["false_alarms_per_hour"] == pytest.approx(1 / 24)
    assert "cross-fitted" in doc["thresholds"]["method"]


def test_learn_with_labelled_recordings_then_replay_isolates(recs, capsys):
    out = recs["dir"] / "sig_labelled.json"
    code = main(["learn", recs["nom1"], recs["nom2"], "--fault-recording", f"k3=-5%:{recs['k3']}",
                 "--fault-recording", f"k2=-5%:{recs['k2']}", "--false-alarms-per-hour", "0.1", "-o", str(out)])
    assert code == 0
    sig = Signature.load(out)
    assert sig.parameters == ("k3", "k2")
    assert sig.thresholds["false_alarms_per_hour"] == pytest.approx(0.1)
    capsys.readouterr()
    assert main(["replay", recs["test_k2"], "--signature", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["alarms"], "the k2 drop was not detected"
    assert rep["alarms"][0]["isolation"][0]["parameter"] == "k2"
    assert rep["alarms"][0]["isolation"][0]["drift"] < 0


def test_options_override_the_choice(recs, capsys):
    out = recs["dir"] / "sig_opts.json"
    assert main(["learn", recs["nom1"], "--decimate", "5", "--rows", "30", "--cols", "600", "--rank", "6",
                 "--hop", "100", "-o", str(out)]) == 0
    cfg = Signature.load(out).config
    assert (cfg.decimate, cfg.rows, cfg.cols, cfg.rank, cfg.hop) == (5, 30, 600, 6, 100)
    assert "given" in capsys.readouterr().out


def test_recordings_with_other_channels_are_refused(recs, capsys):
    code = main(["learn", recs["nom1"], recs["coupled"], "-o", str(recs["dir"] / "bad.json")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert recs["coupled"] in err and "channels" in err
    assert not (recs["dir"] / "bad.json").exists()


@pytest.mark.parametrize("argv,word", [
    (["--fault-recording", "k3:-5%"], "--fault-recording"),
    (["--rows", "0"], "--rows"),
    (["--false-alarms-per-hour", "0"], "--false-alarms-per-hour"),
    (["--model", "no-such-plant"], "no-such-plant"),
])
def test_bad_options_exit_2_with_one_line(recs, capsys, argv, word):
    code = main(["learn", recs["nom1"], *argv, "-o", str(recs["dir"] / "x.json")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and word in err


def test_missing_file_exits_2(recs, capsys):
    assert main(["learn", str(recs["dir"] / "none.mcap"), "-o", str(recs["dir"] / "x.json")]) == 2
    assert "none.mcap" in capsys.readouterr().err


def test_parse_fault_recording():
    assert parse_fault_recording("k3=-5%:a/b.mcap") == ("k3", pytest.approx(-0.05), "a/b.mcap")
    assert parse_fault_recording("d2=+50%:x:y.mcap") == ("d2", pytest.approx(0.5), "x:y.mcap")
    assert parse_fault_recording("k1=0.1:r.mcap")[1] == pytest.approx(0.1)
    with pytest.raises(ConfigError):
        parse_fault_recording("k1=0%:r.mcap")
