"""The paper's Tables 2-6 recomputed beside the printed values, and an isolability analysis past them.

Symbols (the paper's): the plant (A, B, C) is continuous, x = [q; q'] (6 states), y = q (p = 3 outputs),
one common input u (B = [0 0 0 1 1 1]ᵀ). O = [C; CA; ...; CA⁵] is the observability matrix (18 × 6,
Table 2: γ = cond(O)), λ_i the eigenvalues of A (Table 3). Table 4's singular values σ_1 >= ... >= σ_6
come from this recipe (the only one found that reproduces them, see PAPER_NOTES.md):

    Ad, Bd = exact zero-order hold of (A, B) at dt = 0.01 s
    Y_k = C_o Ad^(k-1) Bd / dt,  k = 1..1000        (the discrete impulse response of 10 s, k = 0 dropped)
    H(i, j) = Y_(i+j-1),  i, j = 1..501             (pL × K = 501p × 501; the one entry needing Y_1001 is 0)

with C_o the first output only (q1, p = 1) for Table 4; the isolability analysis also uses all three
outputs stacked (p = 3). θ are the nine parameters (m1, d1, k1, ..., k3), S the sensitivity matrix
S[j, i] = ∂σ_i/∂ln θ_j (per unit relative drift, central differences), Σ_σ the covariance of σ under
measurement noise on Y_k, estimated by seeded simulation.

Table 5 ("correlation coefficients ... normalised such that 1 is the greatest and 0 the smallest"):
for each parameter, its drift is varied over a grid (±10 %, one parameter at a time), the correlation
coefficient between the drift and each σ_i's change is taken in absolute value, and each row is min-max
normalised. Table 6 is Table 5 thresholded. Both are generated here for both plants and compared with the
printed tables; the printed tables cannot be regenerated exactly (the paper does not say how its
regression data were made), so closeness is reported, not asserted.

Past the paper: the binary Table 6 gives Example I's d1, d2 and d3 identical rows. With signed
sensitivities and Σ_σ, two parameters j, k are told apart by the angle between s_j and s_k in the
Mahalanobis metric M = Σ_σ⁻¹, cos φ_jk = |s_jᵀ M s_k| / (‖s_j‖_M ‖s_k‖_M) (lines, since a drift may have
either sign); a drift δ of θ_j is detectable when |δ| ‖s_j‖_M >= z and isolable from θ_k when
|δ| ‖s_j‖_M sin φ_jk >= z (its σ-shift lies z noise standard deviations off the best-fitting θ_k line).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from svfdi_stream.models.plants import Plant, get_plant, observability_matrix
from svfdi_stream.models.simulate import discretize, markov_parameters

PLANTS = ("paper-uncoupled", "paper-coupled")
DT = 0.01  # s
COUNT = 1000  # Markov parameters Y_1..Y_1000
ROWS = 501  # Hankel rows = columns
RANK = 6  # the paper lists six singular values
PARAMETERS = ("m1", "d1", "k1", "m2", "d2", "k2", "m3", "d3", "k3")
COUPLED_NOTE = ("paper-coupled follows the paper's printed numeric A matrix (K33 = 2 k3, D33 = 2 d3), which "
                "reproduces Tables 2 and 3; the text's K and D equations (K33 = k3, D33 = d3) do not.")
TABLE4_RECIPE = ("continuous A, B, C as printed (coupled: the printed A), common input B = [0 0 0 1 1 1]^T, "
                 "first output q1 only; exact ZOH at dt = 0.01 s; Y_k = C1 Ad^(k-1) Bd / dt for k = 1..1000; "
                 "501 x 501 Hankel H(i, j) = Y_(i+j-1), the entry needing Y_1001 set to 0")

# ------------------------------------------------------------------------------------------ printed tables

TABLE2 = {"paper-uncoupled": 249.2320, "paper-coupled": 454.7896}
TABLE3 = {  # in the paper's order
    "paper-uncoupled": [-0.0300 + 3.9999j, -0.0300 - 3.9999j, -0.0100 + 2.4495j, -0.0100 - 2.4495j,
                        -0.0010 + 0.6325j, -0.0010 - 0.6325j],
    "paper-coupled": [-0.0431 + 4.9030j, -0.0431 - 4.9030j, -0.0080 + 2.0974j, -0.0080 - 2.0974j,
                      -0.0019 + 0.8715j, -0.0019 - 0.8715j],
}
TABLE4 = {"paper-uncoupled": [56.4659, 51.7111, 0.1352, 0.0, 0.0, 0.0],
          "paper-coupled": [46.4186, 39.5797, 24.5874, 24.1515, 10.6838, 6.9848]}
TABLE5 = {  # rows m1, d1, k1, m2, d2, k2, m3, d3, k3; columns SV1..SV6
    "paper-uncoupled": [
        [0.9014, 1, 0.3533, 0.0825, 0, 0.0766], [1, 1, 1, 0.7136, 0, 0.3777],
        [0.9638, 1, 0, 0.3411, 0.5061, 0.5920], [0.6571, 0.6571, 0.6571, 0.7383, 0, 1],
        [1, 1, 1, 0.6552, 0, 0.2040], [0.0295, 0.0295, 0.0295, 1, 0, 0.7824],
        [0.2000, 0.2000, 0.2000, 0, 1, 0.4783], [1, 1, 1, 0, 0.5160, 0.4836],
        [0.1018, 0.1018, 0.1018, 0.9599, 1, 0]],
    "paper-coupled": [
        [0.1573, 0, 0.4929, 0.4240, 1, 0.9050], [0.7229, 1, 0.7304, 0.6243, 0, 0.2977],
        [1, 0.8384, 0, 0.7924, 0.9313, 0.6100], [1, 0.9941, 0.4138, 0.3606, 0, 0.3907],
        [0.8411, 0.9746, 0.6043, 0.4854, 0, 1], [0, 0.5938, 0.9933, 1, 0.6442, 0.1995],
        [0.6912, 0.7102, 1, 0.4055, 0, 0.8637], [0.4788, 0.6470, 0.9994, 1, 0.4091, 0],
        [0.9978, 1, 0, 0.9978, 0.9762, 0.9540]],
}
TABLE6 = {  # the marked cells (1), blanks are 0
    "paper-uncoupled": [[0, 1, 0, 0, 0, 0], [1, 1, 1, 0, 0, 0], [1, 1, 0, 0, 0, 0], [0, 0, 0, 0, 0, 1],
                        [1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 0], [1, 1, 1, 0, 0, 0],
                        [0, 0, 0, 1, 1, 0]],
    "paper-coupled": [[0, 0, 0, 0, 1, 0], [0, 1, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0], [1, 1, 0, 0, 0, 0],
                      [0, 1, 0, 0, 0, 1], [0, 0, 1, 1, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 1, 1, 0, 0],
                      [1, 1, 0, 1, 1, 1]],
}

# ------------------------------------------------------------------------------------------ Table 4 recipe


def markov_sequence(plant: Plant, values: dict[str, float] | None = None,
                    outputs: Sequence[int] = (0,)) -> np.ndarray:
    """Y_k = C_o Ad^(k-1) Bd 1 / dt for k = 1..1000 at dt = 0.01 s (common input u1 = u2 = u3): (1000, p)."""
    return markov_parameters(plant, dt=DT, count=COUNT, values=values, outputs=list(outputs))


def recipe_hankel(Y: np.ndarray) -> np.ndarray:
    """The 501p × 501 block Hankel H(i, j) = Y_(i+j-1), the one entry beyond Y_1000 set to 0."""
    p = Y.shape[1]
    Yp = np.vstack([Y, np.zeros((1, p))])
    idx = np.arange(ROWS)[:, None] + np.arange(ROWS)[None, :]
    return Yp[idx].transpose(0, 2, 1).reshape(ROWS * p, ROWS)


def table4_sigma(plant: Plant, values: dict[str, float] | None = None, outputs: Sequence[int] = (0,)) -> np.ndarray:
    """All singular values of the recipe's Hankel, by an explicit SVD (the reference)."""
    return np.linalg.svd(recipe_hankel(markov_sequence(plant, values, outputs)), compute_uv=False)


def _factors(plant: Plant, values: dict[str, float] | None, outputs: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """H = F Gᵀ exactly: H = O Γ minus the corner term, O = [C; C Ad; ...] (501p × 6), Γ = [b, Ad b, ...]."""
    ss = plant.state_space(values)
    Ad, Bd = discretize(ss, DT)
    C = ss.C[list(outputs)]
    p, n = C.shape
    b = Bd.sum(axis=1) / DT
    # Ad^k = W Λ^k W⁻¹ (distinct eigenvalues): every power at once, back in real coordinates
    lam, W = np.linalg.eig(Ad)
    Winv = np.linalg.inv(W)
    powers = lam[None, :] ** np.arange(ROWS)[:, None]  # (501, n)
    O = np.real(((C @ W)[None, :, :] * powers[:, None, :]) @ Winv)  # C Ad^k: (501, p, n)
    G = np.real((powers * (Winv @ b)[None, :]) @ W.T)  # Ad^k b: (501, n)
    corner = np.real((C @ W) @ (lam ** (2 * ROWS - 2) * (Winv @ b)))  # Y_1001, zeroed in the recipe
    F = np.zeros((ROWS * p, n + 1))
    F[:, :n] = O.reshape(ROWS * p, n)
    F[-p:, n] = corner
    Gt = np.zeros((ROWS, n + 1))
    Gt[:, :n] = G
    Gt[-1, n] = -1.0
    return F, Gt


def fast_sigma(plant: Plant, values: dict[str, float] | None = None, outputs: Sequence[int] = (0,),
               rank: int = RANK) -> np.ndarray:
    """The ``rank`` largest singular values of the recipe's Hankel from its exact rank-7 factorisation.

    H = F Gᵀ with F (501p × 7), G (501 × 7); with F = Q_F R_F and G = Q_G R_G, σ(H) = σ(R_F R_Gᵀ). Agrees
    with :func:`table4_sigma` to rounding, and the numerically zero singular values are exactly 0 here.
    """
    s, _ = _fast_svd(plant, values, outputs)
    return np.pad(s, (0, max(0, rank - s.size)))[:rank]


def _fast_svd(plant: Plant, values: dict[str, float] | None, outputs: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(σ, V): the nonzero-rank singular values and right singular vectors (501 × 7) of H = F Gᵀ."""
    F, G = _factors(plant, values, outputs)
    QG, RG = np.linalg.qr(G)
    _, s, wt = np.linalg.svd(np.linalg.qr(F, mode="r") @ RG.T)
    return np.where(s > 1e-12 * s[0], s, 0.0), QG @ wt.T


# ------------------------------------------------------------------------------------------ Tables 5 and 6


def correlation_table(plant: Plant, outputs: Sequence[int] = (0,), drifts: np.ndarray | None = None,
                      parameters: Sequence[str] = PARAMETERS) -> tuple[np.ndarray, np.ndarray]:
    """(Table 5, raw |ρ|): per parameter, |corr(drift, Δσ_i)| over ``drifts``, min-max normalised per row.

    ``drifts`` defaults to 11 relative drifts from -10 % to +10 %. A σ that does not move (its spread below
    1e-10 σ_1) has correlation 0; a row whose parameter moves no σ is all 0 (the parameter is invisible).
    """
    d = np.linspace(-0.1, 0.1, 11) if drifts is None else np.asarray(drifts, float)
    s0 = fast_sigma(plant, None, outputs)
    raw = np.zeros((len(parameters), RANK))
    for j, name in enumerate(parameters):
        sig = np.array([fast_sigma(plant, plant.drifted(name, x), outputs) for x in d])
        for i in range(RANK):
            if sig[:, i].std() > 1e-10 * s0[0]:
                raw[j, i] = abs(np.corrcoef(d, sig[:, i])[0, 1])
    return normalise_rows(raw), raw


def normalise_rows(T: np.ndarray) -> np.ndarray:
    """Min-max per row: the largest entry 1, the smallest 0 (an all-equal row becomes 0)."""
    T = np.asarray(T, float)
    lo, hi = T.min(axis=1, keepdims=True), T.max(axis=1, keepdims=True)
    return np.where(hi > lo, (T - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0)


def threshold_interval(T5: np.ndarray, T6: np.ndarray) -> tuple[float, float] | None:
    """(lo, hi) such that (T5 >= t) == T6 exactly for every t in (lo, hi]; None when no t does."""
    T5, B = np.asarray(T5, float), np.asarray(T6, bool)
    lo = float(T5[~B].max()) if (~B).any() else -np.inf
    hi = float(T5[B].min()) if B.any() else np.inf
    return (lo, hi) if lo < hi else None


def best_threshold(T5: np.ndarray, T6: np.ndarray) -> tuple[float, float]:
    """(t, agreement): the threshold whose binarisation of T5 agrees with T6 on the most cells."""
    T5, B = np.asarray(T5, float), np.asarray(T6, bool)
    cands = np.unique(np.concatenate([T5.ravel(), [np.inf]]))
    agree = [float(np.mean((T5 >= t) == B)) for t in cands]
    k = int(np.argmax(agree))
    return float(cands[k]), agree[k]


# ------------------------------------------------------------------------------------------ isolability


def sensitivity(plant: Plant, outputs: Sequence[int], parameters: Sequence[str] = PARAMETERS,
                step: float = 1e-3) -> np.ndarray:
    """S[j, i] = ∂σ_i/∂ln θ_j by central differences of relative size ``step``: (n_parameters, 6).

    Differences below 1e-10 σ_1 (rounding in the matrix exponential) are set to 0.
    """
    s0 = fast_sigma(plant, None, outputs)
    diff = np.array([fast_sigma(plant, plant.drifted(q, step), outputs)
                     - fast_sigma(plant, plant.drifted(q, -step), outputs) for q in parameters])
    diff[np.abs(diff) <= 1e-10 * s0[0]] = 0.0  # rounding, not a sensitivity
    return diff / (2 * step)


@dataclass(frozen=True)
class NoiseStats:
    """Singular values under measurement noise on Y_k: mean, covariance (r × r), the noise floor, runs.

    ``cov_first_order`` is the same covariance to first order in the noise (:func:`first_order_cov`), the
    check on the simulation.
    """

    mean: np.ndarray
    cov: np.ndarray
    floor: float
    used: int
    runs: int
    snr_db: float
    cov_first_order: np.ndarray


def sigma_noise(plant: Plant, outputs: Sequence[int], *, snr_db: float = 40.0, runs: int = 200,
                seed: int = 0) -> NoiseStats:
    """Covariance of the usable singular values under white noise on Y_k, by seeded simulation.

    Noise on channel c has std rms(Y_c) 10^(-SNR/20) (rms over the 10 s response). The noise floor is the
    largest singular value of a noise-only Hankel (by power iteration); singular values below 5 floors are
    not used (they are not separated from the noise). Each run's σ come from a subspace iteration on the
    noisy Hankel started at the noise-free dominant subspace (exact to well below the noise for σ above
    5 floors).
    """
    rng = np.random.default_rng(seed)
    Y = markov_sequence(plant, None, outputs)
    std = np.sqrt(np.mean(Y**2, axis=0)) * 10.0 ** (-snr_db / 20.0)
    s0, V0 = _fast_svd(plant, None, outputs)
    noise_only = recipe_hankel(rng.standard_normal(Y.shape) * std)
    floor = float(top_sigma(noise_only, rng.standard_normal((ROWS, 4)), 1, iterations=10)[0])
    r = int(np.sum(s0 > 5 * floor))
    if r == 0:
        return NoiseStats(np.zeros(0), np.zeros((0, 0)), floor, 0, runs, snr_db, np.zeros((0, 0)))
    H0 = recipe_hankel(Y)
    V = np.hstack([V0[:, :r], rng.standard_normal((ROWS, 4))])
    samples = np.empty((runs, r))
    for k in range(runs):
        samples[k] = top_sigma(H0 + recipe_hankel(rng.standard_normal(Y.shape) * std), V, r)
    return NoiseStats(samples.mean(axis=0), np.atleast_2d(np.cov(samples, rowvar=False)), floor, r, runs, snr_db,
                      first_order_cov(H0, std, r))


def first_order_cov(H0: np.ndarray, std: np.ndarray, r: int) -> np.ndarray:
    """Cov(σ_1..σ_r) to first order for independent noise of std ``std[c]`` on every Y_k of channel c.

    dσ_i = u_iᵀ dH v_i = Σ_(k,c) e_k,c g_i[k, c] with g_i[k, c] = Σ_(a+b=k) u_i[a p + c] v_i[b] (the
    antidiagonal sums of u_i v_iᵀ per channel, the zeroed corner k = 1000 left out), so
    Cov(σ_i, σ_j) = Σ_(k,c) std_c² g_i[k, c] g_j[k, c].
    """
    p = std.size
    U, _, Vt = np.linalg.svd(H0, full_matrices=False)
    g = np.array([[np.convolve(U[c::p, i], Vt[i])[:COUNT] * std[c] for c in range(p)] for i in range(r)])
    g = g.reshape(r, -1)
    return g @ g.T


def top_sigma(H: np.ndarray, V: np.ndarray, r: int, iterations: int = 3) -> np.ndarray:
    """The r largest singular values of H by subspace iteration from the column basis V (K × b, b >= r)."""
    for _ in range(iterations):
        U, _ = np.linalg.qr(H @ V)
        V, _ = np.linalg.qr(H.T @ U)
    return np.linalg.svd(U.T @ H @ V, compute_uv=False)[:r]


def isolability(S: np.ndarray, cov: np.ndarray, z: float = 3.0) -> dict[str, np.ndarray]:
    """Mahalanobis geometry of the sensitivity directions s_j (rows of S, restricted to cov's σ).

    Returns ``norm`` (‖s_j‖_M, σ-noise std per unit relative drift), ``detect`` (z / ‖s_j‖_M: the smallest
    relative drift moving σ by z noise std; inf when invisible), ``angle_deg`` (φ_jk between the lines
    s_j and s_k) and ``isolate`` (z / (‖s_j‖_M sin φ_jk): the drift of θ_j at which it is told from θ_k).
    """
    r = cov.shape[0]
    Sr = S[:, :r]
    L = np.linalg.cholesky(cov)
    W = np.linalg.solve(L, Sr.T).T  # whitened: ‖W_j‖ = ‖s_j‖_M
    norm = np.linalg.norm(W, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        Wn = W / norm[:, None]
        cosang = np.clip(np.abs(Wn @ Wn.T), 0.0, 1.0)
        angle = np.degrees(np.arccos(cosang))
        sin = np.sqrt(1.0 - cosang**2)
        detect = z / norm
        isolate = z / (norm[:, None] * sin)
    invisible = norm <= 1e-12 * max(float(norm.max()), 1e-300)
    angle[invisible, :] = np.nan
    angle[:, invisible] = np.nan
    detect[invisible] = np.inf
    isolate[invisible, :] = np.inf
    isolate[:, invisible] = np.where(invisible[:, None], np.inf, detect[:, None])
    np.fill_diagonal(isolate, np.nan)
    return {"norm": norm, "detect": detect, "angle_deg": angle, "isolate": isolate}


# ------------------------------------------------------------------------------------------ the reproduction

OUTPUT_SETS = {"q1": (0,), "q1-q3": (0, 1, 2)}
TABLE6_THRESHOLD = 0.95  # inside the interval that turns the printed Table 5 into the printed Table 6
# Other one-at-a-time drift designs, compared with the printed Table 5 (the generated one is ±10 %).
OTHER_DESIGNS = {"-1 %..+1 % (11 points)": np.linspace(-0.01, 0.01, 11),
                 "-50 %..+50 % (11 points)": np.linspace(-0.5, 0.5, 11),
                 "-90 %..0 (10 points)": np.linspace(-0.9, 0.0, 10),
                 "-95 %..-1 % (10 points)": np.linspace(-0.95, -0.01, 10)}


def _c(z: complex) -> list[float]:
    return [float(z.real), float(z.imag)]


def _row(label: str, printed: Any, computed: Any, abs_err: Any, **extra: Any) -> dict[str, Any]:
    return {"label": label, "printed": printed, "computed": computed, "abs_err": abs_err, **extra}


def tables_2_3() -> list[dict[str, Any]]:
    """Tables 2 (cond(O)) and 3 (eigenvalues), computed beside printed, matched to 4 decimals."""
    t2, t3 = [], []
    for name in PLANTS:
        ss = get_plant(name).state_space()
        gamma = float(np.linalg.cond(observability_matrix(ss.A, ss.C)))
        t2.append(_row(f"{name} cond(O)", TABLE2[name], gamma, abs(gamma - TABLE2[name]),
                       match=round(gamma, 4) == TABLE2[name]))
        lam = list(np.linalg.eigvals(ss.A))
        for i, pz in enumerate(TABLE3[name], start=1):
            k = int(np.argmin([abs(z - pz) for z in lam]))
            z = lam.pop(k)
            t3.append(_row(f"{name} λ{i}", _c(pz), _c(z), float(abs(z - pz)),
                           match=bool(round(z.real, 4) == pz.real and round(z.imag, 4) == pz.imag)))
    return [
        {"table": "2", "title": "condition numbers of the observability matrices O = [C; CA; ...; CA^5]",
         "decimals": 4, "match": all(r["match"] for r in t2), "rows": t2},
        {"table": "3", "title": "eigenvalues of A", "decimals": 4, "match": all(r["match"] for r in t3), "rows": t3},
    ]


def table_4(tolerance: float = 1e-3) -> dict[str, Any]:
    """Table 4 by its recipe: the first six within ``tolerance``, printed zeros below 1e-6."""
    rows = []
    for name in PLANTS:
        s = table4_sigma(get_plant(name))[:RANK]
        for i, (pv, cv) in enumerate(zip(TABLE4[name], s, strict=True), start=1):
            err = abs(float(cv) - pv)
            rows.append(_row(f"{name} σ{i}", pv, float(cv), err,
                             match=bool(err <= tolerance if pv else cv < 1e-6)))
    return {"table": "4", "title": "Hankel singular values", "recipe": TABLE4_RECIPE, "tolerance": tolerance,
            "match": all(r["match"] for r in rows), "rows": rows,
            "note": ("uncoupled σ1, σ2 come out low by a uniform 1.4e-5 relative (unexplained); the uncoupled "
                     "rank of 3 is q1 seeing one mode (rank 2) plus the zeroed corner (|Y_1001| ≈ 0.1356)")}


def tables_5_6(threshold: float = TABLE6_THRESHOLD) -> list[dict[str, Any]]:
    """Tables 5 and 6 generated for both plants beside the printed ones, with the threshold search."""
    t5_rows, t6_rows, close, bests = [], [], {}, {}
    printed5 = np.vstack([TABLE5[n] for n in PLANTS])
    printed6 = np.vstack([TABLE6[n] for n in PLANTS]).astype(bool)
    for name in PLANTS:
        plant = get_plant(name)
        T5, _ = correlation_table(plant)
        P5, P6 = np.array(TABLE5[name]), np.array(TABLE6[name], bool)
        T6 = T5 >= threshold
        invisible = ~np.any(T5 > 0, axis=1)
        for j, par in enumerate(PARAMETERS):
            extra = {"invisible": True} if invisible[j] else {}
            t5_rows.append(_row(f"{name} {par}", P5[j].tolist(), np.round(T5[j], 4).tolist(),
                                np.round(np.abs(T5[j] - P5[j]), 4).tolist(), **extra))
            t6_rows.append(_row(f"{name} {par}", P6[j].astype(int).tolist(), T6[j].astype(int).tolist(),
                                int(np.sum(T6[j] != P6[j])), **extra))
        close[name] = {"mean_abs_err": float(np.mean(np.abs(T5 - P5))), "max_abs_err": float(np.max(np.abs(T5 - P5))),
                       "table6_cells_agreeing": float(np.mean(T6 == P6)),
                       "invisible_parameters": [p for p, v in zip(PARAMETERS, invisible, strict=True) if v]}
        t, agree = best_threshold(T5, P6)
        bests[name] = {"threshold": _num(t), "cells_agreeing": agree}
    per_plant = {n: threshold_interval(TABLE5[n], TABLE6[n]) for n in PLANTS}
    both = threshold_interval(printed5, printed6)
    designs = {}
    for label, drifts in OTHER_DESIGNS.items():
        designs[label] = {}
        for name in PLANTS:
            err = np.abs(correlation_table(get_plant(name), drifts=drifts)[0] - np.array(TABLE5[name]))
            rows_close = [p for p, e in zip(PARAMETERS, err.max(axis=1), strict=True) if e < 0.01]
            designs[label][name] = {"mean_abs_err": float(err.mean()), "max_abs_err": float(err.max()),
                                    "cells_within_0.01": float(np.mean(err < 0.01)), "rows_within_0.01": rows_close}
    method = ("one parameter at a time drifted over -10 %..+10 % (11 points), Table-4 recipe σ1..σ6 at each; "
              "|corr(drift, σ_i)| per cell (0 for a σ that does not move), min-max normalised per row")
    return [
        {"table": "5", "title": "normalised correlation coefficients (rows: parameters, columns: SV1..SV6)",
         "method": method, "closeness": close, "other_designs": designs, "rows": t5_rows,
         "note": ("the printed table cannot be regenerated exactly: the paper does not say how its regression "
                  "data were made; of the one-at-a-time designs tried, wide downward drifts come closest "
                  "(other_designs), and only the coupled d3 and k3 rows come within 0.01. With the Table-4 "
                  "recipe q1 sees only mass 1 in Example I, so m2..k3 move no "
                  "singular value; the printed rows for them repeat one value over SV1..SV3 (what a σ that "
                  "does not move gives) and their SV4..SV6 entries are correlations of numerical zeros")},
        {"table": "6", "title": f"structural sensitivity: Table 5 >= {threshold:g}", "threshold": threshold,
         "printed_threshold_interval": {**{n: _interval(v) for n, v in per_plant.items()}, "both": _interval(both)},
         "reproduces_printed": bool(both and both[0] < threshold <= both[1]),
         "computed_best_threshold": bests, "rows": t6_rows,
         "identical_rows": {n: {"printed": [list(tw) for tw in binary_twins(TABLE6[n])],
                                "computed": [list(tw) for tw in binary_twins(
                                    [r["computed"] for r in t6_rows if r["label"].startswith(n + " ")])]}
                            for n in PLANTS},
         "note": "interval (lo, hi]: every threshold in it turns the printed Table 5 into the printed Table 6"},
    ]


def binary_twins(T6: Sequence[Sequence[int]], parameters: Sequence[str] = PARAMETERS) -> list[tuple[str, str]]:
    """Pairs of parameters whose binary rows are identical: a binary table cannot tell them apart."""
    rows = [tuple(int(v) for v in r) for r in T6]
    return [(parameters[a], parameters[b]) for a in range(len(rows)) for b in range(a + 1, len(rows))
            if rows[a] == rows[b] and any(rows[a])]


def isolability_table(*, runs: int = 200, snr_db: float = 40.0, seed: int = 0, z: float = 3.0,
                      focus: Sequence[str] = ("d1", "d2", "d3")) -> dict[str, Any]:
    """Signed sensitivities in the Mahalanobis metric of σ's noise: what can be detected and isolated."""
    configs, rows = [], []
    for name in PLANTS:
        plant = get_plant(name)
        for out_name, outs in OUTPUT_SETS.items():
            ns = sigma_noise(plant, outs, snr_db=snr_db, runs=runs, seed=seed)
            S = sensitivity(plant, outs)
            iso = isolability(S, ns.cov, z)
            iso_fo = isolability(S, ns.cov_first_order, z)
            idx = {p: i for i, p in enumerate(PARAMETERS)}
            hard = []
            visible = np.isfinite(iso["detect"])
            for a in range(len(PARAMETERS)):
                for b in range(a + 1, len(PARAMETERS)):
                    if not (visible[a] and visible[b]):
                        continue
                    worst = max(iso["isolate"][a, b], iso["isolate"][b, a])
                    if worst > 0.2:
                        hard.append({"pair": [PARAMETERS[a], PARAMETERS[b]], "angle_deg": _num(iso["angle_deg"][a, b]),
                                     "isolate": [_num(iso["isolate"][a, b]), _num(iso["isolate"][b, a])]})
            configs.append({
                "plant": name, "outputs": out_name, "sigma_used": ns.used, "noise_floor": ns.floor,
                "sigma_std": np.sqrt(np.diag(ns.cov)).tolist(),
                "sigma_std_first_order": np.sqrt(np.diag(ns.cov_first_order)).tolist(),
                "sensitivity": {p: S[i, :ns.used].tolist() for p, i in idx.items()},
                "detect": {p: _num(iso["detect"][i]) for p, i in idx.items()},
                "invisible": [p for p, v in zip(PARAMETERS, visible, strict=True) if not v],
                "angle_deg": [[_num(v) for v in r] for r in iso["angle_deg"]],
                "isolate": [[_num(v) for v in r] for r in iso["isolate"]],
                "hard_pairs": hard,
                # the monitor's criterion (svfdi_stream.detect.isolation.isolability): |cos φ| > 0.9 cannot be told apart
                "cos_above_0.9": [[PARAMETERS[a], PARAMETERS[b]] for a in range(len(PARAMETERS))
                                  for b in range(a + 1, len(PARAMETERS))
                                  if np.cos(np.radians(iso["angle_deg"][a, b])) > 0.9]})
            pairs = [(focus[i], focus[j]) for i in range(len(focus)) for j in range(i + 1, len(focus))]
            pairs += [tw for tw in binary_twins(TABLE6[name]) if tw not in pairs]
            for a, b in pairs:
                i, j = idx[a], idx[b]
                rows.append(_row(f"{name} {out_name} {a}~{b}", None, {
                    "angle_deg": _num(iso["angle_deg"][i, j]),
                    "angle_deg_first_order": _num(iso_fo["angle_deg"][i, j]),
                    f"detect_{a}": _num(iso["detect"][i]), f"detect_{b}": _num(iso["detect"][j]),
                    f"isolate_{a}_from_{b}": _num(iso["isolate"][i, j]),
                    f"isolate_{b}_from_{a}": _num(iso["isolate"][j, i])}, None))
    return {
        "table": "isolability", "title": "signed sensitivities with the noise covariance of σ (past the paper)",
        "method": (f"S = dσ/dln θ by central differences (±0.1 %); Σ_σ from {runs} seeded runs (seed {seed}) of "
                   f"white noise on Y_k at {snr_db:g} dB per channel; σ below 5 noise floors left out; "
                   f"φ = angle between the lines s_j, s_k in the metric Σ_σ^-1; detect = {z:g}/‖s_j‖, "
                   f"isolate = {z:g}/(‖s_j‖ sin φ), relative drifts from one 10 s impulse response"),
        "configs": configs, "rows": rows,
        "note": ("Rows: the dampers, and every pair with identical printed Table 6 rows (Example II: k2 and "
                 "d3). Table 6 gives d1, d2, d3 of Example I identical rows. With the Table-4 data (q1 only) d2 and "
                 "d3 move no singular value at all: no method on these data can detect them, let alone "
                 "isolate them. With all three outputs stacked their sensitivity directions are nearly "
                 "orthogonal in the noise metric, so each is isolated from the others as soon as it is "
                 "detected; d3 (the 0.16 % damped mode) needs the largest drift."),
    }


def _interval(v: tuple[float, float] | None) -> list[float | None] | None:
    return None if v is None else [_num(v[0]), _num(v[1])]


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def reproduce(*, runs: int = 200, snr_db: float = 40.0, seed: int = 0) -> dict[str, Any]:
    """Everything ``svfdi paper --json`` prints: ``{"tables": [...], "notes": [...]}``."""
    tables = [*tables_2_3(), table_4(), *tables_5_6(), isolability_table(runs=runs, snr_db=snr_db, seed=seed)]
    return {"tables": tables, "notes": [COUPLED_NOTE, get_plant("paper-coupled").note]}
