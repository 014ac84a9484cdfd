"""ERA and modal identification against definitions and the simulator's true modes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from svfdi_stream.models import era
from svfdi_stream.errors import ConfigError, DataError
from svfdi_stream.models.plants import get_plant
from svfdi_stream.models.simulate import markov_parameters, simulate


def _random_system(rng, n=6, p=2, m=2):
    z = 0.97 * np.exp(1j * rng.uniform(0.2, 2.5, n // 2))
    blocks = [np.array([[w.real, w.imag], [-w.imag, w.real]]) for w in z]
    A = np.zeros((n, n))
    for i, b in enumerate(blocks):
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = b
    T = rng.standard_normal((n, n))
    A = T @ A @ np.linalg.inv(T)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n))


def test_markov_hankel_matches_definition():
    rng = np.random.default_rng(0)
    Y = rng.standard_normal((12, 3, 2))
    H = era.markov_hankel(Y, 4, 5, shift=1)
    for i in range(4):
        for j in range(5):
            np.testing.assert_array_equal(H[i * 3:(i + 1) * 3, j * 2:(j + 1) * 2], Y[i + j + 1])


def test_realize_recovers_a_random_system():
    rng = np.random.default_rng(1)
    A, B, C = _random_system(rng)
    Y = np.array([C @ np.linalg.matrix_power(A, k) @ B for k in range(40)])
    r = era.realize(Y)
    assert r.order == 6
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(r.A)), np.sort_complex(np.linalg.eigvals(A)),
                               atol=1e-10)
    # the realisation reproduces the Markov parameters (eq. 14)
    Yr = np.array([r.C @ np.linalg.matrix_power(r.A, k) @ r.B for k in range(40)])
    np.testing.assert_allclose(Yr, Y, atol=1e-9 * np.abs(Y).max())


def test_order_from_gap():
    assert era.order_from_gap(np.array([10.0, 9.0, 1.0, 0.9, 1e-15])) == 4
    assert era.order_from_gap(np.array([10.0, 1.0, 0.9, 0.8])) == 1


def test_correlations_match_direct_sums():
    rng = np.random.default_rng(2)
    y = rng.standard_normal((300, 3))
    R = era.correlations(y, 7, refs=[0, 2])
    for k in range(8):
        direct = y[k:].T @ y[: 300 - k, [0, 2]] / (300 - k)
        np.testing.assert_allclose(R[k], direct, atol=1e-12)


@pytest.mark.parametrize("name, rate", [("paper-uncoupled", 20), ("paper-coupled", 20), ("chain4", 100)])
def test_noise_free_impulse_response(name, rate):
    plant = get_plant(name)
    sim = simulate(plant, duration_s=60, rate_hz=rate, excitation="impulse", snr_db=None)
    modes = era.identify(sim.y, 1 / rate)
    true = plant.modes()
    assert modes.kind == "impulse"
    assert len(modes) == true.frequency_hz.size
    np.testing.assert_allclose(modes.frequency_hz, true.frequency_hz, rtol=1e-3)
    np.testing.assert_allclose(modes.damping_ratio, true.damping_ratio, rtol=2e-2)
    assert np.all(modes.mac > 0.999) and np.all(modes.std_frequency_hz < 1e-6)


def test_lag_stride_is_exact_on_a_free_decay():
    # paper-uncoupled has a 0.2 % damped mode and modes 6x apart; any stride below Nyquist gives them.
    plant = get_plant("paper-uncoupled")
    Y = markov_parameters(plant, dt=0.01, count=2500)
    y = np.vstack([np.zeros((1, 3)), Y])
    for q in (1, 7, 20):
        modes = era.identify(y, 0.01, 6, kind="impulse", decimate=q)
        np.testing.assert_allclose(modes.frequency_hz, plant.modes().frequency_hz, rtol=1e-9)
        np.testing.assert_allclose(modes.damping_ratio, plant.modes().damping_ratio, rtol=1e-6)
    assert plant.modes().damping_ratio.min() < 0.002


def _mac(a, b):
    return abs(np.vdot(a, b)) ** 2 / (np.vdot(a, a).real * np.vdot(b, b).real)


def test_ambient_chain4():
    """20 min of ambient chain4 at 100 Hz and 40 dB, ten seeds.

    Frequencies within 0.5 %; damping errors within the reported 3σ for at least 38 of the 40 modes
    (measured 39: a normal error would leave 0.1 outside) and within 4σ for all.
    """
    plant = get_plant("chain4")
    true = plant.modes()
    ss = plant.state_space()
    lam, vec = np.linalg.eig(ss.A)
    true_shapes = [ss.C @ vec[:, k] for k in np.argsort(np.abs(lam)) if lam[k].imag > 0]
    ratios = []
    for seed in range(10):
        sim = simulate(plant, duration_s=1200, rate_hz=100, snr_db=40, seed=seed)
        modes = era.identify(sim.y, 0.01, channels=sim.channels)
        assert modes.kind == "ambient"
        assert len(modes) == 4, (seed, modes.frequency_hz)
        np.testing.assert_allclose(modes.frequency_hz, true.frequency_hz, rtol=5e-3)
        assert np.all(np.isfinite(modes.std_damping_ratio)) and np.all(modes.std_damping_ratio > 0)
        ratios.append(np.abs(modes.damping_ratio - true.damping_ratio) / modes.std_damping_ratio)
        for phi, est in zip(true_shapes, modes.shapes, strict=True):
            assert _mac(phi, est) > 0.99
    ratios = np.concatenate(ratios)
    assert np.sum(ratios < 3) >= 38, ratios
    assert np.all(ratios < 4), ratios


def test_to_json_schema_sorted():
    sim = simulate(get_plant("paper-coupled"), duration_s=60, rate_hz=20, excitation="impulse", snr_db=None)
    doc = json.loads(json.dumps(era.identify(sim.y, 0.05, channels=sim.channels).to_json()))
    f = [m["frequency_hz"] for m in doc["modes"]]
    assert f == sorted(f) and len(f) == 3
    assert {"frequency_hz", "damping_ratio", "shape", "mac"} <= set(doc["modes"][0])
    assert len(doc["modes"][0]["shape"]) == 3 and doc["channels"] == ["q1", "q2", "q3"]


def test_bad_input():
    y = np.random.default_rng(0).standard_normal((5000, 2))
    bad = y.copy()
    bad[10, 1] = np.nan
    with pytest.raises(DataError, match="NaN"):
        era.identify(bad, 0.01)
    bad[10, 1] = np.inf
    with pytest.raises(DataError, match="NaN or inf"):
        era.identify(bad, 0.01)
    with pytest.raises(DataError, match="too little data"):
        era.identify(y[:20], 0.01)
    with pytest.raises(DataError, match="too little data"):
        era.identify(y[:400], 0.01, kind="ambient", rows=50)
    with pytest.raises(ConfigError):
        era.identify(y, 0.0)
    const = y.copy()
    const[:, 0] = 0.0
    with pytest.raises(DataError, match="constant"):
        era.identify(const, 0.01)
    with pytest.raises(DataError):
        era.realize(np.zeros((10, 2)))


def _two_modes():
    """Two masses in a chain with modes 4x apart (0.25 and 1.0 Hz), both damped at ζ = 0.2 %."""
    from svfdi_stream.models.plants import GROUND, Element, Plant, Sensor

    elements = (Element("spring", "k1", GROUND, 0), Element("damper", "d1", GROUND, 0),
                Element("spring", "k2", 0, 1), Element("damper", "d2", 0, 1))
    values = {"m1": 1.0, "m2": 1.0, "k1": 5.319, "k2": 18.3134, "d1": 0.01447, "d2": 0.008473}
    return Plant("two-modes", ("m1", "m2"), elements, (Sensor(0), Sensor(1)), values, (0, 1))


def test_light_damping_and_modes_four_times_apart():
    """ζ = 0.2 % on both modes, 0.25 and 1.0 Hz: exact from an impulse response, calibrated from ambient data.

    Ambient, 8 seeds of 20 min at 100 Hz and 40 dB: frequencies within 0.5 %; error / jackknife std is
    roughly Student's t with 7 degrees of freedom (8 segments), so 14 of the 16 damping errors within 3 std
    and all within 5 are asked (measured 15 and 4.2).
    """
    plant = _two_modes()
    true = plant.modes()
    np.testing.assert_allclose(true.damping_ratio, 0.002, rtol=1e-3)
    np.testing.assert_allclose(true.frequency_hz, [0.25, 1.0], rtol=1e-5)
    sim = simulate(plant, duration_s=60, rate_hz=20, excitation="impulse", snr_db=None)
    modes = era.identify(sim.y, 0.05)
    np.testing.assert_allclose(modes.frequency_hz, true.frequency_hz, rtol=1e-3)
    np.testing.assert_allclose(modes.damping_ratio, true.damping_ratio, rtol=2e-2)
    ratios = []
    for seed in range(8):
        sim = simulate(plant, duration_s=1200, rate_hz=100, snr_db=40, seed=seed)
        modes = era.identify(sim.y, 0.01)
        assert len(modes) == 2, (seed, modes.frequency_hz)
        np.testing.assert_allclose(modes.frequency_hz, true.frequency_hz, rtol=5e-3)
        ratios.append(np.abs(modes.damping_ratio - true.damping_ratio) / modes.std_damping_ratio)
    ratios = np.concatenate(ratios)
    assert np.sum(ratios < 3) >= 14 and np.all(ratios < 5), ratios


def test_no_heavily_damped_twin_beside_a_lightly_damped_mode():
    # chain4 seed 119 gave a 19 %-damped pole at 0.293 Hz beside the 0.2 %-damped 0.299 Hz mode, 2.3 %
    # apart (outside the 2 % split-pole rule) but inside the twin's own half-power bandwidth
    plant = get_plant("chain4")
    sim = simulate(plant, duration_s=1200, rate_hz=100, snr_db=40, seed=119)
    modes = era.identify(sim.y, 0.01)
    assert len(modes) == 4, (modes.frequency_hz, modes.damping_ratio)
    np.testing.assert_allclose(modes.frequency_hz, plant.modes().frequency_hz, rtol=5e-3)
    assert np.all(modes.damping_ratio < 0.02)
