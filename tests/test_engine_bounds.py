"""The engine's error bounds hold, and the oracle comparisons would notice a wrong one.

Every emitted value is certified to |σ̂_i - σ_i| <= tol σ_1 (tracked windows: residual certificate; dense
windows: Weyl's theorem on the Gram's eigenvalues from Sturm-count brackets). These tests check the
claimed bounds against exact references, and that a bound made too loose on purpose shows up as an error
the contract tests (1e-6 σ_1) would fail on.
"""

import numpy as np
import pytest

from svfdi_stream.engine import _dense
from svfdi_stream.engine.bench import workload_signal
from svfdi_stream.engine.hankel import hankel_singular_values
from svfdi_stream.engine.window_svd import WindowSVD

TOL = 1e-6


def reference(y, L, K, r):
    N = L + K - 1
    return np.array([hankel_singular_values(y[e - N + 1 : e + 1], rows=L, cols=K)[:r] for e in range(N - 1, len(y))])


def tridiagonals(n, rng):
    """Hard tridiagonal cases: Wilkinson's W_n^+ (pairs agreeing to many digits), glued copies of it
    (clusters), random entries over 12 orders of magnitude, a zero off-diagonal (split), a constant one."""
    out = []
    h = (n - 1) / 2
    out.append((np.abs(np.arange(n) - h), np.ones(n - 1)))
    d = np.tile(np.abs(np.arange(7) - 3.0), n // 7 + 1)[:n]
    e = np.ones(n - 1)
    e[6::7] = 1e-9  # glue
    out.append((d, e))
    out.append((rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 6, n), rng.standard_normal(n - 1)))
    e = rng.standard_normal(n - 1)
    e[(n - 1) // 2] = 0.0
    out.append((rng.uniform(0, 1, n), e))
    out.append((np.full(n, 2.0), np.full(n - 1, -1.0)))
    return out


@pytest.mark.parametrize("n", [2, 5, 30, 97])
def test_sturm_newton_brackets_hold_the_eigenvalues(n):
    # the Newton-accelerated bisection returns midpoints of brackets of width <= w certified by Sturm counts:
    # against LAPACK (itself accurate to a few u ‖T‖) every value is within w/2 + 5 u ‖T‖ + LAPACK's error
    rng = np.random.default_rng(n)
    for d, e_ in tridiagonals(n, rng):
        k = min(n, 8)
        e = np.zeros(n)
        e[: n - 1] = e_
        T = np.diag(d) + np.diag(e_, 1) + np.diag(e_, -1)
        want = np.linalg.eigvalsh(T)[::-1][:k]
        t_norm = float(np.max(np.abs(d) + np.r_[0, np.abs(e_)] + np.r_[np.abs(e_), 0]))
        # starting points: none, close (the last window's values), poor (all at the top one), wrong order
        spread = np.ptp(want) + t_norm
        for warm in (np.empty(0), want + 1e-3 * spread * rng.standard_normal(k), np.full(k, want[0]),
                     want[::-1].copy(), np.full(k, 10 * t_norm)):
            lam = np.empty(k)
            ws = np.empty(_dense.WV_PER_K * k)
            width = _dense.top_eigenvalues(d.copy(), e, np.empty(n), k, lam, ws, np.empty(k, dtype=np.int64), warm)
            slack = 0.5 * width + 5 * _dense.EPS * t_norm + 4 * n * _dense.EPS * t_norm
            assert np.all(np.abs(lam - want) <= slack), (d[:4], warm[:2], np.abs(lam - want) / slack)
            assert width <= 4.1 * _dense.EPS * t_norm + 1e-299  # the bracket width it claims is the tight one


@pytest.mark.parametrize("kind", ["modes", "noise_tone", "dead_channel"])
def test_a_loosened_certificate_is_caught_by_the_oracle(kind):
    # tol = 1e-3 claims |σ̂ - σ| <= 1e-3 σ_1: the claim holds, and the engine really uses the room (errors
    # well above the 1e-6 contract), so a certificate that were wrong by that much would fail the contract
    # tests; the default tolerance on the same data stays inside 1e-6
    p, L, K, r = 3, 10, 100, 6
    y = workload_signal(900, p, r, seed=11, kind=kind)
    want = reference(y, L, K, r)
    loose = WindowSVD(channels=p, rows=L, cols=K, rank=r, tol=1e-3).update(y)
    err_loose = np.max(np.abs(loose - want) / want[:, :1])
    strict = WindowSVD(channels=p, rows=L, cols=K, rank=r).update(y)
    err = np.max(np.abs(strict - want) / want[:, :1])
    assert err_loose <= 1e-3
    assert err <= TOL
    if kind == "modes":  # (on the hard signals the dense path is exact to round-off whatever tol says)
        assert err_loose > 10 * TOL


@pytest.mark.parametrize("hop", [1, 2])
def test_windows_right_after_periodic_rebuilds(hop):
    # a rebuild of the sliding sums at a window end, while the tracker takes a step before its check, once
    # read uninitialised work vectors (garbage sketch directions): with a short refresh period every such
    # window is still within the contract
    p, L, K, r = 3, 16, 128, 8
    y = workload_signal(1400, p, r, seed=2)
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=hop, refresh=37)
    got = np.concatenate([eng.update(y[k : k + 1]) for k in range(len(y))])
    want = reference(y, L, K, r)[::hop]
    assert np.all(np.isfinite(got))
    assert np.max(np.abs(got - want) / want[:, :1]) <= TOL
    assert eng.state.refreshes >= 20
