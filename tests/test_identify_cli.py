"""`svfdi identify` end to end through the dispatcher, on small simulated recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from svfdi_stream.cli import main
from svfdi_stream.io.writer import write_recording
from svfdi_stream.models.plants import get_plant
from svfdi_stream.models.simulate import simulate


@pytest.fixture(scope="module")
def impulse_recording(tmp_path_factory):
    sim = simulate(get_plant("paper-coupled"), duration_s=60, rate_hz=20, excitation="impulse", snr_db=None)
    path = tmp_path_factory.mktemp("identify") / "impulse.mcap"
    write_recording(path, sim.t_ns, sim.y, sim.channels, topic="/plant/outputs")
    return path


def test_json_modes_match_the_plant(impulse_recording, capsys):
    assert main(["identify", str(impulse_recording), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    true = get_plant("paper-coupled").modes()
    f = np.array([m["frequency_hz"] for m in doc["modes"]])
    z = np.array([m["damping_ratio"] for m in doc["modes"]])
    np.testing.assert_allclose(f, true.frequency_hz, rtol=1e-3)
    np.testing.assert_allclose(z, true.damping_ratio, rtol=2e-2)
    assert doc["kind"] == "impulse" and doc["channels"] == ["q1", "q2", "q3"] and doc["samples"] == 1200
    for m in doc["modes"]:
        assert {"shape", "mac", "mac_out", "mpc", "emac", "std_damping_ratio"} <= set(m)
        assert m["mpc"] > 0.99 and m["emac"] > 0.99 and len(m["shape"]) == 3


def test_text_output_and_order(impulse_recording, capsys):
    assert main(["identify", str(impulse_recording), "--topic", "/plant/outputs", "--order", "6"]) == 0
    out = capsys.readouterr().out
    assert "ERA order 6" in out and "MPC" in out and "EMAC" in out
    # the three coupled modes, 0.8715, 2.0974 and 4.9030 rad/s, in Hz
    for w in (0.8715, 2.0974, 4.9030):
        assert f"{w / (2 * np.pi):.4f}" in out


def test_ambient_recording_with_uncertainty(tmp_path, capsys):
    plant = get_plant("chain4")
    sim = simulate(plant, duration_s=600, rate_hz=100, snr_db=40, seed=3)
    path = tmp_path / "ambient.mcap"
    write_recording(path, sim.t_ns, sim.y, sim.channels)
    assert main(["identify", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "ambient" and "jackknife" in doc["uncertainty"]
    f = np.array([m["frequency_hz"] for m in doc["modes"]])
    np.testing.assert_allclose(f, plant.modes().frequency_hz, rtol=5e-3)
    assert all(m["std_damping_ratio"] is not None and m["std_damping_ratio"] > 0 for m in doc["modes"])


def _bad(tmp_path, name, t_ns, y):
    path = tmp_path / name
    write_recording(path, t_ns, y, ("q1", "q2"))
    return path


def test_nan_and_short_recordings_are_one_line_errors(tmp_path, capsys):
    rng = np.random.default_rng(0)
    y = rng.standard_normal((3000, 2))
    t = np.arange(3000, dtype=np.int64) * 10_000_000
    y[100, 1] = np.nan
    nan_path = _bad(tmp_path, "nan.mcap", t, y)
    short_path = _bad(tmp_path, "short.mcap", t[:20], rng.standard_normal((20, 2)))
    for path, what in ((nan_path, "NaN"), (short_path, "too little data")):
        assert main(["identify", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(path) in err and what in err, err
        assert "Traceback" not in err


def test_missing_file_and_bad_order(tmp_path, impulse_recording, capsys):
    missing = tmp_path / "none.mcap"
    assert main(["identify", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err
    assert main(["identify", str(impulse_recording), "--order", "0"]) == 2
    assert "--order" in capsys.readouterr().err
    assert main(["identify", str(impulse_recording), "--order", "1000"]) == 2
    assert "field --order: order 1000 outside" in capsys.readouterr().err
    assert main(["identify", str(impulse_recording), "--topic", "/nope"]) == 2
    assert "/nope" in capsys.readouterr().err


def test_a_gap_leaves_the_longest_stretch(tmp_path, capsys):
    plant = get_plant("chain4")
    sim = simulate(plant, duration_s=600, rate_hz=100, snr_db=40, seed=4)
    t = sim.t_ns.copy()
    t[10000:] += 5_000_000_000  # 5 s of nothing after 100 s
    path = tmp_path / "gap.mcap"
    write_recording(path, t, sim.y, sim.channels)
    assert main(["identify", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["samples"] == 50000 and "1 gap(s)" in doc["note"]
    f = np.array([m["frequency_hz"] for m in doc["modes"]])
    np.testing.assert_allclose(f, plant.modes().frequency_hz, rtol=5e-3)
