"""The accumulated GLR against a reference written from its definition; streaming equals batch."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special, stats

from svfdi_stream.detect.accumulate import (AccumulatedGLR, candidate_lengths, chi2_evidence, chi2_evidence_one,
                                            long_run_variance, whitening)
from svfdi_stream.errors import ConfigError

GROUPS = [[0], [1], [0, 1, 2]]
LENGTHS = np.array([1, 3, 8])


def _naive(w, groups, lengths, lrv, bias, clip, ts=None):
    """s_t = max over ℓ ≤ t and groups of -ln P(χ²(k) ≥ Σ_c mean_ℓ(w_c)² / (γ_c(ℓ)/ℓ + b_c)) (at ``ts``)."""
    w = np.clip(w, -clip, clip)
    out = []
    for t in (range(len(w)) if ts is None else ts):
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


def test_long_streams_equal_the_definition_across_buffer_moves():
    """More windows than one vectorised step (the cumulative sums move in their buffer), fed in odd
    pieces and as one batch: both equal the definition, with the winning length and hypothesis."""
    rng = np.random.default_rng(5)
    groups, lengths = [[0], [1, 2], [0, 1, 2]], np.array([2, 7, 40, 300])
    lrv = rng.uniform(0.5, 3.0, (len(lengths), 3))
    bias = rng.uniform(0.0, 0.02, 3)
    n = 5000
    w = rng.standard_normal((n, 3)) + (np.arange(n) >= 4000)[:, None] * [0.0, 1.0, -0.6]
    acc = AccumulatedGLR(groups=groups, lengths=lengths, lrv=lrv, bias_var=bias)
    batch = acc.update(w)
    cuts = np.r_[0, np.sort(rng.choice(np.arange(1, n), 60, replace=False)), n]
    acc.reset()
    parts = [acc.update(w[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    np.testing.assert_allclose(np.concatenate(parts), batch, rtol=1e-12)
    ts = [0, 1, 6, 7, 39, 299, 2047, 2048, 2049, 2400, 4095, 4096, 4100, 4200, 4999]
    np.testing.assert_allclose(batch[ts], _naive(w, groups, lengths, lrv, bias, np.inf, ts), rtol=1e-10)
    assert batch[4999] > 10 and np.median(batch[:4000]) < 3
    acc.reset()
    acc.update(w)
    assert acc.last_length[0] == 0 and acc.last_length[1] == 2  # no 1-window length: the first window has none
    assert batch[0] == 0.0 and acc.last_length[4999] == 300 and acc.last_group[4999] in (1, 2)


def test_evidence_of_a_large_change_stays_finite_and_grows():
    """-ln P(χ² ≥ x) where the tail probability underflows (x beyond ~1500): finite and increasing, so a
    large change cannot read as no evidence; equal to scipy's where that is finite."""
    for k in (1, 2, 3, 6, 10):
        x = np.array([0.0, 0.5, 3.0, 30.0, 300.0, 1200.0])
        np.testing.assert_allclose(chi2_evidence(x, k), -stats.chi2.logsf(x, k), rtol=1e-10, atol=1e-12)
        big = chi2_evidence(np.array([1e3, 2e3, 5e3, 1e5]), k)
        assert np.all(np.isfinite(big)) and np.all(np.diff(big) > 0)
        # across the switch to the asymptotic branch (the tail underflows near x = 1490) the evidence keeps
        # growing by about Δx / 2 per step, without a jump
        steps = np.diff(chi2_evidence(np.arange(1300.0, 1700.0, 10.0), k))
        np.testing.assert_allclose(steps, 5.0, atol=0.1)
    acc, _, _ = _acc()
    out = acc.update(np.full((10, 3), 1e4))
    assert np.all(np.isfinite(out)) and out[-1] > 1e6


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 8, 13, 20])
def test_the_compiled_evidence_equals_the_vectorised_one(k):
    """The per-window kernel's χ² evidence against :func:`chi2_evidence` (scipy's where that is finite)
    from 0 to far beyond the underflow of the tail, across its series / continued-fraction switch."""
    x = np.concatenate([[0.0, 1e-8, 1e-3], np.linspace(0.01, 60.0, 400), np.geomspace(60.0, 1e5, 200),
                        np.arange(max(k - 3, 0), k + 6, 0.25)])
    want = chi2_evidence(x, k)
    got = np.array([chi2_evidence_one(v, k) for v in x])
    # where the tail probability is a normal double, scipy's is exact; beyond, the vectorised function is
    # an asymptotic series cut at O(y⁻³), so the reference there is the series Γ(a, y) ~ y^(a-1) e^(-y)
    # Σ_n (a-1)...(a-n) / yⁿ to 40 terms (exact for integer a, far below round-off at y > 300 otherwise)
    normal = stats.chi2.sf(x, k) > 1e-290
    np.testing.assert_allclose(got[normal], want[normal], rtol=2e-12, atol=1e-13)
    a, y = k / 2, x[~normal] / 2
    terms = np.cumprod([(a - n) / y for n in range(1, 40)], axis=0)
    series = y - (a - 1) * np.log(y) + special.gammaln(a) - np.log1p(terms.sum(axis=0))
    np.testing.assert_allclose(got[~normal], series, rtol=1e-13)
    np.testing.assert_allclose(got[~normal], want[~normal], rtol=1e-7)
    order = np.argsort(x)
    assert np.all(np.diff(got[order]) >= 0)


class _BlockPower:
    """A feature quadratic in the data, like the package's: the mean square of each block of 40 samples."""

    def update(self, y):
        y = np.asarray(y, float)[:, 0]
        n = len(y) // 40
        return (y[:n * 40].reshape(n, 40) ** 2).mean(axis=1)[:, None]


def _mode_hours(hours, seed, n=36000, rate=10.0, f0=0.25, zeta=0.0005):
    """Hours (n × 1) of one lightly damped mode under white forcing (stationary start): at 0.05 % damping
    its energy wanders with a time constant 1 / (2ζω) ≈ 640 s, beyond the longest accumulation (600 s)."""
    from scipy.signal import bilinear, lfilter

    w0 = 2 * np.pi * f0
    b, a = bilinear([1.0], [1.0, 2 * zeta * w0, w0 * w0], fs=rate)
    rng = np.random.default_rng(seed)
    burn = int(20 / (zeta * w0) * rate)
    return [lfilter(b, a, rng.standard_normal(n + burn))[-n:, None] for _ in range(hours)]


def test_error_of_the_nominal_mean_comes_from_the_surrogate_hours():
    """The accumulated test's variance floor b (the error of the nominal mean) against the true variance of
    an hour's mean feature, measured on 150 independent hours of the same process: the short-lag estimate
    (autocovariances up to the longest length) falls below it, the mean square of the surrogate hours'
    means covers it (4 times it to first order, surrogate.py; more for one narrow band, whose few
    periodogram bins the random amplitudes move a lot) without being far above it."""
    from svfdi_stream.detect.calibration import calibrate_accumulated

    (nom,) = _mode_hours(1, seed=11)
    x = _BlockPower().update(nom)
    mean, sd = x.mean(axis=0), x.std(axis=0)
    W = 1.0 / sd[:, None]
    info = calibrate_accumulated(make_feature=_BlockPower, segments=[nom], nominal_w=[(x - mean) @ W],
                                 held_out_w=[(x[:450] - mean) @ W, (x[450:] - mean) @ W], mean=mean, W=W,
                                 groups=[[0]], hop_s=4.0, rate_hz=10.0, alarms_per_hour=1 / 24, run=2,
                                 surrogate_hours=24.0)
    hours = [(_BlockPower().update(y).mean(axis=0) - mean) @ W for y in _mode_hours(150, seed=12)]
    truth = float(np.var(hours))
    used, short = info["mean_error_var"]["used"][0], info["mean_error_var"]["short_lag"][0]
    assert info["mean_error_var"]["from_surrogate_means"] and info["surrogate_hours"] >= 23
    assert short < truth < used < 20 * truth, (short, used, truth)
    assert info["test"]["bias_var"] == [used]
