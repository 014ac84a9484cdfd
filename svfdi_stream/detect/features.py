"""Per-window features of the output stream: the paper's singular values and the subspace tilt.

Symbols: ``p`` channels; the stream is first decimated by ``Q`` (anti-alias low-pass, then every Q-th
sample) and standardised per channel with the nominal mean and scale; ``L`` block rows, ``K`` columns,
``r`` rank; a window ends every ``hop`` decimated samples.

- :class:`SingularValueFeature` (the paper's): the r largest singular values σ_1..σ_r of the pL × K
  raw-data block Hankel of the last L + K - 1 decimated samples, normalised by the window's energy
  ‖H‖_F (``normalise="energy"``, the default: a change of excitation level is then not a fault), by σ_1
  (``"sigma1"``) or not at all (``"raw"``).
- :class:`SubspaceFeature` (the default for ambient data, see DESIGN.md): over a window of 2L + K - 1
  decimated samples the future/past data Hankels Yf, Yp (pL × K each: column t holds y(t..t+L-1) and
  y(t-1..t-L)) give the output-correlation (NExT) Hankel H = Yf Ypᵀ / K, a pL × pL matrix of lags 1..2L-1.
  Fixed nominal CVA weights Wf = Σf^(-1/2), Wp = Σp^(-1/2) give Hw = Wf H Wpᵀ; with the nominal dominant
  subspaces U0, V0 (pL × r) and the next m nominal left singular vectors U0⊥ (pL × m), the window's tilt
  is T = (U0⊥ᵀ Hw V0)(U0ᵀ Hw V0)⁻¹ (m × r); its singular values are the tangents of the principal angles
  between span(Hw V0) and span(U0). Per window the feature is the vectorised, Tikhonov-regularised tilt
  X Yᵀ (Y Yᵀ + ε² I)⁻¹ with X = U0⊥ᵀ Hw V0, Y = U0ᵀ Hw V0 (ε = ``ridge`` · mean singular value of Y):
  a weakly excited mode in one window makes Y nearly singular, and the plain inverse then has very heavy
  tails. Both features are invariant to the excitation level (T is invariant to a scaling of Hw).

Each extractor also returns a per-window *pool vector* that is linear in the window's data (the window's
features for the singular values, vec([U0 U0⊥]ᵀ Hw V0) for the subspace); the mean of pool vectors over
many windows, passed to ``from_pooled``, gives the unregularised feature of all those windows together,
which is what the isolation's drift estimate uses.

Both read their windows from the one streaming path of :mod:`svfdi_stream.detect.windowing` (numba
decimator → ring buffer → windows every ``hop`` decimated samples): the subspace feature from its
Z = [U0 U0⊥]ᵀ Wf H Wpᵀ V0 slid per sample (:mod:`svfdi_stream.engine.stream_kernels`: each new Hankel
column projected on both sides, O(pL (2r + m)) per sample, nothing per window, independent of K; exact
re-sum every ``refresh`` samples), the singular values from ``WindowSVD``.
Every window also carries ``hankel_sigma`` (the data Hankel's normalised σ_1..σ_r, whatever the
feature), and a window holding a NaN or inf sample is a row of NaN. Any split of the input into blocks
gives the same windows, to round-off.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from svfdi_stream.detect.windowing import (
    CHUNK,
    Decimator,
    Windowed,
    anti_alias_sos,
    positive_int,
    samples,
)
from svfdi_stream.engine.stream_kernels import (
    lag_history,
    projected_tilts,
    sliding_projections,
    solve_tilt,
    subspace_block,
    tilts,
)
from svfdi_stream.engine.window_svd import WindowSVD
from svfdi_stream.errors import ConfigError, DataError, SvfdiError

__all__ = ["Decimator", "SubspaceReference", "SingularValueFeature", "SubspaceFeature", "anti_alias_sos",
           "fit_subspace_reference", "correlation_hankel"]


@dataclass(frozen=True)
class SubspaceReference:
    """The fixed nominal quantities of the subspace feature.

    mean, scale : (p,) per-channel standardisation of the decimated samples
    Wf, Wp : (pL, pL) CVA weights Σf^(-1/2), Σp^(-1/2)
    U0, V0 : (pL, r) nominal dominant left/right singular vectors of Hw
    U0perp : (pL, m) the next m left singular vectors
    sv : (min(pL, ...),) nominal singular values of Hw (canonical correlations)
    ridge : float, Tikhonov factor of the per-window tilt
    """

    mean: np.ndarray
    scale: np.ndarray
    Wf: np.ndarray
    Wp: np.ndarray
    U0: np.ndarray
    V0: np.ndarray
    U0perp: np.ndarray
    sv: np.ndarray
    ridge: float = 0.3

    def to_json(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}

    @staticmethod
    def from_json(d: dict) -> SubspaceReference:
        return SubspaceReference(**{k: (np.asarray(v, float) if isinstance(v, list) else float(v))
                                    for k, v in d.items()})


def _future_past(x: np.ndarray, L: int) -> tuple[np.ndarray, np.ndarray]:
    """Yf, Yp (pL × K) of the samples x (2L + K - 1, p): column t = y(t+L..t+2L-1), y(t+L-1..t)."""
    p = x.shape[1]
    win = sliding_window_view(x, 2 * L, axis=0)  # (K, p, 2L): win[t, :, j] = x[t + j]
    # past block i (i = 0..L-1) is y(t + L - 1 - i); future block i is y(t + L + i)
    past = win[:, :, L - 1::-1]
    fut = win[:, :, L:]
    K = win.shape[0]
    Yf = fut.transpose(2, 1, 0).reshape(L * p, K)
    Yp = past.transpose(2, 1, 0).reshape(L * p, K)
    return Yf, Yp


def correlation_hankel(x: np.ndarray, L: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """H = Yf Ypᵀ / K and the future/past covariances Σf = Yf Yfᵀ / K, Σp = Yp Ypᵀ / K."""
    Yf, Yp = _future_past(x, L)
    K = Yf.shape[1]
    return Yf @ Yp.T / K, Yf @ Yf.T / K, Yp @ Yp.T / K


def _inv_sqrt(S: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    w = np.maximum(w, w.max() * 1e-10)
    return (V / np.sqrt(w)) @ V.T


def fit_subspace_reference(segments: list[np.ndarray], *, rows: int, rank: int | None = None,
                           extra: int | None = None, ridge: float = 0.3) -> SubspaceReference:
    """Fit the nominal reference from decimated (not yet standardised) nominal segments.

    ``rank`` None picks the largest gap among the leading canonical correlations; ``extra`` (m) defaults
    to min(pL - r, 2r).
    """
    L = positive_int("rows", rows)
    x_all = np.vstack(segments)
    mean = x_all.mean(axis=0)
    scale = x_all.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    H = Sf = Sp = 0.0
    total = 0
    for seg in segments:
        z = (seg - mean) / scale
        if z.shape[0] < 2 * L + 1:
            continue
        h, f, pp = correlation_hankel(z, L)
        k = z.shape[0] - 2 * L + 1
        H, Sf, Sp, total = H + h * k, Sf + f * k, Sp + pp * k, total + k
    if total == 0:
        raise DataError(f"nominal data too short for {L} block rows", field="rows")
    H, Sf, Sp = H / total, Sf / total, Sp / total
    Wf, Wp = _inv_sqrt(Sf), _inv_sqrt(Sp)
    U, s, Vt = np.linalg.svd(Wf @ H @ Wp.T)
    if rank is None:
        rank = choose_rank(s)
    r = int(rank)
    if not 1 <= r < len(s):
        raise ConfigError(f"rank {r} must be between 1 and pL - 1 = {len(s) - 1}", field="rank")
    m = min(len(s) - r, 2 * r) if extra is None else int(extra)
    return SubspaceReference(mean, scale, Wf, Wp, U[:, :r].copy(), Vt[:r].T.copy(), U[:, r:r + m].copy(), s,
                             float(ridge))


def choose_rank(s: np.ndarray, limit: int = 24) -> int:
    """The first clear gap among the first ``limit`` singular values.

    The first i with s_i / s_(i+1) at least 0.8 of the largest such ratio (filter and noise dynamics give
    further, later gaps of similar size; the first one separates the plant's modes).
    """
    s = np.asarray(s, float)
    n = min(len(s) - 1, limit)
    ratios = s[:n] / np.maximum(s[1:n + 1], 1e-12 * s[0])
    return int(np.nonzero(ratios >= 0.8 * ratios.max())[0][0] + 1)


class SingularValueFeature(Windowed):
    """The paper's feature: r largest singular values of the raw-data pL × K block Hankel, normalised.

    Examples
    --------
    >>> import numpy as np
    >>> f = SingularValueFeature(channels=2, rows=4, cols=20, rank=3, hop=5)
    >>> f.update(np.random.default_rng(0).standard_normal((40, 2))).shape
    (4, 3)
    """

    def __init__(self, *, channels: int, rows: int, cols: int, rank: int, hop: int = 1, decimate: int = 1,
                 normalise: str = "energy", mean: np.ndarray | None = None, scale: np.ndarray | None = None,
                 method: str = "fast") -> None:
        self.rows = positive_int("rows", rows)
        self.cols = positive_int("cols", cols)
        self.rank = positive_int("rank", rank)
        if normalise not in ("energy", "sigma1", "raw"):
            raise ConfigError(f"normalise must be energy, sigma1 or raw, got {normalise!r}", field="normalise")
        if self.rank > min(channels * self.rows, self.cols):
            raise ConfigError(f"rank {rank} exceeds min(pL, K) = {min(channels * self.rows, self.cols)}",
                              field="rank")
        self.normalise = normalise
        self.span = self.rows + self.cols - 1
        p = positive_int("channels", channels)
        # σ_1..σ_r of every window from the streaming engine (its windows end where ours do: every hop-th
        # decimated sample once a span has been seen, restarting at reset); "exact" rebuilds and calls LAPACK
        self._engine = WindowSVD(channels=p, rows=self.rows, cols=self.cols, rank=self.rank, hop=hop,
                                 method=method)
        self._pending: deque[np.ndarray] = deque()
        self._hs = np.empty((0, self.rank))
        # the base scans each window with the Hankel multiplicities of its samples: self.energy = ‖H‖_F
        super().__init__(channels=p, decimate=decimate, hop=hop, hankel_rows=self.rows,
                         mean=np.zeros(p) if mean is None else mean, scale=np.ones(p) if scale is None else scale)

    def reset(self) -> None:
        super().reset()
        self._engine.reset()  # set before the base constructor's first reset
        self._pending.clear()

    def _stream(self, z: np.ndarray) -> None:
        self._pending.extend(self._engine.update(z))

    @property
    def dims(self) -> tuple[int, int, int]:
        return self.rank, self.rank, self.rank

    @property
    def hankel_rank(self) -> int:
        return self.rank

    def _windows(self, x: np.ndarray, lo: np.ndarray, count: int, n_new: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # this piece's windows' σ_1..σ_r, computed by the engine in _stream
        top = np.array([self._pending.popleft() for _ in lo]).reshape(len(lo), self.rank)
        # Σ σ_i² = ‖H‖_F², from the samples (no full SVD): the energy normalisation, also hankel_sigma
        self._hs = top / np.maximum(self.energy, 1e-300)[:, None]
        if self.normalise == "energy":
            f = self._hs
        elif self.normalise == "sigma1":
            f = top / np.maximum(top[:, :1], 1e-300)
        else:
            f = top
        return f, f, f

    def _hankel_sigma(self, piece: np.ndarray, x: np.ndarray, lo: np.ndarray) -> np.ndarray:
        return self._hs.copy()

    def from_pooled(self, pool_mean: np.ndarray) -> np.ndarray:
        return np.asarray(pool_mean, float)


class SubspaceFeature(Windowed):
    """The tilt of the window's CVA-weighted correlation Hankel against the nominal subspace.

    ``cols`` K is the number of columns of the future/past data Hankels: a window spans 2L + K - 1
    decimated samples. ``sigma`` holds the tangents of the r principal angles (unregularised tilt).
    """

    def __init__(self, *, channels: int, rows: int, cols: int, hop: int, decimate: int,
                 reference: SubspaceReference) -> None:
        self.rows = positive_int("rows", rows)
        self.cols = positive_int("cols", cols)
        self.ref = reference
        pL = channels * self.rows
        if reference.Wf.shape != (pL, pL):
            raise ConfigError(f"reference is for pL = {reference.Wf.shape[0]}, not {pL}", field="rows")
        self.rank = reference.U0.shape[1]
        self.extra = reference.U0perp.shape[1]
        self.span = 2 * self.rows + self.cols - 1
        self.history = lag_history(self.rows, self.cols)
        self._Ubig = np.hstack([reference.U0, reference.U0perp])  # (pL, r + m)
        # Z = [U0 U0⊥]ᵀ Wf H Wpᵀ V0 = (Ubigᵀ Wf) H (Wpᵀ V0): fold the fixed factors once
        self._Lf = np.ascontiguousarray(self._Ubig.T @ reference.Wf)
        self._Rp = np.ascontiguousarray(reference.Wp.T @ reference.V0)
        # Z = Lf H Rp slid per sample: the projected columns f = Lf yf, g = Rpᵀ yp of the last K + 1
        # columns and their sum S over the last K (engine.stream_kernels.sliding_projections)
        self._LfT = np.ascontiguousarray(self._Lf.T)
        self._Fb = np.zeros((self.cols + 1, self.rank + self.extra))
        self._Gb = np.zeros((self.cols + 1, self.rank))
        self._S = np.zeros((self.rank + self.extra, self.rank))
        self.refresh = max(4096, 4 * (self.rows + self.cols))
        self._fast: tuple[np.ndarray, ...] | None = None  # work space of the one-call path (``update``)
        self._no_stamps = np.empty(0, np.int64)
        super().__init__(channels=channels, decimate=decimate, hop=hop, mean=reference.mean, scale=reference.scale,
                         hankel_rows=self.rows, hankel_rank=self.rank)

    @property
    def dims(self) -> tuple[int, int, int]:
        r, m = self.rank, self.extra
        return m * r, (r + m) * r, r

    FAST_WINDOWS = 32  # blocks that end at most this many windows run in one compiled call

    def update(self, y: np.ndarray, t_ns: np.ndarray | None = None) -> np.ndarray:
        """As :meth:`Windowed.update`; a block of at most one ring piece that ends at most ``FAST_WINDOWS``
        windows (a live block) runs in one compiled call (:func:`~svfdi_stream.engine.stream_kernels.subspace_block`:
        the same kernels in the same order, so the same windows to the bit)."""
        y = samples(y, self.channels)
        q = self._dec.factor
        n_dec = y.shape[0] // q + 1
        eng = None if self._hsig is None else self._hsig.engine
        if (n_dec > CHUNK or n_dec // self.hop + 1 > self.FAST_WINDOWS or (eng is not None and not eng._fast)
                or not self._trend):  # a learning extractor (skip_trend) takes the general path
            return super().update(y, t_ns)
        timed = t_ns is not None
        t = self._no_stamps
        if timed:
            t = np.ascontiguousarray(t_ns, np.int64)
            if t.shape != (y.shape[0],):
                raise DataError(f"t_ns must have shape ({y.shape[0]},), got {t.shape}", field="t_ns")
        if self._fast is None:
            self._fast = self._fast_buffers()
        zb, lo, Z, T, tan, energy, bad, ends, end_t, hs = self._fast
        dec, ring, ref = self._dec, self.ring, self.ref
        hs_on = eng is not None
        cfg, ist, fst, buf, tol = ((eng._cfg, eng._ist, eng._fst, eng._buf, eng.tol) if hs_on else
                                   self._no_engine)
        k, nw, got, got_hs = subspace_block(
            y, t, timed, dec._sos, dec._zi, dec._zi_unit, q, dec._seen, dec._state, self._mean, self._scale, zb,
            ring._data, ring._t_ns, ring._total, self.span, self._weights, self._Fb, self._Gb, self._S, self.rows,
            self.cols, self.hop, self.refresh, lo, self._LfT, self._Rp, self.rank, float(ref.ridge), Z, T, tan, energy,
            bad, ends, end_t, hs_on, cfg, ist, fst, buf, hs, tol)
        if got != nw or got_hs != nw:  # the kernels and the windowing count windows alike
            raise SvfdiError(f"internal error: the kernels gave {got} and {got_hs} windows where the ring holds "
                             f"{nw} (a bug in svfdi-stream; please report it with the recording)")
        dec._seen += y.shape[0]
        ring._total += k
        if hs_on:
            eng._seen += k
            eng._samples += k
        r, m = self.rank, self.extra
        self.energy, self.bad = energy[:nw].copy(), bad[:nw].copy()
        self.end_index = ends[:nw] * q - 1
        self.end_ns = end_t[:nw].copy() if timed else np.empty(0, np.int64)
        self.pool = Z[:nw].reshape(nw, (r + m) * r).copy()
        self.sigma = tan[:nw].copy()
        self.hankel_sigma = hs[:nw].copy() if hs_on else np.empty((nw, 0))
        return T[:nw].reshape(nw, m * r).copy()

    def _fast_buffers(self) -> tuple[np.ndarray, ...]:
        p, r, m, nw = self.channels, self.rank, self.extra, self.FAST_WINDOWS
        self._no_engine = (np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1), np.zeros(1), 1e-7)
        return (np.empty((CHUNK + 1, p)), np.empty(nw, np.int64), np.empty((nw, r + m, r)),
                np.empty((nw, m, r)), np.empty((nw, r)), np.empty(nw), np.empty(nw, np.bool_),
                np.empty(nw, np.int64), np.empty(nw, np.int64), np.empty((nw, max(self.hankel_rank, 1))))

    def _windows(self, x: np.ndarray, lo: np.ndarray, count: int, n_new: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, r, m = len(lo), self.rank, self.extra
        Z, T, tan = np.empty((n, r + m, r)), np.empty((n, m, r)), np.empty((n, r))
        got = sliding_projections(x, count, n_new, self._Fb, self._Gb, self._S, self._LfT, self._Rp, self.rows,
                                  self.cols, self.hop, self.refresh, Z)
        if got != n:  # the kernel and the windowing count windows alike
            raise SvfdiError(f"internal error: the column kernel gave {got} windows where the ring holds {n} "
                             "(a bug in svfdi-stream; please report it with the recording)")
        if n:
            tilts(Z, n, r, float(self.ref.ridge), T, tan, self._trend)
        return T.reshape(n, m * r), Z.reshape(n, (r + m) * r), tan

    def _window(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One window from its samples (the plain definition: H = Yf Ypᵀ / K)."""
        Yf, Yp = _future_past(x, self.rows)
        f, pv, s = self._features((Yf @ Yp.T / Yf.shape[1])[None])
        return f[0], pv[0], s[0]

    def _features(self, H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tilt, pool vector and angle tangents of correlation Hankels H (n, pL, pL), one numba call.

        With Z = [U0 U0⊥]ᵀ Wf H Wpᵀ V0, Y = Z[:r], X = Z[r:]: the tilt X Yᵀ (Y Yᵀ + ε² I)⁻¹ (through the
        SVD of Y) and the singular values of X Y⁻¹ (:func:`~svfdi_stream.engine.stream_kernels.projected_tilts`).
        """
        r, m, n = self.rank, self.extra, H.shape[0]
        Z, T, tan = np.empty((n, r + m, r)), np.empty((n, m, r)), np.empty((n, r))
        if n:
            projected_tilts(np.ascontiguousarray(H), n, self._Lf, self._Rp, r, float(self.ref.ridge), Z, T, tan,
                            self._trend)
        return T.reshape(n, m * r), Z.reshape(n, (r + m) * r), tan

    def from_pooled(self, pool_mean: np.ndarray) -> np.ndarray:
        r = self.rank
        Z = np.asarray(pool_mean, float).reshape(r + self.extra, r)
        Y, X = Z[:r], Z[r:]
        try:
            return solve_tilt(Z, r).ravel()  # X Y⁻¹
        except np.linalg.LinAlgError:
            return np.linalg.lstsq(Y.T, X.T, rcond=None)[0].T.ravel()
