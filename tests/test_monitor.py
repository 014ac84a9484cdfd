"""Monitor on seeded chain4 simulations: detection, isolation, no false alarms, streaming equals batch.

Seeds: nominal training 101 (20 min), model directions seed 7 (10 min runs), fault runs 202, nominal test 303.
"""

from __future__ import annotations

import numpy as np
import pytest

from svfdi_stream.detect.monitor import Monitor
from svfdi_stream.models.plants import get_plant
from svfdi_stream.detect.signature import Signature
from svfdi_stream.models.simulate import Fault, simulate

PLANT = get_plant("chain4")


@pytest.fixture(scope="module")
def signature() -> Signature:
    nom = simulate(PLANT, duration_s=1200, seed=101)
    return Signature.learn(nom.y, rate_hz=nom.rate_hz, channels=nom.channels, model=PLANT,
                           model_options={"parameters": ["k1", "k2", "k3", "k4"], "duration_s": 600})


@pytest.fixture(scope="module")
def k2_run():
    return simulate(PLANT, duration_s=600, seed=202, fault=Fault("k2", -0.05, 200.0, 0.0))


def test_detects_and_isolates_a_5_percent_k2_drop(signature, k2_run):
    mon = Monitor(signature)
    up = mon.update(k2_run.y, k2_run.t_ns)
    raised = [e for e in up.events if e.kind == "raised"]
    assert raised, "the k2 drop was not detected"
    first = raised[0]
    delay_s = first.t_ns / 1e9 - 200.0
    assert 0 < delay_s <= 120.0
    assert first.onset_ns is not None and abs(first.onset_ns / 1e9 - 200.0) < 60.0
    s = mon.summary(int(k2_run.t_ns[0]))
    best = s["alarms"][0]["isolation"][0]
    assert best["parameter"] == "k2"
    assert -0.065 < best["drift"] < -0.035
    assert s["alarms"][0]["isolation_at_raise"][0]["parameter"] == "k2"
    assert up.windows.scores is not None and up.windows.scores.shape[1] == 4


def test_nominal_run_raises_no_alarm(signature):
    sim = simulate(PLANT, duration_s=1800, seed=303)
    up = Monitor(signature).update(sim.y, sim.t_ns)
    assert len(up.windows) > 100
    assert up.events == []
    assert not up.windows.alarm.any()


@pytest.mark.parametrize("level", [2.0, 0.5])
def test_excitation_level_change_raises_no_alarm(signature, level):
    sim = simulate(PLANT, duration_s=900, seed=304, force_std=level)
    up = Monitor(signature).update(sim.y, sim.t_ns)
    assert up.events == []


def test_streaming_equals_batch(signature, k2_run):
    whole = Monitor(signature)
    a = whole.update(k2_run.y, k2_run.t_ns)
    rng = np.random.default_rng(5)
    cuts = np.sort(rng.choice(len(k2_run.t_ns), size=40, replace=False))
    parts = Monitor(signature)
    edges = [0, *cuts.tolist(), len(k2_run.t_ns)]
    ups = [parts.update(k2_run.y[i:j], k2_run.t_ns[i:j]) for i, j in zip(edges[:-1], edges[1:], strict=True)]
    stat = np.concatenate([u.windows.statistic for u in ups])
    t = np.concatenate([u.windows.t_ns for u in ups])
    np.testing.assert_array_equal(t, a.windows.t_ns)
    np.testing.assert_allclose(stat, a.windows.statistic, rtol=1e-9)
    ev = [e for u in ups for e in u.events]
    assert [(e.kind, e.t_ns, e.onset_ns) for e in ev] == [(e.kind, e.t_ns, e.onset_ns) for e in a.events]
    _assert_close(parts.summary(0), whole.summary(0))


def _assert_close(a, b, path="summary"):
    """Recursive comparison: same structure and strings, floats to 1e-9 relative (pooling order differs)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), path
        for k in a:
            _assert_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and not isinstance(b, bool):
        assert b == pytest.approx(a, rel=1e-9, abs=1e-12), path
    else:
        assert a == b, path


def test_reset_restarts_windows_and_keeps_the_alarm(signature, k2_run):
    mon = Monitor(signature)
    n = len(k2_run.t_ns)
    mon.update(k2_run.y[: n * 3 // 4], k2_run.t_ns[: n * 3 // 4])
    assert mon.alarm
    before = mon.windows
    mon.reset()
    up = mon.update(k2_run.y[n * 3 // 4:], k2_run.t_ns[n * 3 // 4:])
    span = signature.config.window_s
    assert len(up.windows) == 0 or up.windows.t_ns[0] / 1e9 >= k2_run.t_ns[n * 3 // 4] / 1e9 + span - 1.0
    assert mon.alarm and mon.windows >= before


def test_summary_fields(signature, k2_run):
    mon = Monitor(signature)
    mon.update(k2_run.y, k2_run.t_ns)
    mon.finish()
    s = mon.summary(int(k2_run.t_ns[0]))
    assert set(s) == {"windows", "nan_windows", "first_alarm_s", "config", "alarms"}
    a = s["alarms"][0]
    assert set(a) == {"raised_s", "cleared_s", "onset_s", "statistic", "isolation_at_raise", "isolation",
                      "modes_at_raise", "modes"}
    assert {m["mode"] for m in a["modes"]} == set(range(1, len(signature.modal.frequency_hz) + 1))
    assert a["cleared_s"] is None  # still raised at the end
    assert s["first_alarm_s"] == a["raised_s"]
    assert {h["parameter"] for h in a["isolation"]} == {"k1", "k2", "k3", "k4"}
    assert mon.rank == signature.config.rank and mon.channels == PLANT.channels


def test_per_test_ratios_make_up_the_statistic(signature, k2_run):
    mon = Monitor(signature)
    up = mon.update(k2_run.y, k2_run.t_ns)
    r = mon.last_ratios
    assert set(r) == {"omnibus", "accumulated"}
    np.testing.assert_allclose(np.maximum(r["omnibus"], r["accumulated"]), up.windows.statistic)
    assert (r["accumulated"] >= 0).all()
    mon.update(k2_run.y[:3], k2_run.t_ns[-1] + 1 + np.arange(3))
    assert mon.last_ratios == {}


@pytest.mark.parametrize("cap", [1, 2, 6])
def test_pool_since_an_onset_is_the_mean_of_those_windows_also_past_the_history(signature, k2_run, monkeypatch,
                                                                                 cap):
    """The isolation pools the windows since the onset from differences of cumulative sums in a ring of the
    last HISTORY_WINDOWS windows: the mean of exactly the windows the rule picks, also once the ring has
    dropped older ones (it keeps the sum before the oldest window too)."""
    import svfdi_stream.detect.monitor as monitor_mod

    monkeypatch.setattr(monitor_mod, "HISTORY_WINDOWS", cap)
    mon = Monitor(signature)
    W = mon._window_ns
    seen_t, seen_pool = [], []
    n = int(k2_run.rate_hz * 40)
    for a in range(0, 20 * n, n):  # 800 s of data (the run again after its end), 40 s per block
        b = a % len(k2_run.y)
        up = mon.update(k2_run.y[b:b + n], k2_run.t_ns[b:b + n] + (a - b) * 10_000_000)
        seen_t += up.windows.t_ns.tolist()
        seen_pool += list(mon._feature.pool)
        kept_t, kept_pool = seen_t[-cap:], np.array(seen_pool[-cap:])
        if not kept_t:
            continue
        last = len(kept_t) - 1
        for onset in (None, seen_t[0] - 1, kept_t[last // 2] - W // 3, kept_t[-1] + 5):
            mean, times, first, got_last, count, _covered = mon._pool_since(onset)
            assert times.tolist() == kept_t and got_last == last
            if onset is None:
                want = last
            else:
                starts = [i for i, t in enumerate(kept_t) if t - W >= onset]
                ends = [i for i, t in enumerate(kept_t) if t > onset]
                want = starts[0] if starts else (ends[0] if ends else last)
            assert first == want and count == last - first + 1
            np.testing.assert_allclose(mean, kept_pool[first:last + 1].mean(axis=0), rtol=1e-9, atol=1e-12)


def _fault_then_nominal_with_gaps(k2_run):
    """The k2 run, then 600 s of nominal data (the alarm clears), with NaN and inf samples in both parts."""
    tail = simulate(PLANT, duration_s=600, seed=305)
    y = np.vstack([k2_run.y, tail.y])
    t = np.concatenate([k2_run.t_ns, tail.t_ns + k2_run.t_ns[-1] + (k2_run.t_ns[1] - k2_run.t_ns[0])])
    rate = int(round(k2_run.rate_hz))
    y[100 * rate:100 * rate + 7, 1] = np.nan  # while clear
    y[400 * rate, 2] = np.inf  # while raised
    y[1000 * rate:1000 * rate + 3, 0] = np.nan  # after the clear
    return y, t


@pytest.fixture(scope="module")
def modal_signature() -> Signature:
    """Model-free (as ``svfdi learn NOMINAL.mcap``): modal directions only, no parameter scores."""
    nom = simulate(PLANT, duration_s=1200, seed=101)
    return Signature.learn(nom.y, rate_hz=nom.rate_hz, channels=nom.channels)


@pytest.mark.parametrize("cuts,history,model", [("live", None, True), ("random", None, True), ("live", 7, True),
                                                ("live", None, False)])
def test_compiled_windows_equal_the_python_loop(signature, modal_signature, k2_run, monkeypatch, cuts, history,
                                                model):
    """While the alarm is clear the accumulated test, the history and the alarm state run in one compiled call
    per block (``clear_windows.clear_block``), and while it is raised the history, the alarm state and the
    isolation's scores (``raised_windows.raised_block``); the Python loop over every window is their oracle:
    the same windows, alarms and events, statistics and scores to round-off (the compiled T² and x̄ᵀ P x̄ sum
    in another order)."""
    y, t = _fault_then_nominal_with_gaps(k2_run)
    if history is not None:  # a short history: the pool since the onset also past the kept windows
        import svfdi_stream.detect.monitor as monitor_mod

        monkeypatch.setattr(monitor_mod, "HISTORY_WINDOWS", history)
    if cuts == "live":
        edges = list(range(0, len(t), 100)) + [len(t)]
    else:
        rng = np.random.default_rng(11)
        edges = [0, *np.sort(rng.choice(len(t), size=60, replace=False)).tolist(), len(t)]
    runs = []
    sig = signature if model else modal_signature
    assert (sig.directions is not None) == model and sig.modal is not None
    for fast in (True, False):
        mon = Monitor(sig)
        assert mon._fast_clear and mon._fast_raised  # a version-2 signature: the compiled paths are the default
        mon._fast_clear = mon._fast_raised = fast
        ups, latest = [], []
        for i, j in zip(edges[:-1], edges[1:], strict=True):
            ups.append(mon.update(y[i:j], t[i:j]))
            if mon.alarm:  # the ranking an open alarm would report now (drifts and modes: per unit cover)
                a = mon._open
                latest.append([(h.parameter, h.score, h.drift) for h in a.latest]
                              + [(m.mode, m.frequency_shift, m.damping_shift) for m in a.modes] + [a.peak])
        runs.append((mon, ups, latest))
    (fast, a, la), (slow, b, lb) = runs
    assert len(la) > 5  # (model-free: a short alarm of 7 windows)
    _assert_close(la, lb)
    cat = lambda ups, k: np.concatenate([getattr(u.windows, k) for u in ups])  # noqa: E731
    for k in ("t_ns", "index", "alarm"):
        np.testing.assert_array_equal(cat(a, k), cat(b, k))
    np.testing.assert_allclose(cat(a, "statistic"), cat(b, "statistic"), rtol=1e-12, atol=0)
    if model:
        np.testing.assert_allclose(cat(a, "scores"), cat(b, "scores"), rtol=1e-9, atol=1e-12)
    else:
        assert all(u.windows.scores is None for u in a + b)
    ev = lambda ups: [(e.kind, e.t_ns, e.window, e.onset_ns) for u in ups for e in u.events]  # noqa: E731
    assert ev(a) == ev(b)
    kinds = [e[0] for e in ev(a)]
    assert "raised" in kinds and "cleared" in kinds  # both states were crossed
    assert fast.nan_windows == slow.nan_windows > 0
    assert np.isnan(cat(a, "statistic")).any()
    _assert_close(fast.summary(0), slow.summary(0))
    for k in ("omnibus", "accumulated"):
        np.testing.assert_allclose(fast.last_ratios[k], slow.last_ratios[k], rtol=1e-12, atol=0)
    assert fast._state.count == slow._state.count and fast._hist.total == slow._hist.total
    np.testing.assert_array_equal(fast._hist.times(), slow._hist.times())
    np.testing.assert_allclose(fast._hist.view(), slow._hist.view(), rtol=1e-12, atol=1e-12)


def test_compiled_windows_equal_the_python_loop_singular_value_feature():
    """The compiled raised windows with the pool mean as the pooled feature (the singular-value feature, no
    tilt to solve): against the Python loop, thresholds halved on both so that a 40 % k2 drop and an added
    tone raise (ambient data barely move this feature)."""
    nom = simulate(PLANT, duration_s=1200, seed=101)
    sig = Signature.learn(nom.y, rate_hz=nom.rate_hz, channels=nom.channels, model=PLANT, feature="sv",
                          model_options={"parameters": ["k1", "k2", "k3", "k4"], "duration_s": 600})
    run = simulate(PLANT, duration_s=900, seed=202, fault=Fault("k2", -0.40, 200.0, 0.0))
    y = run.y.copy()
    k = np.arange(20000, 60000)
    y[k, 0] += 3 * y[:, 0].std() * np.sin(2 * np.pi * 0.37 * k / run.rate_hz)
    y[40000, 1] = np.nan
    runs = []
    for fast in (True, False):
        mon = Monitor(sig)
        assert mon._tilt_r == 0 and mon._fast_raised
        mon._fast_clear = mon._fast_raised = fast
        mon._h_acc *= 0.5
        mon._h_omni *= 0.5
        ups, latest = [], []
        for s in range(0, len(y), 100):
            ups.append(mon.update(y[s:s + 100], run.t_ns[s:s + 100]))
            if mon.alarm:  # the ranking an open alarm would report now (the drifts: per unit cover)
                latest.append([(h.parameter, h.score, h.drift) for h in mon._open.latest] + [mon._open.peak])
        runs.append((mon, ups, latest))
    (fast, a, la), (slow, b, lb) = runs
    assert len(la) > 3
    _assert_close(la, lb)
    cat = lambda ups, k: np.concatenate([getattr(u.windows, k) for u in ups])  # noqa: E731
    np.testing.assert_array_equal(cat(a, "alarm"), cat(b, "alarm"))
    assert cat(a, "alarm").sum() > 3
    np.testing.assert_allclose(cat(a, "statistic"), cat(b, "statistic"), rtol=1e-12, atol=0)
    np.testing.assert_allclose(cat(a, "scores"), cat(b, "scores"), rtol=1e-9, atol=1e-12)
    ev = lambda ups: [(e.kind, e.t_ns, e.window, e.onset_ns) for u in ups for e in u.events]  # noqa: E731
    assert ev(a) == ev(b) and ev(a)
    _assert_close(fast.summary(0), slow.summary(0))
