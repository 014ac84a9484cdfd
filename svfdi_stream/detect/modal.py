"""Model-free fault directions: one per identified mode's frequency and one per its damping.

With no model and no labelled recordings the nominal data still say which changes the subspace feature
would see: the plant's modes. :func:`modal_directions`

1. identifies the modes from the decimated, standardised nominal samples the feature sees
   (:func:`svfdi_stream.models.era.identify`, NExT + ERA): poles z_i = exp(λ_i Δ) at the decimated step Δ;
2. fits the nominal output correlations R_k (p × p, lags k = 1..4L) as a sum of modal terms,
   R_k ≈ Σ_i α_i Re(z_i^k) + β_i Im(z_i^k), by linear least squares (α_i, β_i real p × p);
3. moves one mode at a time: its frequency ω_i → ω_i (1 + δ) or its damping ratio ζ_i → ζ_i (1 + δ). The
   pole moves, and so does the mode's share of the output energy: under broadband excitation a mode's
   variance is ∝ 1/ζ for any output quantity and ∝ ω⁻³ for positions (the residues α_i, β_i are scaled
   so; over the few seconds of lags a Hankel spans, the decay of a lightly damped mode hardly changes,
   so a damping change shows mostly through that energy). The change ΔR_k of the model correlations gives
   the change ΔH of the correlation Hankel (blocks R_(i+j+1)), hence ΔZ = Lf ΔH Rp of every window's pool
   vector (see :class:`svfdi_stream.detect.features.SubspaceFeature`);
4. J = the mean over nominal windows of the per-window (ridge-regularised) tilt of Z_w + ΔZ(±δ), by
   central differences; Jp the same for the unregularised tilt of the pooled Z.

An alarm then reports, per mode, the frequency and damping shifts of a joint least-squares fit of all
modal directions to the deviation pooled since the onset, and the share of the deviation the mode's
directions explain (``score``), best first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from svfdi_stream.errors import DataError, SvfdiError
from svfdi_stream.results import ModeShift

__all__ = ["ModalDirections", "modal_directions", "rank_modes", "KINDS"]

KINDS = ("frequency", "damping")
STEPS = {"frequency": 0.005, "damping": 0.05}
#: exponents of the mode's variance in its frequency and its damping ratio (position outputs, broadband forces)
ENERGY_EXPONENT = {"frequency": -3.0, "damping": -1.0}
MAX_MODES = 8


@dataclass
class ModalDirections:
    """Directions per mode: columns ordered mode 1 (frequency, damping), mode 2 (frequency, damping), ..."""

    frequency_hz: np.ndarray  # (n,) identified nominal frequencies
    damping_ratio: np.ndarray  # (n,)
    J: np.ndarray  # (d, 2n) per-window feature
    Jp: np.ndarray  # (dp, 2n) pooled feature
    source: str

    @property
    def modes(self) -> int:
        return int(self.frequency_hz.size)

    def columns(self, mode: int) -> list[int]:
        return [len(KINDS) * mode + k for k in range(len(KINDS))]

    def to_json(self) -> dict:
        return {"frequency_hz": self.frequency_hz.tolist(), "damping_ratio": self.damping_ratio.tolist(),
                "kinds": list(KINDS), "J": self.J.tolist(), "Jp": self.Jp.tolist(), "source": self.source}

    @staticmethod
    def from_json(d: dict) -> ModalDirections:
        return ModalDirections(np.asarray(d["frequency_hz"], float), np.asarray(d["damping_ratio"], float),
                               np.asarray(d["J"], float), np.asarray(d["Jp"], float), str(d["source"]))


def ridge_tilt(Z: np.ndarray, r: int, ridge: float) -> np.ndarray:
    """Per-window feature of pool vectors Z (n, (r + m) r): X Yᵀ (Y Yᵀ + ε² I)⁻¹, vectorised (n, m r)."""
    Z = Z.reshape(Z.shape[0], -1, r)
    Y, X = Z[:, :r], Z[:, r:]
    eps = ridge * np.linalg.svd(Y, compute_uv=False).mean(axis=1)
    A = Y @ np.swapaxes(Y, 1, 2) + (eps * eps)[:, None, None] * np.eye(r)
    T = np.swapaxes(np.linalg.solve(A, Y @ np.swapaxes(X, 1, 2)), 1, 2)
    return T.reshape(Z.shape[0], -1)


def _block_hankel(R: np.ndarray, L: int) -> np.ndarray:
    """H (pL × pL) with block (i, j) = R[i + j + 1] (R[k] = E[y(t+k) y(t)ᵀ])."""
    p = R.shape[1]
    idx = np.arange(L)[:, None] + np.arange(L)[None, :] + 1
    return R[idx].transpose(0, 2, 1, 3).reshape(L * p, L * p)


def modal_directions(feature, decimated: list[np.ndarray], pools: np.ndarray, *, dt: float) -> ModalDirections:
    """Modal directions of a subspace ``feature`` (a fresh :class:`SubspaceFeature`) from the decimated,
    not yet standardised nominal segments and the nominal windows' pool vectors (n, (r + m) r).

    Raises :class:`~svfdi_stream.errors.DataError` when no mode can be identified.
    """
    from svfdi_stream.models.era import correlation_sums, identify

    ref = feature.ref
    L, r = feature.rows, feature.rank
    z = [(s - ref.mean) / ref.scale for s in decimated]
    longest = max(z, key=len)
    try:
        res = identify(longest if len(z) == 1 else np.vstack(z), dt, kind="ambient")
    except SvfdiError as err:
        raise DataError(f"no modes identified from the nominal data ({err})") from None
    if len(res) == 0:
        raise DataError("no modes identified from the nominal data")
    keep = np.argsort(-np.asarray(res.mac))[:MAX_MODES]
    keep = np.sort(keep)
    f, zeta = np.asarray(res.frequency_hz)[keep], np.asarray(res.damping_ratio)[keep]
    # nominal correlations, lags 0..4L, pooled over segments
    kmax = 4 * L
    S, cnt = 0.0, 0.0
    for seg in z:
        if seg.shape[0] > kmax + 1:
            s, c = correlation_sums(seg, kmax, list(range(seg.shape[1])))
            S, cnt = S + s, cnt + c
    R = S / np.asarray(cnt)[:, None, None]
    lam = -zeta * 2 * np.pi * f + 1j * 2 * np.pi * f * np.sqrt(np.maximum(1 - zeta ** 2, 0))
    k = np.arange(1, kmax + 1)

    def basis(lmb: np.ndarray) -> np.ndarray:  # (kmax, 2n): Re z^k, Im z^k per mode
        zk = np.exp(np.outer(k, lmb) * dt)
        return np.hstack([zk.real, zk.imag])

    B0 = basis(lam)
    p = R.shape[1]
    coef, *_ = np.linalg.lstsq(B0, R[1:].reshape(kmax, p * p), rcond=None)  # (2n, p²)
    n = f.size
    Zw = pools[np.linspace(0, len(pools) - 1, min(len(pools), 400)).astype(int)]
    Zbar = pools.mean(axis=0)
    Jcols, Jpcols = [], []
    for i in range(n):
        for kind in KINDS:
            h = STEPS[kind]
            feats, pooled = [], []
            for sgn in (+1.0, -1.0):
                lm = lam.copy()
                scale = np.ones(2 * n)
                w, zz = abs(lam[i]), zeta[i]
                if kind == "frequency":
                    w = w * (1 + sgn * h)
                else:
                    zz = zz * (1 + sgn * h)
                lm[i] = -zz * w + 1j * w * np.sqrt(max(1 - zz ** 2, 0))
                scale[[i, n + i]] = (1 + sgn * h) ** ENERGY_EXPONENT[kind]
                dR = (basis(lm) * scale) @ coef - B0 @ coef  # (kmax, p²)
                dRk = np.concatenate([np.zeros((1, p * p)), dR]).reshape(kmax + 1, p, p)
                dZ = (feature._Lf @ _block_hankel(dRk, L) @ feature._Rp).ravel()
                feats.append(ridge_tilt(Zw + dZ, r, ref.ridge).mean(axis=0))
                pooled.append(feature.from_pooled(Zbar + dZ))
            Jcols.append((feats[0] - feats[1]) / (2 * h))
            Jpcols.append((pooled[0] - pooled[1]) / (2 * h))
    src = (f"modes identified from the nominal data (NExT/ERA, order {res.order}); directions from the modal "
           "model of the nominal correlations")
    return ModalDirections(f, zeta, np.array(Jcols).T, np.array(Jpcols).T, src)


def _normal_equations(modal: ModalDirections, precision: np.ndarray):
    """What the joint fit needs that is fixed per signature, kept for the precision it was made with (a
    raised alarm re-ranks the modes on every window): the fit's operator (Jpᵀ P Jp + εI)⁻¹ Jpᵀ P, the
    per-mode diagonal blocks of Jpᵀ P Jp and the column indices of each mode."""
    cached = getattr(modal, "_normal", None)
    if cached is None or cached[0] is not precision:
        Jp = modal.Jp
        PJ = precision @ Jp
        G = Jp.T @ PJ
        G = G + 1e-9 * np.trace(G) / G.shape[0] * np.eye(G.shape[0])
        cols = np.array([modal.columns(i) for i in range(modal.modes)], np.int64)  # (modes, k)
        blocks = G[cols[:, :, None], cols[:, None, :]]  # (modes, k, k)
        cached = (precision, np.linalg.solve(G, PJ.T), blocks, cols)
        modal._normal = cached
    return cached[1:]


def rank_modes(modal: ModalDirections, precision: np.ndarray, deviation: np.ndarray,
               covered: float = 1.0) -> tuple[ModeShift, ...]:
    """Per mode the frequency / damping shift of the joint fit and its share of the deviation, best first."""
    fit, blocks, cols = _normal_equations(modal, precision)
    theta = fit @ deviation
    total = max(float(deviation @ precision @ deviation), 1e-300)
    th = theta[cols]  # (modes, k)
    share = np.clip(np.einsum("mi,mij,mj->m", th, blocks, th) / total, 0.0, 1.0)
    order = np.argsort(-share, kind="stable")
    f = modal.frequency_hz
    return tuple(ModeShift(int(i) + 1, float(f[i]), float(th[i, 0] / covered), float(th[i, 1] / covered),
                           float(share[i])) for i in order)
