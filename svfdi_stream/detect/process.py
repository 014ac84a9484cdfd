"""The process-plant feature: level, spread and coupling of standardised channels, per window.

For process plants (pumps, valves, tanks, heat exchangers; sensors of mixed units logged at about 1 Hz)
the faults change what the subspace and singular-value features are built to ignore: the level of a
channel (a sensor bias, a closed valve), its spread (cavitation noise, imbalance) and how the channels
move together (a leak). Symbols: ``p`` channels, standardised with the nominal mean and scale (z, as in
:mod:`svfdi_stream.detect.features`); ``L`` block rows: each time t gives the Hankel-stacked sample
h(t) = [z(t); z(t-1); ...; z(t-L+1)] (pL); a window holds W = L + K - 1 decimated samples, i.e. K stacked
samples (the K columns of the raw pL × K block Hankel of the window).

Nominal reference (:func:`fit_process_reference`): a PCA model of the stacked samples: their covariance
S = E[h hᵀ] (z has zero nominal mean) = Σ λ_i v_i v_iᵀ, the r leading components P = [v_1..v_r]
explaining 90 % of the variance, and the nominal means of the two PCA statistics of one stacked sample

    T²(h) = Σ_{i ≤ r} (v_iᵀ h)² / λ_i        (inside the model: coupling kept, size changed)
    SPE(h) = ‖(I - P Pᵀ) h‖²                  (outside it: a relation between channels broken)

Per window the feature is the pair (log of the window means of T² and SPE over the K stacked samples,
each over its nominal mean). Together they see a change of level (z leaves zero: T² and SPE grow), of
spread (both grow, or shrink), and of coupling (a relation between channels broken: SPE grows; one kept
but scaled: T²).

The signature then treats this pair like any other feature: mean and shrunk covariance over the nominal
windows, the omnibus T² over it and the CUSUM, each calibrated to its share of the false-alarm rate on
held-out windows. The pool vector (linear in the window's data) is [mean z (p), mean z² (p), mean T²,
mean SPE]; pooled over the windows since an alarm's onset it gives the level and spread of each channel
over that whole stretch, from which :meth:`ProcessFeature.rank_channels` names the channels that moved
most, with their level shift in their own units.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from svfdi_stream.detect.windowing import Windowed as _Windowed
from svfdi_stream.detect.windowing import positive_int as _positive_int
from svfdi_stream.errors import ConfigError, DataError

__all__ = ["ProcessFeature", "ProcessReference", "fit_process_reference", "offset_ratio"]

EXPLAINED = 0.9  # variance share of the PCA components kept


@dataclass(frozen=True)
class ProcessReference:
    """The fixed nominal quantities of the process feature.

    mean, scale : (p,) per-channel standardisation of the decimated samples
    components : (pL, r) leading eigenvectors P of the stacked covariance
    eigenvalues : (r,) their eigenvalues λ
    t2_mean, spe_mean : nominal mean of T² and SPE of one stacked sample
    """

    mean: np.ndarray
    scale: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray
    t2_mean: float
    spe_mean: float

    def to_json(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else float(v)) for k, v in self.__dict__.items()}

    @staticmethod
    def from_json(d: dict) -> ProcessReference:
        return ProcessReference(np.asarray(d["mean"], float), np.asarray(d["scale"], float),
                                np.asarray(d["components"], float).reshape(-1, len(d["eigenvalues"])),
                                np.asarray(d["eigenvalues"], float), float(d["t2_mean"]), float(d["spe_mean"]))


def _stacked(z: np.ndarray, L: int) -> np.ndarray:
    """The Hankel-stacked samples h(t) = [z(t); ...; z(t-L+1)] of z (n, p), as rows (n - L + 1, pL)."""
    win = sliding_window_view(z, L, axis=0)  # (n-L+1, p, L): win[t, :, j] = z[t + j]
    return win[:, :, ::-1].transpose(0, 2, 1).reshape(win.shape[0], -1)


def _pca_stats(H: np.ndarray, P: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    scores = H @ P
    t2 = (scores * scores / lam).sum(axis=1)
    spe = np.maximum((H * H).sum(axis=1) - (scores * scores).sum(axis=1), 0.0)
    return t2, spe


def fit_process_reference(segments: list[np.ndarray], *, rows: int, rank: int | None = None) -> ProcessReference:
    """Fit the standardisation and the PCA model from decimated (not yet standardised) nominal segments.

    ``rank`` None keeps the leading components explaining 90 % of the stacked variance (at most pL - 1).
    """
    L = _positive_int("rows", rows)
    x = np.vstack(segments)
    mean = x.mean(axis=0)
    sd = x.std(axis=0)
    scale = np.where(sd > 1e-12 * np.maximum(np.abs(mean), 1e-300), sd, 1.0)
    stacks = [_stacked((s - mean) / scale, L) for s in segments if s.shape[0] >= L + 1]
    if not stacks:
        raise DataError(f"nominal data too short for {L} block rows", field="rows")
    H = np.vstack(stacks)
    S = H.T @ H / H.shape[0]
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    w, V = w[::-1], V[:, ::-1]
    w = np.maximum(w, max(float(w[0]), 1e-300) * 1e-9)
    pL = H.shape[1]
    if rank is None:
        share = np.cumsum(w) / w.sum()
        rank = int(min(np.searchsorted(share, EXPLAINED) + 1, max(pL - 1, 1)))
    r = int(rank)
    if not 1 <= r <= max(pL - 1, 1):
        raise ConfigError(f"rank {r} must be between 1 and pL - 1 = {pL - 1}", field="rank")
    P, lam = V[:, :r].copy(), w[:r].copy()
    t2, spe = _pca_stats(H, P, lam)
    return ProcessReference(mean, scale, P, lam, float(max(t2.mean(), 1e-12)), float(max(spe.mean(), 1e-12)))


def offset_ratio(segments: list[np.ndarray]) -> float:
    """Median over channels of |mean| / standard deviation: how far the channels sit from zero.

    A process plant's sensors sit on operating levels (pressures, temperatures, flows: tens to hundreds of
    their standard deviations); a structure's vibration outputs swing about zero.
    """
    x = np.vstack(segments)
    sd = x.std(axis=0)
    ratio = np.abs(x.mean(axis=0)) / np.where(sd > 0, sd, np.inf)
    ratio[(sd == 0) & (x.mean(axis=0) != 0)] = np.inf
    return float(np.median(ratio))


class ProcessFeature(_Windowed):
    """Level, spread and PCA coupling statistics of a window of standardised samples (module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> ref = fit_process_reference([rng.standard_normal((300, 3)) + 5], rows=2)
    >>> ProcessFeature(channels=3, rows=2, cols=19, hop=4, reference=ref).update(rng.standard_normal((60, 3))).shape
    (11, 8)
    """

    def __init__(self, *, channels: int, rows: int, cols: int, hop: int, reference: ProcessReference,
                 decimate: int = 1) -> None:
        self.rows = _positive_int("rows", rows)
        self.cols = _positive_int("cols", cols)
        self.ref = reference
        pL = channels * self.rows
        if reference.components.shape[0] != pL:
            raise ConfigError(f"reference is for pL = {reference.components.shape[0]}, not {pL}", field="rows")
        if self.cols < 2:
            raise ConfigError("cols must be at least 2 (a spread needs two samples)", field="cols")
        self.rank = reference.components.shape[1]
        self.span = self.rows + self.cols - 1
        # every window also carries its data Hankel's normalised σ_1..σ_r (hankel_sigma, windowing.py)
        super().__init__(channels=channels, decimate=decimate, hop=hop, mean=reference.mean, scale=reference.scale,
                         hankel_rows=self.rows, hankel_rank=self.rank)

    @property
    def dims(self) -> tuple[int, int, int]:
        return 2, 2 * self.channels + 2, 2

    def _window(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        H = _stacked(x, self.rows)
        t2, spe = _pca_stats(H, self.ref.components, self.ref.eigenvalues)
        m1 = x.mean(axis=0)
        m2 = (x * x).mean(axis=0)
        pool = np.concatenate([m1, m2, [t2.mean(), spe.mean()]])
        f = self.from_pooled(pool)
        return f, pool, f.copy()

    def from_pooled(self, pool_mean: np.ndarray) -> np.ndarray:
        v = np.asarray(pool_mean, float)[2 * self.channels:]
        return np.log(np.maximum(v, 1e-300) / np.array([self.ref.t2_mean, self.ref.spe_mean]))

    def rank_channels(self, pool_mean: np.ndarray, names: tuple[str, ...]) -> list[dict[str, Any]]:
        """The channels by how much they moved, most first: ``{channel, shift, score, spread_ratio}``.

        ``pool_mean`` is the mean pool vector of the windows since an alarm's onset. ``shift`` is the
        change of the channel's mean in its own units; ``score`` its root-mean-square standardised value
        over those windows (1 for nominal data: level and spread together, in nominal standard
        deviations); ``spread_ratio`` its standard deviation over those windows against the nominal one.
        """
        p = self.channels
        v = np.asarray(pool_mean, float)
        m1, m2 = v[:p], np.maximum(v[p:2 * p], 0.0)
        score = np.sqrt(m2)
        sd = np.sqrt(np.maximum(m2 - m1 * m1, 0.0))
        order = np.argsort(-score, kind="stable")
        return [{"channel": names[i], "shift": float(m1[i] * self.ref.scale[i]), "score": float(score[i]),
                 "spread_ratio": float(sd[i])} for i in order]
