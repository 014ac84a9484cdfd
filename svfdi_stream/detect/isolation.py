"""Fault directions, isolability and detectability, and the ranking of parameters for an alarm.

Symbols: x (d,) a window's feature, J (d × q) the fault directions ∂x/∂θ_j per unit *relative* drift of
parameter θ_j (column j), P = Σ⁻¹ the nominal precision of one window's feature; the pooled directions Jp
(dp × q) are the same derivatives of the pooled feature (``from_pooled`` of the mean pool vector, see
:mod:`svfdi_stream.detect.features`), whose nominal value is 0 by construction of the subspace reference.

Directions come from

- a model (:func:`model_directions`): the plant simulated at nominal and at ±δ for each parameter with
  common random numbers (same seed, so the excitation cancels in the difference), the same feature
  configuration; J_j = (x̄(+δ) - x̄(-δ)) / (2δ);
- labelled recordings (:func:`labelled_directions`, model-free as the paper advocates): a recording whose
  parameter θ_j is known to have drifted by δ throughout; J_j = (x̄_fault - x̄_nominal) / δ.

Per alarm, :func:`rank_parameters` fits each direction to the deviation pooled over every window since the
onset: drift_j = Jp_jᵀ P e / (Jp_jᵀ P Jp_j), score_j = (Jp_jᵀ P e)² / ((Jp_jᵀ P Jp_j)(eᵀ P e)), the share
of the whitened deviation that parameter j explains (1 = exactly along its direction).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from svfdi_stream.errors import ConfigError
from svfdi_stream.results import Hypothesis

__all__ = ["Directions", "extract", "hypotheses", "labelled_directions", "model_directions", "parameter_scores",
           "rank_parameters",
           "isolability", "detectability"]


@dataclass
class Directions:
    """Fault directions with their parameter names and where they came from."""

    parameters: tuple[str, ...]
    J: np.ndarray  # (d, q) per-window feature
    Jp: np.ndarray  # (dp, q) pooled feature
    source: list[str]
    step: list[float]  # the drift δ each was learned at

    def to_json(self) -> dict:
        return {"parameters": list(self.parameters), "J": self.J.tolist(), "Jp": self.Jp.tolist(),
                "source": self.source, "step": self.step}

    @staticmethod
    def from_json(d: dict) -> Directions:
        return Directions(tuple(d["parameters"]), np.asarray(d["J"], float), np.asarray(d["Jp"], float),
                          list(d["source"]), [float(s) for s in d["step"]])


def extract(make_feature: Callable[[], object], segments: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Features and pool vectors of every window of every segment (a fresh extractor per segment)."""
    feats, pools = [], []
    for y in segments:
        f = make_feature()
        feats.append(f.update(y))
        pools.append(f.pool)
    return np.vstack(feats), np.vstack(pools)


def _pooled_feature(make_feature, pools: np.ndarray) -> np.ndarray:
    return make_feature().from_pooled(pools.mean(axis=0))


def labelled_directions(make_feature, nominal: tuple[np.ndarray, np.ndarray],
                        labelled: Sequence[tuple[str, float, np.ndarray, str]]) -> Directions:
    """Directions from recordings of known drifts: ``labelled`` = [(parameter, drift, y, source)].

    ``nominal`` = (features, pools) of the nominal windows. Several recordings of one parameter are
    combined by least squares over their drifts.
    """
    feats0, pools0 = nominal
    x0, xp0 = feats0.mean(axis=0), _pooled_feature(make_feature, pools0)
    by_param: dict[str, list[tuple[float, np.ndarray, np.ndarray, str]]] = {}
    for param, drift, y, src in labelled:
        if drift == 0:
            raise ConfigError(f"labelled recording of {param} has zero drift", field="--fault-recording")
        f, pv = extract(make_feature, [y])
        if f.shape[0] == 0:
            raise ConfigError(f"labelled recording {src} is shorter than one window", field="--fault-recording")
        by_param.setdefault(param, []).append((drift, f.mean(axis=0) - x0, _pooled_feature(make_feature, pv) - xp0,
                                               src))
    params, J, Jp, srcs, steps = [], [], [], [], []
    for param, items in by_param.items():
        d = np.array([it[0] for it in items])
        J.append(sum(di * it[1] for di, it in zip(d, items, strict=True)) / float(d @ d))
        Jp.append(sum(di * it[2] for di, it in zip(d, items, strict=True)) / float(d @ d))
        params.append(param)
        srcs.append("recordings: " + ", ".join(it[3] for it in items))
        steps.append(float(np.max(np.abs(d))) * float(np.sign(d[np.argmax(np.abs(d))])))
    return Directions(tuple(params), np.array(J).T, np.array(Jp).T, srcs, steps)


def model_directions(make_feature, plant, *, rate_hz: float, duration_s: float = 1800.0,
                     parameters: Sequence[str] | None = None, step: float = 0.05, excitation: str = "ambient",
                     snr_db: float | None = 40.0, seed: int = 7, impulse_period_s: float | None = None,
                     ) -> Directions:
    """Central finite differences of the mean feature on the simulated plant, common random numbers."""
    from svfdi_stream.models.simulate import simulate

    names = tuple(plant.parameters if parameters is None else parameters)
    kw = dict(duration_s=duration_s, rate_hz=rate_hz, excitation=excitation, snr_db=snr_db, seed=seed,
              impulse_period_s=impulse_period_s)
    J, Jp = [], []
    base = plant.values()
    for name in names:
        if name not in base:
            raise ConfigError(f"the model has no parameter {name!r}", field="--model")
        means, pmeans = [], []
        for sign in (+1.0, -1.0):
            moved = _with_values(plant, plant.drifted(name, sign * step))
            f, pv = extract(make_feature, [simulate(moved, **kw).y])
            means.append(f.mean(axis=0))
            pmeans.append(_pooled_feature(make_feature, pv))
        J.append((means[0] - means[1]) / (2 * step))
        Jp.append((pmeans[0] - pmeans[1]) / (2 * step))
    src = f"model {plant.name}: central differences ±{step:g}, {duration_s:g} s, seed {seed}"
    return Directions(names, np.array(J).T, np.array(Jp).T, [src] * len(names), [step] * len(names))


def _with_values(plant, values: dict[str, float]):
    from dataclasses import replace

    return replace(plant, nominal=dict(values))


def _projections(directions: Directions, precision: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P Jp and the information Jpᵀ P Jp per direction: fixed per signature, kept for the precision they were
    made with (a raised alarm re-ranks on every window)."""
    cached = getattr(directions, "_proj", None)
    if cached is None or cached[0] is not precision:
        PJ = precision @ directions.Jp
        cached = (precision, PJ, np.einsum("dq,dq->q", directions.Jp, PJ))
        directions._proj = cached
    return cached[1], cached[2]


def parameter_scores(directions: Directions, precision: np.ndarray, deviation: np.ndarray,
                     total: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Score and drift of every parameter (in ``directions.parameters`` order) for a pooled ``deviation``:
    the numbers behind :func:`rank_parameters` (``total``: ``deviation`` ᵀ P ``deviation`` when known)."""
    PJ, info = _projections(directions, precision)
    a = deviation @ PJ
    if total is None:
        total = float(deviation @ precision @ deviation)
    return a * a / (info * max(total, 1e-300)), a / info


def hypotheses(names: tuple[str, ...], score: np.ndarray, drift: np.ndarray) -> tuple[Hypothesis, ...]:
    """The hypotheses of :func:`parameter_scores`, best first."""
    order = np.argsort(-score, kind="stable").tolist()
    sc, dr = score.tolist(), drift.tolist()
    return tuple(Hypothesis(names[j], sc[j], dr[j]) for j in order)


def rank_parameters(directions: Directions, precision: np.ndarray, deviation: np.ndarray) -> tuple[Hypothesis, ...]:
    """Hypotheses best first for a pooled ``deviation`` (dp,), in the pooled feature space."""
    return hypotheses(directions.parameters, *parameter_scores(directions, precision, deviation))


def isolability(directions: Directions, precision: np.ndarray) -> dict:
    """|cos| of the angles between whitened directions; pairs above 0.9 cannot be told apart."""
    J = directions.J
    PJ = precision @ J
    G = J.T @ PJ
    norm = np.sqrt(np.diag(G))
    C = G / np.outer(norm, norm)
    names = directions.parameters
    pairs = [[names[i], names[j], float(abs(C[i, j]))] for i in range(len(names)) for j in range(i + 1, len(names))
             if abs(C[i, j]) > 0.9]
    return {"parameters": list(names), "abs_cos": np.abs(C).round(4).tolist(), "not_isolable": pairs,
            "criterion": "|cos| of the whitened fault directions > 0.9"}


def detectability(directions: Directions, precision: np.ndarray, threshold: float, *,
                  max_drift: float = 0.2) -> dict:
    """Smallest relative drift detected in one window with ~95 % probability, per parameter.

    A drift δ along J_j moves the standardised projection by δ ‖J̃_j‖; the window's directional GLR then
    exceeds the threshold h with ≈ 95 % probability when δ ‖J̃_j‖ ≥ √h + 1.645. Parameters whose smallest
    such drift exceeds ``max_drift`` are reported as not reliably detectable.
    """
    J = directions.J
    info = np.einsum("dq,dq->q", J, precision @ J)
    d_min = (np.sqrt(threshold) + 1.645) / np.sqrt(np.maximum(info, 1e-300))
    out = {}
    for name, dm in zip(directions.parameters, d_min, strict=True):
        out[name] = {"min_detectable_drift": float(dm), "reliably_detectable": bool(dm <= max_drift)}
    return {"per_parameter": out, "max_drift": max_drift,
            "criterion": "one-window directional GLR exceeds its threshold with ~95 % probability"}
