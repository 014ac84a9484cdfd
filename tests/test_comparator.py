"""Comparator statistics against plain reference formulas; alarm state machine behaviour (seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from svfdi_stream.detect.comparator import AlarmState, Cusum, DirectionalCusum, DirectionalGLR, Omnibus, Thresholded
from svfdi_stream.errors import ConfigError


@pytest.fixture()
def model():
    rng = np.random.default_rng(3)
    d, q = 6, 3
    A = rng.standard_normal((d, d))
    C = A @ A.T + d * np.eye(d)
    return {"mean": rng.standard_normal(d), "P": np.linalg.inv(C), "J": rng.standard_normal((d, q)), "rng": rng}


def test_omnibus_is_the_hotelling_form(model):
    x = model["rng"].standard_normal((20, 6))
    got = Omnibus(mean=model["mean"], precision=model["P"]).update(x)
    want = [float((xi - model["mean"]) @ model["P"] @ (xi - model["mean"])) for xi in x]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_glr_reference_and_drift_recovery(model):
    mu, P, J = model["mean"], model["P"], model["J"]
    g = DirectionalGLR(mean=mu, precision=P, directions=J)
    x = model["rng"].standard_normal((10, 6))
    got = g.update(x)
    for i, xi in enumerate(x):
        e = xi - mu
        ref = [float((J[:, j] @ P @ e) ** 2 / (J[:, j] @ P @ J[:, j])) for j in range(3)]
        assert got[i] == pytest.approx(max(ref), rel=1e-12)
    # noise-free drift along direction 1: largest GLR there, drift estimate exact
    xs = mu + (-0.05) * J[:, 1]
    g.update(xs)
    assert int(np.argmax(g.last_glr[0])) == 1
    assert g.last_drift[0, 1] == pytest.approx(-0.05, rel=1e-10)
    np.testing.assert_allclose(g.standardised(xs) ** 2, g.last_glr, rtol=1e-10)


def test_cusum_reference():
    rng = np.random.default_rng(4)
    s = rng.chisquare(3, 200)
    s[120:] += 4.0
    c = Cusum(source=None, center=3.0, spread=2.0, k=0.5)
    got = c.update_values(s)
    ref, v, last = [], 0.0, -1
    for i, si in enumerate(s):
        v = max(0.0, v + (si - 3.0) / 2.0 - 0.5)
        last = i if v == 0 else last
        ref.append(v)
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    assert c.last_reset == last
    assert got[150:].min() > got[:120].max()


def test_directional_cusum_sees_a_persistent_drift_of_either_sign():
    rng = np.random.default_rng(5)
    z = rng.standard_normal((300, 3))
    z[200:, 2] -= 1.5  # a small persistent shift: a single window rarely exceeds 3 sigma
    dc = DirectionalCusum(scale=np.ones(3), k=0.5)
    out = dc.update(z)
    assert out[:200].max() < 10 < out[-1]
    assert dc.argmax == 3 + 2  # the negative sum of direction 2
    assert 190 <= dc.reset_window[dc.argmax] <= 215
    # reference for one component
    v, ref = 0.0, []
    for row in z:
        v = max(0.0, v - row[2] - 0.5)
        ref.append(v)
    dc2 = DirectionalCusum(scale=np.ones(3), k=0.5)
    dc2.update(z)
    assert dc2.value[5] == pytest.approx(ref[-1])


def test_thresholding_wraps_any_statistic(model):
    om = Omnibus(mean=model["mean"], precision=model["P"])
    th = Thresholded(statistic=om, threshold=12.0)
    x = model["rng"].standard_normal((50, 6)) * 2
    s, exceeds = th.update(x)
    np.testing.assert_array_equal(exceeds, s >= 12.0)
    with pytest.raises(ConfigError):
        Thresholded(statistic=om, threshold=float("nan"))


def test_alarm_state_hysteresis_and_minimum_duration():
    st = AlarmState(raise_windows=2, clear_windows=3, clear_ratio=0.7)
    seq = [1.5, 0.2, 1.2, 0.9, 1.1, 1.3, 0.8, 0.6, 0.5, 0.9, 0.6, 0.6, 0.6, 2.0]
    events = [(i, st.step(r)) for i, r in enumerate(seq)]
    kinds = [(i, e) for i, e in events if e]
    # isolated spikes do not raise; 1.1, 1.3 raises; 0.8 is between clear and raise and holds;
    # 0.6 0.5 then 0.9 restarts the clear count; three below 0.7 clear
    assert kinds == [(5, "raised"), (12, "cleared")]
    assert not st.active


@pytest.mark.parametrize("kw", [{"raise_windows": 0}, {"clear_windows": 0}, {"clear_ratio": 1.5}])
def test_alarm_state_validation(kw):
    with pytest.raises(ConfigError):
        AlarmState(**kw)


def test_shape_validation(model):
    with pytest.raises(ConfigError):
        Omnibus(mean=np.zeros(3), precision=np.eye(4))
    with pytest.raises(ConfigError):
        DirectionalGLR(mean=np.zeros(3), precision=np.eye(3), directions=np.zeros((3, 1)))
    with pytest.raises(ConfigError):
        Omnibus(mean=np.zeros(3), precision=np.eye(3)).update(np.zeros((2, 4)))
    with pytest.raises(ConfigError):
        DirectionalCusum(scale=np.array([1.0, 0.0]))


def test_an_accumulating_statistic_raises_at_once():
    st = AlarmState(raise_windows=2)
    assert st.step(1.2) is None  # one window of a per-window statistic is not enough
    st2 = AlarmState(raise_windows=2)
    assert st2.step(1.2, sustained=True) == "raised"  # a CUSUM's build-up is its own minimum duration
    st3 = AlarmState(raise_windows=2)
    assert st3.step(0.9, sustained=True) is None
