"""The accumulated GLR against a reference written from its definition; streaming equals batch."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from svfdi_stream.detect.accumulate import AccumulatedGLR, candidate_lengths, long_run_variance, whitening
from svfdi_stream.errors import ConfigError

GROUPS = [[0], [1], [0, 1, 2]]
LENGTHS = np.array([1, 3, 8])


def _naive(w, groups, lengths, lrv, bias, clip):
    """s_t = max over ℓ ≤ t and groups of -ln P(χ²(k) ≥ Σ_c mean_ℓ(w_c)² / (γ_c(ℓ)/ℓ + b_c))."""
    w = np.clip(w, -clip, clip)
    out = []
    for t in range(len(w)):
        best = -np.inf
        for i, ell in enumerate(lengths):
            if t + 1 < ell:
                continue
            m = w[t + 1 - ell:t + 1].mean(axis=0)
            for g in groups:
                v = lrv[i, g] / ell + bias[g]
                best = max(best, -stats.chi2.logsf(np.sum(m[g] ** 2 / v), len(g)))
        out.append(best if np.isfinite(best) else 0.0)
    return np.array(out)


def _acc(clip=None):
    rng = np.random.default_rng(3)
    lrv = rng.uniform(0.5, 3.0, (len(LENGTHS), 3))
    bias = rng.uniform(0.0, 0.1, 3)
    return AccumulatedGLR(groups=GROUPS, lengths=LENGTHS, lrv=lrv, bias_var=bias, clip=clip), lrv, bias


def test_matches_the_definition_and_streaming_equals_batch():
    rng = np.random.default_rng(0)
    w = rng.standard_normal((40, 3)) + np.r_[np.zeros(20), np.full(20, 0.8)][:, None] * [1, 0, 0.5]
    clip = np.array([2.0, 5.0, 5.0])
    acc, lrv, bias = _acc(clip)
    batch = acc.update(w)
    np.testing.assert_allclose(batch, _naive(w, GROUPS, LENGTHS, lrv, bias, clip), rtol=1e-10)
    acc2, _, _ = _acc(clip)
    parts = np.concatenate([acc2.update(w[a:b]) for a, b in ((0, 1), (1, 7), (7, 7), (7, 33), (33, 40))])
    np.testing.assert_allclose(parts, batch, rtol=1e-12)
    assert set(acc.last_length) <= set(LENGTHS.tolist())
    # JSON round trip gives the same test
    again = AccumulatedGLR.from_json(acc.to_json())
    np.testing.assert_allclose(again.update(w), batch, rtol=1e-12)


def test_long_run_variance_of_white_and_of_correlated_sequences():
    rng = np.random.default_rng(1)
    white = [rng.standard_normal((20000, 2))]
    lengths = np.array([1, 10, 50])
    np.testing.assert_allclose(long_run_variance(white, lengths), 1.0, atol=0.1)
    # a moving sum of 10 white values: Var(sum of ℓ) / ℓ grows towards 10² / 10 ... = 10 for ℓ ≫ 10
    e = rng.standard_normal(40000)
    ma = np.convolve(e, np.ones(10), mode="valid")[:, None] / np.sqrt(10)
    g = long_run_variance([ma], np.array([1, 200]))[:, 0]
    assert g[0] == pytest.approx(1.0, abs=0.1) and g[1] == pytest.approx(10.0 * (1 - 10 / 200 * 0.5), rel=0.15)


def test_whitening_gives_identity_covariance_per_group():
    rng = np.random.default_rng(2)
    A = rng.standard_normal((6, 6))
    C = A @ A.T + np.eye(6)
    P = np.linalg.inv(C)
    J = rng.standard_normal((6, 3))
    W = whitening(J, P, [[0], [1, 2]])
    np.testing.assert_allclose(W.T @ C @ W, np.block([[np.eye(1), W[:, :1].T @ C @ W[:, 1:]],
                                                      [W[:, 1:].T @ C @ W[:, :1], np.eye(2)]]), atol=1e-10)


def test_candidate_lengths_and_bad_parameters():
    assert candidate_lengths(1.0)[0] == 1 and candidate_lengths(1.0)[-1] == 600
    assert list(candidate_lengths(100.0)) == sorted(set(candidate_lengths(100.0)))
    with pytest.raises(ConfigError):
        AccumulatedGLR(groups=[[5]], lengths=LENGTHS, lrv=np.ones((3, 3)), bias_var=np.zeros(3))
    with pytest.raises(ConfigError):
        AccumulatedGLR(groups=[[0]], lengths=LENGTHS, lrv=np.ones((2, 3)), bias_var=np.zeros(3))
