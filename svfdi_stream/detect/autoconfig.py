"""Choose the window configuration from nominal data, and say why.

The choices (symbols as in :mod:`svfdi_stream.detect.features`):

- feature: impulse-like data (spiky second differences, a decaying envelope, or an output that repeats
  at long lags: a train of impulse responses) → the paper's singular values (``sv``); stationary data whose
  channels sit on operating levels (median |mean| / std over :data:`OFFSET_RATIO`: pressures, flows,
  temperatures of a process plant) → level, spread and coupling of the standardised channels
  (``process``, :mod:`svfdi_stream.detect.process`); stationary ambient data about zero (a structure's
  vibration) → the subspace tilt (``subspace``). For an impulse train the window spans whole periods and the
  hop is one period, so every window sees the responses at the same phase.
- decimation Q: the highest significant frequency f_max (where 99 % of the standardised spectrum's power
  lies below) should stay under 1/8 of the decimated rate, so Q = floor(rate / (8 f_max)), at least 1.
- block rows L: the block span L·Q/rate at least 0.6 of the slowest period T_slow (the lowest spectral
  peak, or the correlation time for data without peaks), so that future and past (2L samples) cover
  more than a period; bounded so that pL stays ≤ 96 and ≤ n / 12 (n decimated nominal samples).
- window: about 20 slowest periods (60-120 s for a 0.3 Hz mode), but short enough that the nominal data
  holds at least 16 windows' worth (the statistics are fitted on half of it and calibrated on the other);
  K = window - 2L + 1 (subspace) or window - L + 1 (sv), at least pL (and pL is kept ≤ 1/12 of the
  decimated nominal samples, so a few hundred samples still give enough windows).
- hop: one second of data (``DEFAULT_HOP_S``; at least one decimated sample): a window ends every
  second, so alarms come as soon as the evidence does and the trends move smoothly; the overlap of
  windows is accounted for in the calibration. The windows cost O(pL r) per sample and nothing per
  window (the projected correlation Hankel slid per sample, :mod:`svfdi_stream.engine.stream_kernels`),
  not O(K), which is what makes the short hop affordable.
- rank r: for the subspace, the largest gap among the leading canonical correlations of the nominal
  CVA-weighted Hankel; for the singular values, 2 per spectral peak (at most pL).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy import signal

from svfdi_stream.errors import ConfigError, DataError

__all__ = ["Config", "auto_configure"]

FEATURES = ("sv", "subspace", "process")
DEFAULT_HOP_S = 1.0  # seconds between window ends unless given (impulse trains: one period)
OFFSET_RATIO = 3.0  # channels this many standard deviations from zero (median) are a process plant's


@dataclass(frozen=True)
class Config:
    """The window configuration of a signature.

    Attributes
    ----------
    feature : "sv", "subspace" or "process"
    rate_hz : float, input sample rate
    decimate : int, Q
    rows : int, L block rows
    cols : int, K columns
    rank : int, r
    hop : int, decimated samples between windows
    normalise : str, singular-value normalisation ("energy", "sigma1", "raw")
    reason : str, why these values were chosen
    """

    feature: str
    rate_hz: float
    decimate: int
    rows: int
    cols: int
    rank: int
    hop: int
    normalise: str = "energy"
    reason: str = ""

    def __post_init__(self) -> None:
        if self.feature not in FEATURES:
            raise ConfigError(f"feature must be one of {', '.join(FEATURES)}, got {self.feature!r}",
                              field="--feature")
        for name in ("decimate", "rows", "cols", "rank", "hop"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ConfigError(f"{name} must be a positive integer, got {v!r}", field=f"--{name}")
        if not self.rate_hz > 0:
            raise ConfigError(f"rate must be positive, got {self.rate_hz}", field="rate_hz")

    @property
    def span(self) -> int:
        """Decimated samples per window."""
        return (2 * self.rows if self.feature == "subspace" else self.rows) + self.cols - 1

    @property
    def window_s(self) -> float:
        return self.span * self.decimate / self.rate_hz

    @property
    def hop_s(self) -> float:
        return self.hop * self.decimate / self.rate_hz

    def to_json(self) -> dict:
        d = asdict(self)
        d["window_s"], d["hop_s"] = self.window_s, self.hop_s
        return d

    @staticmethod
    def from_json(d: dict) -> Config:
        keys = ("feature", "rate_hz", "decimate", "rows", "cols", "rank", "hop", "normalise", "reason")
        return Config(**{k: d[k] for k in keys if k in d})

    def describe(self) -> str:
        return (f"feature={self.feature} decimate={self.decimate} rows(L)={self.rows} cols(K)={self.cols} "
                f"rank(r)={self.rank} hop={self.hop} (window {self.window_s:g} s, every {self.hop_s:g} s)")


def _spectrum(segments: list[np.ndarray], rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD averaged over segments (weighted by their length) and over standardised channels.

    Every segment's PSD is taken on one frequency grid, that of the longest usable segment (up to 4096
    points): a shorter segment uses its own length as the Welch segment, zero-padded to the common FFT
    length (gappy recordings split into pieces of many different lengths).
    """
    usable = [y for y in segments if y.shape[0] >= 16]
    if not usable:
        raise DataError("nominal data too short to configure windows: at least 16 samples without a gap are needed")
    nfft = min(max(y.shape[0] for y in usable), 4096)
    acc, f = 0.0, None
    for y in usable:
        sd = y.std(0)
        z = (y - y.mean(0)) / np.where(sd > 0, sd, 1.0)
        n = min(z.shape[0], nfft)
        f, P = signal.welch(z, fs=rate_hz, nperseg=n, nfft=nfft, axis=0)
        acc = acc + P.mean(axis=1) * z.shape[0]
    return f, np.asarray(acc)


def _impulse_like(segments: list[np.ndarray]) -> tuple[bool, str]:
    kurt, decay = 0.0, 1.0
    for y in segments:
        if y.shape[0] < 32:
            continue
        d2 = np.diff(y, 2, axis=0)
        d2 = d2 - d2.mean(0)
        # kurtosis is scale-free: divide by each channel's largest |value| first, so that values near the float
        # range (a hostile or broken recording) neither overflow the fourth powers nor give inf / inf
        top = np.abs(d2).max(axis=0)
        ok = (top > 0) & np.isfinite(top)
        u = d2[:, ok] / top[ok]
        v = (u ** 2).mean(0)
        k = np.zeros(1) if not ok.any() else (u ** 4).mean(0) / v ** 2 - 3.0
        kurt = max(kurt, float(k.max()))
        q = y.shape[0] // 8
        c = y - y.mean(0)
        big = float(np.abs(c).max())
        c = c / big if 0 < big < np.inf else c  # (the rms ratio is scale-free too)
        first = np.sqrt((c[:q] ** 2).mean())
        last = np.sqrt((c[-q:] ** 2).mean())
        decay = max(decay, float(first / max(last, 1e-300)))
    if kurt > 10.0:
        return True, f"second differences are spiky (excess kurtosis {kurt:.0f} > 10): impulse-like data"
    if decay > 3.0:
        return True, f"the envelope decays (first/last eighth rms ratio {decay:.1f} > 3): free-decay data"
    return False, f"stationary data (second-difference excess kurtosis {kurt:.1f}, envelope ratio {decay:.1f})"


def _impulse_period(segments: list[np.ndarray], rate_hz: float) -> tuple[float | None, float]:
    """The period of a repeated impulse response, when the data is one, and the autocorrelation there.

    A train of impulses makes the output periodic: its channel-averaged autocorrelation (bias-corrected)
    stays at ≈ 1 at long lags, where that of ambient data has decayed (lags from max(60 s, n/20) to n/3,
    several times the correlation time of lightly damped modes). The period is the smallest divisor T of
    the best lag whose every multiple up to it keeps the autocorrelation.
    """
    y = max(segments, key=lambda s: s.shape[0])
    n = y.shape[0]
    lo, hi = int(max(60.0 * rate_hz, n / 20)), n // 3
    if hi <= lo + 1:
        return None, 0.0
    sd = y.std(axis=0)
    z = (y - y.mean(axis=0)) / np.where(sd > 0, sd, 1.0)
    Z = np.fft.rfft(z, 2 * n, axis=0)
    ac = np.fft.irfft(np.abs(Z) ** 2, axis=0)[:hi + 1].mean(axis=1)
    ac = ac / max(ac[0], 1e-300) * n / (n - np.arange(hi + 1))
    k = lo + int(np.argmax(ac[lo:hi]))
    rho = float(ac[k])
    if rho < 0.97:
        return None, rho
    for m in range(64, 1, -1):  # the smallest period all of whose multiples up to the best lag repeat
        T = k / m
        if T < max(2.0, rate_hz):
            continue
        peaks = [float(ac[max(0, int(round(j * T)) - 2):int(round(j * T)) + 3].max()) for j in range(1, m + 1)]
        if min(peaks) >= 0.97 * rho:
            return T / rate_hz, rho
    return k / rate_hz, rho


def auto_configure(segments: list[np.ndarray], *, rate_hz: float, feature: str = "auto",
                   decimate: int | None = None, rows: int | None = None, cols: int | None = None,
                   rank: int | None = None, hop: int | None = None, normalise: str = "energy") -> Config:
    """Choose every option not given from the nominal ``segments`` (each (n, p)); see the module doc.

    Returns a :class:`Config` whose ``reason`` says what was chosen and why.
    """
    segs = [np.asarray(s, float) for s in segments]
    if not segs or any(s.ndim != 2 for s in segs):
        raise DataError("nominal data must be one or more (n, p) arrays")
    p = segs[0].shape[1]
    n_total = sum(s.shape[0] for s in segs)
    longest = max(s.shape[0] for s in segs)
    why: list[str] = []

    period_s = None
    if feature in ("auto", "sv"):
        period_s, rho = _impulse_period(segs, rate_hz)
    if feature == "auto":
        from svfdi_stream.detect.process import offset_ratio

        off = offset_ratio(segs)
        if off > OFFSET_RATIO:  # checked first: quantised sensors make spiky second differences, not impulses
            feature, text = "process", (f"the channels sit on operating levels (median |mean|/std {off:.3g} > "
                                        f"{OFFSET_RATIO:g}; vibration and impulse responses swing about zero): "
                                        "a process plant, whose faults move levels, spreads and couplings")
        else:
            imp, text = _impulse_like(segs)
            if not imp and period_s is not None:
                imp, text = True, (f"the output repeats every {period_s:.4g} s (autocorrelation {rho:.3f} at long "
                                   "lags): a train of impulse responses")
            feature = "sv" if imp else "subspace"
            text = f"{text}; the channels swing about zero (median |mean|/std {off:.2g} <= {OFFSET_RATIO:g})"
        why.append(f"feature {feature}: {text}")
    elif feature not in FEATURES:
        raise ConfigError(f"feature must be auto, {', '.join(FEATURES)}, got {feature!r}", field="--feature")
    else:
        why.append(f"feature {feature}: given")

    f, P = _spectrum(segs, rate_hz)
    P = np.asarray(P)
    P[0] = 0.0  # the mean
    cum = np.cumsum(P) / max(P.sum(), 1e-300)
    f_max = float(f[min(np.searchsorted(cum, 0.99), len(f) - 1)])
    f_max = max(f_max, f[1])
    # spectral peaks: local maxima at least 1 % of the largest, above the smoothed floor
    peaks, _ = signal.find_peaks(P, height=P.max() * 0.01, prominence=P.max() * 0.005)
    if len(peaks):
        f_slow = float(f[peaks[0]])
        t_slow = 1.0 / f_slow
        slow_text = f"slowest spectral peak {f_slow:.3g} Hz (period {t_slow:.3g} s)"
    else:
        z = segs[int(np.argmax([s.shape[0] for s in segs]))]
        z = (z - z.mean(0)) / np.where(z.std(0) > 0, z.std(0), 1.0)
        lags = min(z.shape[0] // 4, 2000)
        ac = np.array([np.mean(np.sum(z[k:] * z[:z.shape[0] - k], axis=1)) for k in range(lags)]) / p
        below = np.nonzero(ac < np.exp(-1.0))[0]
        tau = (below[0] if len(below) else lags) / rate_hz
        t_slow = max(2.0 * np.pi * tau, 2.0 / rate_hz)
        slow_text = f"no spectral peak; correlation time {tau:.3g} s (time scale 2πτ = {t_slow:.3g} s)"

    if decimate is None:
        decimate = max(1, int(np.floor(rate_hz / (8.0 * f_max))))
        # keep enough decimated samples in the nominal data
        while decimate > 1 and n_total / decimate < 400:
            decimate -= 1
        why.append(f"decimate {decimate}: 99 % of the power lies below {f_max:.3g} Hz, kept under 1/8 of "
                   f"the decimated rate {rate_hz / decimate:.3g} Hz (Chebyshev anti-alias filter)")
    else:
        why.append(f"decimate {decimate}: given")
    rate_d = rate_hz / decimate
    n_dec = n_total / decimate
    longest_dec = longest // decimate
    if feature == "process":
        return _process_config(segs, rate_hz=rate_hz, decimate=int(decimate), rows=rows, cols=cols, rank=rank,
                               hop=hop, why=why)

    if rows is None:
        rows = int(np.ceil(0.6 * t_slow * rate_d))
        # pL ≤ 96, and pL ≤ n/12 so that short nominal data still gives a well-estimated CVA weighting
        cap_rows = max(2, min(96 // p if p <= 48 else 2, int(n_dec // (12 * p)), int(longest_dec // 12)))
        capped = rows > cap_rows
        rows = max(2, min(rows, cap_rows))
        why.append(f"rows {rows}: block span {rows / rate_d:.3g} s against the {slow_text}"
                   + (f" (capped: pL ≤ 96 and pL ≤ 1/12 of the {int(n_dec)} decimated nominal samples)"
                      if capped else ""))
    else:
        why.append(f"rows {rows}: given")

    base = 2 * rows if feature == "subspace" else rows
    if cols is None:
        target = int(round(20.0 * t_slow * rate_d))
        target = max(target, base + 4 * p * rows)
        cap = int(min(n_dec / 16.0, longest_dec))
        span = max(min(target, cap), base + p * rows, base + 8)  # K ≥ pL
        span = min(span, longest_dec)
        per = None if period_s is None or feature != "sv" else period_s * rate_d
        if per is not None and per >= 2 and longest_dec >= per:
            # whole periods of the impulse train: every window then holds the same responses
            span = int(round(per * max(1, round(span / per))))
            span = min(span, int(per * (longest_dec // per)))
        cols = span - base + 1
        if cols < 2:
            raise DataError(f"nominal data too short: {longest} samples give no window with {rows} block rows")
        if per is not None and per >= 2 and longest_dec >= per:
            rule = f"{span / per:.0f} whole impulse periods of {period_s:.4g} s"
        elif span >= target:
            rule = "about 20 slowest periods"
        elif span > cap:
            rule = f"K ≥ pL = {p * rows}, though that exceeds 1/16 of the nominal data"
        elif span == cap:
            rule = f"1/16 of the {n_total / rate_hz:.3g} s of nominal data, short of 20 slowest periods"
        else:
            rule = f"K ≥ pL = {p * rows}"
        why.append(f"cols {cols}: window {span / rate_d:.3g} s ({rule})")
    else:
        why.append(f"cols {cols}: given")
    span = base + cols - 1

    if hop is None and feature == "sv" and period_s is not None and period_s * rate_d >= 2:
        hop = int(round(period_s * rate_d))
        why.append(f"hop {hop}: one impulse period ({hop / rate_d:.3g} s), windows at the same phase")
    elif hop is None:
        hop = max(1, min(span, int(round(DEFAULT_HOP_S * rate_d))))
        why.append(f"hop {hop}: a window every {hop / rate_d:.3g} s (the default of {DEFAULT_HOP_S:g} s)")
    else:
        why.append(f"hop {hop}: given")

    if rank is None:
        if feature == "subspace":
            from svfdi_stream.detect.features import Decimator, fit_subspace_reference

            dec = []
            for s in segs:
                z, _ = Decimator(channels=p, factor=decimate).update(s)
                dec.append(z)
            ref = fit_subspace_reference(dec, rows=rows, rank=None)
            rank = ref.U0.shape[1]
            sv = ref.sv
            why.append(f"rank {rank}: the largest gap in the nominal canonical correlations "
                       f"({sv[rank - 1]:.3g} → {sv[rank]:.3g})")
        else:
            rank = int(min(p * rows, cols, max(2, 2 * max(len(peaks), 1) + 1)))
            why.append(f"rank {rank}: two per spectral peak ({len(peaks)}) plus one")
    else:
        why.append(f"rank {rank}: given")

    cfg = Config(feature=feature, rate_hz=float(rate_hz), decimate=int(decimate), rows=int(rows), cols=int(cols),
                 rank=int(rank), hop=int(hop), normalise=normalise)
    return replace(cfg, reason="; ".join(why))


def _process_config(segs: list[np.ndarray], *, rate_hz: float, decimate: int, rows: int | None,
                    cols: int | None, rank: int | None, hop: int | None, why: list[str]) -> Config:
    """The process feature's windows: short (a fault should show within tens of samples), L = 2."""
    p = segs[0].shape[1]
    n_dec = sum(s.shape[0] for s in segs) // decimate
    longest_dec = max(s.shape[0] for s in segs) // decimate
    if rows is None:
        rows = 2 if 2 * p <= 96 else 1
        why.append(f"rows {rows}: each stacked sample holds the last {rows} samples (lag-{rows - 1} coupling)")
    else:
        why.append(f"rows {rows}: given")
    if cols is None:
        # at least 16 samples and 2p + 2 (one per feature), at most 1/16 of the nominal data
        target = max(16, 2 * p + 2)
        span = int(max(min(target, n_dec // 16, longest_dec), rows + 1))
        cols = span - rows + 1
        rule = "16 samples and one per feature value" if span >= target else "1/16 of the nominal data"
        why.append(f"cols {cols}: window {span * decimate / rate_hz:.3g} s ({span} samples: {rule})")
    else:
        why.append(f"cols {cols}: given")
    span = rows + cols - 1
    if span > longest_dec:
        raise DataError(f"nominal data too short: the longest gap-free piece has {longest_dec} samples, a window "
                        f"needs {span}")
    if hop is None:
        hop = max(1, span // 6)
        why.append(f"hop {hop}: a sixth of the window ({hop * decimate / rate_hz:.3g} s)")
    else:
        why.append(f"hop {hop}: given")
    if rank is None:
        from svfdi_stream.detect.features import Decimator
        from svfdi_stream.detect.process import EXPLAINED, fit_process_reference

        dec = [Decimator(channels=p, factor=decimate).update(s)[0] for s in segs]
        rank = fit_process_reference(dec, rows=rows).components.shape[1]
        why.append(f"rank {rank}: principal components explaining {EXPLAINED:.0%} of the stacked samples' variance")
    else:
        why.append(f"rank {rank}: given")
    cfg = Config(feature="process", rate_hz=float(rate_hz), decimate=decimate, rows=int(rows), cols=int(cols),
                 rank=int(rank), hop=int(hop), normalise="raw")
    return replace(cfg, reason="; ".join(why))
