"""Streaming kernels under the windowed features: the anti-alias decimator and sliding projected columns.

Symbols: p channels, L block rows, K columns, n = pL; a window is the last N = 2L + K - 1 decimated
samples x(w0 .. w0 + N - 1) (counted from 0 since the last reset). Its future/past data Hankels Yf, Yp
(n × K, column t = x(w0+t+L .. w0+t+2L-1) and x(w0+t+L-1 .. w0+t)) give the correlation Hankel

    H = Yf Ypᵀ / K,   H_ij = Σ_{t<K} x(w0+t+L+i) x(w0+t+L-1-j)ᵀ / K   (p × p block, lag ℓ = i + j + 1).

Sliding projected columns. The subspace feature only ever uses Z = Lf H Rp ((r + m) × r, Lf and Rp the
fixed nominal factors), and Z is a sum over the window's columns:

    Z = Σ_t f(c) g(c)ᵀ / K,   f(c) = Lf yf(c),  g(c) = Rpᵀ yp(c),   c = w0 + t + L,

with yf(c) = x(c .. c+L-1) and yp(c) = x(c-1 .. c-L) stacked. Sample u completes the column c = u - L + 1:
it costs f and g (n (2r + m) multiply-adds) and the rank-one update of the running sum S of the last K
columns (f gᵀ in, the leaving column's out), and a window costs nothing more than reading S / K: no pL ×
pL matrix is formed, and nothing depends on K. The columns' f and g are kept for the last K + 1 columns;
every ``refresh`` samples S is summed again from them, so round-off never accumulates over more than
``refresh`` updates (the error against the definition is ~4e-11 relative on chain4, 25x below that of the
pL × pL lag products this replaced). The refresh times are counted in samples, so any split of the stream
into blocks gives bit-identical windows.

One call per block. ``subspace_block`` runs a whole small block of the subspace feature in one compiled
call: decimation, standardisation, the ring's mirrored rows and stamps, the windows' energy scan, the
projected columns, the tilts and (optionally) the data Hankel's σ by the ``WindowSVD``
kernel, in the order and with the kernels of the general path (so its windows are the same, bit for bit);
a block of a 1 s hop then costs one dispatch instead of some sixty numpy and Python steps.

Non-finite samples count as zero in the columns (so nothing is poisoned and they leave the sums exactly);
the caller marks the windows that held one.

Decimation. ``sos_decimate`` runs the cascaded second-order sections (transposed direct form II, as
``scipy.signal.sosfilt``) and keeps every ``q``-th output, at input indices ≡ q - 1 (mod q). The filter
starts in steady state for its first sample; a non-finite input sample makes the next decimated output a
row of NaN and restarts the filter (in steady state) at the next finite sample.

The public wrappers are the feature classes of :mod:`svfdi_stream.detect.features`; these kernels take
only arrays and scalars.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from svfdi_stream.config import JIT
from svfdi_stream.engine._kernels import update_packed
from svfdi_stream.engine.ring import ring_end, ring_store

__all__ = ["lag_history", "lu_tilt", "projected_tilts", "sliding_projections", "solve_tilt", "sos_decimate",
           "subspace_block", "tilts", "window_energy"]


def lag_history(rows: int, cols: int) -> int:
    """Samples before the newest one the kernel may read (a column's past block: 2L - 1 back)."""
    return 2 * rows - 1


@njit(**JIT)
def _finite_row(x, u):
    for a in range(x.shape[1]):
        v = x[u, a]
        if not (v - v == 0.0):  # NaN or ±inf
            return False
    return True


@njit(inline="always", **JIT)
def _project_row(x, row, M, m0, out):
    """out += Σ_a M[m0 + a] x[row, a] (one block row of a Hankel column projected); a non-finite sample adds
    nothing (its window is marked bad elsewhere)."""
    if _finite_row(x, row):
        for a in range(x.shape[1]):
            v = x[row, a]
            w = M[m0 + a]
            for k in range(out.shape[0]):
                out[k] += w[k] * v


@njit(**JIT)
def sliding_projections(x, count, n_new, Fb, Gb, S, LfT, Rp, L, K, hop, refresh, Z):
    """Consume the last ``n_new`` rows of ``x``; write Z = Lf H Rp of every window they end.

    x : (rows, p) the newest samples, oldest first; row rows - n_new is sample number ``count``; it must
        hold ``lag_history(L, K)`` samples before it (or every sample since the reset)
    Fb, Gb : (K + 1, r + m), (K + 1, r) state: f(c), g(c) of the last K + 1 columns, circular in c
    S : (r + m, r) state: Σ f(c) g(c)ᵀ over the last K columns
    LfT : (n, r + m) Lfᵀ; Rp : (n, r)
    Z : (max_windows, r + m, r) output; returns the number of windows written (ends: every hop-th count
        from N on, where N = 2L + K - 1 and a window's end is the count after its last sample)
    """
    rows, p = x.shape
    cap = Fb.shape[0]
    N = 2 * L + K - 1
    xo = count + n_new - rows  # count of x[0]
    rm = LfT.shape[1]
    r = Rp.shape[1]
    f = np.empty(rm)
    g = np.empty(r)
    nw = 0
    for u in range(count, count + n_new):
        if u == 0:
            S[:, :] = 0.0
        c = u - L + 1  # the column sample u completes: yf = x(c .. c+L-1), yp = x(c-1 .. c-L)
        if c >= L:
            f[:] = 0.0
            g[:] = 0.0
            for i in range(L):
                _project_row(x, c + i - xo, LfT, i * p, f)  # the future block row i: x(c + i)
                _project_row(x, c - 1 - i - xo, Rp, i * p, g)  # the past block row i: x(c - 1 - i)
            old = c - K  # the column that leaves the window
            if old >= L:
                so = old % cap
                for k in range(rm):
                    fk = f[k]
                    fo = Fb[so, k]
                    for j in range(r):
                        S[k, j] += fk * g[j] - fo * Gb[so, j]
            else:
                for k in range(rm):
                    for j in range(r):
                        S[k, j] += f[k] * g[j]
            slot = c % cap
            for k in range(rm):  # element loops, not row copies: no shape-check code to compile (seconds)
                Fb[slot, k] = f[k]
            for j in range(r):
                Gb[slot, j] = g[j]
            if refresh > 0 and u > 0 and u % refresh == 0:  # the exact sum of the kept columns
                S[:, :] = 0.0
                for cc in range(max(L, c - K + 1), c + 1):
                    s2 = cc % cap
                    for k in range(rm):
                        fk = Fb[s2, k]
                        for j in range(r):
                            S[k, j] += fk * Gb[s2, j]
        e = u + 1
        if e >= N and (e - N) % hop == 0:
            for k in range(rm):
                for j in range(r):
                    Z[nw, k, j] = S[k, j] / K
            nw += 1
    return nw


@njit(**JIT)
def sos_decimate(y, sos, zi, zi_unit, q, seen, state, out):
    """Filter ``y`` (n, p) with ``sos`` (s, 6) from state ``zi`` (s, 2, p), keep every q-th output.

    zi_unit : (s, 2) steady-state state for a unit input (``scipy.signal.sosfilt_zi``)
    seen : input samples before this block (since the reset)
    state : int64 (2,) flags, in/out: [0] the filter must (re)start at the next finite sample,
            [1] a non-finite sample arrived since the last output
    out : (n // q + 1, p); returns the number of outputs written
    """
    n, p = y.shape
    s = sos.shape[0]
    k = 0
    for t in range(n):
        fin = _finite_row(y, t)
        if not fin:
            state[0] = 1
            state[1] = 1
        elif state[0] == 1:
            for j in range(s):
                for a in range(p):
                    zi[j, 0, a] = zi_unit[j, 0] * y[t, a]
                    zi[j, 1, a] = zi_unit[j, 1] * y[t, a]
            state[0] = 0
        emit = (seen + t + 1) % q == 0
        if fin:
            for a in range(p):
                v = y[t, a]
                for j in range(s):
                    b0 = sos[j, 0]
                    w = b0 * v + zi[j, 0, a]
                    zi[j, 0, a] = sos[j, 1] * v - sos[j, 4] * w + zi[j, 1, a]
                    zi[j, 1, a] = sos[j, 2] * v - sos[j, 5] * w
                    v = w
                if emit:
                    out[k, a] = v
        if emit:
            if state[1] == 1:
                for a in range(p):
                    out[k, a] = np.nan
                state[1] = 0
            k += 1
    return k


@njit(**JIT)
def _jacobi_columns(A, V, want_v):
    """One-sided (Hestenes) Jacobi: rotate the columns of A (m × n) in place until they are orthogonal.

    Afterwards A = A₀ V with V (n × n, accumulated when ``want_v``; pass the identity) orthogonal, so the
    column norms are the singular values of A₀ (unsorted) and A's columns are U S. Accurate to round-off
    relative to each singular value (no squaring); a few sweeps for the 8 × 8 and 16 × 8 blocks here.
    """
    m, n = A.shape
    for _sweep in range(40):
        rotated = False
        for j in range(n - 1):
            for k in range(j + 1, n):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for i in range(m):
                    aj = A[i, j]
                    ak = A[i, k]
                    alpha += aj * aj
                    beta += ak * ak
                    gamma += aj * ak
                if gamma == 0.0 or abs(gamma) <= 1e-15 * np.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + np.hypot(1.0, zeta))
                c = 1.0 / np.sqrt(1.0 + t * t)
                s = c * t
                for i in range(m):
                    aj = A[i, j]
                    ak = A[i, k]
                    A[i, j] = c * aj - s * ak
                    A[i, k] = s * aj + c * ak
                if want_v:
                    for i in range(n):
                        vj = V[i, j]
                        vk = V[i, k]
                        V[i, j] = c * vj - s * vk
                        V[i, k] = s * vj + c * vk
        if not rotated:
            break


@njit(**JIT)
def _column_norms(A, out):
    for j in range(A.shape[1]):
        acc = 0.0
        for i in range(A.shape[0]):
            acc += A[i, j] * A[i, j]
        out[j] = np.sqrt(acc)


@njit(**JIT)
def projected_tilts(H, n, Lf, Rp, r, ridge, Z, T, tan, want_tan=True):
    """Per window w < n: Z = Lf H_w Rp ((r + m) × r), Y = Z[:r], X = Z[r:], and with Y = U S Vᵀ

        T_w   = X Yᵀ (Y Yᵀ + ε² I)⁻¹ = X V diag(1 / (s² + ε²)) (U S)ᵀ,   ε = ridge · mean(s)
        tan_w = singular values of X Y⁻¹ = those of X V diag(1 / s), descending (inf when Y is singular)

    ``want_tan`` False leaves tan NaN and skips its SVD of X V diag(1 / s) (learning reads Z and T only).
    The SVDs are one-sided Jacobi (:func:`_jacobi_columns`: Y V = U S directly). H : (≥ n, n_H, n_H);
    Lf : (r + m, n_H); Rp : (n_H, r); outputs Z (≥ n, r + m, r), T (≥ n, m, r), tan (≥ n, r). A window
    with a non-finite entry of Z gets NaN in T and tan.
    """
    for w in range(n):
        Z[w] = Lf @ (H[w] @ Rp)
    tilts(Z, n, r, ridge, T, tan, want_tan)


@njit(**JIT)
def tilts(Z, n, r, ridge, T, tan, want_tan=True):
    """The tilt T and the tangents of windows w < n from their Z (as ``projected_tilts``, whose second half
    this is, ``want_tan`` too); Z : (≥ n, r + m, r)."""
    rm = Z.shape[1]
    m = rm - r
    W = np.empty((r, r))  # Y, rotated into U S
    V = np.empty((r, r))
    s = np.empty(r)
    XV = np.empty((m, r))
    G = np.empty((m, r)) if m >= r else np.empty((r, m))  # X V diag(1/s), or its transpose when m < r
    sv = np.empty(min(m, r))
    for w in range(n):
        Zw = Z[w]
        ok = True
        for i in range(rm):
            for j in range(r):
                v = Zw[i, j]
                if not (v - v == 0.0):
                    ok = False
        if not ok:
            T[w] = np.nan
            tan[w] = np.nan
            continue
        for i in range(r):  # element loops, not slice copies: no shape-check code to compile (seconds)
            for j in range(r):
                W[i, j] = Zw[i, j]
        V[:, :] = 0.0
        for j in range(r):
            V[j, j] = 1.0
        _jacobi_columns(W, V, True)
        _column_norms(W, s)
        eps = ridge * s.mean()
        smin = s.min()
        for i in range(m):  # XV = X V
            for j in range(r):
                acc = 0.0
                for k in range(r):
                    acc += Zw[r + i, k] * V[k, j]
                XV[i, j] = acc
        for i in range(m):  # T = X V diag(1 / (s² + ε²)) (U S)ᵀ
            for a in range(r):
                acc = 0.0
                for j in range(r):
                    if s[j] > 0.0:
                        acc += XV[i, j] * W[a, j] / (s[j] * s[j] + eps * eps)
                T[w, i, a] = acc
        if not want_tan:
            for j in range(r):
                tan[w, j] = np.nan
            continue
        if smin <= 0.0 or m == 0:
            for j in range(r):
                tan[w, j] = np.inf if smin <= 0.0 else 0.0
            continue
        for i in range(m):
            for j in range(r):
                if m >= r:
                    G[i, j] = XV[i, j] / s[j]
                else:
                    G[j, i] = XV[i, j] / s[j]
        _jacobi_columns(G, V, False)
        _column_norms(G, sv)
        srt = np.sort(sv)
        ns = sv.shape[0]
        for j in range(ns):  # largest first
            sv[j] = srt[ns - 1 - j]
        for j in range(r):
            tan[w, j] = sv[j] if j < sv.shape[0] else 0.0


@njit(**JIT)
def solve_tilt(Z, r):
    """T = X Y⁻¹ (m × r) of Z = [Y; X] ((r + m) × r), from Yᵀ Tᵀ = Xᵀ by an LU with partial pivoting
    (:func:`lu_tilt`), raising ``numpy.linalg.LinAlgError`` when Y is exactly singular or Z holds a NaN or
    inf (as ``np.linalg.solve`` did here). Loops rather than LAPACK: the solve runs on every raised window
    (the isolation's X Y⁻¹ of the pooled Z), and its LAPACK binding cost about 6 µs a call and ~25 ms to
    load at the first alarm."""
    out = np.empty((Z.shape[0] - r, r))
    if not lu_tilt(Z, r, out):
        raise np.linalg.LinAlgError("solve_tilt: Y is singular or Z is not finite")
    return out


@njit(**JIT)
def lu_tilt(Z, r, out):
    """X Y⁻¹ of Z = [Y; X] into ``out`` (m × r) by an LU of Yᵀ with partial pivoting (as LAPACK's
    ``getrf``/``getrs``, unblocked: r = 8 is far below any block size); False (``out`` undefined) when Y is
    exactly singular or Z holds a NaN or inf."""
    m = Z.shape[0] - r
    for i in range(Z.shape[0]):
        for j in range(r):
            v = Z[i, j]
            if not (v - v == 0.0):
                return False
    A = np.empty((r, r))  # Yᵀ, then its L (unit, below the diagonal) and U factors
    B = np.empty((r, m))  # Xᵀ, then the solution
    for i in range(r):
        for j in range(r):
            A[i, j] = Z[j, i]
        for j in range(m):
            B[i, j] = Z[r + j, i]
    for k in range(r):
        piv = k
        big = abs(A[k, k])
        for i in range(k + 1, r):
            if abs(A[i, k]) > big:
                big = abs(A[i, k])
                piv = i
        if big == 0.0:
            return False
        if piv != k:
            for j in range(r):
                A[k, j], A[piv, j] = A[piv, j], A[k, j]
            for j in range(m):
                B[k, j], B[piv, j] = B[piv, j], B[k, j]
        d = A[k, k]
        for i in range(k + 1, r):
            f = A[i, k] / d
            A[i, k] = f
            for j in range(k + 1, r):
                A[i, j] -= f * A[k, j]
            for j in range(m):
                B[i, j] -= f * B[k, j]
    for i in range(r - 1, -1, -1):
        d = A[i, i]
        for j in range(m):
            acc = B[i, j]
            for k in range(i + 1, r):
                acc -= A[i, k] * B[k, j]
            B[i, j] = acc / d
            out[j, i] = B[i, j]
    return True


@njit(**JIT)
def window_energy(x, lo, weights, energy, bad):
    """Per window i (rows lo[i] .. lo[i] + len(weights) - 1 of x): energy[i] = sqrt(Σ_j w_j ‖x_j‖²) (the
    Frobenius norm of the window's block Hankel when w_j is sample j's multiplicity in it) and bad[i]
    whether a sample is NaN or inf (energy NaN then)."""
    span = weights.shape[0]
    p = x.shape[1]
    for i in range(lo.shape[0]):
        acc = 0.0
        b = False
        for j in range(span):
            row = lo[i] + j
            e = 0.0
            for a in range(p):
                v = x[row, a]
                if not (v - v == 0.0):
                    b = True
                e += v * v
            acc += weights[j] * e
        bad[i] = b
        energy[i] = np.nan if b else np.sqrt(acc)


@njit(**JIT)
def subspace_block(y, t, timed, sos, zi, zi_unit, q, seen, dstate, mean, scale, z,
                   ring, ring_t, total, W, weights, Fb, Gb, S, L, K, hop, refresh, lo,
                   LfT, Rp, r, ridge, Z, T, tan, energy, bad, ends, end_t,
                   hs_on, cfg, ist, fst, buf, hs, tol):
    """One block of the subspace feature (``SubspaceFeature.update`` for at most one ring piece).

    y : (n, p) input; t : (n,) int64 stamps, read when ``timed`` (else a decimated sample is stamped with
    its input index). Decimator state: sos, zi, zi_unit, q, seen, dstate (see ``sos_decimate``); z
    (n // q + 1, p) work space. Ring: mirrored rows ``ring`` (2 cap, p), ``ring_t`` (2 cap,), ``total``
    samples pushed before; W the window span, ``weights`` the samples' Hankel multiplicities. Column state
    ``Fb``, ``Gb``, ``S`` and the kernels' outputs as in ``sliding_projections`` and ``tilts``; per window
    ``energy``, ``bad``, ``ends`` (decimated count after the window's last sample) and ``end_t`` (its
    stamp); with ``hs_on`` the ``WindowSVD`` kernel state (cfg, ist, fst, buf, tol) and ``hs`` its σ
    over the window's energy. Bad windows get NaN in T, Z, tan and hs. Returns (decimated samples, windows,
    windows of the column kernel, windows of the σ kernel); the caller checks that the counts agree.
    """
    p = y.shape[1]
    k = sos_decimate(y, sos, zi, zi_unit, q, seen, dstate, z)
    first = (-(seen + 1)) % q
    cap = ring.shape[0] // 2
    for j in range(k):
        idx = seen + first + q * j
        for a in range(p):
            z[j, a] = (z[j, a] - mean[a]) / scale[a]
        ring_store(ring, ring_t, total + j, z[j], t[idx - seen] if timed else idx)
    tot = total + k
    if tot == 0:
        return k, 0, 0, 0
    held = min(tot, cap)
    end = ring_end(tot, cap)
    x = ring[end - held:end]
    xt = ring_t[end - held:end]
    e = max(W, total + 1)
    e += (-(e - W)) % hop
    nw = 0
    while e <= tot:
        ends[nw] = e
        lo[nw] = e - W - (tot - held)
        nw += 1
        e += hop
    window_energy(x, lo[:nw], weights, energy, bad)
    got = sliding_projections(x, total, k, Fb, Gb, S, LfT, Rp, L, K, hop, refresh, Z)
    if got == nw and nw > 0:
        tilts(Z, nw, r, ridge, T, tan, True)
    got_hs = nw
    if hs_on:
        got_hs = update_packed(z[:k], cfg, ist, fst, buf, hs, tol)
    for i in range(nw):
        end_t[i] = xt[lo[i] + W - 1]
        if hs_on and got_hs == nw:
            d = max(energy[i], 1e-300)
            for j in range(hs.shape[1]):
                hs[i, j] /= d
        if bad[i]:
            T[i] = np.nan
            Z[i] = np.nan
            tan[i] = np.nan
            if hs_on:
                hs[i] = np.nan
    return k, nw, got, got_hs
