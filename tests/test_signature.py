"""Signature: learning, cross-fitted calibration, file format and refusals (seeded chain4 data).

Seeds: nominal 21 (20 min) and 22 (10 min, a second recording), impulse 23.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from svfdi_stream.errors import DataError, SignatureError
from svfdi_stream.models.plants import get_plant
from svfdi_stream.detect.signature import FORMAT, VERSION, Signature, calibrate_threshold, shrunk_covariance
from svfdi_stream.models.simulate import simulate

PLANT = get_plant("chain4")


@pytest.fixture(scope="module")
def nominal():
    return [simulate(PLANT, duration_s=1200, seed=21), simulate(PLANT, duration_s=600, seed=22)]


@pytest.fixture(scope="module")
def sig(nominal):
    return Signature.learn([s.y for s in nominal], rate_hz=100.0, channels=PLANT.channels,
                           sources=[{"file": "a.mcap", "sha256": "0" * 64}])


def test_learned_signature_contents(sig, nominal):
    assert sig.channels == PLANT.channels
    assert sig.config.feature == "subspace"
    d = sig.stats["dimension"]
    assert np.asarray(sig.stats["covariance"]).shape == (d, d)
    assert 0 <= sig.stats["shrinkage"] <= 1
    # overlapping windows: the effective count is the number of windows over the windows per span
    run = int(np.ceil(sig.config.span / sig.config.hop))
    assert sig.stats["effective_windows"] == pytest.approx(sig.stats["windows"] / run)
    t = sig.thresholds
    assert t["false_alarms_per_hour"] == pytest.approx(1 / 24)
    assert "cross-fitted" in t["method"]
    # no model, no labels: modal directions from the identified modes, the accumulated GLR along them
    assert sig.modal is not None and set(t["tests"]) == {"omnibus", "accumulated"}
    acc = t["tests"]["accumulated"]
    assert acc["surrogate_hours"] >= 7 and 0 < acc["held_out_hours"] <= 0.5  # of 0.5 h nominal
    # the omnibus T² is calibrated on the held-out windows and on the accumulated test's surrogate hours
    omni = t["tests"]["omnibus"]
    assert omni["surrogate_hours"] == pytest.approx(acc["surrogate_hours"])
    n_sur = round(omni["surrogate_hours"] * 3600.0 / sig.config.hop_s)
    assert 0 < omni["held_out_windows"] - n_sur <= sig.stats["windows"]
    assert omni["tail"].startswith("generalised Pareto of cluster peaks") and "bootstrap" in omni
    for name in ("omnibus", "accumulated"):
        assert t["tests"][name]["threshold"] > 0
    assert sig.provenance["sources"][0]["sha256"] == "0" * 64
    assert sig.provenance["package_version"]
    assert sig.provenance["nominal_samples"] == sum(len(s.y) for s in nominal)


def test_thresholds_are_not_calibrated_on_training_windows(nominal):
    """An in-sample threshold would sit at or below the in-sample maximum; the cross-fitted one sits above
    the held-out values' bulk and reacts to a fresh run as it would to the held-out fold."""
    sig = Signature.learn(nominal[0].y, rate_hz=100.0, channels=PLANT.channels)
    feat = sig.make_feature()
    X = feat.update(nominal[0].y)
    mu = np.asarray(sig.stats["mean"])
    E = X - mu
    in_sample = np.einsum("ij,jk,ik->i", E, sig.precision, E)
    om = sig.thresholds["tests"]["omnibus"]
    # held-out statistics (under the other fold's mean/covariance) are larger than the in-sample ones
    assert om["held_out_max"] > in_sample.max()
    assert om["threshold"] > np.quantile(in_sample, 0.99)


def test_round_trip_and_hash(sig, tmp_path):
    path = tmp_path / "sig.json"
    sig.save(path)
    back = Signature.load(path)
    assert back.to_json() == sig.to_json()
    import hashlib

    assert back.sha256 == hashlib.sha256(path.read_bytes()).hexdigest() == sig.sha256
    doc = json.loads(path.read_text())
    assert doc["format"] == FORMAT and doc["version"] == VERSION
    assert set(doc) >= {"config", "channels", "reference", "stats", "thresholds", "directions", "provenance"}
    assert doc["config"]["reason"]


@pytest.mark.parametrize("content,word", [
    ("{\"format\": \"something-else\"}", "not an svfdi signature"),
    ("not json at all", "invalid JSON"),
    ("[1, 2]", "not an svfdi signature"),
])
def test_foreign_files_are_refused_naming_the_file(tmp_path, content, word):
    path = tmp_path / "x.json"
    path.write_text(content)
    with pytest.raises(SignatureError) as err:
        Signature.load(path)
    msg = str(err.value)
    assert str(path) in msg and word in msg and "\n" not in msg


def test_newer_version_and_damage_are_refused(sig, tmp_path):
    doc = sig.to_json()
    doc["version"] = VERSION + 1
    path = tmp_path / "new.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(SignatureError, match="newer"):
        Signature.load(path)
    doc = sig.to_json()
    del doc["stats"]["covariance"]
    path.write_text(json.dumps(doc))
    with pytest.raises(SignatureError, match=r"stats\.covariance: is missing"):
        Signature.load(path)
    with pytest.raises(SignatureError, match="no such"):
        Signature.load(tmp_path / "missing.json")


def test_channels_must_match(sig):
    sig.check_channels(PLANT.channels)
    with pytest.raises(SignatureError, match="differ") as err:
        sig.check_channels(("q2", "q1", "q3", "q4"), file="r.mcap")
    assert "r.mcap" in str(err.value)
    with pytest.raises(SignatureError):
        sig.check_channels(("q1", "q2", "q3"))


def test_bad_nominal_data_are_refused():
    y = simulate(PLANT, duration_s=100, seed=1).y
    bad = y.copy()
    bad[10, 1] = np.nan
    with pytest.raises(DataError):
        Signature.learn(bad, rate_hz=100.0, channels=PLANT.channels)
    with pytest.raises(DataError):
        Signature.learn(y[:, :3], rate_hz=100.0, channels=PLANT.channels)


def test_impulse_data_choose_the_singular_values():
    sim = simulate(PLANT, duration_s=1200, seed=23, excitation="impulse")  # one impulse: free decay
    sig = Signature.learn(sim.y, rate_hz=100.0, channels=PLANT.channels)
    assert sig.config.feature == "sv"
    assert "free-decay" in sig.config.reason
    raw = Signature.learn(sim.y, rate_hz=100.0, channels=PLANT.channels, normalise="raw")
    assert raw.config.normalise == "raw"


def test_calibration_matches_a_known_tail():
    rng = np.random.default_rng(9)
    seqs = [rng.chisquare(4, 20000) for _ in range(2)]
    alpha = 1e-4
    info = calibrate_threshold(seqs, alarms_per_hour=alpha * 1000.0, windows_per_hour=1000.0, run=1)
    assert info["alpha_per_window"] == pytest.approx(alpha, rel=0.05)
    assert info["threshold"] == pytest.approx(stats.chi2.isf(alpha, 4), rel=0.15)
    lower = calibrate_threshold(seqs, alarms_per_hour=alpha * 1e4, windows_per_hour=1000.0, run=1)
    assert lower["threshold"] < info["threshold"]
    with pytest.raises(DataError):
        calibrate_threshold([np.ones(3)], alarms_per_hour=1.0, windows_per_hour=10.0, run=1)


def test_shrinkage_grows_when_windows_overlap():
    rng = np.random.default_rng(10)
    X = rng.standard_normal((200, 12))
    _, _, lam_many = shrunk_covariance(X, 200)
    _, _, lam_few = shrunk_covariance(X, 10)
    assert lam_few > lam_many
