"""Nominal variation: the nuisance subspace, the condition-indexed reference, and the monitor on top of them.

End to end on chain4 at 20 Hz under a compressed (3 h) temperature cycle of ±8 °C with weather, springs
-0.4 %/°C: learn on one seeded cycle (seed 101), then a fresh cycle (seed 102) raises no alarm and a 5 %
k3 drop (seed 105) is found within 10 min with k3 first; the same seed without the cycle is the control.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from svfdi_stream.cli import main
from svfdi_stream.detect.monitor import NOMINAL, Monitor
from svfdi_stream.detect.nuisance import ConditionWindows, NominalVariation, moving_average, project_precision
from svfdi_stream.detect.signature import Signature
from svfdi_stream.models.environment import parse_environment
from svfdi_stream.models.plants import get_plant
from svfdi_stream.models.simulate import parse_fault, simulate

CYCLE = "daily=8,period=3,walk=0.3,tau=1,record=T"


# ------------------------------------------------------------------ the pieces, against plain definitions
def test_moving_average_is_the_mean_of_the_rows_around():
    X = np.random.default_rng(0).standard_normal((50, 3))
    got = moving_average(X, 7)
    for i in range(50):
        lo, hi = max(0, i - 3), min(50, i - 3 + 7)
        np.testing.assert_allclose(got[i], X[lo:hi].mean(axis=0), atol=1e-12)


def test_projected_precision_profiles_out_the_nuisance_amplitude():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((6, 6))
    P = A @ A.T + 6 * np.eye(6)
    N = rng.standard_normal((6, 2))
    e = rng.standard_normal(6)
    L = np.linalg.cholesky(P)  # min_a (e - N a)ᵀ P (e - N a) by least squares in P's metric
    a = np.linalg.lstsq(L.T @ N, L.T @ e, rcond=None)[0]
    r = e - N @ a
    Pp = project_precision(P, N)
    assert e @ Pp @ e == pytest.approx(r @ P @ r, rel=1e-10)
    np.testing.assert_allclose(Pp @ N, 0.0, atol=1e-10)


def _slow_features(rng, n=3000, d=40, amplitude=3.0):
    t = np.arange(n)
    noise = rng.standard_normal((n, d))
    direction = rng.standard_normal(d)
    direction /= np.linalg.norm(direction)
    slow = amplitude * np.sin(2 * np.pi * t / 1000)[:, None] * direction
    return noise, slow, direction


def test_fit_finds_the_one_slow_direction_and_nothing_in_stationary_or_short_data():
    rng = np.random.default_rng(2)
    noise, slow, direction = _slow_features(rng)
    nv = NominalVariation.fit([noise + slow], run=1, hop_s=10.0)
    assert nv.rank == 1
    assert abs(nv.N[:, 0] @ direction) > 0.99
    assert NominalVariation.fit([noise], run=1, hop_s=10.0).rank == 0
    short = NominalVariation.fit([(noise + slow)[:300]], run=1, hop_s=10.0)  # 300 windows of 10 s: 50 min
    assert short.rank == 0 and not short.active and "too little" in short.describe()


def test_condition_reference_removes_a_smooth_function_and_continues_linearly_beyond_the_range():
    rng = np.random.default_rng(3)
    c = np.linspace(5, 25, 2000)[:, None]
    b1, b2 = rng.standard_normal(8), rng.standard_normal(8)
    z = (c - c.mean()) / c.std()
    X = 5.0 + z * b1 + 0.3 * z ** 2 * b2 + 0.01 * rng.standard_normal((2000, 8))
    nv = NominalVariation.fit([X], conditions=[c], names=("T",), run=1, hop_s=10.0, subspace=False)
    resid = X - nv.offset(c)
    assert np.abs(resid - resid.mean(axis=0)).max() < 0.06
    edge, beyond = nv.offset(np.array([[25.0]])), nv.offset(np.array([[30.0]]))
    slope = (nv.offset(np.array([[25.0]])) - nv.offset(np.array([[24.999]]))) / 0.001
    np.testing.assert_allclose(beyond - edge, slope * 5, rtol=1e-3, atol=1e-6)  # the tangent at 25 °C
    bend = 0.3 * (5 / c.std()) ** 2 * b2  # what the parabola would add on top of its tangent
    assert np.abs(bend).max() > 0.1


def test_the_condition_directions_are_rejected_unless_asked_not_to():
    rng = np.random.default_rng(3)
    c = np.linspace(5, 25, 2000)[:, None]
    X = (c - 15) / 6 * rng.standard_normal(8) + 0.01 * rng.standard_normal((2000, 8))
    kw = dict(conditions=[c], names=("T",), run=1, hop_s=10.0, subspace=False)
    on, off = NominalVariation.fit([X], **kw), NominalVariation.fit([X], reject_conditions=False, **kw)
    assert on.rank == 2 and off.rank == 0 and off.active  # the reference still follows T
    np.testing.assert_allclose(off.offset(c), on.offset(c))
    again = NominalVariation.from_json(json.loads(json.dumps(off.to_json())), d=8)
    assert not again.reject_conditions and again.rank == 0 and "rejected" not in again.describe()


def test_poles_of_one_smeared_mode_are_one_mode():
    from svfdi_stream.detect.modal import pole_groups

    a, b = np.array([1.0, 0.5, -0.2]), np.array([0.1, -0.4, 1.0])
    shapes = np.array([a, a * 1.01 + 0.01, b, a]) / np.linalg.norm([a, a, b, a], axis=1)[:, None]
    # 0.60 and 0.61 Hz with one shape: one mode; 0.62 Hz with another shape: its own; 0.9 Hz: too far
    assert pole_groups(np.array([0.60, 0.61, 0.62, 0.90]), shapes) == [[0, 1], [2], [3]]


def test_condition_windows_stream_as_one_block():
    c = np.random.default_rng(4).standard_normal((1000, 2))
    ends = np.arange(99, 1000, 37)
    whole = ConditionWindows(channels=2, span=100).update(c, ends)
    np.testing.assert_allclose(whole, np.array([c[e - 99:e + 1].mean(axis=0) for e in ends]), atol=1e-12)
    cw = ConditionWindows(channels=2, span=100)
    parts = [cw.update(c[a:a + 130], ends[(ends >= a) & (ends < a + 130)] - a) for a in range(0, 1000, 130)]
    np.testing.assert_allclose(np.vstack(parts), whole, atol=1e-12)


def test_explained_share_is_high_along_the_nuisance_and_low_across():
    rng = np.random.default_rng(5)
    A = rng.standard_normal((10, 10))
    P = A @ A.T + 10 * np.eye(10)
    N = rng.standard_normal((10, 1))
    nv = NominalVariation(N=N)
    across = rng.standard_normal(10)
    across -= N[:, 0] * (N[:, 0] @ P @ across) / (N[:, 0] @ P @ N[:, 0])  # P-orthogonal to N
    assert nv.explained(3 * N[:, 0] + 0.1 * across, P) > 0.9
    assert nv.explained(across, P) < 1e-9


# ------------------------------------------------------------------ end to end on a temperature cycle
@pytest.fixture(scope="module")
def cycle():
    plant = get_plant("chain4")
    learn = simulate(plant, duration_s=10800, rate_hz=20, seed=101, environment=parse_environment(CYCLE))
    options = {"model": plant, "model_options": {"parameters": ["k1", "k2", "k3", "k4"], "duration_s": 900}}
    return {
        "plant": plant,
        "condition": Signature.learn(learn.y, rate_hz=20, channels=learn.channels, conditions=("T",), **options),
        "projection": Signature.learn(learn.y[:, :4], rate_hz=20, channels=learn.channels[:4], **options),
    }


def _replay(signature, y):
    monitor = Monitor(signature)
    t_ns = np.arange(len(y), dtype=np.int64) * 50_000_000
    for a in range(0, len(y), 5000):
        monitor.update(y[a:a + 5000], t_ns[a:a + 5000])
    return monitor.summary(0)


def test_the_signatures_hold_what_they_learned(cycle):
    cond, proj = cycle["condition"], cycle["projection"]
    assert cond.conditions == ("T",) and cond.monitored == ("q1", "q2", "q3", "q4")
    assert proj.conditions == () and proj.variation.rank == 1  # one direction: the temperature's
    for sig in (cond, proj):
        again = Signature.from_json(json.loads(sig.dumps()))
        np.testing.assert_allclose(again.precision, sig.precision, rtol=1e-9, atol=1e-9)
    P = np.linalg.inv(np.asarray(proj.stats["covariance"]))
    N = proj.variation.N
    assert np.abs(proj.precision @ N).max() < 1e-6 * np.abs(P @ N).max()


@pytest.mark.parametrize("kind", ["condition", "projection"])
def test_a_fresh_cycle_adds_no_alarm_and_a_spring_drop_raises_one(cycle, kind):
    # the environment leaves the forces and the noise of a seed unchanged, so the same seed without the
    # cycle is the control: the cycle must add no alarm to what those forces and noise give anyway (the
    # occasional ordinary false alarm of a 3 h run is the base calibration's, at 1 per 24 h targeted)
    sig = cycle[kind]
    plant = cycle["plant"]
    cols = slice(None) if sig.conditions else slice(0, 4)
    fresh = simulate(plant, duration_s=10800, rate_hz=20, seed=102, environment=parse_environment(CYCLE))
    still = simulate(plant, duration_s=10800, rate_hz=20, seed=102, environment=parse_environment("record=T"))
    assert len(_replay(sig, fresh.y[:, cols])["alarms"]) <= min(1, len(_replay(sig, still.y[:, cols])["alarms"]))
    drop = simulate(plant, duration_s=2700, rate_hz=20, seed=105, environment=parse_environment(CYCLE),
                    fault=parse_fault("k3:-5%@1800s"))
    alarms = _replay(sig, drop.y[:, cols])["alarms"]
    assert len(alarms) == 1 and 1800 < alarms[0]["raised_s"] < 1800 + 600
    assert alarms[0]["isolation_at_raise"][0]["parameter"] == "k3"
    latest = alarms[0]["isolation"][0]  # the estimate on every window since the onset, at the end
    assert latest["parameter"] == "k3" and -0.065 < latest["drift"] < -0.035
    assert alarms[0]["nominal_variation"] < 0.5


def test_an_alarm_along_nominal_variation_says_so(cycle):
    # a k3 drop against a signature whose "nominal variation" is the k3 direction itself: the tests keep the
    # unprojected precision (cached before the variation is attached) so the alarm is raised, and the
    # isolation must then say that nominal variation explains it rather than blame k3
    learned = cycle["projection"]
    sig = Signature.from_json(json.loads(learned.dumps()))
    _ = sig.precision
    k3 = sig.directions.parameters.index("k3")
    sig.variation = NominalVariation(N=sig.directions.J[:, [k3]])
    drop = simulate(cycle["plant"], duration_s=2700, rate_hz=20, seed=105, fault=parse_fault("k3:-5%@1800s"))
    alarms = _replay(sig, drop.y[:, :4])["alarms"]
    assert alarms and alarms[0]["nominal_variation"] > 0.5
    assert alarms[0]["isolation"][0]["parameter"] == NOMINAL  # the ranking since the onset, at the end
    first_at_raise = alarms[0]["isolation_at_raise"][0]["parameter"]
    assert (first_at_raise == NOMINAL) == (alarms[0]["nominal_variation_at_raise"] > 0.5)
    assert _replay(learned, drop.y[:, :4])["alarms"][0]["isolation_at_raise"][0]["parameter"] == "k3"


def test_cli_learn_with_a_condition_channel_then_replay_ros2_arrays(tmp_path, capsys):
    day, drop = tmp_path / "day.mcap", tmp_path / "drop.mcap"
    common = ["simulate", "--plant", "chain4", "--rate", "20", "--encoding", "ros2-array"]
    assert main([*common, "--duration", "10800", "--seed", "101", "--environment", CYCLE, "-o", str(day)]) == 0
    assert main([*common, "--duration", "2700", "--seed", "106", "--environment", CYCLE + ",start=1",
                 "--fault", "k2:-5%@1800s", "-o", str(drop)]) == 0
    sig = tmp_path / "sig.json"
    assert main(["learn", str(day), "--condition", "T", "--model", "chain4", "--parameters", "k1,k2,k3,k4",
                 "--model-duration", "900", "-o", str(sig)]) == 0
    assert "quadratic function of T" in capsys.readouterr().out
    assert main(["replay", str(drop), "--signature", str(sig), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["alarms"] and summary["alarms"][0]["isolation_at_raise"][0]["parameter"] == "k2"
    assert 1800 < summary["first_alarm_s"] < 2400
    assert main(["learn", str(day), "--condition", "X", "-o", str(sig)]) == 2
    assert "--condition" in capsys.readouterr().err


@pytest.mark.parametrize("edit, field", [(lambda nv: nv.update(conditions=["X"]), "nominal_variation.conditions"),
                                         (lambda nv: nv.update(N=[[1.0]]), "nominal_variation.N"),
                                         (lambda nv: nv.update(spread=[0.0]), "nominal_variation.spread"),
                                         (lambda nv: nv.update(reject_conditions="yes"),
                                          "nominal_variation.reject_conditions")])
def test_a_damaged_nominal_variation_block_is_named_on_load(cycle, tmp_path, edit, field):
    from svfdi_stream.errors import SignatureError

    doc = json.loads(cycle["condition"].dumps())
    edit(doc["nominal_variation"])
    path = tmp_path / "sig.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(SignatureError, match=field.replace(".", r"\.")):
        Signature.load(path)
    (tmp_path / "ok.json").write_text(cycle["condition"].dumps())
    assert Signature.load(tmp_path / "ok.json").conditions == ("T",)
