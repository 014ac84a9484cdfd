"""The calibration's mechanisms: declustered peaks over threshold, the bootstrap upper bound, and surrogate
hours that vary as real hours do (detect/calibration.py, detect/surrogate.py)."""

import numpy as np
from scipy.signal import bilinear, lfilter

from svfdi_stream.detect.calibration import (
    MIN_BOOTSTRAP_SEQUENCES,
    calibrate_threshold,
    cluster_peaks,
    hour_pieces,
    long_null,
)
from svfdi_stream.detect.surrogate import phase_surrogates, spectral_surrogates

WPH = 3600.0  # windows per hour in the toy sequences


def _blocky_hours(hours, seed, block=5):
    """Sequences of one hour each: iid Exp(1) values, each held for ``block`` windows (overlapping
    windows: clusters of exceedances). Above a high level h the clusters per hour are 3600 / block · e^-h."""
    rng = np.random.default_rng(seed)
    return [np.repeat(rng.exponential(size=int(WPH) // block), block) for _ in range(hours)]


def _cluster_rate(seqs, h, run):
    return sum(len(cluster_peaks(s, h, run)) for s in seqs) / len(seqs)


def test_cluster_peaks_splits_on_gaps_longer_than_run():
    v = np.array([0, 5, 6, 0, 0, 7, 0, 0, 0, 0, 9, 0], float)
    np.testing.assert_array_equal(cluster_peaks(v, 1.0, run=3), [7.0, 9.0])
    np.testing.assert_array_equal(cluster_peaks(v, 1.0, run=2), [6.0, 7.0, 9.0])
    assert len(cluster_peaks(v, 10.0, run=1)) == 0


def test_declustered_threshold_meets_the_target_on_long_fresh_runs():
    """Fitted on 10 hours, the threshold for 1 cluster per 24 h holds on 2400 fresh hours within a factor 2
    (the analytic threshold is ln(720 · 24) = 9.76)."""
    target = 1.0 / 24
    info = calibrate_threshold(_blocky_hours(10, seed=1), alarms_per_hour=target, windows_per_hour=WPH, run=5,
                               declustered=True)
    assert info["tail"].startswith("generalised Pareto of cluster peaks")
    assert abs(info["threshold"] - np.log(720 * 24)) < 0.8, info
    fresh = _blocky_hours(2400, seed=2)
    rate = _cluster_rate(fresh, info["threshold"], run=5)
    assert target / 2 < rate < 2 * target, (rate, info["threshold"])


def test_bootstrap_upper_bound_is_above_the_point_estimate():
    seqs = _blocky_hours(10, seed=3)
    kw = {"alarms_per_hour": 1 / 24, "windows_per_hour": WPH, "run": 5, "declustered": True}
    point = calibrate_threshold(seqs, **kw)
    up = calibrate_threshold(seqs, upper=0.9, **kw)
    lo, hi = up["bootstrap"]["range_10_90"]
    assert up["point_estimate"] == point["threshold"] and up["threshold"] >= point["threshold"]
    assert lo < point["threshold"] < hi and up["threshold"] <= hi + 1e-12
    # too few sequences: no bootstrap
    assert "bootstrap" not in calibrate_threshold(seqs[:3], upper=0.9, **kw)


def test_one_long_held_out_sequence_is_resampled_by_its_hours():
    """A day of held-out windows in one or two contiguous runs (a learn on a long recording, no surrogate
    hours) gets the bound too: the bootstrap draws its hours, not the one run."""
    hours = _blocky_hours(10, seed=4)
    day = np.concatenate(hours)
    pieces = hour_pieces([day, hours[0][:100]], WPH)
    assert len(pieces) == 11 and all(np.array_equal(a, b) for a, b in zip(pieces, hours, strict=False))
    assert len(hour_pieces([np.concatenate([day, day[:100]])], WPH)[-1]) == WPH + 100  # the remainder joins
    assert long_null([day], WPH) and not long_null(hours[:MIN_BOOTSTRAP_SEQUENCES - 1], WPH)
    kw = {"alarms_per_hour": 1 / 24, "windows_per_hour": WPH, "run": 5, "declustered": True, "upper": 0.9}
    one, many = calibrate_threshold([day], **kw), calibrate_threshold(hours, **kw)
    assert one["bootstrap"]["sequences"] == 10
    assert one["threshold"] == many["threshold"]  # the blocks do not straddle the hours: the same resamples


def _mode_hours(hours, seed, n=36000, rate=10.0, f0=0.25, zeta=0.0015):
    """Hours of one mode damped at 0.15 % (its energy's memory 1 / (2πfζ) = 424 s: one hour holds about
    8 independent pieces of it) under white forcing, stationary start."""
    w0 = 2 * np.pi * f0
    b, a = bilinear([1.0], [1.0, 2 * zeta * w0, w0 * w0], fs=rate)
    rng = np.random.default_rng(seed)
    burn = int(20 / (zeta * w0) * rate)
    return [lfilter(b, a, rng.standard_normal(n + burn))[-n:, None] for _ in range(hours)]


def _rms_spread(ys):
    ms = np.array([float(np.mean(y ** 2)) for y in ys])
    return float(ms.std() / ms.mean())


def test_spectral_surrogate_hours_vary_in_rms_as_real_hours_do():
    """One nominal hour of a lightly damped mode: real hours' mean squares spread by ~30 %; the spectral
    surrogates of that one hour spread alike (fresh complex Gaussian bins and the spectrum's own error),
    the phase-randomised ones not at all (they keep the hour's periodogram), which is what made them
    lighter-tailed than fresh hours."""
    real = _rms_spread(_mode_hours(40, seed=1))
    (nom,) = _mode_hours(1, seed=100)
    spec = _rms_spread(list(spectral_surrogates([nom], samples=40 * 36000, seed=0)))
    phase = _rms_spread(list(phase_surrogates([nom], samples=40 * 36000, seed=0)))
    assert 0.8 * real < spec < 2.0 * real, (spec, real)
    assert phase < 1e-6


def test_spectral_surrogates_keep_the_cross_spectrum():
    """Two channels mixing two bands: the surrogates' cross-spectral matrix (averaged over hours) is the
    nominal one smoothed over three bins, cross terms included."""
    rng = np.random.default_rng(4)
    n = 8192
    e = rng.standard_normal((n, 2))
    b, a = bilinear([1.0], [1.0, 0.1, 4.0], fs=10.0)
    y = np.column_stack([lfilter(b, a, e[:, 0]), lfilter(b, a, e[:, 0]) * 0.5 + e[:, 1]])
    F = np.fft.rfft(y - y.mean(0), axis=0)
    S = np.einsum("fi,fj->fij", F, F.conj())
    Ss = (np.roll(S, 1, 0) + S + np.roll(S, -1, 0)) / 3
    acc = np.zeros_like(S)
    hours = 300
    for s in spectral_surrogates([y], samples=hours * n, seed=5, spectrum_error=False):
        G = np.fft.rfft(s - s.mean(0), axis=0)
        acc += np.einsum("fi,fj->fij", G, G.conj())
    acc /= hours
    band = slice(200, 500)  # around the resonance (0.32 Hz: bin 260)
    rel = np.abs(acc[band] - Ss[band]).sum() / np.abs(Ss[band]).sum()
    assert rel < 0.1, rel


def test_learn_warns_when_the_slowest_mode_has_few_independent_pieces():
    from svfdi_stream.detect.calibration import memory_warning, mode_memory

    one_hour = mode_memory([1.06, 0.25, 0.63], [0.005, 0.0015, 0.0031], 3600.0)
    assert one_hour["mode"] == 2 and abs(one_hour["memory_s"] - 424.4) < 0.5
    text = memory_warning(one_hour)
    assert text is not None and "8 independent pieces of mode 2" in text and "1.2 h" in text
    assert memory_warning(mode_memory([0.25], [0.0015], 3 * 3600.0)) is None  # 25 pieces
    assert mode_memory([0.25], [0.0], 3600.0) == {}  # no damping identified: nothing to say
