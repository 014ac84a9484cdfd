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
    Y[:, :] = np.dot(Y, Ri)
    return True


@njit(**JIT)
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
    Yt = np.ascontiguousarray(Y.T)
    for _pass in range(3):
        C = np.dot(Yt, Y)
        if _off_identity(C) <= 1e3 * EPS:
            Q[:, :] = Y
            return True
        if _pass == 2 or not _chol_pass(Y, C):
            return False
        Yt[:, :] = Y.T
    return False

