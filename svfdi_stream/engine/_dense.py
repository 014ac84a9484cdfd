"""The dense fallback of the engine: the top eigenvalues of the maintained Gram G = H Hᵀ (numba, private).

When the tracked subspace cannot be certified (σ_r inside a cluster of noise singular values, more rank
than modes, a dead channel), the engine solves the n × n eigenproblem of the Gram it already maintains
instead of the SVD of the n × K Hankel H: Householder tridiagonalisation T = Pᵀ G P (about 4/3 n³ flops,
written out here so that no LAPACK call, work-space query or allocation is made per window), then
Sturm-count brackets for the m largest eigenvalues of T only, shrunk by bisection until each holds one
eigenvalue and then by Newton's method on det(T - x I) (about 15 counts per value instead of the 55 of
plain bisection: at n = 30 this stage went from 19 µs to 7 µs, two thirds of the dense window before).

Error bound (values only). Householder tridiagonalisation is backward stable: T = Pᵀ (G + E) P with P
orthogonal and ‖E‖₂ ≤ ‖E‖_F ≤ c n u ‖G‖_F (u the unit round-off, c a small constant; Wilkinson, Higham
§19.3), and a Sturm count in floating point is the exact count of a matrix T + F with |F| ≤ 2.5 u |T|
entrywise (Kahan; Demmel §5.3.4), so a bracket of width w whose two ends were counted gives an eigenvalue
of T + F to w, whichever way its points were chosen (bisection or Newton steps). Weyl's theorem then puts each computed λ̂_i within

    δ = c n u ‖G‖_F + 5 u ‖T‖ + w   (+ e_G, the round-off of G against the exact H Hᵀ)

of λ_i(H Hᵀ), with no condition on gaps: clusters cost nothing. With c = 2 (``DENSE_C``) this is what
``dense_bound`` returns. For σ_i = √λ_i, |√λ̂ - √λ| = |λ̂ - λ| / (√λ̂ + √λ), hence

    |σ̂_i - σ_i| <= min(√δ, δ / (√λ̂_i + √max(λ̂_i - δ, 0))),

which is what the engine certifies against its tolerance (relative to σ_1). Since the contract is absolute
(1e-6 σ_1), the square root is harmless: even σ_i = 0 is within √δ, and δ <= 1e-12 σ_1² already meets
the contract for every i; here δ is about 1e-13 λ_1 at n = 256, so only σ_i below a few 1e-6 σ_1 can
miss the tighter default tolerance of 1e-7 σ_1, and those windows go to the SVD of H.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from svfdi_stream.config import JIT

EPS = 2.220446049250313e-16
DENSE_C = 2.0  # c in the backward-error bound c n u ‖G‖_F of the tridiagonalisation
WV_PER_N, WV_PER_K = 5, 10  # the work vector of ``gram_top``: 5 n + 10 k floats


@njit(**JIT)
def tridiagonalize(G, W, d, e, v, w):
    """Householder reduction of the symmetric G (n × n, untouched) to tridiagonal (d diagonal, e sub).

    W (n × n) is work space (overwritten with the reduced trailing blocks); v, w are work vectors (n).
    """
    n = G.shape[0]
    for i in range(n):
        for j in range(n):
            W[i, j] = G[i, j]
    for k in range(n - 2):
        m = n - k - 1  # length of the column below the diagonal
        d[k] = W[k, k]
        xmax = 0.0
        for i in range(k + 2, n):
            xmax = max(xmax, abs(W[i, k]))
        x0 = W[k + 1, k]
        if xmax == 0.0:  # already reduced in this column
            e[k] = x0
            continue
        xmax = max(xmax, abs(x0))
        # the reflector from the column scaled by its largest entry (no overflow or underflow in the norms),
        # v of unit length so that H = I - 2 v vᵀ
        s = 0.0
        for i in range(m):
            xi = W[k + 1 + i, k] / xmax
            v[i] = xi
            s += xi * xi
        nrm = np.sqrt(s)
        x0s = v[0]
        alpha = -nrm if x0s >= 0.0 else nrm
        v[0] = x0s - alpha
        vn = np.sqrt(2.0 * (s + nrm * abs(x0s)))  # ‖x̃ - alpha e1‖ (no cancellation: alpha has x̃0's other sign)
        for i in range(m):
            v[i] /= vn
        alpha *= xmax
        beta = 2.0
        # p = beta A22 v ; w = p - (beta/2)(vᵀp) v ; A22 -= v wᵀ + w vᵀ
        # (rows of the symmetric trailing block as columns: axpy form, which vectorises)
        for i in range(m):
            w[i] = 0.0
        for j in range(m):
            row = W[k + 1 + j]
            vj = beta * v[j]
            for i in range(m):
                w[i] += row[k + 1 + i] * vj
        vp = 0.0
        for i in range(m):
            vp += v[i] * w[i]
        half = 0.5 * beta * vp
        for i in range(m):
            w[i] -= half * v[i]
        for i in range(m):
            row = W[k + 1 + i]
            vi = v[i]
            wi = w[i]
            for j in range(m):
                row[k + 1 + j] -= vi * w[j] + wi * v[j]
        e[k] = alpha
    if n >= 2:
        d[n - 2] = W[n - 2, n - 2]
        e[n - 2] = W[n - 1, n - 2]
    d[n - 1] = W[n - 1, n - 1]


@njit(**JIT)
def top_eigenvalues(d, e, e2, k, lam, ws, cnt, warm):
    """The k largest eigenvalues of the tridiagonal (d, e), largest first, into lam; returns the width w.

    Each eigenvalue is bracketed by Sturm counts (cnt(x) = number of eigenvalues below x, from the signs of
    the pivots q_i of T - x I), starting from Gershgorin's interval, until the bracket is at most
    w = 4 u max|Gershgorin bound| wide. The points are chosen by bisection until the bracket holds this one
    eigenvalue only, then by Newton's method on det(T - x I) = Π q_i (its log-derivative Σ q_i'/q_i comes out
    of the same pass), with a last step of w/2 past the Newton limit to close the bracket from the other
    side; a point outside the bracket, or a step not below half the last one, falls back to bisection.
    Whatever chooses the points, the result is a bracket of width <= w certified by the counts, which is all
    the error bound uses (see ``dense_bound``); Newton only needs far fewer counts (about 15 instead of 55).
    The k lanes run side by side so that the pivots' divisions pipeline. ``ws`` is work space (10 k floats).
    ``warm`` (k values, or empty): starting points, e.g. the last window's eigenvalues when G changed by a
    few rank-2 terms since (each moves by at most their norm, Weyl); Newton then runs from there without
    waiting for isolation, until a step fails to halve (then bisection and the isolation rule take over).
    The brackets are counted either way, so a poor warm start costs time, never accuracy.
    """
    n = d.shape[0]
    lo = np.inf
    hi = -np.inf
    for i in range(n):
        r = 0.0
        if i > 0:
            r += abs(e[i - 1])
        if i < n - 1:
            r += abs(e[i])
        lo = min(lo, d[i] - r)
        hi = max(hi, d[i] + r)
    for i in range(n - 1):
        e2[i] = e[i] * e[i]
    scale = max(abs(lo), abs(hi))
    width = 4.0 * EPS * scale + 1e-300
    tiny = EPS * scale + 1e-300
    lo -= width
    hi += width  # strictly above every eigenvalue
    a = ws[0:k]
    b = ws[k : 2 * k]
    q = ws[2 * k : 3 * k]
    g = ws[3 * k : 4 * k]  # Σ q_i'/q_i = d/dx log|det(T - x I)|
    rr = ws[4 * k : 5 * k]  # q_i'/q_i of the last pivot
    nxt = ws[5 * k : 6 * k]  # the next point of each lane
    ca = ws[6 * k : 7 * k]  # cnt(a), cnt(b): the bracket holds cb - ca eigenvalues
    cb = ws[7 * k : 8 * k]
    wref = ws[8 * k : 9 * k]  # the last Newton step (inf: none)
    free = ws[9 * k : 10 * k]  # 1: Newton allowed before isolation (warm start, not yet failed)
    use_warm = warm.shape[0] >= k
    for j in range(k):
        a[j] = lo  # invariant: cnt(a_j) <= n - 1 - j < cnt(b_j)
        b[j] = hi
        ca[j] = 0.0
        cb[j] = n
        nxt[j] = warm[j] if use_warm else 0.5 * (lo + hi)
        free[j] = 1.0 if use_warm else 0.0
        wref[j] = np.inf
    for it in range(400):
        done = True
        for j in range(k):
            if b[j] - a[j] > width:
                done = False
                break
        if done:
            break
        for j in range(k):
            x = nxt[j]
            if not a[j] < x < b[j]:
                x = 0.5 * (a[j] + b[j])
            lam[j] = x
            v = d[0] - x
            if v == 0.0:
                v = tiny
            q[j] = v
            cnt[j] = 1 if v < 0.0 else 0
            rr[j] = -1.0 / v
            g[j] = rr[j]
        for i in range(1, n):
            di = d[i]
            ei = e2[i - 1]
            for j in range(k):
                v = q[j]
                if v == 0.0:
                    v = tiny
                t = ei / v
                v = di - lam[j] - t
                q[j] = v
                if v < 0.0:
                    cnt[j] += 1
                if v == 0.0:
                    v = tiny
                r = (t * rr[j] - 1.0) / v  # q_i' = -1 + (e²/q_{i-1}) q_{i-1}'/q_{i-1}
                rr[j] = r
                g[j] += r
        for j in range(k):
            x = lam[j]
            below = cnt[j] <= n - 1 - j  # the eigenvalue is at or above x
            if below:
                a[j] = x
                ca[j] = cnt[j]
            else:
                b[j] = x
                cb[j] = cnt[j]
            prop = 0.5 * (a[j] + b[j])
            if cb[j] - ca[j] == 1.0 or free[j] == 1.0:  # Newton's step from x, if it shrinks (else bisection)
                step = -1.0 / g[j]
                jump = abs(step) < 0.25 * width  # converged to round-off: close the other side of the bracket
                if jump:
                    step = 0.5 * width if below else -0.5 * width
                xn = x + step
                if a[j] < xn < b[j] and (jump or abs(step) <= 0.5 * wref[j]):
                    prop = xn
                    if not jump:
                        wref[j] = abs(step)
                else:
                    wref[j] = np.inf
                    free[j] = 0.0
            nxt[j] = prop
    for j in range(k):
        lam[j] = 0.5 * (a[j] + b[j])
    return width


@njit(**JIT)
def dense_bound(n, fro_g, t_norm, width):
    """δ: every computed eigenvalue is within δ of an exact one of G, in order (see the module docstring)."""
    return DENSE_C * n * EPS * fro_g + 5.0 * EPS * t_norm + width


@njit(**JIT)
def sigma_error(lam_hat, delta):
    """Bound on |√λ̂ - √λ| given |λ̂ - λ| <= δ."""
    lh = max(lam_hat, 0.0)
    lo = max(lam_hat - delta, 0.0)
    return min(np.sqrt(delta), delta / (np.sqrt(lh) + np.sqrt(lo) + 1e-300))


@njit(inline="always", **JIT)
def gram_top(G, k, fro_g, W, wv, cnt, lam, warm):
    """λ̂_1..λ̂_k of G (largest first) into lam; returns δ (without e_G) for ‖G‖_F = fro_g.

    W (n × n) and wv (``WV_PER_N`` n + ``WV_PER_K`` k floats), cnt (k ints) are work space; ``warm``: starting
    points for the brackets (see ``top_eigenvalues``), or an empty array.
    """
    n = G.shape[0]
    d = wv[0:n]
    e = wv[n : 2 * n]
    e2 = wv[2 * n : 3 * n]
    v = wv[3 * n : 4 * n]
    w = wv[4 * n : 5 * n]
    o = 5 * n
    tridiagonalize(G, W, d, e, v, w)
    tn = 0.0
    for i in range(n):
        r = abs(d[i])
        if i > 0:
            r += abs(e[i - 1])
        if i < n - 1:
            r += abs(e[i])
        tn = max(tn, r)
    width = top_eigenvalues(d, e, e2, k, lam, wv[o : o + 10 * k], cnt, warm)
    return dense_bound(n, fro_g, tn, width)


@njit(inline="always", **JIT)
def gram_top_vectors(G, k, fro_g, lam, U):
    """λ̂_1..λ̂_k and their eigenvectors (columns of U, n × k) by LAPACK's eigh; returns δ (without e_G).

    The symmetric QR / divide-and-conquer drivers rest on the same backward-stable Householder reduction,
    so the same bound holds (their eigenvalue stage is backward stable as well).
    """
    n = G.shape[0]
    ev, vec = np.linalg.eigh(G)
    for j in range(k):
        lam[j] = ev[n - 1 - j]
        for i in range(n):
            U[i, j] = vec[i, n - 1 - j]
    tn = max(abs(ev[0]), abs(ev[n - 1]))
    return dense_bound(n, fro_g, tn, 4.0 * EPS * tn)

