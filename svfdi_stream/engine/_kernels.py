"""Numba kernels of the streaming Hankel SVD engine (private; the public wrapper is ``engine.WindowSVD``).

Symbols. p channels, L block rows, K columns, n = pL, N = L + K - 1 samples per window, r wanted singular
values, m = r + g tracked directions (g guard vectors). The window that starts at sample s has the block
Hankel H(s) (n × K) and the Gram G(s) = H Hᵀ (n × n), whose p × p blocks are lag products

    G_ij(s) = R_{j-i}(s + i)   (j >= i, transposed below the diagonal),
    R_d(u)  = Σ_{c<K} y[u + c] y[u + c + d]ᵀ.

The lag products carry the window: ``hist[d, u mod L]`` holds R_d(u) for the L start times u the current
window needs, and one new sample costs only the L new lag products (each a rank-2 sliding update of the
previous one). The dense G is only assembled from them when a window needs a product with it (at hop 1,
where that is every window, it is kept by its rank-2 changes instead). The tracked subspace Q (n × m,
orthonormal) is kept with Z = G Q, A = Qᵀ Z and S = Zᵀ Z; when the window slides, G changes by a aᵀ - b bᵀ
(a the newest column of H, b the one that left) and so

    Z += a (Qᵀa)ᵀ - b (Qᵀb)ᵀ,   A += (Qᵀa)(Qᵀa)ᵀ - (Qᵀb)(Qᵀb)ᵀ,   S updated alike,

all O(n m) per sample (from hop ``LAZY_HOP`` on, Z, A, S are not slid: each window takes one power step
Q ← orth(G Q) with its own G instead, ``_power_step``, and computes Z = G Q, A, S exactly). At each
window the Ritz pairs (θ_i, V) of A give σ_i ≈ √θ_i, and a residual certificate (see ``_certify``) bounds
|σ_i - √θ_i|; when it is too loose the subspace is improved by a block Rayleigh-Ritz step on [Ritz vectors,
residual directions] (``_expand_step``: one product G W with W of k columns, the only O(n² k) work; k is
about 2 hop at small hops, since that is the rank of the change; plain orthogonal iteration where the step
cannot be formed) until it passes or stops getting tighter. Windows that follow ones that needed a step
take one before the first check.

Dense windows. A window the tracker cannot certify (no gap below σ_r: noise clusters, more rank than
modes, a dead channel) takes the eigenvalues of G itself (``_dense_window``: Householder + Sturm-count
brackets of :mod:`svfdi_stream.engine._dense`, shrunk by Newton steps from the last window's values and
certified by Weyl's theorem with no gap condition); only if that bound
misses the tolerance (σ_i tiny against σ_1) the SVD of H. After a failure the kernel stays dense for
BACKOFF0 windows, doubled while the tracker fails again soon after its restart (from the eigenvectors of
a dense window), and it also goes dense when blocks of tracked windows cost more steps than a dense solve
(``COST_BLOCK``): no window costs much more than a sliding Gram + eigen-solve.

State vectors (int ``ist``, float ``fst``) are indexed by the constants below.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from svfdi_stream.config import JIT
from svfdi_stream.engine._dense import WV_PER_K, WV_PER_N, gram_top, gram_top_vectors, sigma_error
from svfdi_stream.engine._small import orth_against, orth_cols, put

EPS = 2.220446049250313e-16
LAZY_HOP = 8  # from this hop on, Z = G Q is recomputed per window instead of slid per sample

# integer state
I_T = 0  # samples since reset (index of the next sample)
I_LAST_BAD = 1  # index of the last non-finite sample, -1 if none
I_DIRTY = 2  # 1: the lag products / Z must be rebuilt before use
I_SINCE = 3  # samples since the last exact rebuild of the lag products
I_WINDOWS = 4
I_REBUILDS = 5
I_ITERS = 6
I_FALLBACKS = 7
I_HAVE_Q = 8  # 1 once Q holds a subspace
I_VALID = 9  # 1 when theta/V belong to the last emitted window
I_STEPPED = 10  # windows in a row that needed an improvement step (then one is taken before checking)
I_G_T = 11  # G holds the Gram of the window ending at this sample (-1: not valid)
I_MODE = 12  # 0: tracked subspace; 1: dense Gram eigen-solve per window (the tracker could not certify)
I_UNTIL = 13  # dense windows left before the tracker is tried again
I_BACKOFF = 14  # the current length of a dense stretch (doubles while the tracker keeps failing)
I_TRACK_RUN = 15  # windows certified by the tracker since it was last (re)started
I_DENSE = 16  # windows computed by the dense Gram eigen-solve
I_SVD = 17  # windows computed by the SVD of H (the dense bound did not meet the tolerance)
I_BLK_WIN = 18  # tracked windows in the current block of COST_BLOCK (their cost against a dense solve)
I_BLK_STEPS = 19  # improvement steps those windows took
I_WARM = 20  # theta[:r] approximates the eigenvalues of G of the window that ended at this sample (-1: none)
N_ISTATE = 21
BACKOFF0 = 8  # first dense stretch; doubled up to BACKOFF_MAX while retries fail within TRACK_OK windows
BACKOFF_MAX = 1024
TRACK_OK = 64
COST_BLOCK = 32  # every this many tracked windows: dense for a while if they averaged more steps per window
# than a dense solve of the n × n Gram costs: about n / 40 steps (measured at n = 30-256), n / 80 from
# LAZY_HOP on (where a tracked window also pays one product G Q)
# float state
F_MASS_G = 0  # Σ (‖a‖² + ‖b‖²) since the last exact rebuild: round-off scale of the lag products
F_MASS_Z = 1  # the same since Z was last recomputed as G Q
N_FSTATE = 2


@njit(**JIT)
def _row(Nr, t, u):
    """Ring row of sample u when t is the newest (mirrored storage: rows of the last Nr are contiguous)."""
    return t % Nr + Nr - (t - u)


@njit(**JIT)
def _store_lag(acc, hist, nrm, d, slot):
    """hist[d, slot] = acc and nrm[d, slot] = its ‖·‖_F² (summed in the order of np.sum, row by row)."""
    p = acc.shape[0]
    sq = 0.0
    for a in range(p):
        for b in range(p):
            v = acc[a, b]
            hist[d, slot, a, b] = v
            sq += v * v
    nrm[d, slot] = sq


@njit(**JIT)
def _rebuild_lags(ring, Nr, t, p, L, K, hist, nrm):
    """Exact lag products of the window ending at t: first block row summed, the rest slid L times."""
    N = L + K - 1
    s = t - N + 1
    b0 = _row(Nr, t, s)
    Y = ring[b0 : b0 + N]
    acc = np.zeros((p, p))
    for d in range(L):
        acc[:, :] = 0.0
        for c in range(K):
            for a in range(p):
                ya = Y[c, a]
                for b in range(p):
                    acc[a, b] += ya * Y[c + d, b]
        _store_lag(acc, hist, nrm, d, s % L)
        for i in range(1, L - d):
            u_old = i - 1
            u_new = i - 1 + K
            for a in range(p):
                for b in range(p):
                    acc[a, b] += Y[u_new, a] * Y[u_new + d, b] - Y[u_old, a] * Y[u_old + d, b]
            _store_lag(acc, hist, nrm, d, (s + i) % L)


@njit(**JIT)
def _assemble_gram(hist, s, p, L, G):
    for i in range(L):
        for j in range(i, L):
            blk = hist[j - i, (s + i) % L]
            for a in range(p):
                for b in range(p):
                    G[i * p + a, j * p + b] = blk[a, b]
                    G[j * p + b, i * p + a] = blk[a, b]


@njit(**JIT)
def _window_is_zero(ring, Nr, t, p, N):
    b0 = _row(Nr, t, t - N + 1)
    for j in range(N):
        for c in range(p):
            if ring[b0 + j, c] != 0.0:
                return False
    return True


@njit(**JIT)
def _gram_at(hist, s, p, L, G, ist, t):
    """Make G the Gram of the window ending at t (assembled from the lag products unless it already is).

    While G is in use at every sample it is kept by its rank-2 changes instead (see ``update_packed``); their
    round-off is of the same size as that of the lag products, which ``F_MASS_G`` already counts.
    """
    if ist[I_G_T] != t:
        _assemble_gram(hist, s, p, L, G)
        ist[I_G_T] = t


@njit(**JIT)
def _gram_stats(hist, nrm, s, p, L):
    """trace(G) and ‖G‖_F² of the window starting at s, from the lag products."""
    tr = 0.0
    fro2 = 0.0
    for i in range(L):
        slot = (s + i) % L
        for a in range(p):
            tr += hist[0, slot, a, a]
        fro2 += nrm[0, slot]
        for d in range(1, L - i):
            fro2 += 2.0 * nrm[d, slot]
    return tr, fro2


@njit(**JIT)
def _refresh_products(G, Q, Z, A, S):
    """Z = G Q, A = Qᵀ Z (symmetrised), S = Zᵀ Z."""
    put(Z, 0, 0, np.dot(G, Q))
    put(A, 0, 0, np.dot(Q.T, Z))
    put(A, 0, 0, 0.5 * (A + A.T))
    put(S, 0, 0, np.dot(Z.T, Z))


@njit(inline="always", **JIT)
def _power_step(G, Q, Z, A, S):
    """One step of subspace iteration with the window's G: Q ← orth(Z), Z ≈ G Q on entry (exactly, or slid
    from the last window by the columns that entered and left), then Z = G Q, A = Qᵀ Z, S = Zᵀ Z exactly.

    One product with G (n² m) and a Cholesky QR (``_small.orth_cols``; Householder if that fails).
    Q is the last window's basis: the step first turns it towards the new window's dominant subspace
    (the angle shrinks by about θ_{m+1}/θ_i in direction i), so the Ritz values certified next are those of
    a basis that has seen this window's G; no certificate is assumed from it (``_certify`` checks them).
    """
    if not orth_cols(Z, Q):
        q, _r = np.linalg.qr(Z)
        put(Q, 0, 0, q)
    _refresh_products(G, Q, Z, A, S)


@njit(**JIT)
def _ritz(A, theta, V):
    """Eigenpairs of the m × m projected matrix, largest first."""
    w, v = np.linalg.eigh(0.5 * (A + A.T))
    m = w.shape[0]
    for k in range(m):
        theta[k] = w[m - 1 - k]
        for i in range(m):
            V[i, k] = v[i, m - 1 - k]


@njit(**JIT)
def _expand_step(G, U, GU, T11, SU, Q, Z, A, S, theta, V, Om, sketch):
    """One block Rayleigh-Ritz step on span[U, W], W = orth(residuals G U - U (Uᵀ G U)).

    U (n × m, orthonormal) is Q itself or the Ritz vectors Q V, given with G U, T11 = Uᵀ G U and
    SU = (G U)ᵀ G U, which the caller takes from Z, A, S (or Z V, diag(θ), Vᵀ S V) without touching G; they are
    passed in rather than chosen by a flag because a constant flag at the two call sites would compile this
    step twice. k = m, or with ``sketch`` W only spans R Ω (Ω is m × k, k < m): the residual of a
    window that moved by h samples has rank about 2h (each sample changes G by a aᵀ - b bᵀ), so a few
    directions carry most of it. The only O(n²) work is G W (n² k); the m best Ritz vectors of the
    (m + k)-space become the new Q, with Z = G Q, A = diag(θ) and S = Zᵀ Z carried along exactly: one step of
    block Lanczos restarted at m vectors, far faster convergence than orthogonal iteration for the same
    product. W comes from Gram-Schmidt twice against U and its own earlier columns (``_small.orth_against``,
    no LAPACK QR: its work-space query and copies cost more than the arithmetic of an n × 2 block); returns
    False (state untouched) when W is not orthonormal and orthogonal to U to round-off, so that the caller
    uses plain orthogonal iteration instead.
    """
    n, m = Q.shape
    if sketch:
        R = np.dot(GU, Om) - np.dot(U, np.dot(T11, Om))
    else:
        R = GU - np.dot(U, T11)
    k = R.shape[1]
    W = np.empty((n, k))
    if not orth_against(U, R, W):
        return False
    GW = np.dot(G, W)
    mk = m + k
    T = np.empty((mk, mk))
    put(T, 0, 0, T11)
    C = np.dot(GU.T, W)
    put(T, 0, m, C)
    put(T, m, 0, C.T)
    put(T, m, m, np.dot(W.T, GW))
    ev_a, Y_a = np.linalg.eigh(0.5 * (T + T.T))
    # the m largest first: Yt = [Y1; Y2] their eigenvectors
    Yt = np.empty((mk, m))
    Y1 = np.empty((m, m))
    Y2 = np.empty((k, m))
    for j in range(m):
        for i in range(mk):
            y = Y_a[i, mk - 1 - j]
            Yt[i, j] = y
            if i < m:
                Y1[i, j] = y
            else:
                Y2[i - m, j] = y
    SS = np.empty((mk, mk))  # [GU, GW]ᵀ [GU, GW]
    put(SS, 0, 0, SU)
    X = np.dot(GU.T, GW)
    put(SS, 0, m, X)
    put(SS, m, 0, X.T)
    put(SS, m, m, np.dot(GW.T, GW))
    put(Q, 0, 0, np.dot(U, Y1) + np.dot(W, Y2))
    put(Z, 0, 0, np.dot(GU, Y1) + np.dot(GW, Y2))
    Sn = np.dot(Yt.T, np.dot(SS, Yt))
    put(S, 0, 0, 0.5 * (Sn + Sn.T))
    # Q holds Ritz vectors now: A = Qᵀ G Q is diag(θ) (to round-off, which moves the eigenvalues by less than
    # the certificate's allowance), so the Ritz pairs are (θ, I)
    A[:, :] = 0.0
    V[:, :] = 0.0
    for j in range(m):
        theta[j] = ev_a[mk - 1 - j]
        A[j, j] = theta[j]
        V[j, j] = 1.0
    return True


@njit(**JIT)
def _worst(S, theta, V, Om):
    """Om ← the unit vectors selecting the Ritz vectors with the largest residuals ‖G u_i - θ_i u_i‖."""
    m = theta.shape[0]
    SV = np.dot(S, V)
    q = np.empty(m)
    for i in range(m):
        acc = -theta[i] * theta[i]
        for k in range(m):
            acc += V[k, i] * SV[k, i]
        q[i] = -acc
    # the order of a stable argsort of q (NaN last), by selection: no sort routine to compile for this
    taken = np.zeros(m, dtype=np.bool_)
    Om[:, :] = 0.0
    for c in range(Om.shape[1]):
        best = -1
        for i in range(m):
            if not taken[i] and (best < 0 or q[i] < q[best] or (np.isnan(q[best]) and not np.isnan(q[i]))):
                best = i
        taken[best] = True
        Om[best, c] = 1.0
    return True


@njit(**JIT)
def _certify(theta, V, S, r, tr_g, fro2, mass_g, mass_z, n, tol):
    """Largest certified error bound of σ_1..σ_r, relative to σ_1, and the share due to round-off.

    With U = Q V the Ritz vectors, ρ_i² = ‖G u_i - θ_i u_i‖² = (Vᵀ S V)_ii - θ_i². In the basis [U_r, U_g, Q⊥]
    G has the diagonal blocks Θ_r, Θ_g, C and couplings B_r, B_g of norms ≤ ‖R_r‖_F, ‖R_g‖_F. The largest
    eigenvalue of G off span(U_r) is at most μ = max(θ_{r+1}, λ_max(C)) + ‖R_g‖, with
    λ_max(C) ≤ min(‖C‖_F, trace C), ‖C‖_F² = ‖G‖_F² - ‖Θ‖_F² - 2‖R‖_F², trace C = trace G - Σθ.
    Then θ_i ≤ λ_i ≤ θ_i + 2ρ²/(η + √(η² + 4ρ²)) with η = θ_i - μ > 0 (Cauchy interlacing; Li & Li 2005),
    ρ = ‖R_r‖_F. Without a gap (η ≤ 0: σ_r inside a cluster that the guard block holds) Weyl's theorem on
    G = diag(Θ, C) + [[0, Bᵀ], [B, 0]] still gives λ_i ≤ max(θ_i, λ_max(C)) + ‖R‖_F (all m residuals): the
    i-th largest of the union of the θ's and C's eigenvalues is at most max(θ_i, λ_max(C)). The smaller of
    the two is used. ``e_g`` widens every bound for the round-off of the sliding sums and of Z.
    """
    m = theta.shape[0]
    th1 = max(theta[0], 0.0)
    if not th1 > 0.0:  # the subspace sees nothing of G (zero windows are handled before): not certified
        return np.inf, 0.0
    e_g = 2.0 * EPS * (mass_g + mass_z) + 2.0 * n * EPS * np.sqrt(max(fro2, 0.0))
    floor_s = 4.0 * EPS * (th1 * mass_z + m * th1 * th1)
    rho_r2 = 0.0
    rho_g2 = 0.0
    rho_lo2 = 0.0
    SV = np.dot(S, V)
    for i in range(m):
        q = -theta[i] * theta[i]
        for k in range(m):
            q += V[k, i] * SV[k, i]
        rho_lo2 += max(q - floor_s, 0.0)
        q = max(q, 0.0) + floor_s
        if i < r:
            rho_r2 += q
        else:
            rho_g2 += q
    sum_th = 0.0
    sum_th2 = 0.0
    for i in range(m):
        sum_th += theta[i]
        sum_th2 += theta[i] * theta[i]
    c2 = fro2 - sum_th2 - 2.0 * rho_lo2 + 8.0 * n * EPS * fro2
    c_fro = np.sqrt(max(c2, 0.0))
    c_tr = max(tr_g - sum_th + 4.0 * n * EPS * abs(tr_g), 0.0)
    c_max = min(c_fro, c_tr)
    top = c_max
    if m > r and theta[r] > top:
        top = theta[r]
    top += np.sqrt(rho_g2) + e_g
    rho_all = np.sqrt(rho_r2 + rho_g2)
    worst = 0.0
    worst_round = 0.0
    s1 = np.sqrt(th1)
    for i in range(r):
        th = max(theta[i], 0.0)
        # gap-free (Weyl): λ_i <= λ_i(diag(Θ, C)) + ‖B‖ <= max(θ_i, λ_max(C)) + ‖R‖_F
        delta = max(th, c_max + e_g) - th + rho_all
        eta = th - e_g - top
        if eta > 0.0:  # with a gap to the rest: the quadratic bound (Li & Li), far tighter for small ρ
            delta = min(delta, 2.0 * rho_r2 / (eta + np.sqrt(eta * eta + 4.0 * rho_r2)))
        sq = np.sqrt(th)
        err = max(np.sqrt(th + delta + e_g) - sq, sq - np.sqrt(max(th - e_g, 0.0))) / s1
        err_round = (np.sqrt(th + e_g) - sq) / s1
        if err > worst:
            worst = err
        if err_round > worst_round:
            worst_round = err_round
    return worst, worst_round


@njit(**JIT)
def _exact_window(ring, Nr, t, p, L, K, m, Q, sig_out):
    """Exact SVD of the window ending at t (the oracle path); restarts Q from its left vectors."""
    N = L + K - 1
    n = p * L
    s = t - N + 1
    b0 = _row(Nr, t, s)
    flat = ring.reshape(-1)
    H = np.empty((n, K))
    for j in range(K):
        off = (b0 + j) * p
        for k in range(n):
            H[k, j] = flat[off + k]
    u, sv, _vt = np.linalg.svd(H, full_matrices=False)
    for i in range(n):
        for j in range(m):
            Q[i, j] = u[i, j]
    for k in range(sig_out.shape[0]):
        sig_out[k] = sv[k]


@njit(inline="always", **JIT)
def _rebuild_window(ring, Nr, t, s, p, L, K, hist, nrm, G, ist, fst):
    """Exact lag products and G of the window ending at t (round-off of the sliding sums reset).

    Returns (trace G, ‖G‖_F²)."""
    _rebuild_lags(ring, Nr, t, p, L, K, hist, nrm)
    ist[I_REBUILDS] += 1
    ist[I_SINCE] = 0
    fst[F_MASS_G] = 0.0
    ist[I_G_T] = -1
    _gram_at(hist, s, p, L, G, ist, t)
    return _gram_stats(hist, nrm, s, p, L)


@njit(inline="always", **JIT)
def _go_dense(ist, longer):
    """Dense windows from the next one on, for a stretch that doubles (``longer``) or starts over."""
    b_len = min(max(2 * ist[I_BACKOFF], BACKOFF0), BACKOFF_MAX) if longer else BACKOFF0
    ist[I_BACKOFF] = b_len
    ist[I_UNTIL] = b_len
    ist[I_MODE] = 1


@njit(inline="always", **JIT)
def _dense_window(G, r, tol, e_g, fro2, vec, Wd, wv, cnt, lam, Q, sig, warm):
    """σ_1..σ_r of the window from the dense eigen-solve of the maintained G (``_dense``), into sig.

    Every value is certified by the gap-free bound of ``_dense`` (δ plus ``e_g``, the round-off of G):
    returns False when that exceeds ``tol`` σ_1 (then only the SVD of H itself is safe). ``vec``: also the
    top eigenvectors, into the columns of Q (to restart the tracker, or for ``last_left_vectors``).
    """
    n = G.shape[0]
    m = lam.shape[0]
    fro_g = np.sqrt(max(fro2, 0.0))
    if vec:
        delta = gram_top_vectors(G, m, fro_g, lam, Q) + e_g
    else:  # only the r wanted values: bisection costs per value
        delta = gram_top(G, r, fro_g, Wd, wv, cnt, lam, warm) + e_g
    s1 = np.sqrt(max(lam[0] - delta, 0.0))  # σ_1 is at least this
    if not (s1 > 0.0 and delta < np.inf):
        return False
    for i in range(r):
        if not sigma_error(lam[i], delta) <= tol * s1:  # (also catches a NaN)
            return False
        sig[i] = np.sqrt(max(lam[i], 0.0))
    return True


# the engine's configuration, one int array (a few array arguments dispatch much faster than many)
C_P, C_L, C_K, C_R, C_HOP, C_REFRESH, C_MAXIT, C_VEC, C_NR, C_M = range(10)
N_CFG = 10


@njit(**JIT)
def layout(p, L, m, Nr):
    """Offsets of ring, hist, nrm, G, Q, Z, A, S, theta, V, Wd in the one float buffer, and its length."""
    n = p * L
    sizes = (2 * Nr * p, L * L * p * p, L * L, n * n, n * m, n * m, m * m, m * m, m, m * m, n * n)
    offs = []
    o = 0
    for sz in sizes:
        offs.append(o)
        o += sz
    offs.append(o)
    return offs


@njit(**JIT)
def views(buf, cfg):
    """The state arrays as views of ``buf`` (see ``layout``)."""
    p = cfg[C_P]
    L = cfg[C_L]
    m = cfg[C_M]
    Nr = cfg[C_NR]
    n = p * L
    o = layout(p, L, m, Nr)
    ring = buf[o[0] : o[1]].reshape((2 * Nr, p))
    hist = buf[o[1] : o[2]].reshape((L, L, p, p))
    nrm = buf[o[2] : o[3]].reshape((L, L))
    G = buf[o[3] : o[4]].reshape((n, n))
    Q = buf[o[4] : o[5]].reshape((n, m))
    Z = buf[o[5] : o[6]].reshape((n, m))
    A = buf[o[6] : o[7]].reshape((m, m))
    S = buf[o[7] : o[8]].reshape((m, m))
    theta = buf[o[8] : o[9]]
    V = buf[o[9] : o[10]].reshape((m, m))
    Wd = buf[o[10] : o[11]].reshape((n, n))
    return ring, hist, nrm, G, Q, Z, A, S, theta, V, Wd


@njit(**JIT)
def update_packed(y, cfg, ist, fst, buf, out, tol):
    """Consume the samples y (n_new × p); write one row of σ_1..σ_r per completed window into out.

    The state is packed (``cfg`` ints, one float buffer ``buf``, see ``views``; a few array arguments
    dispatch much faster than many): what ``WindowSVD`` calls. Returns the number of windows written.
    """
    ring, hist, nrm, G, Q, Z, A, S, theta, V, Wd = views(buf, cfg)
    Nr = cfg[C_NR]
    p = cfg[C_P]
    L = cfg[C_L]
    K = cfg[C_K]
    r = cfg[C_R]
    hop = cfg[C_HOP]
    refresh = cfg[C_REFRESH]
    max_iter = cfg[C_MAXIT]
    want_vec = cfg[C_VEC] == 1
    N = L + K - 1
    n = p * L
    m = Q.shape[1]
    flat = ring.reshape(-1)
    # Qᵀa, Qᵀb of the newest sample; ``ab_t`` is the sample they belong to (-1: none in this call). They are
    # only computed where Z, A, S are slid; the first sketch of a window reads them only when they are
    # this sample's (they were once read uninitialised after a rebuild, and garbage there made the QR fail)
    alpha = np.zeros(m)
    beta = np.zeros(m)
    ab_t = -1
    za = np.empty(m)
    zb = np.empty(m)
    sig = np.empty(r)
    va = np.empty(n)
    vb = np.empty(n)
    wv = np.empty(WV_PER_N * n + WV_PER_K * m)  # work space of the dense eigen-solve
    cnt = np.empty(m, dtype=np.int64)
    lam = np.empty(m)
    warm = np.empty(r)
    # large hops: sliding Z, A, S costs ~4 n m flops per sample, more than one BLAS product G Q per window
    lazy = hop >= LAZY_HOP
    steps_dense = n / 80.0 if lazy else n / 40.0
    Om = np.empty((m, min(m, 2 * hop)))
    sketch2 = 2 * hop + 2 < m  # later steps: the Ritz vectors with the largest residuals
    Om2 = np.empty((m, min(m, 2 * hop + 2)))
    # lazy hops below n / 4: the columns that entered and left since the last window (rows of Dt, those that
    # left negated in Ds) slide Z = G Q to the new window in two products of n × 2h × m, half of one G Q
    slide = lazy and 4 * hop < n
    Dt = np.empty((2 * hop if slide else 0, n))
    Ds = np.empty((2 * hop if slide else 0, n))
    n_d = -1  # samples in Dt since the last window end (-1: Z is not the last window's G Q, or no window yet)
    n_out = 0
    for k in range(y.shape[0]):
        t = ist[I_T]
        pos = t % Nr
        bad = False
        for c in range(p):
            v = y[k, c]
            ring[pos, c] = v
            ring[pos + Nr, c] = v
            if not np.isfinite(v):
                bad = True
        ist[I_T] = t + 1
        if bad:
            ist[I_LAST_BAD] = t
            ist[I_DIRTY] = 1
        if t < N - 1:
            continue
        s = t - N + 1
        is_end = (t - (N - 1)) % hop == 0
        if ist[I_DIRTY] == 1 or ist[I_SINCE] >= refresh:
            if ist[I_LAST_BAD] >= s:  # a non-finite sample is still inside the window
                if is_end:
                    out[n_out, :] = np.nan
                    n_out += 1
                    ist[I_WINDOWS] += 1
                    ist[I_VALID] = 0
                continue
            _rebuild_lags(ring, Nr, t, p, L, K, hist, nrm)
            ist[I_REBUILDS] += 1
            ist[I_DIRTY] = 0
            ist[I_SINCE] = 0
            fst[F_MASS_G] = 0.0
            ist[I_G_T] = -1
            if ist[I_HAVE_Q] == 1:
                _gram_at(hist, s, p, L, G, ist, t)
                _refresh_products(G, Q, Z, A, S)
                fst[F_MASS_Z] = 0.0
            n_d = -1
        else:
            # slide the lag products: R_d(u) = R_d(u-1) + y[u+K-1] y[t]ᵀ - y[u-1] y[u-1+d]ᵀ, u = s+L-1-d
            rt = _row(Nr, t, t)
            for d in range(L):
                u = s + L - 1 - d
                rn = _row(Nr, t, u + K - 1)
                ro = _row(Nr, t, u - 1)
                ro2 = ro + d
                src = hist[d, (u - 1) % L]
                dst = hist[d, u % L]
                acc = 0.0
                for a in range(p):
                    yn = ring[rn, a]
                    yo = ring[ro, a]
                    for b in range(p):
                        val = src[a, b] + yn * ring[rt, b] - yo * ring[ro2, b]
                        dst[a, b] = val
                        acc += val * val
                nrm[d, u % L] = acc
            ist[I_SINCE] += 1
            # rank-2 change of G: + a aᵀ - b bᵀ with a = newest column, b = the column that left
            oa = _row(Nr, t, t - L + 1) * p
            ob = _row(Nr, t, s - 1) * p
            aa = 0.0
            bb = 0.0
            ab = 0.0
            for i in range(n):
                av = flat[oa + i]
                bv = flat[ob + i]
                aa += av * av
                bb += bv * bv
                ab += av * bv
            fst[F_MASS_G] += aa + bb
            if hop == 1 and ist[I_G_T] == t - 1:  # G in use at every sample: its rank-2 change beats re-assembly
                for i in range(n):
                    va[i] = flat[oa + i]
                    vb[i] = flat[ob + i]
                for i in range(n):
                    av = va[i]
                    bv = vb[i]
                    gi = G[i]
                    for j in range(n):
                        gi[j] += av * va[j] - bv * vb[j]
                ist[I_G_T] = t
            if n_d >= 0:
                if n_d < hop:
                    for i in range(n):
                        Dt[2 * n_d, i] = flat[oa + i]
                        Ds[2 * n_d, i] = flat[oa + i]
                        Dt[2 * n_d + 1, i] = flat[ob + i]
                        Ds[2 * n_d + 1, i] = -flat[ob + i]
                n_d += 1
            if ist[I_HAVE_Q] == 1 and not lazy:
                alpha[:] = 0.0
                beta[:] = 0.0
                za[:] = 0.0
                zb[:] = 0.0
                for i in range(n):
                    av = flat[oa + i]
                    bv = flat[ob + i]
                    for j in range(m):
                        alpha[j] += Q[i, j] * av
                        beta[j] += Q[i, j] * bv
                        za[j] += Z[i, j] * av
                        zb[j] += Z[i, j] * bv
                for i in range(n):
                    av = flat[oa + i]
                    bv = flat[ob + i]
                    for j in range(m):
                        Z[i, j] += av * alpha[j] - bv * beta[j]
                for i in range(m):
                    for j in range(m):
                        A[i, j] += alpha[i] * alpha[j] - beta[i] * beta[j]
                        S[i, j] += (
                            za[i] * alpha[j] + alpha[i] * za[j] - zb[i] * beta[j] - beta[i] * zb[j]
                            + aa * alpha[i] * alpha[j] + bb * beta[i] * beta[j]
                            - ab * (alpha[i] * beta[j] + beta[i] * alpha[j])
                        )
                fst[F_MASS_Z] += aa + bb
                ab_t = t
        if not is_end:
            continue
        # ---- a window ends here: certified Ritz values, improved or replaced when the bound fails ----
        tr_g, fro2 = _gram_stats(hist, nrm, s, p, L)
        if not 1e-280 < fro2 < 1e280:  # ‖G‖_F² at the edge of the float range (or a window of zeros)
            if _window_is_zero(ring, Nr, t, p, N):
                sig[:] = 0.0
            else:  # squares of the samples overflow or underflow: only the SVD of H itself is safe
                _exact_window(ring, Nr, t, p, L, K, m, Q, sig)
                ist[I_FALLBACKS] += 1
                ist[I_HAVE_Q] = 0  # Z = G Q cannot be kept at this scale; rebuilt from the data later
                ist[I_DIRTY] = 1
            for i in range(r):
                out[n_out, i] = sig[i]
            n_out += 1
            ist[I_WINDOWS] += 1
            ist[I_VALID] = 0
            ist[I_STEPPED] = 0
            continue
        done = False
        have_g = False  # G assembled for this window
        tracking = ist[I_MODE] == 0 and ist[I_HAVE_Q] == 1
        iters0 = ist[I_ITERS]
        if tracking and lazy:  # Z, A, S were not slid sample by sample: a power step Q ← orth(G Q) instead
            _gram_at(hist, s, p, L, G, ist, t)
            have_g = True
            if n_d == hop:  # Z ← G Q of this window from the last one's (only the step's direction uses it)
                put(Z, 0, 0, Z + np.dot(Ds.T, np.dot(Dt, Q)))
            else:
                put(Z, 0, 0, np.dot(G, Q))
            _power_step(G, Q, Z, A, S)
            fst[F_MASS_Z] = 0.0
            ist[I_ITERS] += 1
            iters0 = ist[I_ITERS]  # (every lazy window pays it: the block cost counts the steps beyond it)
        if tracking:
            prev_err = np.inf
            fresh = False  # theta/V already hold the Ritz pairs of A (after an expansion step)
            stepped = False
            # the last windows needed a step (hop 1 usually does): take it before checking, from Q itself,
            # which saves one Ritz solve; every 16th such window is checked first, to notice when steps stop
            # being needed
            if not lazy and ist[I_STEPPED] > 0 and ist[I_STEPPED] % 16 != 0 and n >= 2 * m:
                _gram_at(hist, s, p, L, G, ist, t)
                have_g = True
                sketch = 2 * hop < m
                if sketch:
                    # Ω = [Qᵀa, Qᵀb of this sample, fixed well-spread columns] (hop > 1: the other samples'
                    # directions; all fixed when this sample did not slide Z, e.g. right after a rebuild)
                    c0 = 2 if ab_t == t else 0
                    for i in range(m):
                        if c0 == 2:
                            Om[i, 0] = alpha[i]
                            Om[i, 1] = beta[i]
                        for c in range(c0, Om.shape[1]):
                            Om[i, c] = np.cos(0.7548776662466927 * (i + 1) * (c + 1) + 0.5698402909980532 * c)
                if _expand_step(G, Q.copy(), Z.copy(), 0.5 * (A + A.T), S.copy(), Q, Z, A, S, theta, V, Om, sketch):
                    ist[I_ITERS] += 1
                    fresh = True
                    stepped = True
            for it in range(max_iter + 1):
                if not fresh:
                    _ritz(A, theta, V)
                fresh = False
                err, err_round = _certify(theta, V, S, r, tr_g, fro2, fst[F_MASS_G], fst[F_MASS_Z], n, tol)
                if err <= tol:
                    done = True
                    break
                if it == max_iter or (it >= 1 and not err <= 0.5 * prev_err):
                    break  # the steps do not bring the bound down (no certifiable gap): dense solve
                prev_err = err
                if not have_g:
                    _gram_at(hist, s, p, L, G, ist, t)
                    have_g = True
                if err_round > 0.25 * tol:  # round-off of the sliding sums dominates: rebuild them
                    tr_g, fro2 = _rebuild_window(ring, Nr, t, s, p, L, K, hist, nrm, G, ist, fst)
                    _refresh_products(G, Q, Z, A, S)
                    fst[F_MASS_Z] = 0.0
                elif n >= 2 * m and _expand_step(
                    G, np.dot(Q, V), np.dot(Z, V), np.diag(theta), np.dot(V.T, np.dot(S, V)),
                    Q, Z, A, S, theta, V, Om2, sketch2 and _worst(S, theta, V, Om2),
                ):  # (from the Ritz vectors)
                    # Z = G Q still carries the round-off of its sliding updates: F_MASS_Z stays
                    ist[I_ITERS] += 1
                    fresh = True
                    stepped = True
                else:  # orthogonal iteration on the Ritz basis: Q ← orth(Z V), Z ← G Q
                    q, _r = np.linalg.qr(np.dot(Z, V))
                    put(Q, 0, 0, q)
                    ist[I_ITERS] += 1
                    stepped = True
                    _refresh_products(G, Q, Z, A, S)
                    fst[F_MASS_Z] = 0.0
            ist[I_STEPPED] = ist[I_STEPPED] + 1 if stepped else 0
        if done:
            ist[I_WARM] = t
            for i in range(r):
                sig[i] = np.sqrt(max(theta[i], 0.0))
            ist[I_TRACK_RUN] += 1
            ist[I_BLK_WIN] += 1
            ist[I_BLK_STEPS] += ist[I_ITERS] - iters0
            if ist[I_BLK_WIN] >= COST_BLOCK:
                if ist[I_BLK_STEPS] > steps_dense * ist[I_BLK_WIN]:  # certified, but dearer than dense
                    _go_dense(ist, True)
                    ist[I_HAVE_Q] = 0
                ist[I_BLK_WIN] = 0
                ist[I_BLK_STEPS] = 0
        else:
            # ---- dense: eigenvalues of the maintained G, certified without any gap condition ----
            if tracking:  # the tracker failed on this window: dense for a while, longer if it keeps failing
                _go_dense(ist, ist[I_TRACK_RUN] < TRACK_OK)
            restart = ist[I_MODE] == 0 or ist[I_UNTIL] <= 0  # (re)start the tracker from this window
            vec = restart or want_vec
            if not have_g:
                _gram_at(hist, s, p, L, G, ist, t)
            e_g = 2.0 * EPS * fst[F_MASS_G] + 2.0 * n * EPS * np.sqrt(max(fro2, 0.0))
            # the brackets start from this window's Ritz values (the tracker just failed here) or the last
            # window's values (G moved by h rank-2 terms since): a speed-up only, the counts certify
            nw = r if tracking or ist[I_WARM] == t - hop else 0
            for i in range(nw):
                warm[i] = theta[i]
            ok = _dense_window(G, r, tol, e_g, fro2, vec, Wd, wv, cnt, lam, Q, sig, warm[:nw])
            if not ok and fst[F_MASS_G] > 0.0:  # maybe the round-off of the sliding sums: rebuild and retry
                tr_g, fro2 = _rebuild_window(ring, Nr, t, s, p, L, K, hist, nrm, G, ist, fst)
                e_g = 2.0 * n * EPS * np.sqrt(max(fro2, 0.0))
                ok = _dense_window(G, r, tol, e_g, fro2, vec, Wd, wv, cnt, lam, Q, sig, warm[:nw])
            ist[I_FALLBACKS] += 1
            if ok:
                ist[I_DENSE] += 1
            else:  # the bound misses the tolerance (σ_i tiny against σ_1): the SVD of H itself
                _exact_window(ring, Nr, t, p, L, K, m, Q, sig)
                ist[I_SVD] += 1
            if restart:
                ist[I_MODE] = 0
                ist[I_HAVE_Q] = 1
                ist[I_TRACK_RUN] = 0
                ist[I_BLK_WIN] = 0
                ist[I_BLK_STEPS] = 0
                ist[I_STEPPED] = 0
                _refresh_products(G, Q, Z, A, S)
                fst[F_MASS_Z] = 0.0
                _ritz(A, theta, V)
            else:
                ist[I_HAVE_Q] = 0  # Z, A, S are not kept while dense
                ist[I_UNTIL] -= 1
                V[:, :] = 0.0  # (Q holds G's eigenvectors when want_vec)
                for i in range(m):
                    V[i, i] = 1.0
                for i in range(r):  # the next dense window's starting points
                    theta[i] = lam[i]
            ist[I_WARM] = t if ok or restart else -1
        for i in range(r):
            out[n_out, i] = sig[i]
        n_out += 1
        ist[I_WINDOWS] += 1
        ist[I_VALID] = 1
        # every tracked outcome leaves Z = G Q of this window (refreshed or carried exactly by the steps)
        n_d = 0 if slide and ist[I_MODE] == 0 and ist[I_HAVE_Q] == 1 else -1
    return n_out
