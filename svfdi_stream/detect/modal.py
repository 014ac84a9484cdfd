"""Model-free fault directions: per identified mode its frequency, its damping and its shape.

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
4. turns one mode's shape at a time: φ_i (the leading left singular vector of [α_i β_i]) towards u, for u
   each of the shapes of the (up to ``SHAPE_NEIGHBOURS``) modes nearest in frequency, made orthonormal
   and orthogonal to φ_i (to first order a stiffness change mixes a mode with the others, ∝ 1/(ω_i² -
   ω_j²)): α_i → α_i + u φ_iᵀ α_i + α_i φ_i uᵀ, the same for β_i (outputs and references turn alike);
5. J = the mean over nominal windows of the per-window (ridge-regularised) tilt of Z_w + ΔZ(±δ), by
   central differences; Jp the same for the unregularised tilt of the pooled Z.

Why the shapes: a temperature that scales every stiffness alike moves every frequency by the same factor
and leaves the mode shapes as they are, while the loss of one spring moves the frequencies by unequal
amounts, mostly along that same uniform shift (k3 of chain4 -5 %: -0.61, -0.28, -0.77, -0.90 %), and
turns the shapes. Once the directions of nominal variation are rejected (:mod:`svfdi_stream.detect.nuisance`)
the frequency and damping directions keep little of a spring drop: on chain4 under a ±8 °C daily cycle
they span 2-8 % of a 5 % drop's noncentrality (model direction, condition-indexed precision), with the
shape directions 28-64 % (k1, k2 least, k3, k4 most).

An alarm then reports, per mode, the frequency and damping shifts of a joint fit of all modal directions
(shapes included: a drop turns the shapes too, and without their columns the frequency columns take what
the shapes should explain) to the deviation pooled since the onset, and ranks the modes by how far their
frequency fell, each in units of how well the fit determines it (z_i = θ_f,i / √(G⁻¹)_ff,i, a signed
partial statistic given every other column), best first; ``score`` is the fall below the least-fallen
mode, max_j z_j - z_i, as a share of all the modes' falls. Why this and not the share of the deviation a
mode's frequency and damping columns explain (the ranking before, which named one of the two most moved
modes at the raise in 4 of 16 drops on chain4 under the ±8 °C day of ``benchmarks/environment.py`` with
``--condition T``):

- *the sign*: a loss of stiffness (or a gain of mass) can only lower every natural frequency (Rayleigh's
  monotonicity), so the modes a damage moves most are the ones whose frequency fell most. With nominal
  variation rejected, a common shift of all frequencies is what a temperature does and is not identified
  (it lies along the rejected directions): the size of each mode's shift and its share of the fit carry
  that arbitrary common part, the order of the falls hardly does. A rise (a stiffening, a lost mass)
  ranks as the other modes falling; the signed shifts in the report still show it.
- *the metric*: the fit is least squares in the pooled feature's own coordinates restricted to the
  directions the precision tests (Q, the projector onto the range of the nuisance-rejecting precision
  P'), not weighted by P' itself. P' is the inverse covariance of one window's feature over the nominal
  data; it weights most the directions in which nominal windows barely vary, and there the first-order
  modal model is off by more than the noise: noise-free, the modal columns fit a 5 % spring drop's pooled
  deviation (the model's own direction) to R² 0.24-0.59 under P on chain4 learned over the day (no
  rejection), 0.84-0.91 in Q, and under P modes 4 and 3 seem not to move where k1 and k3 move them most
  (-1.62 %, -1.34 %). The rejection stays consistent: what P' does not test, the fit does not see.
- *the scale*: a mode whose frequency coefficient the fit pins down poorly (close modes, a mode the shapes
  of others nearly span) takes large values from noise alone; dividing by √(G⁻¹)_ff stops it winning by them.

Measured at the raise over the 16 drops of each plant of ``benchmarks/environment.py`` (chain4,
chain4-other; the benchmark's learning day and a second one, seed 21, with drop seeds 301+; both model-free
signatures: q1..q4 without rejection and ``--condition T``; ``benchmarks/modal_ranking.py``): the
first-named mode one of the two most moved in 120 of 128 (the share: 76), with the deviation pooled to the
end of the run in 128 of 128 (the share: 88). Without an environment (``benchmarks/carry.py``'s plants and
fault seeds, 2 per spring, signatures learned from its nominal hour with 3 surrogate hours) it is 23 of 27
at the raise and 25 of 27 at the end (the share: 25 and 26; rand-clustered's k5 drop, -0.97 % on mode 5
against -0.47 % on mode 3, is named mode 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from svfdi_stream.errors import DataError, SvfdiError
from svfdi_stream.results import ModeShift

__all__ = ["ModalDirections", "fit_metric", "modal_directions", "modal_groups", "mode_fit", "mode_list",
           "rank_modes", "KINDS"]

KINDS = ("frequency", "damping")
STEPS = {"frequency": 0.005, "damping": 0.05, "shape": 0.02}
#: per mode, the shape directions mix in the shapes of at most this many modes nearest in frequency
SHAPE_NEIGHBOURS = 3
#: poles closer than this in relative frequency, with shapes of MAC above POLE_MAC, are one mode
POLE_GAP, POLE_MAC = 0.05, 0.9
#: exponents of the mode's variance in its frequency and its damping ratio (position outputs, broadband forces)
ENERGY_EXPONENT = {"frequency": -3.0, "damping": -1.0}
MAX_MODES = 8


@dataclass
class ModalDirections:
    """Directions per mode: columns ordered mode 1 (frequency, damping), mode 2 (frequency, damping), ..."""

    frequency_hz: np.ndarray  # (n,) identified nominal frequencies
    damping_ratio: np.ndarray  # (n,)
    J: np.ndarray  # (d, c n) per-window feature
    Jp: np.ndarray  # (dp, c n) pooled feature
    source: str
    per_mode: int = len(KINDS)  # c: frequency, damping, then c - 2 shape directions

    @property
    def modes(self) -> int:
        return int(self.frequency_hz.size)

    def columns(self, mode: int) -> list[int]:
        return [self.per_mode * mode + k for k in range(self.per_mode)]

    def to_json(self) -> dict:
        return {"frequency_hz": self.frequency_hz.tolist(), "damping_ratio": self.damping_ratio.tolist(),
                "kinds": list(KINDS) + ["shape"] * (self.per_mode - len(KINDS)), "J": self.J.tolist(),
                "Jp": self.Jp.tolist(), "source": self.source}

    @staticmethod
    def from_json(d: dict) -> ModalDirections:
        f = np.asarray(d["frequency_hz"], float)
        J = np.asarray(d["J"], float)
        return ModalDirections(f, np.asarray(d["damping_ratio"], float), J, np.asarray(d["Jp"], float),
                               str(d["source"]), len(d.get("kinds", KINDS)))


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


def modal_directions(feature, decimated: list[np.ndarray], pools: np.ndarray, *, dt: float,
                     shapes: bool = True) -> ModalDirections:
    """Modal directions of a subspace ``feature`` (a fresh :class:`SubspaceFeature`) from the decimated,
    not yet standardised nominal segments and the nominal windows' pool vectors (n, (r + m) r).

    ``shapes``: also the mode-shape directions (step 5 of the module docstring). Raises
    :class:`~svfdi_stream.errors.DataError` when no mode can be identified.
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
    keep = np.argsort(-np.asarray(res.mac))[:2 * MAX_MODES]  # poles; a mode may hold several
    keep = keep[np.argsort(np.asarray(res.frequency_hz)[keep], kind="stable")]
    f, zeta = np.asarray(res.frequency_hz)[keep], np.asarray(res.damping_ratio)[keep]
    mac = np.asarray(res.mac)[keep]
    era_shapes = np.asarray(res.shapes)[keep]
    era_shapes = era_shapes / np.maximum(np.linalg.norm(era_shapes, axis=1), 1e-300)[:, None]
    # nominal correlations, lags 0..4L, pooled over segments
    kmax = 4 * L
    S, cnt = 0.0, 0.0
    for seg in z:
        if seg.shape[0] > kmax + 1:
            s, c = correlation_sums(seg, kmax, list(range(seg.shape[1])))
            S, cnt = S + s, cnt + c
    R = S / np.asarray(cnt)[:, None, None]
    k = np.arange(1, kmax + 1)
    p = R.shape[1]

    def poles(freq: np.ndarray, damp: np.ndarray) -> np.ndarray:
        return -damp * 2 * np.pi * freq + 1j * 2 * np.pi * freq * np.sqrt(np.maximum(1 - damp ** 2, 0))

    def basis(lmb: np.ndarray) -> np.ndarray:  # (kmax, 2n): Re z^k, Im z^k per pole
        zk = np.exp(np.outer(k, lmb) * dt)
        return np.hstack([zk.real, zk.imag])

    def fit(freq, damp):  # the residues (2n, p²) of the poles in the nominal correlations
        B = basis(poles(freq, damp))
        return B, np.linalg.lstsq(B, R[1:].reshape(kmax, p * p), rcond=None)[0]

    # poles of one mode (a smeared peak) become one pole at their residue-energy weighted mean: two close
    # poles fit a smeared peak with large residues that nearly cancel, and turning those amplifies noise
    groups = sorted(pole_groups(f, era_shapes), key=lambda g: -mac[g].max())[:MAX_MODES]
    groups = sorted(groups, key=lambda g: f[g[0]])
    n_poles = sum(map(len, groups))
    if any(len(g) > 1 for g in groups):
        _, coef = fit(f, zeta)
        energy = np.linalg.norm(coef.reshape(2, f.size, p * p), axis=(0, 2)) ** 2 + 1e-300
        f, zeta = (np.array([np.average(v[g], weights=energy[g]) for g in groups]) for v in (f, zeta))
    else:
        f, zeta = f[[g[0] for g in groups]], zeta[[g[0] for g in groups]]
    B0, coef = fit(f, zeta)
    n = f.size
    lam = poles(f, zeta)
    Zw = pools[np.linspace(0, len(pools) - 1, min(len(pools), 400)).astype(int)]
    Zbar = pools.mean(axis=0)

    def response(dR: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # model correlations moved by dR (kmax, p²)
        dRk = np.concatenate([np.zeros((1, p * p)), dR]).reshape(kmax + 1, p, p)
        dZ = (feature._Lf @ _block_hankel(dRk, L) @ feature._Rp).ravel()
        return ridge_tilt(Zw + dZ, r, ref.ridge).mean(axis=0), feature.from_pooled(Zbar + dZ)

    n_shape = min(SHAPE_NEIGHBOURS, n - 1, p - 1) if shapes else 0
    phis = np.array([mode_shape(coef, i, n, p) for i in range(n)])
    Jcols, Jpcols = [], []
    for i in range(n):
        moves = []
        for kind in KINDS:
            h = STEPS[kind]
            dRs = []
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
                dRs.append((basis(lm) * scale) @ coef - B0 @ coef)  # (kmax, p²)
            moves.append((h, dRs))
        h = STEPS["shape"]
        for u in shape_moves(phis, i, f, n_shape):
            dRs = []
            for sgn in (+1.0, -1.0):
                turned = [rotate_residue(coef[c].reshape(p, p), phis[i], sgn * h * u).ravel() for c in (i, n + i)]
                dRs.append(np.outer(B0[:, i], turned[0]) + np.outer(B0[:, n + i], turned[1]))
            moves.append((h, dRs))
        for h, dRs in moves:
            (fa, pa), (fb, pb) = response(dRs[0]), response(dRs[1])
            Jcols.append((fa - fb) / (2 * h))
            Jpcols.append((pa - pb) / (2 * h))
    src = (f"modes identified from the nominal data (NExT/ERA, order {res.order}); directions from the modal "
           "model of the nominal correlations")
    if n_poles > n:
        src += f"; {n_poles} poles as {n} modes (poles within {POLE_GAP:.0%} in frequency with one shape)"
    return ModalDirections(f, zeta, np.array(Jcols).T, np.array(Jpcols).T, src, len(KINDS) + n_shape)


def pole_groups(f: np.ndarray, phis: np.ndarray) -> list[list[int]]:
    """Poles (sorted by frequency) grouped into modes: neighbours within ``POLE_GAP`` in frequency whose
    (unit, complex) identified shapes agree (MAC above ``POLE_MAC``) are one mode. Nominal data over
    changing conditions (a day of temperature moves every frequency by a percent or two) smear each mode's
    peak and the identification fits it with two or more poles (chain4 over a ±8 °C day: 7 poles for 4
    modes); as separate modes they would split one mode's evidence and its name."""
    groups: list[list[int]] = []
    for j in range(f.size):
        if groups:
            last = groups[-1][-1]
            if f[j] / f[last] - 1 < POLE_GAP and abs(np.vdot(phis[j], phis[last])) ** 2 > POLE_MAC:
                groups[-1].append(j)
                continue
        groups.append([j])
    return groups


def mode_shape(coef: np.ndarray, i: int, n: int, p: int) -> np.ndarray:
    """Mode i's unit output shape: the leading left singular vector of its residues [α_i β_i]."""
    return np.linalg.svd(np.hstack([coef[i].reshape(p, p), coef[n + i].reshape(p, p)]))[0][:, 0]


def shape_moves(shapes: np.ndarray, i: int, f: np.ndarray, count: int) -> list[np.ndarray]:
    """``count`` orthonormal directions, orthogonal to mode i's shape, that it mixes in as a stiffness
    changes: to first order a mode's shape moves along the others' (∝ 1/(ω_i² - ω_j²), so the nearest in
    frequency first), completed by the rest of the orthogonal complement where they are nearly parallel."""
    if count <= 0:
        return []
    phi = shapes[i]
    near = [j for j in np.argsort(np.abs(f - f[i]), kind="stable") if j != i][:count]
    basis = [phi]
    for j in near:
        v = shapes[j] - sum((b @ shapes[j]) * b for b in basis)
        if np.linalg.norm(v) > 0.1:
            basis.append(v / np.linalg.norm(v))
    if len(basis) < count + 1:  # complete with the complement of what is taken
        U = np.linalg.svd(np.column_stack(basis), full_matrices=True)[0]
        basis += [U[:, k] for k in range(len(basis), count + 1)]
    return basis[1:count + 1]


def rotate_residue(res: np.ndarray, phi: np.ndarray, u: np.ndarray) -> np.ndarray:
    """First-order change of a mode's residue (p × p, outputs × references) when its shape φ turns
    towards u (|u| the angle) on both sides: Δ = u φᵀ res + res φ uᵀ."""
    return np.outer(u, phi @ res) + np.outer(res @ phi, u)


def modal_groups(modal: ModalDirections) -> list[list[int]]:
    """Hypotheses of the accumulated test on modal directions: every mode's frequency and damping (what a
    change of the modes' stiffness or damping shows), the same with every shape direction (what a local
    change shows beside a uniform one), and each mode's frequency and damping alone."""
    fd = [modal.columns(i)[:len(KINDS)] for i in range(modal.modes)]
    groups = [sum(fd, [])]
    if modal.per_mode > len(KINDS):
        groups.append(list(range(modal.J.shape[1])))
    return groups + fd


#: eigenvalues of the precision below this fraction of its largest are its null space: the rejected
#: nominal-variation directions (about 1e-17 of the largest there; the smallest tested direction of the
#: model-free signatures of benchmarks/environment.py is at 1e-5 of it or above)
NULL_RTOL = 1e-10


def fit_metric(precision: np.ndarray) -> np.ndarray:
    """Q = V Vᵀ, V the eigenvectors of the precision with eigenvalues above ``NULL_RTOL`` of its largest:
    the orthogonal projector onto the directions the (nuisance-rejecting) precision tests, I without
    rejection."""
    w, V = np.linalg.eigh(0.5 * (precision + precision.T))
    V = V[:, np.abs(w) > NULL_RTOL * np.abs(w).max()]
    return V @ V.T


def _normal_equations(modal: ModalDirections, precision: np.ndarray):
    """What the joint fit needs that is fixed per signature, kept for the precision it was made with (a
    raised alarm re-ranks the modes on every window): the fit's operator G⁻¹ Jpᵀ Q (Q = :func:`fit_metric`
    of the precision, G = Jpᵀ Q Jp + εI), the column indices of each mode's frequency and damping, and the
    scale of each mode's frequency coefficient, √(G⁻¹)_ff."""
    cached = getattr(modal, "_normal", None)
    if cached is None or cached[0] is not precision:
        Jp = modal.Jp
        QJ = fit_metric(precision) @ Jp
        G = Jp.T @ QJ
        G = G + 1e-9 * np.trace(G) / G.shape[0] * np.eye(G.shape[0])
        cols = np.array([modal.columns(i)[:len(KINDS)] for i in range(modal.modes)], np.int64)  # (modes, 2)
        Gi = np.linalg.inv(G)
        cached = (precision, Gi @ QJ.T, cols, np.sqrt(np.diag(Gi)[cols[:, 0]]))
        modal._normal = cached
    return cached[1:]


def rank_modes(modal: ModalDirections, precision: np.ndarray, deviation: np.ndarray,
               covered: float = 1.0) -> tuple[ModeShift, ...]:
    """Per mode the frequency / damping shift of the joint fit (over every column, shapes included), ranked
    by how far the mode's frequency fell below the least-fallen mode's (the module docstring says why),
    best first."""
    return mode_list(modal, *mode_fit(modal, precision, deviation), covered)


def mode_fit(modal: ModalDirections, precision: np.ndarray, deviation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The numbers behind :func:`rank_modes`: per mode its (frequency, damping) coefficients of the joint
    fit, (modes, 2), and its score: with z_i = θ_f,i / √(G⁻¹)_ff,i (mode i's frequency shift in units of
    how well the fit determines it, given every other column), the fall max_j z_j - z_i as a share of the
    sum of those falls (zeros when no mode fell more than another)."""
    fit, cols, scale = _normal_equations(modal, precision)
    th = (fit @ deviation)[cols]  # (modes, 2)
    z = th[:, 0] / scale
    fall = z.max() - z
    s = fall.sum()
    return th, fall / s if s > 0 else np.zeros_like(fall)


def mode_list(modal: ModalDirections, th: np.ndarray, score: np.ndarray, covered: float = 1.0
              ) -> tuple[ModeShift, ...]:
    """The mode shifts of :func:`mode_fit`, best first."""
    order = np.argsort(-score, kind="stable").tolist()
    f, sh = modal.frequency_hz.tolist(), score.tolist()
    tf, td = (th[:, 0] / covered).tolist(), (th[:, 1] / covered).tolist()
    return tuple(ModeShift(i + 1, f[i], tf[i], td[i], sh[i]) for i in order)
