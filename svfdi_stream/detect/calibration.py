"""Thresholds for a target false-alarm rate: tail models of held-out and surrogate nominal statistics.

- :func:`calibrate_threshold`: from held-out nominal windows alone (one hour: the version-1 tests), a tail
  model per statistic (a generalised Pareto fit, shape ≥ 0, to the values above their 80 % quantile, or a
  moment-matched scaled χ² when too few), the extremal index θ (exceedance clusters per exceedance) and
  the windows per hour give the threshold with P(exceed) = F / (windows per hour · θ) for a rate of F
  alarms per hour. With surrogate hours (``declustered``): peaks over threshold on *cluster maxima*
  (clusters of exceedances of the 95 % quantile u, split by gaps longer than a window span): the rate λ_u
  of clusters per hour and a generalised Pareto law of their peaks give h with λ_u · P(peak > h) = F.
  The extremal index of the per-window form is measured at u, where the overlapping windows make long
  clusters (θ small), and is applied at h, where clusters are short: that set the 1-per-24-h threshold
  too low (chain4: 12.6 against 17.5 declustered). ``upper``: the threshold is an upper confidence bound,
  the 90 % quantile of the thresholds fitted to resamples of whole hours, since a 24-h tail fitted to
  ~10 hours is itself uncertain and its point estimate is exceeded about half the time. Without surrogate
  hours (a signature with condition channels: surrogates of the monitored channels would lose their relation
  to the conditions) the omnibus T² takes the same declustered fit and bound on its held-out windows once they
  span 6 hours or more (:func:`long_null`, resampled by the hour: :func:`hour_pieces`). Measured on chain4
  under the ±8 °C day of benchmarks/environment.py, learned on a day: the per-window fit put the omnibus
  threshold at 813 and a fresh day reached 851 twice, near its warmest hour (2 false alarms, where the omnibus
  is given 0.2 per 24 h); declustered with the bound it is 1026: no false alarm that day, and the 16 drops
  found as fast as before (median 39 s, slowest 150 s). The accumulated GLR keeps its per-window fit there:
  its held-out windows are cross-fitted between the day's two halves, whose temperatures differ, and the
  declustered bound on them (32.0 against 21.95) slowed the 16 drops (median 39 → 48 s, slowest 150 → 267 s)
  while the per-window threshold raised no false alarm on two fresh days and 16 × 30 min before drops.
  Every bound resamples hours: held-out folds of two hours or more count as their hours, not as one unit
  each (a 1-h learn is unchanged; on a 24-h learn with surrogate hours chain4's model-direction threshold
  went 26.5 → 31.0, drops a few seconds later, no false alarm either way: benchmarks/results/environment.md).
- :func:`calibrate_accumulated`: the accumulated GLR (:mod:`svfdi_stream.detect.accumulate`) on the
  held-out nominal windows and on tens of hours of surrogate nominal data (:func:`surrogate_features`,
  :func:`svfdi_stream.detect.surrogate.spectral_surrogates`: fresh Gaussian hours of the nominal
  recording's smoothed cross-spectrum) run through the same feature. The signature calibrates its
  omnibus T² on the same surrogate hours.

The error of the nominal mean. Every fresh window is compared with the mean μ̂ learned from the nominal
data, so each fresh hour shares that mean's error δ = μ̂ - μ: along the whitened directions a fresh window
is w = ε - δ, with ε the window's own zero-mean fluctuation. The rate that must hold is the rate given
this δ, which one learn cannot know (δ is the error of its own estimate). Two ways out: re-estimate the
reference from the monitored stream (a running mean, or the windows before each candidate onset), or make
δ part of the noise model of long accumulations. The first absorbs slow drifts into the reference and
doubles the variance of every comparison; the second is taken here: the mean of the last ℓ windows has
the variance γ(ℓ)/ℓ + var(δ), so δ adds about δ²/var(δ) (a χ² variable of the hypothesis's dimension, a
few units) to g at any length, never minutes of growing evidence, while a fault's mean shift still grows
against γ(ℓ)/ℓ. What that needs is var(δ) itself; γ(ℓ_max)/N, from autocovariances up to the longest
candidate length (10 min), gives it only if the windows have no memory beyond that length, and a mode
damped at ζ has memory 1/(2πfζ) (424 s at 0.25 Hz, 0.15 %: one hour holds about 4 independent pieces
of its envelope). The surrogate hours stand in for it: each is a fresh realisation of the smoothed
nominal spectrum with that spectrum's own error drawn anew, so its mean departs from μ̂ as a fresh hour's
does (an hour's sampling) plus the error of the spectrum estimate; var(δ) is taken as the mean square of
the surrogate hours' means (γ(ℓ_max)/N as a floor), and γ(ℓ) is estimated with each surrogate hour about
its own mean (its offset is the mean's error, not memory). The threshold is then calibrated on the
surrogate hours, offsets included: the realised rate is the target averaged over learn errors as the
surrogates draw them. What no surrogate of one hour can show is how far that hour itself is from the
plant's long-run behaviour beyond what its own spectrum's error says: several nominal hours (``learn``
accepts several recordings) pin it; :func:`mode_memory` says how few independent pieces the slowest
mode gives (:func:`mode_memory`), and the signature warns when they are few.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy import stats as _st

from svfdi_stream.errors import DataError

__all__ = ["calibrate_threshold", "calibrate_accumulated", "hour_pieces", "long_null", "mode_memory",
           "surrogate_features"]

SURROGATE_SEED = 20231
# the learn-time budget: 24 h at hops of 3 s or more, 8.3 h at a 1 s hop. Not only time: at 24 h the bound over
# resamples narrows to the surrogates' own law, which on a plant whose slowest mode leaves ~6 independent
# pieces in the nominal hour is narrower than fresh hours' (benchmarks/results/detection_carry.md: rand-spread
# 12 false alarms in 48 fresh hours against 3 at this budget)
MAX_SURROGATE_WINDOWS = 30_000
MIN_OFFSETS = 4  # surrogate hours needed before their means estimate the error of the nominal mean
# per-window projections are clipped at this many nominal standard deviations: not the parameter directions
# (a 5 % drift moves one window by ~4-6 sd, and the first windows after an abrupt change further: a clip at
# 6 sd slowed chain4 detections from 13-101 s to 27-91 s) but the modal subspace, whose projections have
# much heavier tails (a held-out maximum of χ²(8) ≈ 48 on one chain4 hour; a clip at 6 sd left a threshold
# of 58 there, at 3 sd 16)
CLIP_SD = {"directions": np.inf, "modal": 3.0}
UPPER = 0.9  # the thresholds calibrated on surrogate hours: this quantile over resamples of the hours
BOOTSTRAP = 40
MIN_BOOTSTRAP_SEQUENCES = 6
# the level of the declustered fit: near the 80 % quantile a cluster holds several independent peaks and
# its maximum is not yet in the Pareto regime (a fit there overstated the threshold of a toy with a known
# tail by 0.7, a factor 2 in rate); at the 95 % quantile ten surrogate hours still give hundreds of clusters
CLUSTER_LEVEL = 0.95
MIN_PIECES = 10.0  # learn warns below this many independent pieces of the slowest mode's envelope


def _extremal_index(values: np.ndarray, level: float, run: int) -> float:
    """Runs estimator: clusters (exceedances separated by more than ``run`` windows) per exceedance."""
    idx = np.nonzero(values >= level)[0]
    if len(idx) == 0:
        return 1.0
    clusters = 1 + int(np.sum(np.diff(idx) > run))
    return float(clusters / len(idx))


def cluster_peaks(values: np.ndarray, level: float, run: int) -> np.ndarray:
    """The maximum of each exceedance cluster of ``level`` (exceedances separated by more than ``run``
    windows start a new cluster)."""
    idx = np.nonzero(values >= level)[0]
    if len(idx) == 0:
        return np.empty(0)
    starts = np.concatenate([[0], np.nonzero(np.diff(idx) > run)[0] + 1])
    return np.maximum.reduceat(values[idx], starts)


def _declustered_threshold(seqs: list[np.ndarray], *, alarms_per_hour: float, windows_per_hour: float,
                           run: int) -> dict | None:
    """Peaks over threshold on cluster maxima: the rate λ_u of clusters above u (the
    :data:`CLUSTER_LEVEL` quantile) per hour and a generalised Pareto law of their peaks give h with
    λ_u · P(peak > h) = the target rate. None when fewer than 20 clusters."""
    allv = np.concatenate(seqs)
    u = float(np.quantile(allv, CLUSTER_LEVEL))
    peaks = np.concatenate([cluster_peaks(s, u, run) for s in seqs])
    hours = len(allv) / windows_per_hour
    if len(peaks) < 20:
        return None
    lam = len(peaks) / hours
    exc = peaks - u
    xi, _, sigma = _st.genpareto.fit(exc, floc=0.0)
    if xi < 0:  # a bounded tail is not trusted beyond the data: at least exponential
        xi, sigma = 0.0, float(np.mean(exc))
    xi = float(min(xi, 0.5))
    sigma = float(np.mean(exc) * (1 - xi)) if not np.isfinite(sigma) or sigma <= 0 else float(sigma)
    q = min(alarms_per_hour / lam, 1.0)
    h = u + float(_st.genpareto.ppf(1 - q, xi, loc=0.0, scale=sigma))
    return {"threshold": h, "tail": f"generalised Pareto of cluster peaks above the {CLUSTER_LEVEL:.0%} quantile",
            "tail_level": u, "clusters_per_hour": lam, "clusters": int(len(peaks)), "shape": xi, "scale": sigma,
            "held_out_windows": int(len(allv)), "held_out_max": float(allv.max())}


def long_null(values: Sequence[np.ndarray], windows_per_hour: float) -> bool:
    """Whether held-out null ``values`` span enough hours (:data:`MIN_BOOTSTRAP_SEQUENCES`) for the
    declustered tail and its bound without surrogate hours (a learn on a day of nominal data: e.g. with
    condition channels, which surrogates of the monitored channels cannot follow)."""
    return sum(len(v) for v in values) >= MIN_BOOTSTRAP_SEQUENCES * windows_per_hour


def hour_pieces(seqs: Sequence[np.ndarray], windows_per_hour: float) -> list[np.ndarray]:
    """Sequences of two hours or more cut into whole hours (the last piece keeps the remainder): the units
    the bound resamples, so that one long held-out day counts as its hours and not as one unit."""
    n = max(int(round(windows_per_hour)), 1)
    out = []
    for s in seqs:
        k = len(s) // n
        if k < 2:
            out.append(s)
        else:
            out += [s[i * n:(i + 1) * n] for i in range(k - 1)] + [s[(k - 1) * n:]]
    return out


def calibrate_threshold(values: Sequence[np.ndarray], *, alarms_per_hour: float, windows_per_hour: float,
                        run: int, upper: float | None = None, seed: int = SURROGATE_SEED,
                        declustered: bool = False) -> dict:
    """Threshold for ``alarms_per_hour`` exceedance clusters from held-out null ``values`` (one array per
    contiguous sequence of windows). Returns the threshold and how it was obtained.

    ``upper``: with at least :data:`MIN_BOOTSTRAP_SEQUENCES` hour-long sequences (surrogate hours, or the
    hours of long held-out sequences: :func:`hour_pieces`), the threshold is the ``upper`` quantile of the
    thresholds fitted to :data:`BOOTSTRAP` resamples of them (drawn with replacement): an upper confidence
    bound that covers the estimation error of a 1-per-24-h tail fitted to a few hours, instead of the point
    estimate that is exceeded about half the time."""
    kw = {"alarms_per_hour": alarms_per_hour, "windows_per_hour": windows_per_hour, "run": run,
          "declustered": declustered}
    info = _fit_threshold(values, **kw)
    seqs = hour_pieces([np.asarray(v, float) for v in values if len(v)], windows_per_hour)
    if upper is None or len(seqs) < MIN_BOOTSTRAP_SEQUENCES:
        return info
    rng = np.random.default_rng(seed)
    boot = [_fit_threshold([seqs[i] for i in rng.integers(0, len(seqs), len(seqs))], **kw)["threshold"]
            for _ in range(BOOTSTRAP)]
    h = float(np.quantile(boot, upper))
    info.update(point_estimate=info["threshold"], threshold=float(max(h, info["threshold"])),
                bootstrap={"resamples": BOOTSTRAP, "sequences": len(seqs), "quantile": float(upper),
                           "range_10_90": [float(np.quantile(boot, 0.1)), float(np.quantile(boot, 0.9))]})
    return info


def _fit_threshold(values: Sequence[np.ndarray], *, alarms_per_hour: float, windows_per_hour: float,
                   run: int, declustered: bool = False) -> dict:
    """The point estimate of :func:`calibrate_threshold`."""
    seqs = [np.asarray(v, float) for v in values if len(v)]
    allv = np.concatenate(seqs) if seqs else np.empty(0)
    if len(allv) < 8:
        raise DataError(f"only {len(allv)} held-out nominal windows: too few to calibrate a threshold "
                        "(give more nominal data, or a shorter window)")
    if declustered:
        info = _declustered_threshold(seqs, alarms_per_hour=alarms_per_hour, windows_per_hour=windows_per_hour,
                                      run=run)
        if info is not None:
            info["threshold"] = float(max(info["threshold"], info["tail_level"]))
            return info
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


def mode_memory(frequency_hz: Sequence[float], damping_ratio: Sequence[float], duration_s: float) -> dict:
    """The slowest mode's memory τ = 1 / (2π f ζ) (the correlation time of its energy) and how many
    independent pieces of it ``duration_s`` of nominal data hold (duration / τ): the number of effective
    samples behind the nominal mean and spread of every feature that mode moves.

    >>> m = mode_memory([0.25, 0.63], [0.0015, 0.0031], 3600.0)
    >>> m["mode"], round(m["memory_s"]), round(m["independent_pieces"], 1)
    (1, 424, 8.5)
    """
    f = np.asarray(frequency_hz, float)
    z = np.asarray(damping_ratio, float)
    ok = (f > 0) & (z > 0)
    if not np.any(ok):
        return {}
    tau = np.where(ok, 1.0 / (2.0 * np.pi * np.where(ok, f * z, 1.0)), 0.0)
    i = int(np.argmax(tau))
    return {"mode": i + 1, "frequency_hz": float(f[i]), "damping_ratio": float(z[i]), "memory_s": float(tau[i]),
            "nominal_s": float(duration_s), "independent_pieces": float(duration_s / tau[i])}


def memory_warning(memory: dict) -> str | None:
    """A warning with the numbers when the nominal data hold fewer than :data:`MIN_PIECES` pieces."""
    if not memory or memory["independent_pieces"] >= MIN_PIECES:
        return None
    need_h = MIN_PIECES * memory["memory_s"] / 3600.0
    return (f"the nominal data ({memory['nominal_s'] / 3600.0:.2g} h) hold only about "
            f"{memory['independent_pieces']:.0f} independent pieces of mode {memory['mode']} "
            f"({memory['frequency_hz']:.3g} Hz, damping {memory['damping_ratio']:.2%}: its energy has a memory of "
            f"{memory['memory_s']:.0f} s): the nominal mean and spread the thresholds rest on are pinned by that few, "
            f"and a fresh hour may differ from them more than the surrogate hours show, so the false-alarm rate may "
            f"exceed its target; about {need_h:.1f} h of nominal data (several recordings can be given) would "
            f"give {MIN_PIECES:.0f}")


def surrogate_features(*, make_feature: Callable[[], Any], segments: Sequence[np.ndarray], hours: float,
                       hop_s: float, rate_hz: float, seed: int = SURROGATE_SEED) -> list[np.ndarray]:
    """The features of ``hours`` surrogate nominal hours (at most the learn-time budget of windows), one
    array per surrogate segment (:func:`svfdi_stream.detect.surrogate.spectral_surrogates`)."""
    from svfdi_stream.detect.surrogate import spectral_surrogates

    out: list[np.ndarray] = []
    if hours <= 0:
        return out
    hours = min(hours, MAX_SURROGATE_WINDOWS * hop_s / 3600.0)
    for y in spectral_surrogates(segments, samples=int(hours * 3600.0 * rate_hz), seed=seed):
        x = make_feature().update(y)
        if len(x):
            out.append(x)
    return out


def calibrate_accumulated(*, make_feature: Callable[[], Any], segments: Sequence[np.ndarray],
                          nominal_w: Sequence[np.ndarray],
                          held_out_w: Sequence[np.ndarray], mean: np.ndarray, W: np.ndarray, groups: list[list[int]],
                          hop_s: float, rate_hz: float, alarms_per_hour: float, run: int, surrogate_hours: float,
                          basis: str = "directions", seed: int = SURROGATE_SEED,
                          surrogate_x: Sequence[np.ndarray] | None = None) -> dict:
    """Calibrate the accumulated GLR; returns the threshold info with the test's parameters (``"test"``).

    ``nominal_w``: whitened projections of every nominal window under the final mean and precision (the
    long-run variances are estimated on them and on the surrogate windows); ``held_out_w``: the
    cross-fitted held-out windows' projections; ``segments``: the raw nominal segments the surrogates are
    drawn from (each surrogate hour's mean departs from the nominal mean; the module docstring says how
    that enters the test); ``surrogate_x``: their features when already computed
    (:func:`surrogate_features`), else drawn here.
    """
    from svfdi_stream.detect.accumulate import AccumulatedGLR, candidate_lengths, long_run_variance

    lengths = candidate_lengths(hop_s)
    n_nominal = int(sum(len(w) for w in nominal_w))
    if surrogate_x is None:
        surrogate_x = surrogate_features(make_feature=make_feature, segments=segments, hours=surrogate_hours,
                                         hop_s=hop_s, rate_hz=rate_hz, seed=seed)
    sur_w = [(x - mean) @ W for x in surrogate_x]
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
    # without surrogate hours (condition channels) the per-window fit stays, even on a day of held-out windows:
    # see the module docstring
    info = calibrate_threshold(seqs, alarms_per_hour=alarms_per_hour, windows_per_hour=3600.0 / hop_s, run=run,
                               upper=UPPER if sur_w else None, declustered=bool(sur_w))
    info.update(surrogate_hours=float(sum(len(w) for w in sur_w) * hop_s / 3600.0),
                held_out_hours=float(sum(len(w) for w in held_out_w) * hop_s / 3600.0),
                surrogate="fresh Gaussian realisations of the smoothed nominal cross-spectrum, its error drawn anew",
                mean_error_var={"from_surrogate_means": len(offsets) >= MIN_OFFSETS,
                                "short_lag": (lrv[-1] / max(n_nominal, 1)).tolist(), "used": bias.tolist()},
                test=acc.to_json())
    return info
