"""Streaming singular values of sliding block-Hankel windows: ``WindowSVD``.

Symbols: p channels, L block rows, K columns, r tracked singular values, h the hop. A *window* is the
pL × K block Hankel H of the last N = L + K - 1 samples (``H[i*p:(i+1)*p, j] = y[s + i + j]``, see
:func:`svfdi_stream.engine.hankel.block_hankel`), and σ_1 >= ... >= σ_r are its r largest singular values.

Window timing. Counting samples from 0 since construction or :meth:`WindowSVD.reset`, the first window
ends at sample N - 1 (the N-th sample) and then one ends at every h-th sample: at samples N - 1 + k h,
k = 0, 1, ... The hop phase is thus relative to the first complete window, and restarts with it after a
reset. Because windows are defined by sample numbers only, any split of the stream into blocks gives the
same windows and (to round-off) the same values.

Methods. ``method="exact"`` rebuilds H and calls LAPACK (``numpy.linalg.svd``) per window: the oracle.
``method="fast"`` (default) runs one numba kernel per ``update`` call (see
:mod:`svfdi_stream.engine._kernels`): sliding lag products of the Gram G = H Hᵀ, a warm-started subspace
of r + g directions kept consistent with G at O(pL (r + g)) per sample, Ritz values per window with a
residual certificate of their error, block Rayleigh-Ritz steps on the Ritz vectors and their residuals when
the certificate is too loose, and an exact rebuild of the lag products every ``refresh`` samples. From hop 8
on (the monitor's ``hankel_sigma`` runs at hop 10) each window first takes one power step Q ← orth(G Q)
with its own G (G Q slid from the last window's by the columns that entered and left when the hop is
below pL / 4; Cholesky QR twice): h samples move the dominant subspace by more than the certificate
allows, and one power step shrinks that angle by about θ_{m+1}/θ_i, which on data with a gap below σ_r
is enough for the certificate without a block Rayleigh-Ritz step. No bound is taken from the step
itself: the certificate below is evaluated on Q's exact products G Q, Qᵀ G Q, (G Q)ᵀ G Q. Every
emitted value is certified to |σ̂_i - σ_i| <= ``tol`` · σ_1 (default 1e-7, inside the 1e-6 contract) or
computed exactly.

Certificates. (1) Tracked windows: with θ the Ritz values of the m = r + g dimensional subspace, R its
residual G U - U Θ and C the compression of G to the complement (λ_max(C) bounded through trace and
Frobenius norm), Cauchy interlacing gives θ_i <= λ_i, and λ_i <= θ_i + 2‖R_r‖²/(η + √(η² + 4‖R_r‖²)) when
there is a gap η = θ_i - max(θ_{r+1}, λ_max(C)) - ‖R_g‖ > 0 (Li & Li), or, with no gap at all (a cluster
at the rank boundary held by the guard block), λ_i <= max(θ_i, λ_max(C)) + ‖R‖_F by Weyl's theorem on
G = diag(Θ, C) + [[0, Bᵀ], [B, 0]], ‖B‖ <= ‖R‖_F. (2) Dense windows (:mod:`svfdi_stream.engine._dense`):
when σ_r sits inside a cluster of noise singular values (noise-dominated data, more rank than modes, a
dead channel) no subspace bound can pass, because λ_max(C) is itself of the size of λ_r. Those windows
take the eigenvalues of the maintained n × n Gram instead of the SVD of the n × K matrix H: Householder
tridiagonalisation (backward stable, ‖E‖ <= c n u ‖G‖_F) and brackets of width w counted by Sturm
sequences (shrunk by bisection until each holds one eigenvalue, then by Newton steps on det(T - x I);
the bound needs only the counted ends), so by Weyl each λ̂_i is within δ = c n u ‖G‖_F + 5 u ‖T‖ + w + e_G
of λ_i(H Hᵀ) whatever the gaps (e_G: the round-off of the sliding sums). The square root is harmless for the absolute contract: |√λ̂ - √λ| <= min(√δ, δ / (√λ̂ + √(λ̂ - δ))),
so σ_i near σ_1 carry an error of about δ / (2 σ_1), and even σ_i = 0 is within √δ; a Gram error
δ <= 1e-12 σ_1² meets 1e-6 σ_1 for every i, and here δ is about 1e-13 λ_1 at n = 256. Only windows
whose tiny σ_i (below a few 1e-6 σ_1) miss the tighter ``tol`` go to the SVD of H.

Paths. The kernel starts from a dense window (its eigenvectors start the tracker). A tracked window whose
certificate does not pass after the improvement steps, or a block of 32 tracked windows that averaged
more steps than a dense solve costs (max(2, pL / 40)), switches to dense windows for a stretch of 8
windows, doubled (up to 1024) while the tracker keeps failing soon after it is restarted. So on any data a
window costs at most about one dense Gram eigen-solve plus the O((pL)²) per-sample Gram update: what a
plain sliding Gram + ``eigvalsh`` costs, and on data with a gap far less.

Deferred certificates (considered, not used). Between two certified windows one sample changes G by
a aᵀ - b bᵀ, so by Weyl each λ_i moves by at most ‖a‖² + ‖b‖²; carrying certified values forward with
that allowance (or with a first-order update u_iᵀ(a aᵀ - b bᵀ)u_i and a second-order remainder
‖a aᵀ - b bᵀ‖²/gap) would skip the eigen-solve. It cannot hold the contract for even one sample on the
benchmark's signals: ‖a‖² is 1.7e-2 λ_1 at W1 and 6e-3 λ_1 at W2/W3, while 1e-6 σ_1 on σ_r needs
|Δλ_r| <= 2e-6 σ_1 σ_r, about 3e-7 λ_1 at W1 (σ_r ≈ 0.13 σ_1), and the gap λ_r - λ_{r+1} is 1.2e-2 λ_1 there,
so even the remainder is larger than the allowance. Likewise the tracked subspace without an improvement
step: one sample after an exact basis its residual certificate is 1.6e-3 (W1) and 1.7e-5 (W2) against
the 1e-7 tolerance. So every hop-1 window keeps one certified solve: a sketched Rayleigh-Ritz step
(tracked) or the dense Gram solve.

Non-finite input: every window containing a NaN or inf sample is a row of NaN; the engine rebuilds its
state from the data once the bad samples have left the window, so later windows are exact again.
"""

from __future__ import annotations

import contextlib
import sys
from dataclasses import dataclass

import numpy as np

from svfdi_stream import config
from svfdi_stream.errors import ConfigError, DataError

__all__ = ["EngineState", "WindowSVD"]

#: What is said on stderr when the fast engine has to be compiled (no usable entry in numba's cache).
COMPILE_NOTICE = "svfdi: compiling the engine for this machine (first run only, up to a minute)"
_engine_called = False  # the fast kernel has been called in this process (its cache lookup is done)


@contextlib.contextmanager
def _compile_notice(dispatcher, message: str = COMPILE_NOTICE):
    """Print ``message`` on stderr if ``dispatcher`` gets compiled inside the block.

    numba's ``numba:compile`` event starts only after its on-disk cache lookup has missed, so the message
    appears exactly when the kernel is compiled rather than loaded (once per machine and source version).
    """
    from numba.core import event

    class Notice(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            if ev.data["dispatcher"] is dispatcher:
                print(message, file=sys.stderr, flush=True)

        def on_end(self, ev: event.Event) -> None:
            pass

    with event.install_listener("numba:compile", Notice()):
        yield


@dataclass(frozen=True)
class EngineState:
    """Read-only counters of a :class:`WindowSVD` (cumulative over resets).

    Attributes
    ----------
    samples : samples consumed
    windows : windows emitted (NaN windows included)
    refreshes : exact rebuilds of the sliding Gram (periodic, at start and after gaps or bad samples)
    iterations : subspace improvement steps (each one O((pL)² (r + g)) product with G)
    fallbacks : windows the tracked subspace did not certify, computed by a dense solve instead
    resets : calls of :meth:`WindowSVD.reset`
    dense : of the fallbacks, those from the eigen-solve of the maintained Gram (the usual dense path)
    svd : of the fallbacks, those from the SVD of H (the Gram bound missed the tolerance)
    """

    samples: int
    windows: int
    refreshes: int
    iterations: int
    fallbacks: int
    resets: int
    dense: int = 0
    svd: int = 0


def _int_arg(value: object, name: str, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ConfigError(f"{name} must be an integer, got {value!r}", field=name)
    v = int(value)
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{name} must be {rng}, got {v}", field=name)
    return v


class WindowSVD:
    """The r largest singular values of every sliding block-Hankel window of a p-channel stream.

    Parameters
    ----------
    channels : int
        p, number of output channels.
    rows : int
        L, block rows of the Hankel matrix.
    cols : int
        K, columns of the Hankel matrix.
    rank : int
        r, how many singular values to return (1 <= r <= min(pL, K)).
    hop : int
        A window ends at every ``hop``-th sample (after the first one); default 1.
    method : {"fast", "exact"}
        Tracked numba engine with certified error, or rebuild + LAPACK per window.
    vectors : bool
        Also keep the top-r left singular vectors of the last window (``last_left_vectors``).
    guard : int, optional
        Guard directions g tracked beyond r (default max(2, min(5, r // 2 + 1)), limited by min(pL, K) - r).
    tol : float, optional
        Certified error bound of the fast path, relative to σ_1 (default ``config.ENGINE_TOL``).
    refresh : int, optional
        Samples between exact rebuilds of the sliding Gram (default max(4 K, 4096)).

    Examples
    --------
    >>> import numpy as np
    >>> y = np.random.default_rng(0).standard_normal((40, 2))
    >>> eng = WindowSVD(channels=2, rows=3, cols=10, rank=2, hop=5)
    >>> eng.update(y).shape    # windows end at samples 11, 16, ..., 36
    (6, 2)
    """

    def __init__(
        self,
        *,
        channels: int,
        rows: int,
        cols: int,
        rank: int,
        hop: int = 1,
        method: str = "fast",
        vectors: bool = False,
        guard: int | None = None,
        tol: float | None = None,
        refresh: int | None = None,
    ) -> None:
        p = _int_arg(channels, "channels", 1)
        L = _int_arg(rows, "rows", 1)
        K = _int_arg(cols, "cols", 1)
        n_max = min(p * L, K)
        r = _int_arg(rank, "rank", 1, n_max)
        h = _int_arg(hop, "hop", 1)
        if method not in ("fast", "exact"):
            raise ConfigError(f"method must be 'fast' or 'exact', got {method!r}", field="method")
        if not isinstance(vectors, bool | np.bool_):
            raise ConfigError(f"vectors must be a bool, got {vectors!r}", field="vectors")
        g = max(2, min(5, r // 2 + 1)) if guard is None else _int_arg(guard, "guard", 0)
        g = min(g, n_max - r)
        tol = config.ENGINE_TOL if tol is None else tol
        if isinstance(tol, bool) or not isinstance(tol, float | int) or not 0.0 < float(tol) < 1.0:
            raise ConfigError(f"tol must be a number in (0, 1), got {tol!r}", field="tol")
        if refresh is None:
            refresh = config.ENGINE_REFRESH or max(4 * K, 4096)
        refresh = _int_arg(refresh, "refresh", 1)

        self.channels, self.rows, self.cols, self.rank, self.hop = p, L, K, r, h
        self.method, self.vectors, self.guard = method, bool(vectors), g
        self._fast = method == "fast"
        self.tol, self.refresh = float(tol), refresh
        self._n = p * L
        self._N = L + K - 1
        self._samples = 0
        self._resets = 0
        self._last_u: np.ndarray | None = None
        if method == "fast":
            from svfdi_stream.engine import _kernels as kern

            self._kern = kern
            m = r + g
            n = self._n
            self._Nr = self._N + 1  # one sample more than a window: the column that just left
            self._ist = np.zeros(kern.N_ISTATE, dtype=np.int64)
            self._fst = np.zeros(kern.N_FSTATE)
            self._cfg = np.zeros(kern.N_CFG, dtype=np.int64)
            self._cfg[[kern.C_P, kern.C_L, kern.C_K, kern.C_R, kern.C_HOP]] = p, L, K, r, h
            self._cfg[[kern.C_REFRESH, kern.C_MAXIT, kern.C_VEC, kern.C_NR, kern.C_M]] = (
                refresh, config.ENGINE_MAX_ITER, int(self.vectors), self._Nr, m
            )
            # ring (2 (N+1) × p), lag products (L × L × p × p) and their norms, G and the dense solve's work
            # space (n × n each), Q, Z (n × m), A, S, V (m × m), θ: O(n² + N p) in one buffer
            self._buf = np.zeros(kern.layout(p, L, m, self._Nr)[-1])
            (self._ring, self._hist, self._nrm, self._G, self._Q, self._Z, self._A, self._S, self._theta,
             self._V, self._Wd) = kern.views(self._buf, self._cfg)  # fmt: skip
        else:
            self._tail = np.zeros((0, p))
            self._counters = {"windows": 0}
        self._clear()

    # ------------------------------------------------------------------------------------------------------
    def _clear(self) -> None:
        if self.method == "fast":
            k = self._kern
            self._ist[k.I_T] = 0
            self._ist[k.I_LAST_BAD] = -1
            self._ist[k.I_DIRTY] = 1
            self._ist[k.I_SINCE] = 0
            self._ist[k.I_VALID] = 0
            self._ist[k.I_STEPPED] = 0
            self._ist[k.I_G_T] = -1
            self._ist[k.I_MODE] = 0
            self._ist[k.I_TRACK_RUN] = 0
            self._ist[k.I_UNTIL] = 0
            self._ist[k.I_WARM] = -1
        else:
            self._tail = np.zeros((0, self.channels))
            self._last_u = None
        self._seen = 0  # samples since reset

    def reset(self) -> None:
        """Start over after a gap in the data: the next window needs L + K - 1 new samples."""
        self._clear()
        self._resets += 1

    def _count_windows(self, n: int) -> int:
        first_end = self._N - 1
        lo = self._seen
        hi = lo + n - 1
        if n == 0 or hi < first_end:
            return 0
        if self.hop == 1:
            return hi - (lo if lo > first_end else first_end) + 1
        start = max(lo, first_end)
        k0 = -(-(start - first_end) // self.hop)
        e0 = first_end + k0 * self.hop
        return 0 if e0 > hi else (hi - e0) // self.hop + 1

    def update(self, block: np.ndarray) -> np.ndarray:
        """Consume samples; return σ_1..σ_r of every window completed inside the block.

        Parameters
        ----------
        block : array_like, shape (n, p) (or (n,) when p == 1)
            New samples, oldest first.

        Returns
        -------
        sigma : ndarray, shape (n_windows, r)
            Largest first; a row of NaN for a window that contains a non-finite sample.
        """
        y = block
        if not (  # the common case needs no conversion: skip the calls (this is per-window latency at hop 1)
            type(y) is np.ndarray and y.dtype == np.float64 and y.ndim == 2 and y.flags.c_contiguous
        ):
            y = np.asarray(block, dtype=np.float64)
            if y.ndim == 1 and self.channels == 1:
                y = y[:, None]
            y = np.ascontiguousarray(y)
        if y.ndim != 2 or y.shape[1] != self.channels:
            raise DataError(f"block must have shape (n, {self.channels}), got {np.shape(block)}", field="block")
        n = y.shape[0]
        seen = self._seen
        if self.hop == 1 and seen >= self._N - 1:  # every sample ends a window (the per-window latency path)
            n_win = n
        else:
            n_win = self._count_windows(n)
        out = np.empty((n_win, self.rank))
        if n:
            if self._fast:
                if _engine_called:
                    written = self._kern.update_packed(y, self._cfg, self._ist, self._fst, self._buf, out, self.tol)
                else:
                    written = self._first_fast_update(y, out)
            else:
                written = self._update_exact(y, out)
            if written != n_win:  # pragma: no cover - internal consistency
                raise RuntimeError("window count mismatch")
        self._seen = seen + n
        self._samples += n
        return out

    def _first_fast_update(self, y: np.ndarray, out: np.ndarray) -> int:
        """The process's first call of the kernel: says so on stderr if it has to be compiled."""
        global _engine_called
        kern = self._kern
        with _compile_notice(kern.update_packed):
            written = kern.update_packed(y, self._cfg, self._ist, self._fst, self._buf, out, self.tol)
        _engine_called = True
        return written

    def _update_exact(self, y: np.ndarray, out: np.ndarray) -> int:
        N, L, K, p, r = self._N, self.rows, self.cols, self.channels, self.rank
        ext = np.concatenate([self._tail, y])
        base = self._seen - self._tail.shape[0]  # sample number of ext[0]
        ends = self._seen + np.arange(y.shape[0])
        ends = ends[(ends >= N - 1) & ((ends - (N - 1)) % self.hop == 0)]
        finite = np.isfinite(ext).all(axis=1)
        for w, e in enumerate(ends):
            lo = e - N + 1 - base
            win = ext[lo : lo + N]
            last = w == ends.size - 1
            if not finite[lo : lo + N].all():
                out[w] = np.nan
                if last:
                    self._last_u = np.full((p * L, r), np.nan)
                continue
            H = np.empty((p * L, K))
            for i in range(L):
                H[i * p : (i + 1) * p, :] = win[i : i + K].T
            if last and self.vectors:
                u, s, _ = np.linalg.svd(H, full_matrices=False)
                self._last_u = _fix_signs(u[:, :r].copy())
            else:
                s = np.linalg.svd(H, compute_uv=False)
            out[w] = s[:r]
        self._tail = ext[-(N - 1) :].copy() if N > 1 else ext[:0].copy()
        self._counters["windows"] += ends.size
        return int(ends.size)

    # ------------------------------------------------------------------------------------------------------
    @property
    def last_left_vectors(self) -> np.ndarray | None:
        """Top-r left singular vectors (pL × r, columns largest first) of the last window, or None.

        Only with ``vectors=True``; NaN when that window held non-finite samples. Each column's sign is
        fixed so that its entry of largest magnitude is positive.
        """
        if not self.vectors:
            return None
        if self.method == "exact":
            return self._last_u
        k = self._kern
        if self._ist[k.I_WINDOWS] == 0:
            return None
        if self._ist[k.I_VALID] == 0:
            return np.full((self._n, self.rank), np.nan)
        return _fix_signs(self._Q @ self._V[:, : self.rank])

    @property
    def nbytes(self) -> int:
        """Bytes held by the engine's arrays: O((pL)² + N p) for the fast path (G, the lag products, the
        dense solve's work space, the ring of N + 1 samples, the tracked basis), O(N p) for ``exact``."""
        if self.method == "fast":
            return int(self._buf.nbytes + self._ist.nbytes + self._fst.nbytes + self._cfg.nbytes)
        return int(self._tail.nbytes)

    @property
    def state(self) -> EngineState:
        """Counters (read-only snapshot)."""
        if self.method == "fast":
            k = self._kern
            ist = self._ist
            return EngineState(
                samples=self._samples,
                windows=int(ist[k.I_WINDOWS]),
                refreshes=int(ist[k.I_REBUILDS]),
                iterations=int(ist[k.I_ITERS]),
                fallbacks=int(ist[k.I_FALLBACKS]),
                resets=self._resets,
                dense=int(ist[k.I_DENSE]),
                svd=int(ist[k.I_SVD]),
            )
        return EngineState(
            samples=self._samples,
            windows=self._counters["windows"],
            refreshes=0,
            iterations=0,
            fallbacks=0,
            resets=self._resets,
        )

    def __repr__(self) -> str:
        return (
            f"WindowSVD(channels={self.channels}, rows={self.rows}, cols={self.cols}, rank={self.rank}, "
            f"hop={self.hop}, method={self.method!r})"
        )


def _fix_signs(U: np.ndarray) -> np.ndarray:
    idx = np.argmax(np.abs(U), axis=0)
    sgn = np.sign(U[idx, np.arange(U.shape[1])])
    sgn[sgn == 0] = 1.0
    return U * sgn
