"""Small dense helpers of the tracker (numba, private): an orthonormal basis by Cholesky QR.

``orth_cols`` replaces a Householder QR of an n × m block (n >> m) in the per-window power step of the
tracker (``_kernels``): numba's ``np.linalg.qr`` makes a LAPACK work-space query and several allocations
per call, which at the engine's sizes (n = 30-256, m = 8-15) costs more than the arithmetic.

Cholesky QR twice (CholQR2; Yamamoto, Nakatsukasa, Yanagisawa & Fukaya 2015): with C = Yᵀ Y = Rᵀ R,
Y R⁻¹ is orthonormal to O(κ(Y)² u); a second pass on that result brings the loss of orthogonality to O(u)
whenever κ(Y) <= u^(-1/2) (about 1e8). The columns are scaled to unit length first, so κ is that of their
directions, not of their (very unequal) lengths: the power step's Y = G Q has columns close to θ_i q_i,
nearly orthogonal directions, κ close to 1. The result is checked: ``orth_cols`` returns False (and leaves
Q untouched) when a pivot is not positive or the result is not orthonormal to 1e3 u, and the caller then
takes the Householder QR.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from svfdi_stream.config import JIT

EPS = 2.220446049250313e-16


@njit(**JIT)
def put(dst, i0, j0, src):
    """dst[i0:i0 + a, j0:j0 + b] = src (a × b) as plain loops.

    numba compiles every array slice assignment into a broadcasting copy with a formatted shape error, some
    thousands of LLVM instructions per calling function, which its linking then optimises again in every
    caller up to the entry point; the engine's shapes always match, so this copies (bounds checked) instead.
    """
    a, b = src.shape
    if i0 < 0 or j0 < 0 or i0 + a > dst.shape[0] or j0 + b > dst.shape[1]:
        raise ValueError("put: block outside the destination")
    for i in range(a):
        for j in range(b):
            dst[i0 + i, j0 + j] = src[i, j]


@njit(inline="always", **JIT)
def _chol_pass(Y, C):
    """Y ← Y R⁻¹ with Rᵀ R = C (= Yᵀ Y); False when the Cholesky factorisation breaks down."""
    m = C.shape[0]
    R = np.zeros((m, m))
    for j in range(m):
        s = C[j, j]
        for k in range(j):
            s -= R[k, j] * R[k, j]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        R[j, j] = d
        for i in range(j + 1, m):
            t = C[j, i]
            for k in range(j):
                t -= R[k, j] * R[k, i]
            R[j, i] = t / d
    Ri = np.zeros((m, m))  # R⁻¹ (upper triangular), then one product Y R⁻¹
    for j in range(m):
        Ri[j, j] = 1.0 / R[j, j]
        for i in range(j - 1, -1, -1):
            t = 0.0
            for k in range(i + 1, j + 1):
                t += R[i, k] * Ri[k, j]
            Ri[i, j] = -t / R[i, i]
    put(Y, 0, 0, np.dot(Y, Ri))
    return True


@njit(inline="always", **JIT)
def _off_identity(C):
    m = C.shape[0]
    worst = 0.0
    for i in range(m):
        for j in range(m):
            worst = max(worst, abs(C[i, j] - (1.0 if i == j else 0.0)))
    return worst


@njit(**JIT)
def orth_cols(X, Q):
    """Q ← an orthonormal basis of span(X) (n × m, n >= m) by CholQR2; False (Q untouched) if it fails.

    The second pass is skipped when the first already gives Yᵀ Y = I to 1e3 u (its Gram is the check).
    """
    n, m = X.shape
    Y = np.empty((n, m))
    for j in range(m):
        s = 0.0
        for i in range(n):
            s += X[i, j] * X[i, j]
        if not 0.0 < s < np.inf:
            return False
        s = 1.0 / np.sqrt(s)
        for i in range(n):
            Y[i, j] = X[i, j] * s
    Yt = np.empty((m, n))
    put(Yt, 0, 0, Y.T)
    for _pass in range(3):
        C = np.dot(Yt, Y)
        if _off_identity(C) <= 1e3 * EPS:
            put(Q, 0, 0, Y)
            return True
        if _pass == 2 or not _chol_pass(Y, C):
            return False
        put(Yt, 0, 0, Y.T)
    return False



@njit(**JIT)
def orth_against(U, R, W):
    """W ← an orthonormal basis of the part of span(R) orthogonal to the orthonormal U (n × m, R n × k).

    Classical Gram-Schmidt twice per column (against U and the columns already done), each column scaled
    to unit length first; a column that loses more than 1 - 1e-8 of its length to the projections is
    replaced by a fixed well-spread vector, projected the same way. Returns False when the result is not
    orthonormal and orthogonal to U to 1e3 u (the caller then takes another step), True otherwise.
    """
    n, m = U.shape
    k = R.shape[1]
    c = np.empty(m + k)
    w = np.empty(n)
    for j in range(k):
        for attempt in range(2):
            if attempt == 0:
                for i in range(n):
                    w[i] = R[i, j]
            else:
                for i in range(n):
                    w[i] = np.cos(0.7548776662466927 * (i + 1) * (j + 2) + 0.5698402909980532 * j)
            s = 0.0
            for i in range(n):
                s += w[i] * w[i]
            if not 0.0 < s < np.inf:
                continue
            s = 1.0 / np.sqrt(s)
            for i in range(n):
                w[i] *= s
            for _pass in range(2):
                for l in range(m + j):
                    c[l] = 0.0
                for i in range(n):
                    wi = w[i]
                    ui = U[i]
                    for l in range(m):
                        c[l] += ui[l] * wi
                    wr = W[i]
                    for l in range(j):
                        c[m + l] += wr[l] * wi
                for i in range(n):
                    acc = 0.0
                    ui = U[i]
                    for l in range(m):
                        acc += ui[l] * c[l]
                    wr = W[i]
                    for l in range(j):
                        acc += wr[l] * c[m + l]
                    w[i] -= acc
            s = 0.0
            for i in range(n):
                s += w[i] * w[i]
            if s > 1e-16:  # (of a unit vector: not lost to the projections)
                s = 1.0 / np.sqrt(s)
                for i in range(n):
                    W[i, j] = w[i] * s
                break
            if attempt == 1:
                return False
    # the check: [U, W]ᵀ W = [0; I] to 1e3 u
    for j in range(k):
        for l in range(m + k):
            acc = 0.0
            if l < m:
                for i in range(n):
                    acc += U[i, l] * W[i, j]
                want = 0.0
            else:
                for i in range(n):
                    acc += W[i, l - m] * W[i, j]
                want = 1.0 if l - m == j else 0.0
            if not abs(acc - want) <= 1e3 * EPS:
                return False
    return True
