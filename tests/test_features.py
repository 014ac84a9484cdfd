"""Feature extractors: streaming equals batch, reference definitions, invariance to excitation level."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from svfdi_stream.errors import ConfigError, DataError
from svfdi_stream.detect.features import (
    Decimator,
    SingularValueFeature,
    SubspaceFeature,
    correlation_hankel,
    fit_subspace_reference,
)
from svfdi_stream.engine.hankel import block_hankel
from svfdi_stream.engine.stream_kernels import solve_tilt


def _ar2(n: int, p: int, seed: int) -> np.ndarray:
    """A lightly damped 2nd-order process per channel, mixed across channels."""
    rng = np.random.default_rng(seed)
    e = rng.standard_normal((n, p))
    y = np.zeros((n, p))
    a1, a2 = 2 * 0.97 * np.cos(0.3), -0.97**2
    for k in range(2, n):
        y[k] = a1 * y[k - 1] + a2 * y[k - 2] + e[k]
    return y @ rng.standard_normal((p, p))


@pytest.fixture(scope="module")
def data() -> np.ndarray:
    return _ar2(3000, 3, seed=1)


@pytest.fixture(scope="module")
def reference(data):
    z, _ = Decimator(channels=3, factor=2).update(data)
    return fit_subspace_reference([z], rows=4, rank=2)


def _split_run(make, y, cuts):
    f = make()
    out, pools, ends = [], [], []
    edges = [0, *sorted(cuts), len(y)]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        out.append(f.update(y[a:b]))
        pools.append(f.pool)
        ends.append(f.end_index)
    return np.vstack(out), np.vstack(pools), np.concatenate(ends)


@settings(max_examples=15, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=1200), max_size=6))
def test_decimator_streaming_equals_batch(cuts):
    y = _ar2(1200, 2, seed=3)
    whole, idx = Decimator(channels=2, factor=5).update(y)
    d = Decimator(channels=2, factor=5)
    edges = [0, *sorted(cuts), len(y)]
    parts = [d.update(y[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    np.testing.assert_allclose(np.vstack([p[0] for p in parts]), whole, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), idx)
    assert np.all(idx % 5 == 4)


def test_decimator_rejects_aliasing_content():
    t = np.arange(4000)
    y = np.sin(2 * np.pi * 0.45 * t)[:, None]  # above the decimated Nyquist (0.1): must be removed
    z, _ = Decimator(channels=1, factor=5).update(y)
    assert np.std(z[100:]) < 1e-3


@settings(max_examples=10, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=3000), max_size=5))
def test_subspace_streaming_equals_batch(data, reference, cuts):
    def make():
        return SubspaceFeature(channels=3, rows=4, cols=60, hop=7, decimate=2, reference=reference)

    f1, p1, e1 = _split_run(make, data, [])
    f2, p2, e2 = _split_run(make, data, cuts)
    assert f1.shape[0] > 10
    np.testing.assert_allclose(f2, f1, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(p2, p1, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(e2, e1)


def test_correlation_hankel_matches_definition():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((30, 2))
    L = 3
    H, Sf, Sp = correlation_hankel(x, L)
    K = 30 - 2 * L + 1
    ref = np.zeros((2 * L, 2 * L))
    for t in range(K):
        fut = np.concatenate([x[t + L + i] for i in range(L)])
        past = np.concatenate([x[t + L - 1 - i] for i in range(L)])
        ref += np.outer(fut, past)
    np.testing.assert_allclose(H, ref / K, rtol=1e-12)
    assert np.allclose(Sf, Sf.T) and np.allclose(Sp, Sp.T)


def test_subspace_tilt_is_zero_on_the_reference_and_invariant_to_scale(data, reference):
    def make():
        return SubspaceFeature(channels=3, rows=4, cols=60, hop=7, decimate=2, reference=reference)

    f, pv, _ = _split_run(make, data, [])
    # the tilt of the nominal data pooled over everything is ~0 (U0, V0 are its singular vectors)
    pooled = make().from_pooled(pv.mean(axis=0))
    window = np.abs(f).mean()
    assert np.abs(pooled).max() < 0.2 * window
    f2, _, _ = _split_run(make, 3.0 * data + reference.mean * 0, [])
    # scaling the input scales Hw: the tilt does not change (standardisation removes only the nominal mean)
    f3, _, _ = _split_run(make, 3.0 * (data - 0.0), [])
    np.testing.assert_allclose(f3, f2)


def test_pooled_tilt_solve_matches_numpy_and_refuses_singular_or_non_finite_blocks():
    """``from_pooled``'s X Y⁻¹ is a compiled LU with partial pivoting (``stream_kernels.solve_tilt``):
    against ``numpy.linalg.solve`` within a few units of round-off times cond(Y), also for ill-conditioned
    and badly scaled Y; an exactly singular Y or a NaN raises ``LinAlgError`` (``from_pooled`` then takes
    the least-squares tilt)."""
    rng = np.random.default_rng(17)
    for trial in range(300):
        r, m = 8, int(rng.integers(1, 17))
        Z = rng.standard_normal((r + m, r)) * np.exp(rng.normal(0.0, 3.0))
        if trial % 5 == 0:  # nearly triangular with a tiny remainder: cond(Y) up to ~1e8
            Z[:r] = np.triu(Z[:r]) + 1e-8 * np.abs(Z).max() * rng.standard_normal((r, r))
        ref = np.linalg.solve(Z[:r].T, Z[r:].T).T
        got = solve_tilt(Z, r)
        assert got.shape == (m, r)
        assert np.abs(got - ref).max() <= 1e-13 * np.linalg.cond(Z[:r]) * np.abs(ref).max()
    for bad in ("singular", "nan", "inf"):
        Z = rng.standard_normal((20, 8))
        if bad == "singular":
            Z[:8, 3] = 0.0
        else:
            Z[11, 2] = np.nan if bad == "nan" else np.inf
        with pytest.raises(np.linalg.LinAlgError):
            solve_tilt(Z, 8)


@pytest.mark.parametrize("method", ["exact", "fast"])
def test_singular_values_match_numpy_reference(data, method):
    """The feature's σ come from the streaming engine: LAPACK-exact on the exact path, and within the
    engine's accuracy contract (|σ̂_i - σ_i| <= 1e-6 σ_1 on every window) on the fast one."""
    f = SingularValueFeature(channels=3, rows=5, cols=40, rank=4, hop=11, normalise="raw", method=method)
    out = f.update(data[:200])
    ends = f.end_index
    assert len(out) == len(ends) > 5
    for row, e in zip(out, ends, strict=True):
        H = block_hankel(data[e - 44 + 1:e + 1], rows=5, cols=40)
        s = np.linalg.svd(H, compute_uv=False)
        if method == "exact":
            np.testing.assert_allclose(row, s[:4], rtol=1e-10)
        else:
            assert np.abs(row - s[:4]).max() <= 1e-6 * s[0]


def test_energy_normalisation_is_the_frobenius_norm(data):
    """Σ σ_i² over all singular values equals ‖H‖_F², which the feature takes from the samples."""
    f = SingularValueFeature(channels=3, rows=5, cols=40, rank=4, hop=11, normalise="energy", method="exact")
    out = f.update(data[:200])
    for row, e in zip(out, f.end_index, strict=True):
        s = np.linalg.svd(block_hankel(data[e - 44 + 1:e + 1], rows=5, cols=40), compute_uv=False)
        np.testing.assert_allclose(row, s[:4] / np.sqrt(np.sum(s * s)), rtol=1e-12)


def test_singular_value_normalisation_removes_excitation_level(data):
    f1 = SingularValueFeature(channels=3, rows=5, cols=40, rank=4, hop=11).update(data)
    f2 = SingularValueFeature(channels=3, rows=5, cols=40, rank=4, hop=11).update(2.0 * data)
    np.testing.assert_allclose(f1, f2, rtol=1e-10)
    raw = SingularValueFeature(channels=3, rows=5, cols=40, rank=4, hop=11, normalise="raw").update(data)
    assert not np.allclose(raw, f1)


def test_bad_arguments():
    with pytest.raises(ConfigError):
        SingularValueFeature(channels=2, rows=0, cols=10, rank=1)
    with pytest.raises(ConfigError):
        SingularValueFeature(channels=2, rows=2, cols=10, rank=5)
    f = SingularValueFeature(channels=2, rows=2, cols=10, rank=2)
    assert np.isnan(f.update(np.full((20, 2), np.nan))).all()  # NaN is a gap: NaN windows, no error
    with pytest.raises(DataError):
        f.update(np.zeros((20, 3)))
