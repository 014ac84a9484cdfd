"""The one streaming path under every feature: decimate → standardise → ring → windows → features and σ.

Symbols: ``p`` channels, ``Q`` decimation factor, ``N`` (``span``) decimated samples per window, ``hop``
decimated samples between window ends, ``L`` block rows, ``r`` rank.

1. :class:`Decimator` (numba, :func:`svfdi_stream.engine.stream_kernels.sos_decimate`): Chebyshev
   anti-alias low-pass with its state kept between blocks, every Q-th sample.
2. The decimated samples are standardised with the nominal mean and scale and pushed into one
   :class:`~svfdi_stream.engine.ring.RingBuffer` (mirrored storage: every window and the history a kernel
   needs are one contiguous view; nothing is concatenated or shifted per block). The ring holds the
   decimated samples' time stamps: int ns when the caller passes them, else their input index.
3. Windows end at every ``hop``-th decimated sample once ``N`` have been seen since the last reset
   (counted in samples, so any split of the input into blocks gives the same windows). Each feature
   computes its windows from the ring (the subspace feature from its projected correlation Hankel slid
   per sample, no per-window rebuild; the singular values from the ``WindowSVD`` engine), and every window also carries
   ``hankel_sigma``: the r largest singular values of its pL × (N - L + 1) data Hankel, divided by the
   window's energy ‖H‖_F, computed by ``WindowSVD`` on the same decimated samples.
4. A window holding a NaN or inf sample (input, after the anti-alias filter) is a row of NaN in the
   features, pool vectors, ``sigma`` and ``hankel_sigma``; the stream goes on, later windows are exact.

The input is cut into pieces of at most ``CHUNK`` decimated samples so the ring (capacity ``N`` +
history + ``CHUNK``) always still holds every window a piece ends. A block of the subspace feature that
is one piece and ends few windows (a live block) runs steps 1-4 in one compiled call
(:func:`svfdi_stream.engine.stream_kernels.subspace_block`, the same kernels in the same order as here).
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from svfdi_stream.engine.stream_kernels import sos_decimate, window_energy
from svfdi_stream.engine.ring import RingBuffer
from svfdi_stream.engine.window_svd import WindowSVD
from svfdi_stream.errors import ConfigError, DataError

__all__ = ["CHUNK", "Decimator", "HankelSigma", "Windowed", "anti_alias_sos", "hankel_energy", "hankel_weights"]

CHUNK = 512  # decimated samples pushed to the ring at once


def anti_alias_sos(factor: int) -> np.ndarray | None:
    """Chebyshev I low-pass (order 8, 0.05 dB ripple) at 0.8 of the decimated Nyquist; None for Q = 1."""
    if factor == 1:
        return None
    return signal.cheby1(8, 0.05, 0.8 / factor, output="sos")


def positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}", field=name)
    return int(value)


def samples(y: np.ndarray, channels: int) -> np.ndarray:
    """(n, p) C-contiguous float64; NaN and inf are kept (they are gaps, handled downstream)."""
    try:
        arr = np.ascontiguousarray(y, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"samples are not numbers: {exc}", field="y") from None
    if arr.ndim == 1 and channels == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != channels:
        raise DataError(f"expected samples of shape (n, {channels}), got {np.shape(y)}", field="y")
    return arr


class Decimator:
    """Streaming anti-alias filter and down-sampling by ``factor``.

    ``update(y)`` returns the decimated samples produced by the block and the input index (counted from
    the first sample since the last reset) of each one. Output k is the filtered sample at input index
    k·Q + Q - 1. A non-finite input sample makes the next output a row of NaN; the filter restarts in
    steady state at the next finite sample.
    """

    def __init__(self, *, channels: int, factor: int) -> None:
        self.channels = positive_int("channels", channels)
        self.factor = positive_int("decimate", factor)
        sos = anti_alias_sos(self.factor)
        self._sos = np.zeros((0, 6)) if sos is None else np.ascontiguousarray(sos)
        self._zi_unit = (np.zeros((0, 2)) if sos is None else
                         np.ascontiguousarray(signal.sosfilt_zi(self._sos)))
        self.reset()

    def reset(self) -> None:
        self._zi = np.zeros((self._sos.shape[0], 2, self.channels))
        self._state = np.array([1, 0], np.int64)  # [restart at next finite sample, bad since last output]
        self._seen = 0

    def update(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y = samples(y, self.channels)
        n, q = y.shape[0], self.factor
        out = np.empty((n // q + 1, self.channels))
        k = sos_decimate(y, self._sos, self._zi, self._zi_unit, q, self._seen, self._state, out)
        first = (-(self._seen + 1)) % q  # offset in this block of the first output (index ≡ q-1 mod q)
        idx = self._seen + first + q * np.arange(k, dtype=np.int64)
        self._seen += n
        return out[:k], idx


class HankelSigma:
    """The r largest singular values of each window's pL × (N - L + 1) data Hankel over ‖H‖_F.

    ``update(z)`` takes standardised decimated samples (as pushed to the ring) and returns those of the
    windows they complete; its windows end where the features' do (``WindowSVD`` with the same span and
    hop, restarting at ``reset``). ‖H‖_F² = Σ_j w_j ‖x_j‖² with w_j the multiplicity of sample j in H.
    """

    def __init__(self, *, channels: int, rows: int, span: int, rank: int, hop: int, method: str = "fast") -> None:
        self.rows, self.span = rows, span
        cols = span - rows + 1
        self.rank = min(rank, channels * rows, cols)
        self.engine = WindowSVD(channels=channels, rows=rows, cols=cols, rank=self.rank, hop=hop, method=method)
        self.weights = hankel_weights(rows, cols)

    def reset(self) -> None:
        self.engine.reset()



def hankel_weights(rows: int, cols: int) -> np.ndarray:
    """Multiplicity of each of the L + K - 1 window samples in the L-row, K-column block Hankel."""
    span = rows + cols - 1
    j = np.arange(span)
    return np.minimum.reduce([j + 1, np.full_like(j, rows), np.full_like(j, cols), span - j]).astype(float)


def hankel_energy(x: np.ndarray, lo: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """‖H‖_F = sqrt(Σ_j w_j ‖x_j‖²) of the windows x[lo_i : lo_i + len(weights)] (NaN where one is bad)."""
    return window_scan(x, lo, weights)[0]


def window_scan(x: np.ndarray, lo: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(energy, bad) of the windows x[lo_i : lo_i + len(weights)] (:func:`window_energy`)."""
    energy, bad = np.empty(len(lo)), np.empty(len(lo), np.bool_)
    if len(lo):
        window_energy(x, np.ascontiguousarray(lo, np.int64), weights, energy, bad)
    return energy, bad


class Windowed:
    """Shared streaming machinery of the features (see the module doc).

    Subclasses set ``span`` (and may set ``rows``/``rank`` for ``hankel_sigma``), define ``dims`` and
    either ``_windows(x, lo, count, n_new)`` (all windows of a piece at once, from the ring view ``x``
    whose row ``lo_i`` starts window i) or the per-window ``_window(x)`` (x the window's N samples).

    After each ``update``: ``end_index`` holds each window's last input sample (counted since the last
    reset), ``end_ns`` its time stamp when ``t_ns`` was given, ``sigma`` the feature trend, ``pool`` the
    pool vectors, ``hankel_sigma`` the data Hankel's normalised σ_1..σ_r and ``bad`` which windows held a
    non-finite sample (those rows are NaN).
    """

    span: int  # decimated samples per window
    history: int = 0  # samples before a piece the subclass's kernel may read

    def __init__(self, *, channels: int, decimate: int, hop: int, mean: np.ndarray, scale: np.ndarray,
                 hankel_rows: int | None = None, hankel_rank: int | None = None) -> None:
        self.channels = positive_int("channels", channels)
        self.hop = positive_int("hop", hop)
        self._dec = Decimator(channels=self.channels, factor=decimate)
        self._mean = np.asarray(mean, float).reshape(self.channels)
        self._scale = np.asarray(scale, float).reshape(self.channels)
        self.ring = RingBuffer(channels=self.channels, capacity=max(self.span, self.history + 1) + CHUNK)
        self._hsig = None
        self._trend = True  # compute ``sigma`` (see skip_trend)
        if hankel_rows is not None and hankel_rank is not None and self.span - hankel_rows + 1 >= 1:
            self._hsig = HankelSigma(channels=self.channels, rows=hankel_rows, span=self.span,
                                     rank=hankel_rank, hop=self.hop)
        # multiplicities of the window's samples in its data Hankel: the scan of each piece's windows gives
        # their energy ‖H‖_F (``energy``, for hankel_sigma) and which hold a NaN or inf sample
        if self._hsig is not None:
            self._weights = self._hsig.weights
        elif hankel_rows:
            self._weights = hankel_weights(hankel_rows, self.span - hankel_rows + 1)
        else:
            self._weights = np.ones(self.span)
        self.energy = np.empty(0)
        self.end_index = np.empty(0, np.int64)
        self.end_ns = np.empty(0, np.int64)
        self.bad = np.empty(0, bool)
        self.pool = np.empty((0, 0))
        self.sigma = np.empty((0, 0))
        self.hankel_sigma = np.empty((0, 0))
        self.reset()

    @property
    def decimate(self) -> int:
        return self._dec.factor

    @property
    def hankel_rank(self) -> int:
        """Number of ``hankel_sigma`` values per window (0 when the window has no data Hankel)."""
        return 0 if self._hsig is None else self._hsig.rank

    def skip_hankel_sigma(self) -> None:
        """Windows carry no ``hankel_sigma`` from now on (``hankel_rank`` 0): for a run whose outputs record
        no windows, which then does not pay for the data Hankel's SVD of every window."""
        self._hsig = None

    def skip_trend(self) -> None:
        """Windows carry NaN for ``sigma`` from now on (the features and pool vectors are unchanged): for
        learning, which reads only those and then does not pay for the trend of every window."""
        self._trend = False

    def reset(self) -> None:
        """Forget the buffered samples (after a gap): the next window needs a full span of new samples."""
        self._dec.reset()
        self.ring.clear()
        if self._hsig is not None:
            self._hsig.reset()

    def update(self, y: np.ndarray, t_ns: np.ndarray | None = None) -> np.ndarray:
        """Consume input samples (n, p) (and optionally their times, int ns); return the features of every
        window completed, (n_windows, dim). See the class doc for what else it sets."""
        y = samples(y, self.channels)
        t = None
        if t_ns is not None:
            t = np.asarray(t_ns, np.int64)
            if t.shape != (y.shape[0],):
                raise DataError(f"t_ns must have shape ({y.shape[0]},), got {t.shape}", field="t_ns")
        first_idx = self._dec._seen  # input index (since reset) of y[0]
        z, idx = self._dec.update(y)
        z -= self._mean  # z is the decimator's fresh output: standardise in place
        z /= self._scale
        self._stream(z)
        parts = [self._piece(z[a:a + CHUNK], idx[a:a + CHUNK] if t is None else t[idx[a:a + CHUNK] - first_idx],
                             t is not None)
                 for a in range(0, z.shape[0], CHUNK)]
        parts = [p for p in parts if p is not None]
        if len(parts) == 1:
            e, stamps, self.bad, self.pool, self.sigma, hs, feats = parts[0]
        else:
            dim, pdim, sdim = self.dims
            e, stamps, self.bad, self.pool, self.sigma, hs, feats = (
                np.concatenate([p[k] for p in parts]) if parts else empty
                for k, empty in enumerate((np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, bool),
                                           np.empty((0, pdim)), np.empty((0, sdim)),
                                           np.empty((0, self.hankel_rank)), np.empty((0, dim)))))
        self.end_index = e * self._dec.factor - 1
        self.end_ns = stamps if t is not None else np.empty(0, np.int64)
        self.hankel_sigma = hs
        return feats

    def _piece(self, piece: np.ndarray, stamps: np.ndarray, timed: bool) -> tuple | None:
        """Push one piece (<= CHUNK decimated samples) to the ring; the outputs of the windows it ends
        (ends, end stamps, bad, pool, sigma, hankel_sigma, features), None when it ends none."""
        ring, W, h = self.ring, self.span, self.hop
        count = ring.total
        ring.push(piece, stamps)
        n_new = piece.shape[0]
        total = count + n_new
        # windows end at decimated counts c (exclusive end) with c >= W and (c - W) % h == 0
        first = max(W, count + 1)
        first += (-(first - W)) % h
        e = np.arange(first, total + 1, h, dtype=np.int64)
        x = ring.view()
        lo = e - W - (total - x.shape[0])  # row of x starting each window
        self.energy, bad = window_scan(x, lo, self._weights)
        f, pv, s = self._windows(x, lo, count, n_new)
        hs = self._hankel_sigma(piece, x, lo)
        if not len(e):
            return None
        if hs is None:
            hs = np.empty((len(e), 0))
        if bad.any():
            f, pv, s, hs = f.copy(), pv.copy(), s.copy(), hs.copy()
            f[bad], pv[bad], s[bad], hs[bad] = np.nan, np.nan, np.nan, np.nan
        end_ns = ring.times()[lo + W - 1] if timed else np.empty(0, np.int64)
        return e, end_ns, bad, pv, s, hs, f

    @property
    def dims(self) -> tuple[int, int, int]:  # (feature, pool, sigma) dimensions
        raise NotImplementedError

    def _stream(self, z: np.ndarray) -> None:
        """See each decimated, standardised block before its windows are cut (streaming features)."""

    def _windows(self, x: np.ndarray, lo: np.ndarray, count: int, n_new: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Features, pool vectors and trend of the windows x[lo_i : lo_i + span] (default: per window)."""
        dim, pdim, sdim = self.dims
        out = [self._window(x[i:i + self.span]) for i in lo]
        if not out:
            return np.empty((0, dim)), np.empty((0, pdim)), np.empty((0, sdim))
        return tuple(np.array([o[k] for o in out]).reshape(len(out), d)  # type: ignore[return-value]
                     for k, d in enumerate((dim, pdim, sdim)))

    def _window(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _hankel_sigma(self, piece: np.ndarray, x: np.ndarray, lo: np.ndarray) -> np.ndarray | None:
        """``hankel_sigma`` of the windows a piece ends (None when the feature has none)."""
        if self._hsig is None:
            return None
        return self._hsig.engine.update(piece) / np.maximum(self.energy, 1e-300)[:, None]

    def from_pooled(self, pool_mean: np.ndarray) -> np.ndarray:
        raise NotImplementedError
