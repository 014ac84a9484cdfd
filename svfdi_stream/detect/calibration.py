"""Thresholds for a target false-alarm rate: tail models of held-out and surrogate nominal statistics.

- :func:`calibrate_threshold`: a tail model per statistic (a generalised Pareto fit, shape ≥ 0, to the
  values above their 80 % quantile, or a moment-matched scaled χ² when too few), the extremal index θ
  (exceedance clusters per exceedance) and the windows per hour give the threshold with
  P(exceed) = F / (windows per hour · θ) for a rate of F alarms per hour.
- :func:`calibrate_accumulated`: the accumulated GLR (:mod:`svfdi_stream.detect.accumulate`) on the
  held-out nominal windows and on tens of hours of surrogate nominal data
  (:mod:`svfdi_stream.detect.surrogate`) run through the same feature; the surrogate hours put the
  1-per-24-h quantile inside the data instead of far beyond it.

The error of the nominal mean. Every fresh window is compared with the mean μ̂ learned from one nominal
hour, so each fresh hour shares that mean's error δ = μ̂ - μ: along the whitened directions a fresh window
is w = ε - δ, with ε the window's own zero-mean fluctuation. The rate that must hold is the rate given
this δ, which one learn cannot know (δ is the error of its own estimate). Two ways out: re-estimate the
reference from the monitored stream (a running mean, or the windows before each candidate onset), or make
δ part of the noise model of long accumulations. The first absorbs slow drifts into the reference and
doubles the variance of every comparison; the second is taken here: the mean of the last ℓ windows has
the variance γ(ℓ)/ℓ + var(δ), so δ adds about δ²/var(δ) (a χ² variable of the hypothesis's dimension, a
few units) to g at any length, never minutes of growing evidence, while a fault's mean shift still grows
against γ(ℓ)/ℓ. What that needs is var(δ) itself; γ(ℓ_max)/N, from autocovariances up to the longest
candidate length (10 min), gives it only if the windows have no memory beyond that length. The
surrogate hours stand in for it: each is a draw whose spectrum is the nominal periodogram times a random
a²(f) (:mod:`svfdi_stream.detect.surrogate`; to first order their means depart from the nominal mean with
4 times the variance of the nominal mean's error, more for a single narrow band: a conservative margin,
which costs power only at the longest lengths); var(δ) is taken as the mean square of the surrogate
hours' means (γ(ℓ_max)/N as a floor), and γ(ℓ) is estimated with each surrogate hour about its own mean
(its offset is the mean's error, not memory). The
threshold is then calibrated on the surrogate hours, offsets included: the realised rate is the target
averaged over learn errors as the surrogates draw them, and close to it for any one learn whose δ is of
the size the surrogates show, because δ's share of the evidence is bounded. What the surrogates cannot
show is an error the nominal periodogram itself carries (an hour whose lightly damped modes happened to
hold more or less energy than usual): every surrogate inherits it, and the realised rate then depends on
that one hour (benchmarks/results/detection_carry.md measures it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy import stats as _st

from svfdi_stream.errors import DataError

__all__ = ["calibrate_threshold", "calibrate_accumulated"]

SURROGATE_SEED = 20231
MAX_SURROGATE_WINDOWS = 30_000  # the learn-time budget: 24 h at hops of 3 s or more, 8.3 h at a 1 s hop
MIN_OFFSETS = 4  # surrogate hours needed before their means estimate the error of the nominal mean
# per-window projections are clipped at this many nominal standard deviations: not the parameter directions
# (a 5 % drift moves one window by ~4-6 sd, and the first windows after an abrupt change further: a clip at
# 6 sd slowed chain4 detections from 13-101 s to 27-91 s) but the modal subspace, whose projections have
# much heavier tails (a held-out maximum of χ²(8) ≈ 48 on one chain4 hour; a clip at 6 sd left a threshold
# of 58 there, at 3 sd 16)
CLIP_SD = {"directions": np.inf, "modal": 3.0}


def _extremal_index(values: np.ndarray, level: float, run: int) -> float:
    """Runs estimator: clusters (exceedances separated by more than ``run`` windows) per exceedance."""
    idx = np.nonzero(values >= level)[0]
    if len(idx) == 0:
        return 1.0
    clusters = 1 + int(np.sum(np.diff(idx) > run))
    return float(clusters / len(idx))


def calibrate_threshold(values: Sequence[np.ndarray], *, alarms_per_hour: float, windows_per_hour: float,
                        run: int) -> dict:
    """Threshold for ``alarms_per_hour`` exceedance clusters from held-out null ``values`` (one array per
    contiguous sequence of windows). Returns the threshold and how it was obtained."""
    seqs = [np.asarray(v, float) for v in values if len(v)]
    allv = np.concatenate(seqs) if seqs else np.empty(0)
    if len(allv) < 8:
        raise DataError(f"only {len(allv)} held-out nominal windows: too few to calibrate a threshold "
                        "(give more nominal data, or a shorter window)")
    u = float(np.quantile(allv, 0.8))
    theta = float(np.mean([_extremal_index(s, u, run) for s in seqs]))
    theta = float(np.clip(theta, 1.0 / max(run, 1), 1.0))
    alpha = alarms_per_hour / (windows_per_hour * theta)
    alpha = float(min(alpha, 0.2))
    exc = allv[allv > u] - u
    info: dict[str, Any] = {"alpha_per_window": alpha, "extremal_index": theta, "held_out_windows": int(len(allv)),
                            "held_out_max": float(allv.max()), "tail_level": u}
    if len(exc) >= 20:
        xi, _, sigma = _st.genpareto.fit(exc, floc=0.0)
        # a bounded tail (ξ < 0) fitted to a few dozen exceedances is not trusted for extrapolation far beyond
        # them: at least exponential (ξ = 0); σ refitted for that shape
        if xi < 0:
            xi, sigma = 0.0, float(np.mean(exc))
        xi = float(min(xi, 0.5))
        sigma = float(np.mean(exc) * (1 - xi)) if not np.isfinite(sigma) or sigma <= 0 else float(sigma)
        q = alpha / 0.2  # P(X > h | X > u) with P(X > u) = 0.2
        h = u + float(_st.genpareto.ppf(1 - q, xi, loc=0.0, scale=sigma))
        info.update(tail="generalised Pareto above the 80 % quantile", shape=xi, scale=sigma, exceedances=len(exc))
    else:
        m, v = float(allv.mean()), float(allv.var())
        a = v / (2 * m) if m > 0 and v > 0 else 1.0
        nu = 2 * m * m / v if m > 0 and v > 0 else 1.0
        h = float(a * _st.chi2.isf(alpha, nu))
        info.update(tail="moment-matched scaled chi-square", scale=a, dof=nu)
    info["threshold"] = float(max(h, allv.max() * 0 + u))
    return info


def calibrate_accumulated(*, make_feature: Callable[[], Any], segments: Sequence[np.ndarray],
                          nominal_w: Sequence[np.ndarray],
                          held_out_w: Sequence[np.ndarray], mean: np.ndarray, W: np.ndarray, groups: list[list[int]],
                          hop_s: float, rate_hz: float, alarms_per_hour: float, run: int, surrogate_hours: float,
                          basis: str = "directions", seed: int = SURROGATE_SEED) -> dict:
    """Calibrate the accumulated GLR; returns the threshold info with the test's parameters (``"test"``).

    ``nominal_w``: whitened projections of every nominal window under the final mean and precision (the
    long-run variances are estimated on them and on the surrogate windows); ``held_out_w``: the
    cross-fitted held-out windows' projections; ``segments``: the raw nominal segments the surrogates are
    drawn from, with random amplitudes as well as phases (``fresh``: each surrogate hour's mean departs from
    the nominal mean; the module docstring says how that enters the test).
    """
    from svfdi_stream.detect.accumulate import AccumulatedGLR, candidate_lengths, long_run_variance
    from svfdi_stream.detect.surrogate import phase_surrogates

    lengths = candidate_lengths(hop_s)
    n_nominal = int(sum(len(w) for w in nominal_w))
    sur_w: list[np.ndarray] = []
    if surrogate_hours > 0:
        hours = min(surrogate_hours, MAX_SURROGATE_WINDOWS * hop_s / 3600.0)
        for y in phase_surrogates(segments, samples=int(hours * 3600.0 * rate_hz), seed=seed, fresh=True):
            x = make_feature().update(y)
            if len(x):
                sur_w.append((x - mean) @ W)
    allw = np.vstack(list(nominal_w))
    clip = CLIP_SD[basis] * np.sqrt(np.mean(allw * allw, axis=0))
    sur_c = [np.clip(w, -clip, clip) for w in sur_w if len(w) > 1]
    # γ(ℓ): the nominal windows about the nominal mean, each surrogate hour about its own mean
    lrv = long_run_variance([np.clip(w, -clip, clip) for w in nominal_w if len(w) > 1]
                            + [w - w.mean(axis=0) for w in sur_c], lengths)
    bias = lrv[-1] / max(n_nominal, 1)  # var(δ) if the windows had no memory beyond the longest length
    offsets = np.array([w.mean(axis=0) for w in sur_c]) if sur_c else np.zeros((0, lrv.shape[1]))
    if len(offsets) >= MIN_OFFSETS:  # var(δ) as the surrogate hours' means show it (see the module docstring)
        bias = np.maximum(bias, np.mean(offsets ** 2, axis=0))
    acc = AccumulatedGLR(groups=groups, lengths=lengths, lrv=lrv, bias_var=bias, clip=clip)
    seqs = []
    for w in list(held_out_w) + sur_w:
        acc.reset()
        seqs.append(acc.update(w))
    info = calibrate_threshold(seqs, alarms_per_hour=alarms_per_hour, windows_per_hour=3600.0 / hop_s, run=run)
    info.update(surrogate_hours=float(sum(len(w) for w in sur_w) * hop_s / 3600.0),
                held_out_hours=float(sum(len(w) for w in held_out_w) * hop_s / 3600.0),
                surrogate="multichannel phase-randomised surrogates of the nominal segments",
                mean_error_var={"from_surrogate_means": len(offsets) >= MIN_OFFSETS,
                                "short_lag": (lrv[-1] / max(n_nominal, 1)).tolist(), "used": bias.tolist()},
                test=acc.to_json())
    return info
