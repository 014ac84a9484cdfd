"""The streaming monitor: features → calibrated tests → alarm state → isolation, per window.

Per window the monitor computes the feature (see :mod:`svfdi_stream.detect.features`), the omnibus T², the
directional GLR (when the signature has fault directions) and a CUSUM: two-sided per fault direction on the
standardised projections when there are directions, else over T². A version-2 signature with fault or modal
directions has instead of these two the GLR accumulated since a candidate onset
(:mod:`svfdi_stream.detect.accumulate`; its winning length gives the onset estimate, and an alarm with modal
directions also reports the modes' shifts, :func:`svfdi_stream.detect.modal.rank_modes`). Each test is
thresholded at its own calibrated threshold; the window's ``statistic`` is the largest ratio statistic /
threshold over the tests, so ``threshold`` is 1. The alarm state machine raises after ``raise_windows``
consecutive windows at or above 1 (at once when the CUSUM is above its threshold: its build-up is its own
minimum duration) and clears after ``clear_windows`` consecutive windows below ``clear_ratio``. The onset
estimate is the end of the last window at which the CUSUM (for the directional one: the sum that is largest)
was at zero before the raise. The isolation ranks the parameters on the feature pooled over every window that
starts at or after the onset (all windows since the onset when none does yet), at the raise and again at every
window while the alarm is raised.

With nominal variation in the signature (:mod:`svfdi_stream.detect.nuisance`), the condition channels are
split off the input, each window's feature is corrected to the nominal conditions, every test and the
isolation use the nuisance-rejecting precision (the signature's ``precision``), and each alarm reports the
share of its deviation that nominal variation explains (``nominal_variation``); above one half the
isolation ranking starts with the hypothesis ``nominal variation`` instead of blaming a parameter.

Streaming equals batch: any split of the samples into blocks gives the same windows, statistics and
events.

Compiled windows. With the accumulated test, the windows of a block run in compiled code while nothing
needs Python: :func:`~svfdi_stream.detect.clear_windows.clear_block` computes the tests of every window of
the block and steps the history and the alarm state until the first window that raises;
:func:`~svfdi_stream.detect.raised_windows.raised_block` steps the raised windows (history, state, the pool
since the onset and the parameter scores) until the first that clears. The Python loop of ``update`` takes
the windows with events (and every window of a version-1 signature or one with nominal variation), and is
the oracle the tests hold both kernels to.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from svfdi_stream.detect.accumulate import _CHUNK, AccumulatedGLR, whitening
from svfdi_stream.detect.clear_windows import clear_block
from svfdi_stream.detect.features import SingularValueFeature, SubspaceFeature
from svfdi_stream.detect.comparator import AlarmState, Cusum, DirectionalCusum, DirectionalGLR, Omnibus
from svfdi_stream.detect.isolation import _projections, hypotheses, parameter_scores
from svfdi_stream.detect.modal import mode_fit, mode_list
from svfdi_stream.detect.nuisance import ConditionWindows
from svfdi_stream.detect.pooling import pool_since
from svfdi_stream.detect.raised_windows import raised_block
from svfdi_stream.engine.ring import RingBuffer
from svfdi_stream.errors import DataError, SvfdiError
from svfdi_stream.results import AlarmEvent, Hypothesis, ModeShift, WindowBatch

__all__ = ["Monitor", "MonitorUpdate"]

HISTORY_WINDOWS = 4096  # windows kept for pooling since the onset
NOMINAL = "nominal variation"  # the hypothesis ranked first when nominal variation explains most of an alarm


@dataclass
class MonitorUpdate:
    """What one ``update`` produced: the windows' outputs and the alarm events, in order."""

    windows: WindowBatch
    events: list[AlarmEvent] = field(default_factory=list)


class _Ranking:
    """One isolation's numbers (parameter scores and drifts, the share nominal variation explains, the
    pooled deviation the modes are fitted to); its hypotheses, the modes' fit and their shifts are made
    when first read: a raised alarm re-ranks on every window, and of those rankings only the last one of
    each alarm is ever reported (the per-window scores only need the parameter scores)."""

    __slots__ = ("_names", "_score", "_drift", "_share", "_modal", "_fit", "_covered", "_hyp", "_modes")

    def __init__(self, names=(), score=None, drift=None, share=None, modal=None, fit=None, covered=1.0) -> None:
        self._names, self._score, self._drift, self._share = names, score, drift, share
        self._modal, self._fit, self._covered = modal, fit, covered  # fit: (P, deviation)
        self._hyp: tuple[Hypothesis, ...] | None = None
        self._modes: tuple[ModeShift, ...] | None = None

    @property
    def hypotheses(self) -> tuple[Hypothesis, ...]:
        if self._hyp is None:
            out = () if self._score is None else hypotheses(self._names, self._score, self._drift)
            if self._share is not None and self._share > 0.5:
                out = (Hypothesis(NOMINAL, self._share, 0.0), *out)
            self._hyp = out
        return self._hyp

    @property
    def modes(self) -> tuple[ModeShift, ...]:
        if self._modes is None:
            self._modes = () if self._modal is None else mode_list(self._modal, *mode_fit(self._modal, *self._fit),
                                                                  self._covered)
        return self._modes


_NO_RANKING = _Ranking()


@dataclass
class _Alarm:
    raised_ns: int
    onset_ns: int | None
    statistic: float
    first: _Ranking  # at the raise
    last: _Ranking  # the latest window's
    cleared_ns: int | None = None
    peak: float = 0.0
    channels_at_raise: list = field(default_factory=list)
    channels: list = field(default_factory=list)
    nominal_share: float | None = None
    nominal_share_at_raise: float | None = None

    at_raise = property(lambda self: self.first.hypotheses)
    latest = property(lambda self: self.last.hypotheses)
    modes_at_raise = property(lambda self: self.first.modes)
    modes = property(lambda self: self.last.modes)


class Monitor:
    """Watch a stream against a signature.

    Parameters
    ----------
    signature : Signature
    raise_windows, clear_windows, clear_ratio : alarm hysteresis (see :class:`AlarmState`)

    Examples
    --------
    >>> mon = Monitor(signature)                                   # doctest: +SKIP
    >>> up = mon.update(y_block, t_ns_block)                       # doctest: +SKIP
    >>> up.windows.statistic, [e.kind for e in up.events]          # doctest: +SKIP
    """

    def __init__(self, signature, *, raise_windows: int = 2, clear_windows: int = 3,
                 clear_ratio: float = 0.7) -> None:
        self.signature = signature
        self._feature = signature.make_feature()
        self._variation = signature.variation
        self._mon_idx, self._cond_idx = signature.split_columns()
        self._condwin = None
        if signature.conditions:
            self._condwin = ConditionWindows(channels=len(signature.conditions),
                                             span=signature.config.span * signature.config.decimate)
        self._P_raw: np.ndarray | None = None  # Σ⁻¹ without the nuisance projection, for the explained share
        mean = np.asarray(signature.stats["mean"], float)
        P = signature.precision
        tests = signature.thresholds["tests"]
        self._omnibus = Omnibus(mean=mean, precision=P)
        self._h_omni = float(tests["omnibus"]["threshold"])
        self._dirs = signature.directions
        self._modal = signature.modal
        self._mean = mean
        self._glr = None
        self._acc = None
        self._dcusum = None
        if "accumulated" in tests:  # version 2: the GLR accumulated since a candidate onset
            a = tests["accumulated"]
            self._acc = AccumulatedGLR.from_json(a["test"])
            basis = self._dirs.J if a.get("basis", "directions") == "directions" else self._modal.J
            self._W = whitening(basis, P, self._acc.groups)
            self._h_acc = float(a["threshold"])
            # e = x - μ gives T² = eᵀ P e and the accumulated test's input eᵀ W from one product e [P W]
            self._PW = np.ascontiguousarray(np.hstack([P, self._W]))
        else:  # version 1: per-window directional GLR and a CUSUM
            if self._dirs is not None:
                self._glr = DirectionalGLR(mean=mean, precision=P, directions=self._dirs.J)
                self._h_glr = float(tests["glr"]["threshold"])
            c = tests["cusum"]
            if c.get("kind") == "directional" and self._glr is not None:
                self._dcusum = DirectionalCusum(scale=np.asarray(c["scale"], float), k=c["k"])
            else:
                self._cusum = Cusum(source=None, center=c["center"], spread=c["spread"], k=c["k"],
                                    cap=c.get("cap"))
            self._h_cusum = float(c["threshold"])
        self._state = AlarmState(raise_windows=raise_windows, clear_windows=clear_windows, clear_ratio=clear_ratio)
        # windows of the accumulated test while the alarm is clear: one compiled call per block (False: the
        # Python loop for every window, the oracle of the tests)
        self._fast_clear = self._acc is not None
        self._work: tuple[np.ndarray, ...] = ()  # its work space, grown to the largest block
        # and while an alarm is raised (the isolation on every window): when the pooled feature is a compiled
        # tilt (subspace, tilt_r = r) or the pool mean itself (singular values, 0), without nominal variation
        self._tilt_r = (self._feature.rank if isinstance(self._feature, SubspaceFeature) else
                        0 if isinstance(self._feature, SingularValueFeature) else -1)
        self._fast_raised = (self._fast_clear and self._tilt_r >= 0 and self._variation is None
                             and (self._dirs is not None or self._modal is not None))
        self._raised_work: tuple | None = None
        self._p, self._q = len(signature.channels), len(signature.parameters)
        # per signature parameter, its column in the directions (-1: none), for the per-window scores
        names = () if self._dirs is None else tuple(self._dirs.parameters)
        self._score_cols = np.array([names.index(p) if p in names else -1 for p in signature.parameters], np.int64)
        self._score_same = names == tuple(signature.parameters)
        self._pooled0 = np.asarray(signature.stats.get("pooled_nominal", np.zeros(mean.shape)), float)
        self._window = 0
        self._nan_windows = 0
        self._last_share: float | None = None
        self._samples_since_reset = 0
        # per good window, in order (the last HISTORY_WINDOWS), stamped with its end time: the cumulative sum
        # of its pool vector and, with condition channels, of its condition correction (one row, so that
        # the pool since an onset is a difference of two rows)
        self._hist: RingBuffer | None = None
        self._history = HISTORY_WINDOWS  # and one row more: the sum before the oldest window kept
        self._cum: np.ndarray | None = None
        self._pool_dim = 0
        self._reset_t: int | None = None
        self._alarms: list[_Alarm] = []
        self._open: _Alarm | None = None
        self._window_ns = int(round(signature.config.window_s * 1e9))
        #: per test, statistic / threshold of each window of the last ``update`` ("omnibus", "glr", "cusum")
        self.last_ratios: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ read-only state
    @property
    def rank(self) -> int:
        return int(self._feature.dims[2])

    @property
    def parameters(self) -> tuple[str, ...]:
        return self.signature.parameters

    @property
    def channels(self) -> tuple[str, ...]:
        return self.signature.channels

    @property
    def config(self) -> dict[str, Any]:
        return self.signature.config.to_json()

    @property
    def alarm(self) -> bool:
        return self._state.active

    @property
    def windows(self) -> int:
        return self._window

    @property
    def hankel_rank(self) -> int:
        """Values per window of ``WindowBatch.hankel_sigma`` (the data Hankel's normalised σ_1..σ_r)."""
        return int(self._feature.hankel_rank)

    @property
    def nan_windows(self) -> int:
        """Windows that held a NaN or inf sample (NaN statistics, skipped by the tests)."""
        return self._nan_windows

    # ------------------------------------------------------------------ streaming
    def skip_hankel_sigma(self) -> None:
        """Before the first window: windows carry no data-Hankel σ (``hankel_rank`` 0). ``replay`` and
        ``monitor`` call it when no output records windows (an MCAP output, Rerun or Foxglove), so that a
        run whose only output is its summary does not pay for an SVD per window that nothing shows."""
        if self._window:
            raise SvfdiError("internal error: hankel_sigma can only be dropped before the first window")
        self._feature.skip_hankel_sigma()

    def reset(self) -> None:
        """After a gap in the stream: windows restart from new samples; the alarm state is kept."""
        self._feature.reset()
        if self._condwin is not None:
            self._condwin.reset()
        self._samples_since_reset = 0

    def update(self, y: np.ndarray, t_ns: np.ndarray) -> MonitorUpdate:
        """Consume a block of samples (n, p) with their times (n,) in ns."""
        y = np.asarray(y, float)
        t_ns = np.asarray(t_ns, np.int64)
        if y.ndim != 2 or y.shape[1] != self._p or t_ns.shape != (y.shape[0],):
            raise DataError(f"expected y of shape (n, {self._p}) and t_ns of shape (n,), got "
                            f"{y.shape} and {t_ns.shape}", field="y")
        feats = self._feature.update(y[:, self._mon_idx] if self._cond_idx.size else y)
        n = feats.shape[0]
        q = self._q
        ends = self._feature.end_index - self._samples_since_reset
        offsets = None
        if self._condwin is not None:
            offsets = self._variation.offset(self._condwin.update(y[:, self._cond_idx], ends))
            feats = feats - offsets
        if n == 0:
            self.last_ratios = {}
            self._samples_since_reset += y.shape[0]
            return MonitorUpdate(WindowBatch.empty(self.rank, self.parameters, hankel_rank=self._feature.hankel_rank))
        t_end = t_ns[ends]
        self._samples_since_reset += y.shape[0]
        pools = self._feature.pool
        rows = pools if offsets is None else np.hstack([pools, offsets])  # the history's rows
        if self._hist is None:
            self._hist = RingBuffer(channels=rows.shape[1], capacity=self._history + 1)
            self._pool_dim = pools.shape[1]
            self._cum = np.zeros(rows.shape[1])
        q_scores = np.zeros((n, q)) if q else None
        alarm = np.empty(n, bool)
        events: list[AlarmEvent] = []
        if self._fast_clear and n <= _CHUNK:
            # the tests of every window, and the windows before the first raise, in one compiled call
            good, stat_o, acc, lengths, ratio, start, n_good = self._clear_run(feats, rows, t_end)
            self._nan_windows += n - n_good
            per_test = {"omnibus": stat_o, "accumulated": acc}
            alarm[:start] = False
            if q_scores is not None and n_good < n:  # a bad window repeats the last window's scores
                for i in np.flatnonzero(~good[:start]):
                    q_scores[i] = q_scores[i - 1] if i else np.nan
            return self._windows_from(start, t_end, rows, good, ratio, acc, lengths, None, None, q_scores, alarm,
                                      events, per_test)
        # a window that held a NaN or inf sample is a gap: its statistics are NaN, the tests skip it
        good = np.isfinite(feats).all(axis=1)
        n_good = int(np.count_nonzero(good))
        self._nan_windows += n - n_good
        all_good = n_good == n

        def spread(v: np.ndarray) -> np.ndarray:  # per good window → per window, NaN for the bad ones
            if all_good:
                return v
            out = np.full((n, *v.shape[1:]), np.nan)
            out[good] = v
            return out

        fg = feats if all_good else feats[good]
        if self._acc is not None:
            e = fg - self._mean
            d = e.shape[1]
            ePW = e @ self._PW
            w_acc = ePW[:, d:]
            stat_o = spread((ePW[:, :d] * e).sum(axis=1) / self._h_omni)  # (np.sum's wrapper costs 3 µs more)
        else:
            stat_o = spread(self._omnibus.update(fg) / self._h_omni)
        ratio = stat_o.copy()
        z = None
        if self._glr is not None:
            g = spread(self._glr.update(fg))
            ratio = np.maximum(ratio, g / self._h_glr)
            primary = g
            if self._dcusum is not None:
                z = spread(self._glr.standardised(fg))
        else:
            primary = stat_o * self._h_omni
        per_test = {"omnibus": stat_o.copy()}
        acc = lengths = None
        if self._acc is not None:
            acc = spread(self._acc.update(w_acc) / self._h_acc)
            lengths = spread(self._acc.last_length.astype(float))
            per_test["accumulated"] = acc
        else:
            per_test["cusum"] = np.empty(n)
        if self._glr is not None:
            per_test["glr"] = g / self._h_glr
        return self._windows_from(0, t_end, rows, good, ratio, acc, lengths, primary, z, q_scores, alarm, events,
                                  per_test)

    def _clear_run(self, feats: np.ndarray, rows: np.ndarray, t_end: np.ndarray):
        """The accumulated test's windows of a block (at most ``_CHUNK``) by :func:`.clear_windows.clear_block`:
        the tests of all, the history and alarm steps of those before the first raise. Returns good, the
        omnibus and accumulated ratios, the winning lengths, the ratio so far, the windows done and the
        number of good windows."""
        n = feats.shape[0]
        a, h, st = self._acc, self._hist, self._state
        a._room(n)
        if not self._work or self._work[0].shape[0] < n:
            m = max(n, 32)
            self._work = (np.empty(m, np.bool_), np.empty(m), np.empty(m, np.int64), np.empty(m, np.int64),
                          np.empty(4, np.int64))
        good, best, bl, bg, state = self._work
        stat_o, acc, lengths, ratio = np.empty((4, n))  # (returned: fresh every block)
        state[:] = st.active, st._above, st._below, st.count
        done, ng, appended = clear_block(
            np.ascontiguousarray(feats), np.ascontiguousarray(rows), t_end, self._mean, self._PW, self._h_omni,
            self._h_acc, a.clip, a._buf, a._pos, a.lengths, a._var, a._gstart, a._gcols, a._dims, a._count,
            self._cum, h._data, h._t_ns, h._total, state, st.raise_windows, good, stat_o, acc, lengths, ratio,
            best, bl, bg)
        a._advance(ng)
        a.last_length, a.last_group = bl[:ng].copy(), bg[:ng].copy()
        h._total += appended
        st._above, st.count = int(state[1]), int(state[3])
        return good[:n], stat_o, acc, lengths, ratio, done, ng  # (good: read by this update only)

    def _windows_from(self, start, t_end, rows, good, ratio, acc, lengths, primary, z, scores, alarm, events,
                      per_test) -> MonitorUpdate:
        """The per-window loop from window ``start`` on (history, CUSUM or accumulated test, alarm state,
        isolation, events) and the block's output."""
        n = t_end.shape[0]
        index = np.arange(self._window, self._window + n, dtype=np.int64)
        i = start - 1
        while i + 1 < n:
            i += 1
            if self._fast_raised and self._state.active:
                done = self._raised_run(i, good, ratio, acc, rows, t_end, scores, alarm)
                i += done
                if i >= n:
                    break
            if not good[i]:
                if self._acc is None:
                    per_test["cusum"][i] = np.nan
                alarm[i] = self._state.active
                if scores is not None:
                    scores[i] = scores[i - 1] if i else np.nan
                continue
            t = int(t_end[i])
            np.add(self._cum, rows[i], out=self._cum)  # (the ring keeps its own copy of every row)
            self._hist.append(self._cum, t)
            kept = min(self._hist.total, self._history)  # windows whose end times the onset may be
            if self._acc is not None:
                c = float(acc[i])
                # onset: the end of the last window before the winning accumulation length
                back = int(lengths[i])
                self._reset_t = None if back >= kept else self._hist.stamp(back)
                ratio[i] = max(ratio[i], c)
                sustained = c >= 1.0
            elif z is not None:
                dc = self._dcusum
                c = dc.step(z[i])
                # onset: the end of the last window at which the largest sum was zero
                back = dc.count - 1 - int(dc.reset_window[dc.argmax])
                self._reset_t = None if back >= kept else self._hist.stamp(back)
            else:
                c = self._cusum.step(float(primary[i]))
                if c == 0.0:
                    self._reset_t = t
            if self._acc is None:
                per_test["cusum"][i] = c / self._h_cusum
                ratio[i] = max(ratio[i], c / self._h_cusum)
                sustained = c >= self._h_cusum
            kind = self._state.step(float(ratio[i]), sustained=sustained)
            if kind == "raised":
                onset = self._reset_t if self._reset_t is not None and self._reset_t < t else None
                rk = self._isolate(onset, t)
                self._open = _Alarm(t, onset, float(ratio[i]), rk, rk, peak=float(ratio[i]),
                                    nominal_share=self._last_share, nominal_share_at_raise=self._last_share)
                self._open.channels_at_raise = self._open.channels = self._moved_channels(onset)
                self._alarms.append(self._open)
                events.append(AlarmEvent("raised", t, int(index[i]), float(ratio[i]), 1.0, onset, rk.hypotheses,
                                         rk.modes))
            elif self._open is not None:
                self._open.peak = max(self._open.peak, float(ratio[i]))
                self._open.last = self._isolate(self._open.onset_ns, t)
                self._open.channels = self._moved_channels(self._open.onset_ns)
                self._open.nominal_share = self._last_share
                if kind == "cleared":
                    self._open.cleared_ns = t
                    events.append(AlarmEvent("cleared", t, int(index[i]), float(ratio[i]), 1.0,
                                             self._open.onset_ns, self._open.latest, self._open.modes))
                    self._open = None
            alarm[i] = self._state.active
            if scores is not None and self._open is not None:
                sc = self._open.last._score
                if sc is None:
                    scores[i] = 0.0
                elif self._score_same:
                    scores[i] = sc
                else:
                    scores[i] = np.where(self._score_cols >= 0, sc[self._score_cols], 0.0)
        self._window += n
        self.last_ratios = per_test
        # (the feature's sigma and hankel_sigma are new arrays at every update, and t_end a fancy index of t_ns)
        batch = WindowBatch(t_ns=t_end, index=index, sigma=self._feature.sigma, statistic=ratio,
                            threshold=np.ones(n), alarm=alarm, scores=scores, parameters=self.parameters,
                            hankel_sigma=self._feature.hankel_sigma)
        return MonitorUpdate(batch, events)

    def _raised_run(self, i0, good, ratio, acc, rows, t_end, scores, alarm) -> int:
        """Windows i0, ... of the block while the alarm stays raised by :func:`.raised_windows.raised_block`
        (history, alarm state, isolation and scores; the last window's ranking kept); returns how many."""
        h, st, op = self._hist, self._state, self._open
        if self._raised_work is None:
            d = self._mean.shape[0]
            if self._dirs is None:  # modal directions only: no parameter scores, the pooled deviation for the modes
                PJ, info = np.zeros((d, 0)), np.zeros(0)
            else:
                PJ, info = _projections(self._dirs, self.signature.precision)
            self._raised_work = (np.ascontiguousarray(self.signature.precision, float), np.ascontiguousarray(PJ),
                                 np.ascontiguousarray(info), np.empty(4, np.int64), np.empty(1), d, info.shape[0])
        P, PJ, info, state, out, d, q = self._raised_work
        if scores is None:
            scores = np.empty((good.shape[0], 0))
        state[:] = st.active, st._above, st._below, st.count
        out[0] = op.peak
        pooled, score, drift = np.empty(d), np.empty(q), np.empty(q)
        onset = op.onset_ns
        done, appended = raised_block(
            i0, good, ratio, acc, np.ascontiguousarray(rows), t_end, self._cum, h._data, h._t_ns, h._total,
            self._history, self._window_ns, 0 if onset is None else onset, onset is not None, state,
            st.clear_windows, st.clear_ratio, self._tilt_r, self._pool_dim, self._pooled0, P, PJ, info,
            self._score_cols, scores, alarm, pooled, score, drift, out)
        if appended:  # the last good window's ranking, as ``_isolate`` makes it
            h._total += appended
            st._below, st.count = int(state[2]), int(state[3])
            op.peak = float(out[0])
            self._last_share = None
            names, sc, dr = ((), None, None) if self._dirs is None else (self._dirs.parameters, score, drift)
            op.last = _Ranking(names, sc, dr, None, self._modal, (self.signature.precision, pooled))
            op.channels = self._moved_channels(onset)
            op.nominal_share = None
        return done

    def _pool_since(self, onset_ns: int | None) -> tuple[np.ndarray, np.ndarray, int, int, int, float]:
        """Mean history row (pool vector, then the condition correction) of the windows since the onset;
        window end times, first and last index, count, mean covered fraction (:mod:`.pooling`)."""
        row, first, last, count, covered = self._pool(onset_ns)
        return row, self._hist.times()[int(self._hist.total > self._history):], first, last, count, covered

    def _pool(self, onset_ns: int | None) -> tuple[np.ndarray, int, int, int, float]:
        """``_pool_since`` without the window end times (what the isolation reads, at every raised window)."""
        h = self._hist
        off = int(h.total > self._history)  # row 0 then only holds the sum before the kept windows
        held = len(h)
        lo = h._end() - held  # the ring's first held row in its mirrored storage
        row = np.empty(h.channels)
        first, last, count, covered = pool_since(h._data, h._t_ns, lo, off, held, 0 if onset_ns is None else onset_ns,
                                                 onset_ns is not None, self._window_ns, row)
        return row, first, last, count, covered

    def _moved_channels(self, onset_ns: int | None) -> list[dict[str, Any]]:
        """Features that rank sensors (process plants): the channels that moved most since the onset."""
        rank = getattr(self._feature, "rank_channels", None)
        if rank is None or self._hist is None:
            return []
        return rank(self._pool(onset_ns)[0][:self._pool_dim], self.signature.monitored)

    def _isolate(self, onset_ns: int | None, t_ns: int) -> _Ranking:
        """Rank parameters and modes on the pool vectors of the windows since the onset."""
        self._last_share = None
        if self._hist is None or (self._dirs is None and self._variation is None and self._modal is None):
            return _NO_RANKING
        row, _first, _last, _count, covered = self._pool(onset_ns)
        dp = self._pool_dim
        pooled = self._feature.from_pooled(row[:dp]) - self._pooled0
        if self._variation is not None:
            effect = None
            if row.size > dp:  # the mean condition correction of the same windows
                effect = row[dp:]
                pooled = pooled - effect
            if self._P_raw is None:
                self._P_raw = np.linalg.inv(np.asarray(self.signature.stats["covariance"], float))
            self._last_share = self._variation.explained(pooled, self._P_raw, effect)
        # windows that began before the onset hold the change over part of their span only: to first order
        # the pooled deviation is drift × (mean covered fraction) × direction
        P = self.signature.precision
        # the scores are scale-free and the drifts linear in the deviation: rank the deviation per unit cover
        pooled = pooled / covered
        total = float(pooled @ P @ pooled)
        score = drift = None
        if self._dirs is not None:
            score, drift = parameter_scores(self._dirs, P, pooled, total)
        return _Ranking(() if self._dirs is None else self._dirs.parameters, score, drift, self._last_share,
                        self._modal, (P, pooled))

    def finish(self) -> list[AlarmEvent]:
        """End of the stream: alarms still raised stay open (``cleared_s`` null); no new events."""
        return []

    # ------------------------------------------------------------------ reporting
    def summary(self, t0_ns: int) -> dict[str, Any]:
        """The replay JSON fields except ``samples``."""
        def s(t: int | None) -> float | None:
            return None if t is None else (int(t) - int(t0_ns)) / 1e9

        alarms = [{"raised_s": s(a.raised_ns), "cleared_s": s(a.cleared_ns), "onset_s": s(a.onset_ns),
                   "statistic": a.statistic,
                   "isolation_at_raise": [h.to_json() for h in a.at_raise],
                   "isolation": [h.to_json() for h in a.latest],
                   **({"channels_at_raise": a.channels_at_raise, "channels": a.channels} if a.channels else {}),
                   **({} if a.nominal_share is None else {"nominal_variation": a.nominal_share,
                                                     "nominal_variation_at_raise": a.nominal_share_at_raise}),
                   **({} if self._modal is None else {"modes_at_raise": [m.to_json() for m in a.modes_at_raise],
                                                     "modes": [m.to_json() for m in a.modes]})}
                  for a in self._alarms]
        return {"windows": int(self._window), "nan_windows": int(self._nan_windows),
                "first_alarm_s": alarms[0]["raised_s"] if alarms else None, "config": self.config, "alarms": alarms}
