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

Every stage is streaming-exact: the anti-alias filter keeps its state (``sosfilt`` with ``zi``) and the
decimation phase is counted in input samples, so any split of the input into blocks gives the same
windows.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import signal

from svfdi_stream.engine.window_svd import WindowSVD
from svfdi_stream.errors import ConfigError, DataError

__all__ = ["Decimator", "SubspaceReference", "SingularValueFeature", "SubspaceFeature", "anti_alias_sos",
           "fit_subspace_reference", "correlation_hankel"]


def anti_alias_sos(factor: int) -> np.ndarray | None:
    """Chebyshev I low-pass (order 8, 0.05 dB ripple) at 0.8 of the decimated Nyquist; None for Q = 1."""
    if factor == 1:
        return None
    return signal.cheby1(8, 0.05, 0.8 / factor, output="sos")


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}", field=name)
    return int(value)


def _samples(y: np.ndarray, channels: int) -> np.ndarray:
    arr = np.asarray(y, dtype=np.float64)
    if arr.ndim == 1 and channels == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != channels:
        raise DataError(f"expected samples of shape (n, {channels}), got {np.shape(y)}", field="y")
    if not np.all(np.isfinite(arr)):
        raise DataError("samples contain NaN or infinity", field="y")
    return arr


class Decimator:
    """Streaming anti-alias filter and down-sampling by ``factor``.

    ``update(y)`` returns the decimated samples produced by the block and the input index (counted from
    the first sample since the last reset) of each one. Output k is the filtered sample at input index
    k·Q + Q - 1.
    """

    def __init__(self, *, channels: int, factor: int) -> None:
        self.channels = _positive_int("channels", channels)
        self.factor = _positive_int("decimate", factor)
        self._sos = anti_alias_sos(self.factor)
        self.reset()

    def reset(self) -> None:
        self._zi = None if self._sos is None else np.zeros((self._sos.shape[0], 2, self.channels))
        self._seen = 0

    def update(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y = _samples(y, self.channels)
        n = y.shape[0]
        if n == 0:
            return np.empty((0, self.channels)), np.empty(0, np.int64)
        if self._sos is not None:
            if self._seen == 0:
                # start in steady state for the first sample (no start-up transient from an offset)
                self._zi = signal.sosfilt_zi(self._sos)[:, :, None] * y[0][None, None, :]
            z, self._zi = signal.sosfilt(self._sos, y, axis=0, zi=self._zi)
        else:
            z = y
        q = self.factor
        first = (-(self._seen + 1)) % q  # offset in this block of the first output (index ≡ q-1 mod q)
        picks = np.arange(first, n, q)
        idx = self._seen + picks
        self._seen += n
        return z[picks], idx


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
    L = _positive_int("rows", rows)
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


class _Windowed:
    """Shared streaming machinery: decimate, standardise, buffer, emit a window every ``hop`` samples."""

    span: int  # decimated samples per window

    def __init__(self, *, channels: int, decimate: int, hop: int, mean: np.ndarray, scale: np.ndarray) -> None:
        self.channels = _positive_int("channels", channels)
        self.hop = _positive_int("hop", hop)
        self._dec = Decimator(channels=self.channels, factor=decimate)
        self._mean = np.asarray(mean, float).reshape(self.channels)
        self._scale = np.asarray(scale, float).reshape(self.channels)
        self.end_index = np.empty(0, np.int64)
        self.pool = np.empty((0, 0))
        self.sigma = np.empty((0, 0))
        self.reset()

    @property
    def decimate(self) -> int:
        return self._dec.factor

    def reset(self) -> None:
        """Forget the buffered samples (after a gap): the next window needs a full span of new samples."""
        self._dec.reset()
        self._buf = np.empty((0, self.channels))
        self._buf_idx = np.empty(0, np.int64)
        self._count = 0  # decimated samples since reset

    def update(self, y: np.ndarray) -> np.ndarray:
        """Consume input samples; return the features of every window completed, (n_windows, dim).

        After the call, ``end_index`` holds each window's last input sample (counted since the last
        reset), ``sigma`` the display values and ``pool`` the pool vectors.
        """
        z, idx = self._dec.update(y)
        z = (z - self._mean) / self._scale
        self._stream(z)
        buf = np.concatenate([self._buf, z])
        bidx = np.concatenate([self._buf_idx, idx])
        start_count = self._count - self._buf.shape[0]  # decimated count of buf[0]
        self._count += z.shape[0]
        W, h = self.span, self.hop
        # windows end at decimated counts c (exclusive end) with c >= W and (c - W) % h == 0
        first = max(W, start_count + W)
        first += (-(first - W)) % h
        ends = np.arange(first, self._count + 1, h)
        feats, pools, sig = [], [], []
        for c in ends:
            lo = c - W - start_count
            f, pv, s = self._window(buf[lo:lo + W])
            feats.append(f)
            pools.append(pv)
            sig.append(s)
        self.end_index = bidx[ends - 1 - start_count] if len(ends) else np.empty(0, np.int64)
        keep = min(buf.shape[0], W - 1)
        self._buf = buf[buf.shape[0] - keep:].copy()
        self._buf_idx = bidx[bidx.shape[0] - keep:].copy()
        dim, pdim, sdim = self.dims
        self.pool = np.array(pools).reshape(len(ends), pdim)
        self.sigma = np.array(sig).reshape(len(ends), sdim)
        return np.array(feats).reshape(len(ends), dim)

    @property
    def dims(self) -> tuple[int, int, int]:  # (feature, pool, sigma) dimensions
        raise NotImplementedError

    def _stream(self, z: np.ndarray) -> None:
        """See each decimated, standardised block before its windows are cut (streaming features)."""

    def _window(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def from_pooled(self, pool_mean: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class SingularValueFeature(_Windowed):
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
        self.rows = _positive_int("rows", rows)
        self.cols = _positive_int("cols", cols)
        self.rank = _positive_int("rank", rank)
        if normalise not in ("energy", "sigma1", "raw"):
            raise ConfigError(f"normalise must be energy, sigma1 or raw, got {normalise!r}", field="normalise")
        if self.rank > min(channels * self.rows, self.cols):
            raise ConfigError(f"rank {rank} exceeds min(pL, K) = {min(channels * self.rows, self.cols)}",
                              field="rank")
        self.normalise = normalise
        self.span = self.rows + self.cols - 1
        p = _positive_int("channels", channels)
        # σ_1..σ_r of every window from the streaming engine (its windows end where ours do: every hop-th
        # decimated sample once a span has been seen, restarting at reset); "exact" rebuilds and calls LAPACK
        self._engine = WindowSVD(channels=p, rows=self.rows, cols=self.cols, rank=self.rank, hop=hop,
                                 method=method)
        self._pending: deque[np.ndarray] = deque()
        # multiplicity of each window sample in H (for ‖H‖_F² = Σ_j w_j ‖x_j‖², the energy normalisation)
        j = np.arange(self.span)
        self._weights = np.minimum.reduce([j + 1, np.full_like(j, self.rows), np.full_like(j, self.cols),
                                           self.span - j]).astype(float)
        super().__init__(channels=p, decimate=decimate, hop=hop,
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

    def _window(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        top = self._pending.popleft()  # this window's σ_1..σ_r, computed by the engine in _stream
        if self.normalise == "energy":  # Σ σ_i² = ‖H‖_F², from the samples (no full SVD)
            f = top / max(np.sqrt(float(self._weights @ np.einsum("ij,ij->i", x, x))), 1e-300)
        elif self.normalise == "sigma1":
            f = top / max(top[0], 1e-300)
        else:
            f = top.copy()
        return f, f, f

    def from_pooled(self, pool_mean: np.ndarray) -> np.ndarray:
        return np.asarray(pool_mean, float)


class SubspaceFeature(_Windowed):
    """The tilt of the window's CVA-weighted correlation Hankel against the nominal subspace.

    ``cols`` K is the number of columns of the future/past data Hankels: a window spans 2L + K - 1
    decimated samples. ``sigma`` holds the tangents of the r principal angles (unregularised tilt).
    """

    def __init__(self, *, channels: int, rows: int, cols: int, hop: int, decimate: int,
                 reference: SubspaceReference) -> None:
        self.rows = _positive_int("rows", rows)
        self.cols = _positive_int("cols", cols)
        self.ref = reference
        pL = channels * self.rows
        if reference.Wf.shape != (pL, pL):
            raise ConfigError(f"reference is for pL = {reference.Wf.shape[0]}, not {pL}", field="rows")
        self.rank = reference.U0.shape[1]
        self.extra = reference.U0perp.shape[1]
        self.span = 2 * self.rows + self.cols - 1
        self._Ubig = np.hstack([reference.U0, reference.U0perp])  # (pL, r + m)
        # Z = [U0 U0⊥]ᵀ Wf H Wpᵀ V0 = (Ubigᵀ Wf) H (Wpᵀ V0): fold the fixed factors once
        self._Lf = self._Ubig.T @ reference.Wf
        self._Rp = reference.Wp.T @ reference.V0
        super().__init__(channels=channels, decimate=decimate, hop=hop, mean=reference.mean, scale=reference.scale)

    @property
    def dims(self) -> tuple[int, int, int]:
        r, m = self.rank, self.extra
        return m * r, (r + m) * r, r

    def _window(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Yf, Yp = _future_past(x, self.rows)
        # Z = Lf Yf Ypᵀ Rp / K, multiplied from the right: the thin (K × r) factor first keeps every product
        # O(pL K r) instead of O((r + m) pL K) for Lf Yf (3x fewer flops at the default configuration)
        Z = self._Lf @ (Yf @ (Yp.T @ self._Rp)) / Yf.shape[1]  # (r + m, r)
        r = self.rank
        Y, X = Z[:r], Z[r:]
        sy = np.linalg.svd(Y, compute_uv=False)
        eps = self.ref.ridge * float(np.mean(sy))
        T = np.linalg.solve(Y @ Y.T + eps * eps * np.eye(r), Y @ X.T).T  # X Yᵀ (Y Yᵀ + ε² I)⁻¹
        return T.ravel(), Z.ravel(), _angle_tangents(X, Y)

    def from_pooled(self, pool_mean: np.ndarray) -> np.ndarray:
        r = self.rank
        Z = np.asarray(pool_mean, float).reshape(r + self.extra, r)
        Y, X = Z[:r], Z[r:]
        try:
            return np.linalg.solve(Y.T, X.T).T.ravel()  # X Y⁻¹
        except np.linalg.LinAlgError:
            return np.linalg.lstsq(Y.T, X.T, rcond=None)[0].T.ravel()


def _angle_tangents(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Singular values of X Y⁻¹, largest first (inf when Y is singular)."""
    try:
        T = np.linalg.solve(Y.T, X.T).T
    except np.linalg.LinAlgError:
        return np.full(Y.shape[0], np.inf)
    s = np.linalg.svd(T, compute_uv=False)
    out = np.zeros(Y.shape[0])
    out[:len(s)] = s
    return out
