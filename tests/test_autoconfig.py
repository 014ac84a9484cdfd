"""Auto-configuration on the two plants it must serve (seeded): chain4 at 100 Hz with minutes of ambient
data, and a process plant with 8 mixed sensors at 1 Hz, a few hundred nominal samples and channel scales
six orders of magnitude apart.

Seeds: chain4 nominal 31; process nominal 41, fresh nominal 42-44, changed process 45.
"""

from __future__ import annotations

import numpy as np
import pytest

from svfdi_stream.detect.autoconfig import Config, auto_configure
from svfdi_stream.errors import ConfigError, DataError
from svfdi_stream.detect.monitor import Monitor
from svfdi_stream.models.plants import get_plant
from svfdi_stream.detect.signature import Signature
from svfdi_stream.models.simulate import simulate

# temperatures (K), pressures (Pa), flows (m³/s), levels (m), a valve position (%), a concentration (mol/l)
SCALES = np.array([1e-3, 2e-3, 0.5, 1.0, 3.0, 2e2, 1e3, 1e5])
OFFSETS = np.array([0.01, 0.02, 2.0, 1.5, 50.0, 300.0, 350.0, 1e5])


def process(n: int, seed: int, *, period_s: float = 40.0, scales: np.ndarray = SCALES) -> np.ndarray:
    """Two first-order lags (5 s, 20 s) and a lightly damped loop oscillation, seen by 8 sensors at 1 Hz."""
    rng = np.random.default_rng(seed)
    A = np.zeros((4, 4))
    A[0, 0], A[1, 1], A[1, 0] = np.exp(-1 / 5), np.exp(-1 / 20), 0.1
    w = 2 * np.pi / period_s
    A[2:, 2:] = 0.97 * np.array([[np.cos(w), -np.sin(w)], [np.sin(w), np.cos(w)]])
    x = np.zeros(4)
    out = np.empty((n + 200, 4))
    for k in range(n + 200):
        x = A @ x + rng.standard_normal(4)
        out[k] = x
    M = np.random.default_rng(99).standard_normal((4, 8))  # the sensor mixing is the plant's, fixed
    z = out[200:] @ M
    return (z + 0.05 * rng.standard_normal(z.shape)) * scales + OFFSETS


def test_chain4_configuration():
    y = simulate(get_plant("chain4"), duration_s=1200, seed=31).y
    cfg = auto_configure([y], rate_hz=100.0)
    assert cfg.feature == "subspace"
    assert cfg.decimate == 10  # modes up to 1.2 Hz: decimated rate 10 Hz
    slowest_period_s = 1 / 0.299
    assert 2 * cfg.rows * cfg.decimate / 100.0 >= slowest_period_s  # future + past span the slowest mode
    assert 60.0 <= cfg.window_s <= 120.0
    assert cfg.hop < cfg.span
    assert 6 <= cfg.rank <= 10  # four modes: eight states
    for word in ("feature", "decimate", "rows", "cols", "hop", "rank"):
        assert f"{word} " in cfg.reason


def test_given_options_are_kept_and_said():
    y = simulate(get_plant("chain4"), duration_s=600, seed=31).y
    cfg = auto_configure([y], rate_hz=100.0, feature="sv", decimate=5, rows=10, cols=300, rank=6, hop=50)
    assert (cfg.feature, cfg.decimate, cfg.rows, cfg.cols, cfg.rank, cfg.hop) == ("sv", 5, 10, 300, 6, 50)
    assert cfg.reason.count("given") == 6
    assert Config.from_json(cfg.to_json()) == cfg


def test_bad_and_too_short_data():
    with pytest.raises(ConfigError):
        auto_configure([np.zeros((100, 2))], rate_hz=1.0, feature="wavelet")
    with pytest.raises(DataError):
        auto_configure([np.zeros((10, 2))], rate_hz=1.0)
    with pytest.raises(ConfigError):
        Config(feature="sv", rate_hz=1.0, decimate=0, rows=2, cols=2, rank=1, hop=1)


@pytest.fixture(scope="module")
def process_signature():
    y = process(400, 41)
    return Signature.learn(y, rate_hz=1.0, channels=[f"s{i}" for i in range(8)])


def test_process_plant_configuration(process_signature):
    cfg = process_signature.config
    assert cfg.feature == "subspace" and cfg.decimate == 1
    assert 8 * cfg.rows <= 400 / 12  # pL kept small against the 400 samples
    assert cfg.window_s <= 100.0
    assert process_signature.stats["windows"] >= 16
    assert cfg.rank == 4  # the process has four states


def test_process_plant_standardises_channel_scales(process_signature):
    """The per-channel standardisation makes the features independent of the units: the same data in
    other units (scales ×1000 on half the channels) gives the same signature statistics."""
    y = process(400, 41)
    k = np.array([1e3, 1, 1e3, 1, 1e3, 1, 1e3, 1])
    other = Signature.learn((y - OFFSETS) * k + OFFSETS * k, rate_hz=1.0, channels=[f"s{i}" for i in range(8)])
    np.testing.assert_allclose(other.stats["mean"], process_signature.stats["mean"], rtol=1e-6, atol=1e-9)
    assert other.config == process_signature.config


def test_process_plant_nominal_quiet_and_change_detected(process_signature):
    t = np.arange(2000, dtype=np.int64) * 1_000_000_000
    alarms = 0
    for seed in (42, 43, 44):
        alarms += len(Monitor(process_signature).update(process(2000, seed), t).events)
    assert alarms <= 2  # at most one raise/clear pair in 100 min at 1 per 24 h (400 samples to learn from)
    # from 400 nominal samples only gross changes are seen: the loop period 40 s → 15 s is, 20 s was not
    changed = process(2000, 45, period_s=15.0)
    up = Monitor(process_signature).update(changed, t)
    assert any(e.kind == "raised" for e in up.events)


def test_a_train_of_impulses_chooses_phase_locked_singular_values():
    """Seed 32: the paper's uncoupled plant struck every 30 s; ambient runs of the same plant stay subspace."""
    plant = get_plant("paper-uncoupled")
    y = simulate(plant, duration_s=3600, seed=32, excitation="impulse", impulse_period_s=30.0).y
    cfg = auto_configure([y], rate_hz=100.0)
    assert cfg.feature == "sv" and "impulse" in cfg.reason
    assert cfg.hop_s == pytest.approx(30.0, abs=0.5)
    periods = cfg.window_s / 30.0
    assert abs(periods - round(periods)) < 0.05 and periods >= 1
    amb = simulate(plant, duration_s=3600, seed=32).y
    assert auto_configure([amb], rate_hz=100.0).feature == "subspace"


def test_impulse_check_is_scale_free_and_quiet_near_the_float_range():
    """The data-kind check gives the same verdict at 1 and 1e300 (no overflow of fourth powers, no inf / inf)."""
    import warnings

    from svfdi_stream.detect.autoconfig import _impulse_like

    rng = np.random.default_rng(0)
    y = rng.standard_normal((2000, 3))
    y[:, 2] = 0.0  # a dead channel
    spiky = y.copy()
    spiky[::200, :2] *= 50
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for data, impulse in ((y, False), (spiky, True)):
            assert _impulse_like([data]) == _impulse_like([data * 1e300])
            assert _impulse_like([data])[0] is impulse
