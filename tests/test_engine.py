"""WindowSVD against the plain reference (explicit Hankel + numpy.linalg.svd) on every window.

Accuracy contract: |σ̂_i - σ_i| <= 1e-6 σ_1 for every window and every i <= r.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from svfdi_stream.engine.window_svd import WindowSVD
from svfdi_stream.errors import ConfigError, DataError
from svfdi_stream.engine.hankel import block_hankel, hankel_singular_values

TOL = 1e-6


def damped_modes(n, p, freqs, zetas, *, seed, noise=0.01, amps=None, ambient=False):
    """p channels of lightly damped modes plus white noise.

    ``ambient=False``: free decays re-excited by a random impulse every 400 samples (sums of damped
    sinusoids with random phases and mode shapes); ``ambient=True``: each modal coordinate is a lightly
    damped resonator driven by white noise.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    y = np.zeros((n, p))
    amps = np.ones(len(freqs)) if amps is None else np.asarray(amps)
    for f, z, a in zip(freqs, zetas, amps, strict=True):
        w = 2 * np.pi * f
        if ambient:
            a1, a2 = 2 * np.exp(-z * w) * np.cos(w * np.sqrt(1 - z * z)), -np.exp(-2 * z * w)
            x = np.zeros(n)
            e = rng.standard_normal(n)
            for k in range(2, n):
                x[k] = a1 * x[k - 1] + a2 * x[k - 2] + e[k]
            x *= a / x.std()
        else:
            hit = (t // 400) * 400
            x = a * np.exp(-z * w * (t - hit)) * np.cos(w * (t - hit) + rng.uniform(0, 2 * np.pi))
        y += np.outer(x, rng.standard_normal(p))
    return y + noise * rng.standard_normal((n, p))


def reference(y, L, K, r, hop=1):
    N = L + K - 1
    ends = range(N - 1, y.shape[0], hop)
    out = np.empty((len(ends), r))
    for w, e in enumerate(ends):
        win = y[e - N + 1 : e + 1]
        out[w] = np.nan if not np.isfinite(win).all() else hankel_singular_values(win, rows=L, cols=K)[:r]
    return out


def max_rel_err(got, want):
    ok = np.isfinite(want[:, 0])
    return float(np.max(np.abs(got[ok] - want[ok]) / want[ok, :1])) if ok.any() else 0.0


def feed(eng, y, sizes):
    outs, k = [], 0
    for n in sizes:
        outs.append(eng.update(y[k : k + n]))
        k += n
    outs.append(eng.update(y[k:]))
    return np.concatenate(outs)


@pytest.mark.parametrize("scale", [1e-4, 1.0, 1e4])
@pytest.mark.parametrize("ambient", [False, True])
def test_every_window_within_contract(scale, ambient):
    p, L, K, r = 3, 6, 40, 4
    y = scale * damped_modes(1500, p, [0.03, 0.11, 0.23], [0.005, 0.01, 0.02], seed=1, ambient=ambient)
    got = WindowSVD(channels=p, rows=L, cols=K, rank=r).update(y)
    want = reference(y, L, K, r)
    assert got.shape == want.shape
    assert max_rel_err(got, want) <= TOL


def test_white_noise_and_close_pairs():
    p, L, K, r = 2, 8, 30, 5
    y = np.random.default_rng(3).standard_normal((700, p))
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r)
    assert max_rel_err(eng.update(y), reference(y, L, K, r)) <= TOL
    # two nearly undamped modes of equal amplitude: σ1..σ4 crowd together (closest pair ~3 % apart)
    y = damped_modes(1200, p, [0.1, 0.23], [0.0005, 0.0005], seed=4, noise=1e-3)
    want = reference(y, L, K, 4)
    assert np.median(np.min(-np.diff(want, axis=1), axis=1) / want[:, 0]) < 0.05
    assert max_rel_err(WindowSVD(channels=p, rows=L, cols=K, rank=4).update(y), want) <= TOL


def test_wide_and_tall_windows():
    for p, L, K, r in [(1, 30, 8, 3), (4, 5, 12, 6), (2, 1, 9, 1)]:
        y = damped_modes(300, p, [0.05, 0.2], [0.01, 0.01], seed=5)
        assert max_rel_err(WindowSVD(channels=p, rows=L, cols=K, rank=r).update(y), reference(y, L, K, r)) <= TOL


@settings(max_examples=25, deadline=None)
@given(
    hop=st.integers(1, 7),
    sizes=st.lists(st.integers(0, 90), max_size=15),
    seed=st.integers(0, 1000),
)
def test_streaming_equals_batch(hop, sizes, seed):
    p, L, K, r = 2, 4, 20, 3
    y = damped_modes(400, p, [0.04, 0.13], [0.01, 0.005], seed=seed)
    batch = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=hop).update(y)
    blocks = feed(WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=hop), y, sizes)
    ones = feed(WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=hop), y, [1] * 120)
    want = reference(y, L, K, r, hop)
    for got in (batch, blocks, ones):
        assert got.shape == want.shape
        assert max_rel_err(got, want) <= TOL
    np.testing.assert_allclose(blocks, batch, rtol=0, atol=2 * TOL * np.max(want[:, 0]))


def test_hop_phase_is_relative_to_first_window():
    eng = WindowSVD(channels=1, rows=2, cols=3, rank=1, hop=3, method="exact")
    y = np.random.default_rng(0).standard_normal(20)
    out = eng.update(y)  # N = 4: windows end at samples 3, 6, 9, 12, 15, 18
    assert out.shape == (6, 1)
    np.testing.assert_allclose(out[1, 0], np.linalg.svd(block_hankel(y[3:7], rows=2, cols=3))[1][0])


@pytest.mark.parametrize("method", ["fast", "exact"])
def test_nan_windows_and_exact_recovery(method):
    p, L, K, r = 2, 5, 25, 3
    N = L + K - 1
    y = damped_modes(600, p, [0.05, 0.17], [0.01, 0.01], seed=7)
    y[200, 1] = np.nan
    y[350, 0] = np.inf
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, method=method)
    got = feed(eng, y, [37, 1, 150, 3, 200])
    want = reference(y, L, K, r)
    bad = np.zeros(want.shape[0], bool)
    for i in (200, 350):
        bad[max(0, i - N + 1) : i + 1] = True  # windows (by end sample - (N-1)) containing sample i
    assert np.isnan(got[bad]).all() and np.isfinite(got[~bad]).all()
    assert max_rel_err(got, want) <= TOL


def test_reset_restarts_windows():
    p, L, K, r = 2, 3, 10, 2
    y = damped_modes(100, p, [0.1], [0.01], seed=8)
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=2)
    eng.update(y[:50])
    eng.reset()
    got = eng.update(y[50:])
    assert max_rel_err(got, reference(y[50:], L, K, r, hop=2)) <= TOL
    assert eng.state.resets == 1 and eng.state.samples == 100


@pytest.mark.parametrize("method", ["fast", "exact"])
def test_left_vectors(method):
    p, L, K, r = 2, 6, 30, 4
    y = damped_modes(300, p, [0.05, 0.12], [0.01, 0.01], seed=9)
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, vectors=True, method=method)
    eng.update(y)
    U = eng.last_left_vectors
    H = block_hankel(y[-(L + K - 1) :], rows=L, cols=K)
    u, s, _ = np.linalg.svd(H)
    # the top-r subspace (well separated from the rest here) and each direction (distinct σ here)
    np.testing.assert_allclose(U.T @ U, np.eye(r), atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(U * u[:, :r], axis=0)), 1.0, atol=1e-6)


def test_soak_stays_exact_and_bounded():
    p, L, K, r = 2, 6, 40, 4
    n = 200_000
    y = damped_modes(n, p, [0.02, 0.09], [0.003, 0.01], seed=10, noise=0.02)
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=5)
    nbytes = sum(v.nbytes for v in vars(eng).values() if isinstance(v, np.ndarray))
    got = feed(eng, y, [50_000] * 3)
    assert sum(v.nbytes for v in vars(eng).values() if isinstance(v, np.ndarray)) == nbytes
    idx = np.arange(got.shape[0] - 400, got.shape[0])  # the last windows, after 2e5 samples
    N = L + K - 1
    want = np.array([hankel_singular_values(y[i * 5 : i * 5 + N], rows=L, cols=K, rank=r) for i in idx])
    assert max_rel_err(got[idx], want) <= TOL
    assert eng.state.refreshes >= n // eng.refresh


def test_validation():
    with pytest.raises(ConfigError):
        WindowSVD(channels=2, rows=3, cols=4, rank=7)
    with pytest.raises(ConfigError):
        WindowSVD(channels=2, rows=3, cols=4, rank=2, hop=0)
    with pytest.raises(ConfigError):
        WindowSVD(channels=2, rows=3, cols=4, rank=2, method="magic")
    with pytest.raises(TypeError):
        WindowSVD(2, 3, 4, 2)  # keyword-only
    eng = WindowSVD(channels=2, rows=3, cols=4, rank=2)
    with pytest.raises(DataError):
        eng.update(np.zeros((5, 3)))
    assert eng.update(np.zeros((0, 2))).shape == (0, 2)


@pytest.mark.parametrize("hop", [1, 3, 16])
def test_benchmark_shaped_stream_within_contract(hop):
    # the W1 shape on the benchmark's signal: exercises the sketched (small hop) and full expansion steps
    from svfdi_stream.engine.bench import workload_signal

    p, L, K, r = 3, 10, 100, 6
    y = workload_signal(1200, p, r, seed=3)
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=hop)
    got = feed(eng, y, [150, 1, 7, 300])
    assert max_rel_err(got, reference(y, L, K, r, hop)) <= TOL
    assert eng.state.iterations > 0


def test_extreme_scales_and_zero_windows():
    # squares of 1e160 overflow and of 1e-160 underflow: those windows must still come out right (exactly)
    p, L, K, r = 3, 4, 30, 3
    y = np.random.default_rng(11).standard_normal((500, p))
    y[150:260] *= 1e160
    y[300:340] *= 1e-160
    y[400:450] = 0.0
    got = feed(WindowSVD(channels=p, rows=L, cols=K, rank=r), y, [37, 1, 90, 120])
    want = reference(y, L, K, r)
    zero = want[:, 0] == 0.0
    assert zero.any() and (got[zero] == 0.0).all()
    assert max_rel_err(got[~zero], want[~zero]) <= TOL


# ---- the hard cases: σ_r inside a noise cluster, more rank than modes, a dead channel -----------------------
HARD = ["noise_tone", "rank_gt_modes", "dead_channel"]


@pytest.mark.parametrize("kind", HARD)
@pytest.mark.parametrize("hop", [1, 16])
def test_hard_signals_within_contract_on_the_dense_gram_path(kind, hop):
    from svfdi_stream.engine.bench import workload_signal

    p, L, K, r = 3, 10, 100, 6  # the W1 shape
    N = L + K - 1
    y = workload_signal(N - 1 + 300 * hop, p, r, seed=5, kind=kind)
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=hop)
    got = feed(eng, y, [N + 3, 1, 2 * hop + 1, 57])
    want = reference(y, L, K, r, hop)
    assert got.shape == want.shape
    assert max_rel_err(got, want) <= TOL
    st = eng.state
    # the tracker cannot certify these: the windows come from the Gram eigen-solve, not from the SVD of H
    assert st.dense >= st.windows // 2
    assert st.fallbacks == st.dense + st.svd and st.svd <= 2


def test_hard_signal_w2_shape_and_tracker_comes_back():
    # noise cluster first, then well separated modes: the tracker must be tried again and take over
    from svfdi_stream.engine.bench import workload_signal

    p, L, K, r = 3, 32, 96, 8
    N = L + K - 1
    hard = workload_signal(N + 400, p, r, seed=2, kind="noise_tone")
    easy = workload_signal(3000, p, r, seed=2)
    y = np.concatenate([hard, easy / np.std(easy) * np.std(hard)])
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r)
    got = feed(eng, y, [N + 500, 700, 1])
    assert max_rel_err(got, reference(y, L, K, r)) <= TOL
    st = eng.state
    assert st.dense >= 400 and st.windows - st.fallbacks >= 1000  # dense on the noise, tracked after it


@settings(max_examples=15, deadline=None)
@given(
    kind=st.sampled_from(HARD),
    hop=st.integers(1, 9),
    sizes=st.lists(st.integers(0, 120), max_size=12),
    seed=st.integers(0, 1000),
)
def test_hard_signals_any_block_split(kind, hop, sizes, seed):
    from svfdi_stream.engine.bench import workload_signal

    p, L, K, r = 3, 5, 30, 5
    y = workload_signal(500, p, r, seed=seed, kind=kind)
    batch = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=hop).update(y)
    blocks = feed(WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=hop), y, sizes)
    want = reference(y, L, K, r, hop)
    assert batch.shape == blocks.shape == want.shape
    assert max_rel_err(batch, want) <= TOL and max_rel_err(blocks, want) <= TOL


@pytest.mark.parametrize("hop", [1, 4])
def test_hard_signal_nan_recovery(hop):
    from svfdi_stream.engine.bench import workload_signal

    p, L, K, r = 3, 6, 40, 5
    N = L + K - 1
    y = workload_signal(900, p, r, seed=9, kind="dead_channel")
    y[300, 2] = np.nan
    y[301, 0] = np.inf
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=hop)
    got = feed(eng, y, [100, 1, 250, 3])
    want = reference(y, L, K, r, hop)
    ends = np.arange(N - 1, y.shape[0], hop)
    bad = (ends >= 300) & (ends - N + 1 <= 301)
    assert np.isnan(got[bad]).all() and np.isfinite(got[~bad]).all()
    assert max_rel_err(got, want) <= TOL
    assert eng.state.dense > 0


def test_left_vectors_on_the_dense_path():
    p, L, K, r = 2, 6, 30, 3
    y = np.random.default_rng(12).standard_normal((300, p))
    y[:, 0] += 5 * np.sin(0.4 * np.arange(300))  # one tone in white noise: σ_2, σ_3 in the noise cluster
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, vectors=True)
    eng.update(y)
    assert eng.state.dense > 0
    H = block_hankel(y[-(L + K - 1) :], rows=L, cols=K)
    u, s, _ = np.linalg.svd(H)
    U = eng.last_left_vectors
    np.testing.assert_allclose(U.T @ U, np.eye(r), atol=1e-9)
    assert s[0] - s[1] > 0.1 * s[0]  # the first direction is well separated: it must match
    np.testing.assert_allclose(abs(U[:, 0] @ u[:, 0]), 1.0, atol=1e-8)


def test_tracker_still_carries_the_easy_signal():
    # the well separated bench signal stays on the tracked path where that is cheaper than a dense solve
    # (pL = 96: a dense solve costs about 2.4 steps), and goes dense where it is not (pL = 30: about 0.75)
    # -- counts, not timings; the values are checked on both paths
    from svfdi_stream.engine.bench import workload_signal

    for (p, L, K, r), tracked in (((3, 32, 128, 8), True), ((3, 10, 100, 6), False)):
        y = workload_signal(1800, p, r, seed=4)
        eng = WindowSVD(channels=p, rows=L, cols=K, rank=r)
        got = eng.update(y)
        assert max_rel_err(got, reference(y, L, K, r)) <= TOL
        st = eng.state
        if tracked:
            assert st.fallbacks <= 0.05 * st.windows
        else:
            assert st.dense >= 0.5 * st.windows


@pytest.mark.parametrize("n", [1, 2, 7, 30, 61])
def test_dense_gram_eigenvalues_and_their_bound(n):
    # the dense solver against LAPACK on clustered, rank-deficient and badly scaled Gram matrices
    from svfdi_stream.engine import _dense

    rng = np.random.default_rng(n)
    cases = []
    H = rng.standard_normal((n, 3 * n + 2))
    cases.append(H @ H.T)  # Marchenko-Pastur: a continuum of eigenvalues
    Qm, _ = np.linalg.qr(rng.standard_normal((n, n)))
    lam = np.ones(n)
    lam[: n // 2] = 1.0 + 1e-9 * rng.standard_normal(n // 2)  # a tight cluster
    cases.append((Qm * lam) @ Qm.T)
    Hz = H.copy()
    Hz[::3] = 0.0  # dead rows
    cases.append(Hz @ Hz.T)
    Hs = H * np.logspace(0, -170, n)[:, None]  # rows from 1 down to 1e-170
    cases.append(Hs @ Hs.T)
    k = min(n, 6)
    for G in cases:
        W = np.empty((n, n))
        wv = np.empty(_dense.WV_PER_N * n + _dense.WV_PER_K * k)
        cnt = np.empty(k, dtype=np.int64)
        got = np.empty(k)
        fro = float(np.sqrt(np.sum(G * G)))
        delta = _dense.gram_top(G, k, fro, W, wv, cnt, got, np.empty(0))
        want = np.linalg.eigvalsh(G)[::-1][:k]
        assert np.all(np.abs(got - want) <= delta)
        assert delta <= 1e-12 * fro + 1e-299  # of order n u ‖G‖_F
        U = np.empty((n, k))
        d2 = _dense.gram_top_vectors(G, k, fro, got, U)
        assert np.all(np.abs(got - want) <= d2)


def test_memory_is_quadratic_in_the_hankel_rows_and_linear_in_the_window():
    def nbytes(p, L, K, r):
        return WindowSVD(channels=p, rows=L, cols=K, rank=r).nbytes

    base = nbytes(3, 10, 100, 6)
    n2 = (3 * 10) ** 2
    assert base <= 8 * (6 * n2 + 2 * (10 + 100) * 3) + 4096
    # K x 10: only the ring grows, by 2 p samples per column
    assert nbytes(3, 10, 1000, 6) - base == 8 * 2 * 3 * 900
    eng = WindowSVD(channels=3, rows=10, cols=100, rank=6)
    before = eng.nbytes
    eng.update(np.random.default_rng(0).standard_normal((5000, 3)))
    assert eng.nbytes == before
