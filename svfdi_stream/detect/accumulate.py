"""A GLR on the residual accumulated since a candidate onset: power from every window since a change.

One window's feature is too noisy for a small change (a 5 % spring drop moves the natural frequencies by
well under 1 %); the evidence since the change starts grows with its duration. Per window the monitor
projects the deviation e = x - μ onto the fault hypotheses: hypothesis h is a basis J_h (d × k_h) of fault
directions (one parameter: k = 1; the modal subspace: one column per mode frequency and per mode damping;
one mode: its two columns), and w_h = R_h⁻ᵀ J_hᵀ P e with R_hᵀ R_h = J_hᵀ P J_h, so that w_h has identity
covariance in one nominal window; the heavier-tailed modal projections are clipped per component to ±3
nominal standard deviations, a Huber-type guard: one window whose subspace a weakly excited mode tilts
must not look like minutes of evidence, while a persistent shift of a fraction of a standard deviation
passes. Over the last ℓ windows (ℓ from a geometric set of candidate lengths, 1 window to ~10 min) the
mean w̄_h(ℓ) has, per component c, the variance

    v_c(ℓ) = γ_c(ℓ) / ℓ + b_c,     γ_c(ℓ) = Σ_(|k|<ℓ) (1 - |k|/ℓ) ρ_c(k)

where ρ_c is the autocovariance of w_c over windows (overlapping windows are strongly correlated) and
b_c the variance of the error of the nominal mean along c (the mean is estimated, so a long accumulation
meets its error; estimated from the spread of surrogate hours' means, see
:mod:`svfdi_stream.detect.calibration`, which says why the error enters the noise model). The GLR of a change along h since ℓ windows ago is
g_h(ℓ) = Σ_(c∈h) w̄_c(ℓ)² / v_c(ℓ), χ²(k_h) under the nominal law; the statistic of a window is the largest
evidence s = -ln P(χ²(k_h) ≥ g_h(ℓ)) over hypotheses and lengths, so hypotheses of different dimension
compete on one scale. The ℓ that wins gives the onset estimate (the end of the window ℓ windows back).

The threshold of s is calibrated on held-out nominal windows and on long surrogate nominal data (see
:mod:`svfdi_stream.detect.surrogate`), because its tail at 1 false alarm per 24 h lies far beyond what one
hour of nominal data shows.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy import special as _sc
from scipy import stats as _st
from scipy.fft import irfft, next_fast_len, rfft

from svfdi_stream.config import JIT
from svfdi_stream.errors import ConfigError

__all__ = ["AccumulatedGLR", "candidate_lengths", "chi2_evidence", "long_run_variance", "whitening"]

_CHUNK = 2048  # windows per vectorised step (and the buffer's spare rows)
_LN2 = float(np.log(2.0))


def chi2_evidence(x: np.ndarray, k: int) -> np.ndarray:
    """-ln P(χ²(k) ≥ x), finite for every finite x (``scipy.stats.chi2.logsf`` is -inf once the tail
    probability underflows, near x ≈ 1500): closed forms for k = 1, 2; else the incomplete gamma function,
    and its asymptotic expansion where that underflows."""
    x = np.maximum(np.asarray(x, float), 0.0)
    if k == 1:
        return -(_sc.log_ndtr(-np.sqrt(x)) + _LN2)
    if k == 2:
        return 0.5 * x
    with np.errstate(divide="ignore"):
        out = -np.log(_sc.chdtrc(k, x))
    far = ~np.isfinite(out)
    if np.any(far):
        a, z = 0.5 * k, 0.5 * x[far]
        out[far] = z - (a - 1) * np.log(z) + _sc.gammaln(a) - np.log1p((a - 1) / z + (a - 1) * (a - 2) / z ** 2)
    return out


@njit(**JIT)
def chi2_evidence_one(x, k):  # pragma: no cover - compiled
    """-ln P(χ²(k) ≥ x) of one value, the compiled twin of :func:`chi2_evidence` (which the tests hold it
    to): k = 1 by erfc (its asymptotic series where erfc underflows), k = 2 in closed form, else the
    regularised upper incomplete gamma Q(k/2, x/2) in logarithms (series for x/2 < k/2 + 1, a Lentz
    continued fraction beyond), finite for every finite x."""
    if x <= 0.0:
        return 0.0
    if k == 2:
        return 0.5 * x
    if k == 1:
        z = math.sqrt(0.5 * x)
        if z < 26.0:
            return -math.log(math.erfc(z))
        t = 1.0 / (2.0 * z * z)  # erfc z = exp(-z²) / (z √π) · (1 - t + 3t² - 15t³ + 105t⁴ - ...)
        return z * z + math.log(z * math.sqrt(math.pi)) - math.log(1.0 - t + 3.0 * t * t - 15.0 * t ** 3
                                                                   + 105.0 * t ** 4)
    a, y = 0.5 * k, 0.5 * x
    lead = -y + a * math.log(y) - math.lgamma(a)
    if y < a + 1.0:  # P(a, y) = exp(lead) Σ yⁿ / (a (a+1) ... (a+n)); Q = 1 - P
        ap, term = a, 1.0 / a
        total = term
        for _ in range(10000):
            ap += 1.0
            term *= y / ap
            total += term
            if abs(term) < abs(total) * 1e-17:
                break
        return -math.log1p(-math.exp(lead + math.log(total)))
    tiny = 1e-300
    b = y + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        if abs(d) < tiny:
            d = tiny
        c = b + an / c
        if abs(c) < tiny:
            c = tiny
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return -(lead + math.log(h))


@njit(**JIT)
def _scan(S, pos, w, lengths, var, gstart, gcols, dims, count, best, blen, bgrp):  # pragma: no cover
    """The whole per-window step in one compiled pass: the new windows' cumulative sums into rows
    pos .. pos + n - 1 of S (as ``S[pos - 1] + cumsum(w)``), then per window and hypothesis j the largest
    g_j(ℓ) over the lengths covered since the reset (the first, i.e. shortest, length on ties) and its
    evidence, and the hypothesis of the largest evidence (the first on ties); 0 where no length is
    covered yet."""
    n, C = w.shape
    G = gstart.shape[0] - 1
    run = np.zeros(C)
    for t in range(n):
        r = pos + t
        for c in range(C):
            run[c] += w[t, c]
            S[r, c] = S[pos - 1, c] + run[c]
        seen = count + 1 + t
        top, tl, tj = -np.inf, 0, 0
        for j in range(G):
            gb, il = -1.0, -1
            for i in range(lengths.shape[0]):
                ell = lengths[i]
                if seen < ell:
                    continue
                acc = 0.0
                for q in range(gstart[j], gstart[j + 1]):
                    c = gcols[q]
                    m = (S[r, c] - S[r - ell, c]) / ell
                    acc += m * m / var[i, c]
                if acc > gb:
                    gb, il = acc, i
            if il < 0:
                continue
            ev = chi2_evidence_one(gb, dims[j])
            if ev > top:
                top, tl, tj = ev, lengths[il], j
        if top == -np.inf:
            best[t], blen[t], bgrp[t] = 0.0, 0, 0
        else:
            best[t], blen[t], bgrp[t] = top, tl, tj


LENGTHS_S = (10.0, 20.0, 40.0, 60.0, 90.0, 130.0, 180.0, 250.0, 350.0, 480.0, 600.0)


def candidate_lengths(hop_s: float, max_s: float = LENGTHS_S[-1]) -> np.ndarray:
    """Candidate accumulation lengths in windows: 1 window and ~10 s ... ``max_s`` at this hop."""
    ls = {1} | {max(1, int(round(d / hop_s))) for d in LENGTHS_S if d <= max_s}
    return np.array(sorted(ls), np.int64)


def whitening(J: np.ndarray, precision: np.ndarray, groups: list[list[int]]) -> np.ndarray:
    """W (d × c): w = e @ W stacks every group's whitened projections R_h⁻ᵀ J_hᵀ P e."""
    cols = []
    for g in groups:
        Jh = J[:, g]
        G = Jh.T @ precision @ Jh
        G = 0.5 * (G + G.T) + 1e-12 * np.trace(G) / len(g) * np.eye(len(g))
        R = np.linalg.cholesky(G).T  # G = Rᵀ R
        cols.append(np.linalg.solve(R.T, (precision @ Jh).T).T)  # P J_h R⁻¹
    return np.hstack(cols)


def long_run_variance(seqs: list[np.ndarray], lengths: np.ndarray) -> np.ndarray:
    """γ_c(ℓ) for each length ℓ and component c, (M, c), from nominal sequences (n_i, c) of w."""
    lmax = int(lengths.max())
    c = seqs[0].shape[1]
    num = np.zeros((lmax, c))
    cnt = np.zeros(lmax)
    for s in seqs:
        n = s.shape[0]
        if n < 2:
            continue
        x = s - 0.0  # the nominal mean of w is 0 by construction
        nfft = next_fast_len(2 * n)
        F = rfft(x, n=nfft, axis=0)
        ac = irfft(F * np.conj(F), n=nfft, axis=0)[:min(n, lmax)]
        num[:ac.shape[0]] += ac
        cnt[:ac.shape[0]] += n - np.arange(ac.shape[0])
    rho = num / np.maximum(cnt, 1)[:, None]
    out = np.empty((len(lengths), c))
    for i, ell in enumerate(lengths):
        k = np.arange(1, ell)
        out[i] = rho[0] + 2.0 * ((1.0 - k / ell)[:, None] * rho[1:ell]).sum(axis=0)
    # a sum's variance cannot fall below a fraction of one window's (noisy long lags)
    return np.maximum(out, 0.05 * rho[0][None, :])


class AccumulatedGLR:
    """The accumulated GLR over candidate onsets (see the module docstring).

    Per window, in one compiled call (:func:`_scan`): the window's cumulative sum into a buffer, a pass
    over lengths and hypotheses, and the χ² evidence of each hypothesis's best length.

    Parameters
    ----------
    groups : list of lists of component indices of w, one per hypothesis
    lengths : (M,) candidate lengths in windows
    lrv : (M, c) γ_c(ℓ), see :func:`long_run_variance`
    bias_var : (c,) b_c
    clip : (c,) the clip level of each component (default: none)

    ``update(w)`` takes (n, c) and returns the evidence s per window; ``last_length`` (n,) and
    ``last_group`` (n,) say which length and hypothesis won (length 0: no window yet).
    """

    def __init__(self, *, groups: list[list[int]], lengths: np.ndarray, lrv: np.ndarray,
                 bias_var: np.ndarray, clip: np.ndarray | None = None) -> None:
        self.lengths = np.asarray(lengths, np.int64)
        self.lrv = np.asarray(lrv, float)
        self.bias_var = np.asarray(bias_var, float)
        self.groups = [list(map(int, g)) for g in groups]
        c = self.lrv.shape[1] if self.lrv.ndim == 2 else -1
        if self.lrv.shape != (len(self.lengths), c) or self.bias_var.shape != (c,) or not self.groups:
            raise ConfigError("accumulated GLR: lengths, variances and groups do not match", field="accumulated")
        if any(i < 0 or i >= c for g in self.groups for i in g) or np.any(self.lengths < 1):
            raise ConfigError("accumulated GLR: a group names a component that does not exist",
                              field="accumulated")
        self.clip = np.full(c, np.inf) if clip is None else np.asarray(clip, float).reshape(c)
        self._clipped = bool(np.any(np.isfinite(self.clip)))
        self._var = self.lrv / self.lengths[:, None] + self.bias_var[None, :]  # (M, c)
        self._gstart = np.cumsum([0] + [len(g) for g in self.groups]).astype(np.int64)  # hypothesis j: its
        self._gcols = np.array([i for g in self.groups for i in g], np.int64)  # components gcols[gstart[j]:gstart[j+1]]
        self._dims = np.array([len(g) for g in self.groups], np.int64)
        self.reset()

    @property
    def components(self) -> int:
        return self.lrv.shape[1]

    def reset(self) -> None:
        """Forget the accumulated windows (after a gap: windows restart from new samples)."""
        H = int(self.lengths.max())
        # cumulative sums of w in a buffer: rows [pos - H, pos) are the last H sums, row pos - 1 the newest;
        # rows before the first window are 0 (the sum of nothing) and masked by the window count
        self._buf = np.zeros((H + _CHUNK, self.components))
        self._pos = H
        self._longest = H  # the longest length: rows of sums kept before the new ones
        self._count = 0
        self.last_length = np.empty(0, np.int64)
        self.last_group = np.empty(0, np.int64)

    def update(self, w: np.ndarray) -> np.ndarray:
        w = np.asarray(w, float).reshape(-1, self.components)
        if self._clipped:
            w = np.clip(w, -self.clip, self.clip)
        if w.shape[0] <= _CHUNK:
            out, self.last_length, self.last_group = self._update(w)
            return out
        parts = [self._update(w[a:a + _CHUNK]) for a in range(0, w.shape[0], _CHUNK)]  # two or more
        self.last_length = np.concatenate([p[1] for p in parts])
        self.last_group = np.concatenate([p[2] for p in parts])
        return np.concatenate([p[0] for p in parts])

    def _update(self, w: np.ndarray):
        """The means since each candidate onset from differences of cumulative sums; per hypothesis the
        best length by g (the evidence is increasing in g for a fixed dimension), then the evidence of
        those only: one compiled call (:func:`_scan`)."""
        n = w.shape[0]
        best, blen, bgrp = np.empty(n), np.empty(n, np.int64), np.empty(n, np.int64)
        if n == 0:
            return best, blen, bgrp
        self._room(n)
        _scan(self._buf, self._pos, np.ascontiguousarray(w), self.lengths, self._var, self._gstart, self._gcols,
              self._dims, self._count, best, blen, bgrp)
        self._advance(n)
        return best, blen, bgrp

    def _room(self, n: int) -> None:
        """Make room for n <= ``_CHUNK`` new rows of sums after ``_pos`` (move the last H sums to the front)."""
        if self._pos + n > self._buf.shape[0]:
            H = self._longest
            self._buf[:H] = self._buf[self._pos - H:self._pos]
            self._pos = H

    def _advance(self, n: int) -> None:
        """n windows were scanned into the buffer from ``_pos`` (by ``_scan``, here or in the monitor)."""
        self._pos += n
        self._count += n

    def to_json(self) -> dict:
        return {"groups": self.groups, "lengths": self.lengths.tolist(), "lrv": self.lrv.tolist(),
                "bias_var": self.bias_var.tolist(),
                "clip": None if np.all(np.isinf(self.clip)) else self.clip.tolist()}

    @staticmethod
    def from_json(d: dict) -> AccumulatedGLR:
        return AccumulatedGLR(groups=d["groups"], lengths=np.asarray(d["lengths"], np.int64),
                              lrv=np.asarray(d["lrv"], float), bias_var=np.asarray(d["bias_var"], float),
                              clip=None if d.get("clip") is None else np.asarray(d["clip"], float))


def detection_time(acc: AccumulatedGLR, shift_w: np.ndarray, threshold: float, *, hop_s: float,
                   window_s: float) -> float | None:
    """About how long after an abrupt change the accumulated GLR reaches ``threshold`` half the time.

    ``shift_w`` (c,) is the change of the whitened projections per window. A hypothesis h of k components
    at length ℓ has the noncentrality λ = Σ_(c∈h) shift_c² / v_c(ℓ); it is taken to reach the threshold when
    λ + k (the mean of the noncentral χ²) reaches the χ²(k) quantile of the threshold. The time counts
    one full window after the change plus ℓ - 1 hops (windows that cover the change only in part add
    power too, so real delays are often a little shorter); None when no candidate length reaches it.
    """
    shift = np.asarray(shift_w, float)
    for i, ell in enumerate(acc.lengths):
        for grp in acc.groups:
            lam = float(np.sum(shift[grp] ** 2 / acc._var[i, grp]))
            if lam + len(grp) >= _st.chi2.isf(np.exp(-threshold), len(grp)):
                return float(window_s + (ell - 1) * hop_s)
    return None


def power_diagnostics(cfg, info: dict, W: np.ndarray, directions, modal, *, drift: float = 0.05,
                      frequency_shift: float = 0.01, warn_s: float = 300.0) -> dict:
    """How long the accumulated test needs for a ``drift`` of each parameter (or a ``frequency_shift`` of
    each mode when there are only modal directions), and warnings with what would help when it is long."""
    acc = AccumulatedGLR.from_json(info["test"])
    h = float(info["threshold"])
    kw = {"hop_s": cfg.hop_s, "window_s": cfg.window_s}
    out: dict = {"criterion": f"accumulated GLR reaches its threshold about half the time, abrupt change, "
                              f"one window + hops (at most {acc.lengths.max() * cfg.hop_s:.0f} s accumulated)"}
    slow = []
    if directions is not None:
        times = {}
        for j, name in enumerate(directions.parameters):
            t = detection_time(acc, drift * directions.J[:, j] @ W, h, **kw)
            times[name] = t
            if t is None or t > warn_s:
                slow.append((f"a {drift:.0%} change of {name}", t))
        out["time_to_detect_s"] = {"drift": drift, "per_parameter": times}
    elif modal is not None:
        times = {}
        for i in range(modal.modes):
            t = detection_time(acc, frequency_shift * modal.J[:, modal.columns(i)[0]] @ W, h, **kw)
            times[f"mode {i + 1}"] = t
            if t is None or t > warn_s:
                slow.append((f"a {frequency_shift:.0%} shift of mode {i + 1} ({modal.frequency_hz[i]:.3g} Hz)", t))
        out["time_to_detect_s"] = {"frequency_shift": frequency_shift, "per_mode": times}
    warnings = []
    for what, t in slow:
        longest = acc.lengths.max() * cfg.hop_s + cfg.window_s
        when = f"about {t:.0f} s" if t is not None else f"longer than {longest:.0f} s"
        warnings.append(f"{what} would take {when} to detect (more than {warn_s:.0f} s): more nominal data "
                        "(a long accumulation meets the error of the nominal mean), more sensors"
                        + (", or a model / labelled recordings (--model, --fault-recording)" if directions is None
                           else "") + " would help")
    out["warnings"] = warnings
    return {"power": out}
