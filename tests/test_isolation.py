"""Fault directions, ranking, isolability and detectability (seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from svfdi_stream.errors import ConfigError
from svfdi_stream.detect.features import SingularValueFeature
from svfdi_stream.detect.isolation import (
    Directions,
    detectability,
    extract,
    isolability,
    labelled_directions,
    model_directions,
    rank_parameters,
)
from svfdi_stream.models.plants import get_plant


def _dirs(J: np.ndarray, names=None) -> Directions:
    names = tuple(names or (f"p{j}" for j in range(J.shape[1])))
    return Directions(names, J, J.copy(), ["test"] * J.shape[1], [0.05] * J.shape[1])


def test_ranking_recovers_the_parameter_and_its_drift():
    rng = np.random.default_rng(1)
    J = rng.standard_normal((8, 4))
    P = np.eye(8)
    for j in range(4):
        for drift in (-0.05, 0.2):
            hyps = rank_parameters(_dirs(J), P, drift * J[:, j])
            assert hyps[0].parameter == f"p{j}"
            assert hyps[0].score == pytest.approx(1.0)
            assert hyps[0].drift == pytest.approx(drift)
            assert [h.score for h in hyps] == sorted((h.score for h in hyps), reverse=True)


def test_ranking_in_noise_is_mostly_right():
    rng = np.random.default_rng(2)
    J = rng.standard_normal((12, 3))
    P = np.eye(12)
    hits = 0
    for _ in range(200):
        j = int(rng.integers(3))
        dev = 0.1 * J[:, j] + 0.02 * rng.standard_normal(12)
        hits += rank_parameters(_dirs(J), P, dev)[0].parameter == f"p{j}"
    assert hits >= 180


def test_isolability_flags_parallel_directions_only():
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal(6), rng.standard_normal(6)
    J = np.column_stack([a, 2.0 * a + 0.01 * b, b])
    iso = isolability(_dirs(J, ["k1", "m1", "k2"]), np.eye(6))
    assert [(x, y) for x, y, _ in iso["not_isolable"]] == [("k1", "m1")]
    assert np.asarray(iso["abs_cos"]).shape == (3, 3)


def test_detectability_reports_weak_directions():
    J = np.column_stack([np.full(4, 100.0), np.full(4, 1e-3)])
    det = detectability(_dirs(J, ["strong", "weak"]), np.eye(4), threshold=25.0)["per_parameter"]
    assert det["strong"]["reliably_detectable"] and not det["weak"]["reliably_detectable"]
    assert det["strong"]["min_detectable_drift"] == pytest.approx((5 + 1.645) / 200.0)


def test_directions_json_round_trip():
    d = _dirs(np.arange(6.0).reshape(3, 2), ["a", "b"])
    back = Directions.from_json(d.to_json())
    assert back.parameters == ("a", "b")
    np.testing.assert_array_equal(back.J, d.J)


def _make():
    return SingularValueFeature(channels=2, rows=4, cols=60, rank=3, hop=20)


def _ar(n, seed, pole):
    rng = np.random.default_rng(seed)
    e = rng.standard_normal((n, 2))
    y = np.zeros((n, 2))
    for k in range(2, n):
        y[k] = 2 * pole * np.cos(0.4) * y[k - 1] - pole**2 * y[k - 2] + e[k]
    return y


def test_labelled_directions_are_mean_differences_over_the_drift():
    nom = _ar(3000, 1, 0.9)
    fault = _ar(3000, 2, 0.95)
    f0, p0 = extract(_make, [nom])
    d = labelled_directions(_make, (f0, p0), [("pole", 0.1, fault, "rec")])
    f1, _ = extract(_make, [fault])
    np.testing.assert_allclose(d.J[:, 0], (f1.mean(0) - f0.mean(0)) / 0.1)
    assert d.parameters == ("pole",) and "rec" in d.source[0]
    with pytest.raises(ConfigError):
        labelled_directions(_make, (f0, p0), [("pole", 0.0, fault, "rec")])


def test_model_directions_with_common_random_numbers():
    plant = get_plant("chain4")

    def make():
        return SingularValueFeature(channels=4, rows=20, cols=400, rank=8, hop=200, decimate=10)

    d = model_directions(make, plant, rate_hz=100.0, duration_s=300.0, parameters=["k1", "k4", "d4"], seed=3)
    assert d.parameters == ("k1", "k4", "d4") and d.J.shape == (8, 3)
    norms = np.linalg.norm(d.J, axis=0)
    assert norms[0] > 0 and norms[1] > 0
    assert norms[2] < norms[1]  # the damper moves the normalised singular values less than the spring
    with pytest.raises(ConfigError):
        model_directions(make, plant, rate_hz=100.0, duration_s=100.0, parameters=["zz"])
