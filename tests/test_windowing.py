"""The one streaming path: numba decimator and the sliding projected correlation Hankel against plain
numpy oracles, ring windows equal to per-window definitions, streaming equals batch with NaN gaps and
exact rebuilds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal
from test_features import _ar2  # a lightly damped, mixed 2nd-order process

from svfdi_stream.detect.features import SingularValueFeature, SubspaceFeature, fit_subspace_reference
from svfdi_stream.detect.windowing import CHUNK, Decimator, anti_alias_sos
from svfdi_stream.engine.hankel import block_hankel
from svfdi_stream.engine.stream_kernels import sliding_projections


def naive_correlation_hankel(x: np.ndarray, L: int) -> np.ndarray:
    """H = Yf Ypᵀ / K straight from the definition: column t of Yf is x(t+L..t+2L-1), of Yp x(t+L-1..t)."""
    K = x.shape[0] - 2 * L + 1
    p = x.shape[1]
    H = np.zeros((p * L, p * L))
    for t in range(K):
        fut = np.concatenate([x[t + L + i] for i in range(L)])
        past = np.concatenate([x[t + L - 1 - i] for i in range(L)])
        H += np.outer(fut, past)
    return H / K


def _kernel_windows(x: np.ndarray, L: int, K: int, hop: int, refresh: int, cuts, Lf, Rp) -> np.ndarray:
    """Run the column kernel over x cut into blocks, the history kept as the ring keeps it (the whole stream)."""
    rm, r = Lf.shape[0], Rp.shape[1]
    Fb, Gb, S = np.zeros((K + 1, rm)), np.zeros((K + 1, r)), np.zeros((rm, r))
    out, count = [], 0
    for a, b in zip([0, *cuts], [*cuts, len(x)], strict=True):
        Z = np.empty((len(x), rm, r))
        nw = sliding_projections(np.ascontiguousarray(x[:b]), count, b - a, Fb, Gb, S, np.ascontiguousarray(Lf.T),
                                 Rp, L, K, hop, refresh, Z)
        out.append(Z[:nw])
        count = b
    return np.concatenate(out)


def _factors(p: int, L: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.standard_normal((5, p * L)), rng.standard_normal((p * L, 2))


@settings(max_examples=20, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=300), max_size=5, unique=True),
       hop=st.integers(min_value=1, max_value=9), refresh=st.sampled_from([0, 7, 50]))
def test_column_kernel_equals_the_definition_for_any_split(cuts, hop, refresh):
    """Z = Lf H Rp slid per sample equals Lf (Yf Ypᵀ / K) Rp of every window, for any block split."""
    L, K = 3, 20
    x = _ar2(300, 2, seed=5)
    Lf, Rp = _factors(2, L)
    got = _kernel_windows(x, L, K, hop, refresh, sorted(cuts), Lf, Rp)
    N = 2 * L + K - 1
    ends = list(range(N, len(x) + 1, hop))
    assert got.shape[0] == len(ends)
    for Z, e in zip(got, ends, strict=True):
        np.testing.assert_allclose(Z, Lf @ naive_correlation_hankel(x[e - N:e], L) @ Rp, rtol=1e-10, atol=1e-10)


def test_column_kernel_counts_non_finite_samples_as_zero():
    L, K = 2, 12
    x = _ar2(120, 2, seed=6)
    x[40, 1] = np.nan
    x[41, 0] = np.inf
    Lf, Rp = _factors(2, L, seed=1)
    got = _kernel_windows(x, L, K, 1, 25, [33, 70], Lf, Rp)
    clean = np.where(np.isfinite(x).all(axis=1)[:, None], x, 0.0)
    N = 2 * L + K - 1
    for Z, e in zip(got, range(N, len(x) + 1), strict=True):
        assert np.isfinite(Z).all()
        want = Lf @ naive_correlation_hankel(clean[e - N:e], L) @ Rp
        np.testing.assert_allclose(Z, want, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("q", [1, 3, 10])
def test_decimator_equals_scipy_sosfilt(q):
    y = _ar2(2000, 3, seed=7)
    z, idx = Decimator(channels=3, factor=q).update(y)
    sos = anti_alias_sos(q)
    ref = y if sos is None else signal.sosfilt(sos, y, axis=0, zi=signal.sosfilt_zi(sos)[:, :, None] * y[0])[0]
    np.testing.assert_array_equal(idx, np.arange(q - 1, 2000, q))
    np.testing.assert_allclose(z, ref[q - 1::q], rtol=1e-12, atol=1e-12)


def test_decimator_nan_is_one_bad_output_then_a_fresh_start():
    q = 5
    y = _ar2(1000, 2, seed=8)
    y[502, 0] = np.nan  # inside the stretch of output 100 (input indices 500..504)
    z, idx = Decimator(channels=2, factor=q).update(y)
    bad = ~np.isfinite(z).all(axis=1)
    assert bad.tolist() == [k == 100 for k in range(len(z))]
    # after the bad sample the filter restarts in steady state at sample 503: like a new decimator fed
    # y[503:] whose output phase is that of the stream (outputs at indices 504 (NaN in the stream), 509, ...)
    fresh = Decimator(channels=2, factor=q)
    fresh._seen = 503  # phase only: a new filter state, output at input indices ≡ q - 1
    zf, idf = fresh.update(y[503:])
    np.testing.assert_array_equal(idf[1:], idx[101:])
    np.testing.assert_allclose(z[101:], zf[1:], rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def stream():
    y = _ar2(6000, 3, seed=1)
    z, _ = Decimator(channels=3, factor=2).update(y)
    return y, fit_subspace_reference([z], rows=4, rank=2)


def _subspace(ref, hop=3):
    return SubspaceFeature(channels=3, rows=4, cols=50, hop=hop, decimate=2, reference=ref)


def test_ring_windows_equal_the_per_window_definition(stream):
    """Every window from the sliding projected columns equals the plain H = Yf Ypᵀ / K of its samples."""
    y, ref = stream
    f = _subspace(ref)
    f.refresh = 97  # several exact rebuilds in the run
    feats = f.update(y)
    z, _ = Decimator(channels=3, factor=2).update(y)
    z = (z - ref.mean) / ref.scale
    oracle = _subspace(ref)
    ends = (f.end_index + 1) // 2
    assert len(ends) > 500
    for row, pool, tan, e in zip(feats[::37], f.pool[::37], f.sigma[::37], ends[::37], strict=True):
        of, op, os_ = oracle._window(z[e - f.span:e])
        np.testing.assert_allclose(pool, op, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(row, of, rtol=1e-8, atol=1e-11)
        np.testing.assert_allclose(tan, os_, rtol=1e-8, atol=1e-11)


def test_hankel_sigma_is_the_data_hankels_normalised_singular_values(stream):
    y, ref = stream
    f = _subspace(ref, hop=50)
    f.update(y[:3000])
    z, _ = Decimator(channels=3, factor=2).update(y[:3000])
    z = (z - ref.mean) / ref.scale
    L, span = 4, f.span
    assert f.hankel_sigma.shape == (len(f.end_index), f.rank) and len(f.end_index) > 10
    for hs, e in zip(f.hankel_sigma, (f.end_index + 1) // 2, strict=True):
        s = np.linalg.svd(block_hankel(z[e - span:e], rows=L, cols=span - L + 1), compute_uv=False)
        assert np.abs(hs - s[:f.rank] / np.sqrt(np.sum(s * s))).max() <= 1e-6 * s[0] / np.sqrt(np.sum(s * s))


def test_learning_extractor_gives_the_same_features_and_pools_without_trend_or_hankel_sigma(stream):
    """What learning skips (the trend's SVD, the data Hankel's σ) changes neither features nor pools."""
    y, ref = stream
    full, lean = _subspace(ref), _subspace(ref)
    lean.skip_trend()
    lean.skip_hankel_sigma()
    np.testing.assert_array_equal(lean.update(y), full.update(y))
    np.testing.assert_array_equal(lean.pool, full.pool)
    assert np.isfinite(full.sigma).all() and np.isnan(lean.sigma).all() and lean.sigma.shape == full.sigma.shape
    assert lean.hankel_sigma.shape == (len(full.end_index), 0)
    full, lean = _subspace(ref), _subspace(ref)  # live-sized blocks: the full one takes the one-call path
    lean.skip_trend()
    for a in range(0, 3000, 100):
        np.testing.assert_array_equal(lean.update(y[a:a + 100]), full.update(y[a:a + 100]))
        np.testing.assert_array_equal(lean.pool, full.pool)
        assert np.isnan(lean.sigma).all() and lean.sigma.shape == full.sigma.shape


def test_quadratic_form_equals_the_three_operand_einsum():
    from svfdi_stream.detect.comparator import quadratic_form

    rng = np.random.default_rng(3)
    E, A = rng.standard_normal((200, 30)), rng.standard_normal((30, 30))
    P = A @ A.T
    np.testing.assert_allclose(quadratic_form(E, P), np.einsum("ij,jk,ik->i", E, P, E), rtol=1e-12)


def _run(make, y, cuts, t_ns=None):
    f = make()
    out = {k: [] for k in ("feat", "pool", "sigma", "hs", "end", "bad", "ns")}
    for a, b in zip([0, *cuts], [*cuts, len(y)], strict=True):
        out["feat"].append(f.update(y[a:b], None if t_ns is None else t_ns[a:b]))
        out["pool"].append(f.pool)
        out["sigma"].append(f.sigma)
        out["hs"].append(f.hankel_sigma)
        out["end"].append(f.end_index)
        out["bad"].append(f.bad)
        out["ns"].append(f.end_ns)
    return {k: np.concatenate(v) for k, v in out.items()}


@settings(max_examples=12, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=6000), max_size=6, unique=True),
       nan_at=st.lists(st.integers(min_value=0, max_value=5999), max_size=3))
def test_streaming_equals_batch_with_gaps(stream, cuts, nan_at):
    """Any block split gives the same windows, NaN windows included, to round-off (both features)."""
    y, ref = stream
    y = y.copy()
    y[nan_at, 1] = np.nan
    t_ns = np.arange(len(y), dtype=np.int64) * 5_000_000 + 123
    for make in (lambda: _subspace(ref), lambda: SingularValueFeature(channels=3, rows=4, cols=40, rank=3, hop=5,
                                                                      decimate=2)):
        whole = _run(make, y, [], t_ns)
        parts = _run(make, y, sorted(cuts), t_ns)
        np.testing.assert_array_equal(parts["end"], whole["end"])
        np.testing.assert_array_equal(parts["bad"], whole["bad"])
        np.testing.assert_array_equal(parts["ns"], t_ns[whole["end"]])
        for k in ("feat", "pool", "sigma", "hs"):
            np.testing.assert_allclose(parts[k], whole[k], rtol=1e-9, atol=1e-12, equal_nan=True)
        # a window is NaN exactly when it holds a decimated sample hit by a bad input sample
        assert np.isnan(whole["feat"][whole["bad"]]).all() and np.isfinite(whole["feat"][~whole["bad"]]).all()
        assert np.isnan(whole["hs"][whole["bad"]]).all() and np.isfinite(whole["hs"][~whole["bad"]]).all()
        assert whole["bad"].sum() <= 1 + len(nan_at) * (make().span // make().hop + 1)


def test_large_blocks_are_cut_to_the_ring(stream):
    """A block far longer than the ring (many CHUNKs) gives the windows of small blocks."""
    y, ref = stream
    assert len(y) // 2 > 4 * CHUNK
    whole = _run(lambda: _subspace(ref), y, [])
    small = _run(lambda: _subspace(ref), y, list(range(100, len(y), 100)))
    np.testing.assert_allclose(small["feat"], whole["feat"], rtol=1e-9, atol=1e-12)


def test_projected_tilts_equal_the_plain_formulas():
    """The numba tilt (through the SVD of Y) against the textbook X Yᵀ (Y Yᵀ + ε² I)⁻¹ and svd(X Y⁻¹)."""
    from svfdi_stream.engine.stream_kernels import projected_tilts

    rng = np.random.default_rng(11)
    n, nH, r, m, ridge = 6, 12, 3, 4, 0.3
    H = rng.standard_normal((n, nH, nH))
    Lf, Rp = rng.standard_normal((r + m, nH)), rng.standard_normal((nH, r))
    H[4, 0, 0] = np.nan
    Z, T, tan = np.empty((n, r + m, r)), np.empty((n, m, r)), np.empty((n, r))
    projected_tilts(H, n, Lf, Rp, r, ridge, Z, T, tan)
    for w in range(n):
        Zw = Lf @ H[w] @ Rp
        if w == 4:
            assert np.isnan(T[w]).all() and np.isnan(tan[w]).all()
            continue
        Y, X = Zw[:r], Zw[r:]
        eps = ridge * np.linalg.svd(Y, compute_uv=False).mean()
        np.testing.assert_allclose(Z[w], Zw, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(T[w], X @ Y.T @ np.linalg.inv(Y @ Y.T + eps**2 * np.eye(r)), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(tan[w], np.linalg.svd(X @ np.linalg.inv(Y), compute_uv=False), rtol=1e-10)


@pytest.mark.parametrize(("r", "m"), [(8, 16), (5, 2), (1, 3)])
def test_projected_tilts_jacobi_equals_lapack_at_other_shapes(r, m):
    """The Jacobi SVDs against LAPACK on the default shape (r 8, m 16), on m < r and on r = 1; a graded Y
    (condition number 1e6) keeps its small singular values' relative accuracy."""
    from svfdi_stream.engine.stream_kernels import projected_tilts

    rng = np.random.default_rng(r * 100 + m)
    n, nH, ridge = 5, 3 * (r + m), 0.3
    H = rng.standard_normal((n, nH, nH))
    Lf, Rp = rng.standard_normal((r + m, nH)), rng.standard_normal((nH, r))
    # window 1: H whose projection Y is graded (singular values 1 .. 1e-6)
    Q1, _ = np.linalg.qr(rng.standard_normal((r, r)))
    Q2, _ = np.linalg.qr(rng.standard_normal((r, r)))
    Yg = Q1 @ np.diag(np.logspace(0, -6, r)) @ Q2.T
    Xg = rng.standard_normal((m, r))
    H[1] = np.linalg.pinv(Lf) @ np.vstack([Yg, Xg]) @ np.linalg.pinv(Rp)
    Z, T, tan = np.empty((n, r + m, r)), np.empty((n, m, r)), np.empty((n, r))
    projected_tilts(H, n, Lf, Rp, r, ridge, Z, T, tan)
    for w in range(n):
        Y, X = Z[w, :r], Z[w, r:]
        s = np.linalg.svd(Y, compute_uv=False)
        eps = ridge * s.mean()
        np.testing.assert_allclose(T[w], X @ Y.T @ np.linalg.inv(Y @ Y.T + eps**2 * np.eye(r)), rtol=1e-9, atol=1e-12)
        ref = np.zeros(r)
        sv = np.linalg.svd(X @ np.linalg.inv(Y), compute_uv=False)
        ref[:len(sv)] = sv
        np.testing.assert_allclose(tan[w], ref, rtol=1e-8 if w == 1 else 1e-10, atol=1e-12 * ref.max())


def test_live_blocks_in_one_call_equal_the_general_path_to_the_bit(stream):
    """A block that is one ring piece and ends few windows runs in one compiled call (subspace_block); the
    same blocks through the general path (Windowed.update, _piece, the lag-product kernel, the tilts,
    WindowSVD) give the same windows bit for bit, NaN windows, stamps and hankel_sigma included."""
    y, ref = stream
    y = y.copy()
    y[2500, 0] = np.nan
    t_ns = np.arange(len(y), dtype=np.int64) * 5_000_000 + 7
    for timed in (None, t_ns):
        fast, general = _subspace(ref), _subspace(ref)
        general.FAST_WINDOWS = 0  # every block takes the general path
        rows = {"fast": [], "general": []}
        for a in range(0, len(y), 40):
            for key, f in (("fast", fast), ("general", general)):
                t = None if timed is None else timed[a:a + 40]
                rows[key].append((f.update(y[a:a + 40], t), f.pool, f.sigma, f.hankel_sigma, f.end_index, f.bad,
                                  f.end_ns))
        assert fast._fast is not None and general._fast is None
        for got, want in zip(zip(*rows["fast"], strict=True), zip(*rows["general"], strict=True), strict=True):
            np.testing.assert_array_equal(np.concatenate(got), np.concatenate(want))
        assert np.isnan(np.concatenate([r[0] for r in rows["fast"]])).any()
