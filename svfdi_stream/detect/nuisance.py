"""Nominal variation: what changes of conditions (temperature, load) move in feature space, and its rejection.

A structure's nominal state is not one state: a warm afternoon moves every natural frequency by a percent or
two, more than a 5 % loss of one spring does. Learned from nominal data that span the conditions, the
:class:`NominalVariation` model removes that part of a window's deviation before it is tested, in two ways:

**Condition-indexed reference** (with measured condition channels c, e.g. ``T``, averaged over each
window's span): the nominal mean is a smooth function of the conditions,

    μ(c) = B φ(c),   φ(c) = [1, z_1, z_1², z_2, z_2², ...],   z_i = (c_i - c̄_i) / s_i

(B (d × (1 + 2 nc)) by least squares over the nominal windows; the quadratic terms follow the curvature
of a feature over ±2 % of frequency shift). Outside the learned range of z the quadratic term continues
along its tangent at the nearest edge (a quadratic fitted on a range is not to be trusted beyond it; the
line is the mildest continuation). Each window's feature is corrected to the conditions of the nominal
mean: x ← x - B (φ(c) - φ̄), and the columns of B join the nuisance directions N below: a condition
outside the learned range then moves the feature mostly along directions the tests do not look at,
whatever the fit would extrapolate to. This softens extrapolation, it does not make it safe: learned on
6.4-8.8 °C only and used at 19-27 °C (chain4-other of benchmarks/environment.py), the fit alone gave 6
false alarms in 6 h, with its directions rejected 4. The nominal data must span the conditions.

**Nuisance subspace** (with or without conditions; without them it carries the whole rejection): the
directions N (d × r) along which the nominal features move *slowly*, i.e. beyond the window-to-window
noise. With S(x) the moving average of the features over M windows (~10 min), the fast part F = x - S(x)
gives the noise covariance Σε; the generalised eigenvectors of cov(S(x)) against Σε with an eigenvalue
above ``factor`` times the noise level (read at rank ``max_rank + 1``) are the nuisance. The tests then
use the projected precision

    P' = P - P N (Nᵀ P N)⁻¹ Nᵀ P,

so that T² = min_a (x - μ - N a)ᵀ P (x - μ - N a): the deviation is tested only for the part no amount
of nominal variation can explain (the GLR with the nuisance amplitude as a free parameter), the directional
GLR tests J_jᵀ P' e, and the isolation ranks the parameters with P' too. The share of a deviation that
nominal variation explains, 1 - e'ᵀ P e' / eᵀ P e (e' the deviation with its best nuisance component and
condition effect removed), says when an alarm is mostly along nominal variation.

Why these and not others: a temperature that scales all stiffnesses moves the features along a
one-dimensional, slightly curved path (one dominant slow eigenvalue, ~40x the noise level over a day with
a ±8 °C cycle, the next at the noise level), so a projection needs no value of the condition, is
invariant to how far the condition goes (a warmer day than the learning day raises no alarm), and costs
one dimension out of hundreds. Factor analysis would model the nuisance amplitude as a random variable
with the learned variance, so a condition beyond the learned range would alarm again. A condition-indexed
reference uses a measured condition where there is one and loses no dimension, but extrapolates outside
the learned range; both are available and combine. What is lost: a fault component along N (a uniform
loss of all stiffnesses is a warm day to this model, as it is physically).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from svfdi_stream.errors import ConfigError, DataError

__all__ = ["NominalVariation", "ConditionWindows", "project_precision", "moving_average"]

SMOOTH_S = 600.0  # seconds of windows in the moving average that separates slow from fast variation
MAX_RANK = 8
FACTOR = 4.0


def moving_average(X: np.ndarray, M: int) -> np.ndarray:
    """Centred moving average over M rows (shorter at the ends: the mean of the rows available)."""
    n = X.shape[0]
    c = np.vstack([np.zeros((1, X.shape[1])), np.cumsum(X, axis=0)])
    lo = np.clip(np.arange(n) - M // 2, 0, n)
    hi = np.clip(np.arange(n) - M // 2 + M, 0, n)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def project_precision(P: np.ndarray, N: np.ndarray) -> np.ndarray:
    """P' = P - P N (Nᵀ P N)⁻¹ Nᵀ P: the precision of the deviation with its N-component profiled out."""
    if N.shape[1] == 0:
        return P
    PN = P @ N
    return P - PN @ np.linalg.solve(N.T @ PN, PN.T)


@dataclass
class NominalVariation:
    """Condition model and nuisance subspace (see the module docstring); ``fit`` on nominal features."""

    conditions: tuple[str, ...] = ()
    center: np.ndarray = field(default_factory=lambda: np.zeros(0))  # c̄ (nc,)
    spread: np.ndarray = field(default_factory=lambda: np.zeros(0))  # s (nc,)
    B: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (d, 2 nc) slopes (no intercept)
    phi_mean: np.ndarray = field(default_factory=lambda: np.zeros(0))  # φ̄ over the nominal windows (2 nc,)
    N: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (d, r) nuisance directions
    eigenvalues: list[float] = field(default_factory=list)  # slow/noise ratios, largest first
    noise_level: float = 0.0
    condition_range: list[list[float]] = field(default_factory=list)
    reject_conditions: bool = True  # the condition's own directions B join N

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(cls, X: list[np.ndarray], *, conditions: list[np.ndarray] | None = None, names: tuple[str, ...] = (),
            run: int, hop_s: float, subspace: bool = True, max_rank: int = MAX_RANK,
            factor: float = FACTOR, reject_conditions: bool = True) -> NominalVariation:
        """From nominal window features X (one (n_i, d) array per contiguous segment) and, with condition
        channels ``names``, their per-window condition values ((n_i, nc) per segment)."""
        Xs = [np.asarray(x, float) for x in X if len(x)]
        if not Xs:
            raise DataError("no nominal windows to learn the nominal variation from")
        d = Xs[0].shape[1]
        model = cls(conditions=tuple(names), reject_conditions=bool(reject_conditions))
        if names:
            if conditions is None or len(conditions) != len(X):
                raise ConfigError("condition values are needed per segment", field="--condition")
            C = np.vstack([np.asarray(c, float).reshape(len(x), len(names)) for x, c in zip(X, conditions, strict=True)
                           if len(x)])
            if not np.all(np.isfinite(C)):
                raise DataError(f"the condition channel(s) {', '.join(names)} hold NaN or infinity",
                                field="--condition")
            model.center = C.mean(axis=0)
            sd = C.std(axis=0)
            model.spread = np.where(sd > 0, sd, 1.0)
            model.condition_range = [[float(a), float(b)] for a, b in zip(C.min(0), C.max(0), strict=True)]
            Phi = model._phi(C)
            model.phi_mean = Phi.mean(axis=0)
            A = np.hstack([np.ones((len(Phi), 1)), Phi - model.phi_mean])
            Xall = np.vstack(Xs)
            coef, *_ = np.linalg.lstsq(A, Xall, rcond=None)
            model.B = coef[1:].T  # (d, 2 nc)
            Xs = [x - model.offset(c) for x, c in zip(Xs, [c for x, c in zip(X, conditions, strict=True) if len(x)],
                                                    strict=True)]
        if subspace:
            model._fit_subspace(Xs, d=d, run=run, hop_s=hop_s, max_rank=max_rank, factor=factor)
        else:
            model.N = np.zeros((d, 0))
        if names and model.reject_conditions:  # the condition's own directions too (no trust in extrapolation)
            Bn = model.B / np.maximum(np.linalg.norm(model.B, axis=0), 1e-300)
            model.N = np.hstack([Bn, model.N])
        return model

    def _fit_subspace(self, Xs, *, d, run, hop_s, max_rank, factor) -> None:
        from svfdi_stream.detect.signature import shrunk_covariance

        M = max(4 * run, int(round(SMOOTH_S / hop_s)))
        slow, fast = [], []
        for x in Xs:
            if len(x) < 2 * M:  # too short to tell slow from fast
                continue
            s = moving_average(x, M)
            slow.append(s)
            fast.append(x - s)
        self.N = np.zeros((d, 0))
        # independent slow samples: one per M windows; the noise level is read at rank max_rank + 1, which
        # needs several slow samples per rank (with about an hour of nominal data there are too few)
        max_rank = min(max_rank, sum(len(s) for s in slow) // (4 * M) - 1)
        if not slow or max_rank < 1:
            return
        F = np.vstack(fast)
        S = np.vstack(slow)
        S = S - S.mean(axis=0)
        _, Ce, _ = shrunk_covariance(F, len(F) / run)
        w, U = np.linalg.eigh(Ce)
        W = (U / np.sqrt(np.maximum(w, w.max() * 1e-12))) @ U.T  # Σε^(-1/2)
        G = W @ (S.T @ S / len(S)) @ W
        lam, V = np.linalg.eigh(0.5 * (G + G.T))
        lam, V = lam[::-1], V[:, ::-1]
        k = min(max_rank, len(lam) - 1)
        self.noise_level = float(max(lam[k], 1e-300))
        r = int(np.sum(lam[:k] > factor * self.noise_level))
        self.eigenvalues = [float(v / self.noise_level) for v in lam[:k + 1]]
        self.N = np.linalg.solve(W, V[:, :r]) if r else np.zeros((d, 0))  # back to feature coordinates
        if r:
            self.N /= np.linalg.norm(self.N, axis=0)

    # ------------------------------------------------------------------ use
    @property
    def rank(self) -> int:
        return int(self.N.shape[1])

    @property
    def _condition_rank(self) -> int:
        return 2 * len(self.conditions) if self.reject_conditions else 0

    @property
    def active(self) -> bool:
        return bool(self.conditions) or self.rank > 0

    def _phi(self, C: np.ndarray) -> np.ndarray:
        z = (np.asarray(C, float).reshape(-1, len(self.conditions)) - self.center) / self.spread
        if self.condition_range:  # beyond the learned range: the quadratic's tangent at the edge
            lo, hi = ((np.asarray(self.condition_range, float).T - self.center) / self.spread)
            e = np.clip(z, lo, hi)
            sq = e * e + 2 * e * (z - e)
        else:
            sq = z * z
        return np.column_stack([np.column_stack([z[:, i], sq[:, i]]) for i in range(z.shape[1])])

    def offset(self, C: np.ndarray | None) -> np.ndarray:
        """The condition effect B (φ(c) - φ̄) to subtract from each window's feature, (n, d)."""
        if not self.conditions:
            return 0.0
        return (self._phi(C) - self.phi_mean) @ self.B.T

    def precision(self, P: np.ndarray) -> np.ndarray:
        """The nuisance-rejecting precision P' (``P`` itself without a nuisance subspace)."""
        return project_precision(P, self.N)

    def explained(self, deviation: np.ndarray, precision: np.ndarray, condition_effect=None) -> float:
        """Share of the deviation's P-energy that nominal variation explains (0..1)."""
        e = np.asarray(deviation, float)
        raw = e + (0.0 if condition_effect is None else condition_effect)
        total = float(raw @ precision @ raw)
        if not total > 0:
            return 0.0
        rest = float(e @ project_precision(precision, self.N) @ e)
        return float(np.clip(1.0 - rest / total, 0.0, 1.0))

    def describe(self) -> str:
        parts = []
        if self.conditions:
            rng = ", ".join(f"{n} {a:.3g}..{b:.3g}" for n, (a, b) in zip(self.conditions, self.condition_range,
                                                                          strict=True))
            parts.append(f"reference as a quadratic function of {rng}")
        slow = self.rank - self._condition_rank
        if self._condition_rank:
            parts[-1] += f", its {self._condition_rank} direction(s) rejected"
        if slow:
            parts.append(f"{slow} direction(s) of slow nominal variation rejected (slow variance "
                         + ", ".join(f"{v:.3g}" for v in self.eigenvalues[:slow]) + " x the noise level)")
        elif self.eigenvalues:
            parts.append(f"no slow nominal variation above {FACTOR:g} x the noise level "
                         f"(largest {self.eigenvalues[0]:.3g} x)")
        elif self.N.shape[1] == 0 and not self.conditions:
            parts.append("too little nominal data to tell slow variation from noise")
        return "nominal variation: " + ("; ".join(parts) or "none")

    # ------------------------------------------------------------------ files
    def to_json(self) -> dict[str, Any]:
        return {"conditions": list(self.conditions), "center": self.center.tolist(), "spread": self.spread.tolist(),
                "B": self.B.tolist(), "phi_mean": self.phi_mean.tolist(), "N": self.N.tolist(),
                "eigenvalues": self.eigenvalues, "noise_level": self.noise_level,
                "condition_range": self.condition_range, "reject_conditions": self.reject_conditions}

    @classmethod
    def from_json(cls, doc: dict[str, Any], *, d: int) -> NominalVariation:
        nc = len(doc["conditions"])
        m = cls(tuple(doc["conditions"]), np.asarray(doc["center"], float).reshape(nc),
                np.asarray(doc["spread"], float).reshape(nc), np.asarray(doc["B"], float).reshape(d if nc else 0,
                                                                                                  2 * nc),
                np.asarray(doc["phi_mean"], float).reshape(2 * nc), np.asarray(doc["N"], float).reshape(d, -1),
                [float(v) for v in doc.get("eigenvalues", [])], float(doc.get("noise_level", 0.0)),
                [list(map(float, r)) for r in doc.get("condition_range", [])], bool(doc.get("reject_conditions", True)))
        return m


class ConditionWindows:
    """Per window, the mean of the condition channels over the window's input samples (streaming).

    ``update(c, ends)`` takes a block of condition samples (n, nc) and the windows' last input sample
    indices within the block (possibly negative: a window may begin in earlier blocks), and returns (w, nc).
    """

    def __init__(self, *, channels: int, span: int) -> None:
        self.channels, self.span = int(channels), int(span)
        self.reset()

    def reset(self) -> None:
        self._tail = np.empty((0, self.channels))

    def update(self, c: np.ndarray, ends: np.ndarray) -> np.ndarray:
        buf = np.vstack([self._tail, np.asarray(c, float).reshape(-1, self.channels)])
        off = self._tail.shape[0]
        cs = np.vstack([np.zeros((1, self.channels)), np.cumsum(buf, axis=0)])
        hi = np.asarray(ends, np.int64) + off + 1
        lo = np.maximum(hi - self.span, 0)
        out = (cs[hi] - cs[lo]) / np.maximum(hi - lo, 1)[:, None]
        self._tail = buf[max(0, buf.shape[0] - self.span):]
        return out
