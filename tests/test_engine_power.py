"""The engine's per-window power step (large hops) and its Cholesky QR, against the exact oracle.

The monitor's own use of WindowSVD (``hankel_sigma``: p = 4, L = 21, K = 663, r = 8, a window every 10
decimated samples) on simulated plants: chain4 and random plants the engine was not tuned on, other noise
levels, a dead channel, a NaN gap, random block splits. Contract: |σ̂_i - σ_i| <= 1e-6 σ_1 every window.
"""

import numpy as np
import pytest

from svfdi_stream.detect.windowing import Decimator
from svfdi_stream.engine._small import orth_cols
from svfdi_stream.engine.window_svd import WindowSVD
from svfdi_stream.models.plants import get_plant
from svfdi_stream.models.random_plants import random_plant
from svfdi_stream.models.simulate import simulate

from test_engine import TOL, feed, max_rel_err, reference

P, L, K, R, HOP = 4, 21, 663, 8, 10
N = L + K - 1


def decimated(plant, windows, *, seed, snr_db=40.0, q=10):
    """Standardised decimated samples of the plant's ambient response, enough for ``windows`` windows."""
    n = N - 1 + windows * HOP
    sim = simulate(plant, duration_s=(n + 100) * q / 100.0, rate_hz=100.0, snr_db=snr_db, seed=seed)
    z, _ = Decimator(channels=sim.y.shape[1], factor=q).update(sim.y)
    z = z[100 : 100 + n]
    return np.ascontiguousarray((z - z.mean(axis=0)) / z.std(axis=0))


@pytest.mark.parametrize("sizes", [[N + 3, 1, 9, 512, 37], [512], [HOP]])
def test_monitor_shape_on_chain4_within_contract(sizes):
    y = decimated(get_plant("chain4"), 60, seed=31)
    eng = WindowSVD(channels=P, rows=L, cols=K, rank=R, hop=HOP)
    got = feed(eng, y, sizes)
    want = reference(y, L, K, R, HOP)
    assert got.shape == want.shape == (60, R)
    assert max_rel_err(got, want) <= TOL
    st = eng.state
    # the tracked path carries it: one power step per window (plus a rare extra step), hardly a dense window
    assert st.fallbacks <= 2 and st.windows - 1 <= st.iterations <= 1.5 * st.windows


@pytest.mark.parametrize("seed, snr_db, modes", [(3, 25.0, "spread"), (8, 60.0, "clustered"), (13, 40.0, "spread")])
def test_monitor_shape_on_random_plants(seed, snr_db, modes):
    y = decimated(random_plant(seed, modes=modes), 40, seed=seed + 100, snr_db=snr_db)
    got = feed(WindowSVD(channels=P, rows=L, cols=K, rank=R, hop=HOP), y, [N, 23, 300, 1000])
    assert max_rel_err(got, reference(y, L, K, R, HOP)) <= TOL


def test_monitor_shape_dead_channel_and_nan_gap():
    y = decimated(get_plant("chain4"), 70, seed=5)
    y[:, 2] = np.random.default_rng(1).standard_normal(y.shape[0])  # a sensor gone to noise
    y[N + 150, 1] = np.nan
    eng = WindowSVD(channels=P, rows=L, cols=K, rank=R, hop=HOP)
    got = feed(eng, y, [N + 20, 7, 400, 1000])
    want = reference(y, L, K, R, HOP)
    bad = np.isnan(want[:, 0])
    assert bad.any() and np.isnan(got[bad]).all() and np.isfinite(got[~bad]).all()
    assert max_rel_err(got, want) <= TOL


def test_orth_cols_matches_householder_and_refuses_rank_deficiency():
    rng = np.random.default_rng(0)
    n, m = 84, 13
    for scale in (1.0, 1e-150, 1e150):
        X = rng.standard_normal((n, m)) * np.logspace(0, -6, m) * scale  # very unequal column lengths
        Q = np.empty((n, m))
        assert orth_cols(X, Q)
        np.testing.assert_allclose(Q.T @ Q, np.eye(m), atol=1e-13)
        q, _ = np.linalg.qr(X)
        np.testing.assert_allclose(np.abs(np.diag(q.T @ Q)), 1.0, atol=1e-9)  # the same nested spans
    X = rng.standard_normal((n, m))
    X[:, 5] = X[:, 2] - 3 * X[:, 7]  # rank m - 1
    Q = np.full((n, m), 7.0)
    assert not orth_cols(X, Q) and (Q == 7.0).all()  # refused, untouched
    X[:, 5] = np.nan
    assert not orth_cols(X, Q)


def test_orth_against_gives_an_orthonormal_complement_block():
    # the hop-1 step's W: orthonormal, orthogonal to U, the same span as the part of R outside U
    from svfdi_stream.engine._small import orth_against

    rng = np.random.default_rng(1)
    n, m = 96, 13
    U, _ = np.linalg.qr(rng.standard_normal((n, m)))
    for scale in (1.0, 1e-150, 1e150):
        R = (U @ rng.standard_normal((m, 2)) + 1e-7 * rng.standard_normal((n, 2))) * scale  # mostly inside U
        W = np.empty((n, 2))
        assert orth_against(U, R, W)
        np.testing.assert_allclose(W.T @ W, np.eye(2), atol=1e-13)
        assert np.max(np.abs(U.T @ W)) <= 1e-13
        P = R - U @ (U.T @ R)
        np.testing.assert_allclose(np.linalg.norm(P - W @ (W.T @ P)) / np.linalg.norm(P), 0.0, atol=1e-7)
    R = np.column_stack([U[:, 3], U[:, 3] + U[:, 4]])  # entirely inside U: fixed directions stand in
    W = np.empty((n, 2))
    assert orth_against(U, R, W)
    assert np.max(np.abs(U.T @ W)) <= 1e-13
    R[5, 1] = np.nan
    assert not orth_against(U, R, W) or np.isfinite(W).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_monitor_shape_random_block_splits_agree(seed):
    # windows inside one block slide Z from the last window; windows across blocks take the product G Q:
    # any split gives the same values (to round-off) and all meet the contract
    y = decimated(random_plant(40 + seed), 50, seed=seed)
    rng = np.random.default_rng(seed)
    sizes = list(rng.integers(1, 200, 40))
    whole = WindowSVD(channels=P, rows=L, cols=K, rank=R, hop=HOP).update(y)
    split = feed(WindowSVD(channels=P, rows=L, cols=K, rank=R, hop=HOP), y, sizes)
    want = reference(y, L, K, R, HOP)
    assert max_rel_err(whole, want) <= TOL and max_rel_err(split, want) <= TOL
    assert np.max(np.abs(whole - split) / want[:, :1]) <= 2 * TOL
