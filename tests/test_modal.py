"""Model-free modal directions and the accumulated GLR's calibration, on seeded chain4 runs.

Seeds: nominal 31 (1 h), k3 -10 % 32, nominal 41 (1 h) and fresh nominal 42 (8 h). The realised
false-alarm rate is checked at a target of 2 per hour (so that 8 h hold enough alarms to compare: the
1-per-24-h figures need days of data and are in benchmarks/detection.py --carry).
"""

from __future__ import annotations

import numpy as np
import pytest

from svfdi_stream.detect.accumulate import power_diagnostics
from svfdi_stream.detect.monitor import Monitor
from svfdi_stream.detect.signature import Signature
from svfdi_stream.models.environment import parse_environment
from svfdi_stream.models.plants import get_plant
from svfdi_stream.models.simulate import Fault, simulate

PLANT = get_plant("chain4")


@pytest.fixture(scope="module")
def modal_sig() -> Signature:
    nom = simulate(PLANT, duration_s=3600, seed=31)
    return Signature.learn(nom.y, rate_hz=100.0, channels=nom.channels, surrogate_hours=2)


def test_modes_identified_from_nominal_data(modal_sig):
    true = PLANT.modes().frequency_hz
    assert modal_sig.directions is None and modal_sig.modal is not None
    f = modal_sig.modal.frequency_hz
    assert len(f) == len(true) and np.allclose(f, true, rtol=0.01)
    assert modal_sig.thresholds["tests"]["accumulated"]["basis"] == "modal"


def test_an_alarm_names_the_moved_mode(modal_sig):
    # k3 -10 % moves mode 3 most (-2.7 %; modes 1, 2 by -1.3, -1.0 %, mode 4 by -0.1 %)
    run = simulate(PLANT, duration_s=900, seed=32, fault=Fault("k3", -0.10, 200.0))
    mon = Monitor(modal_sig)
    up = mon.update(run.y, run.t_ns)
    raised = [e for e in up.events if e.kind == "raised"]
    assert raised and raised[0].t_ns >= 200e9
    a = mon.summary(0)["alarms"][0]
    assert a["isolation"] == [] and a["modes"][0]["mode"] == 3 and a["modes_at_raise"]
    assert a["modes"][0]["frequency_shift"] < 0
    assert set(a["modes"][0]) == {"mode", "frequency_hz", "frequency_shift", "damping_shift", "score"}
    assert raised[0].modes and raised[0].modes[0].mode == a["modes_at_raise"][0]["mode"]


def test_modes_reach_the_output_recording_and_its_log(modal_sig, tmp_path):
    from svfdi_stream.io.output import OutputRecording, read_output
    from svfdi_stream.sinks.foxglove import alarm_text

    run = simulate(PLANT, duration_s=900, seed=32, fault=Fault("k3", -0.10, 200.0))
    up = Monitor(modal_sig).update(run.y, run.t_ns)
    raised = [e for e in up.events if e.kind == "raised"][0]
    path = tmp_path / "out.mcap"
    with OutputRecording(path, channels=PLANT.channels, rank=modal_sig.config.rank,
                         hankel_rank=up.windows.hankel_sigma.shape[1]) as out:
        out.on_windows(up.windows)
        out.on_event(raised)
    got = read_output(path)
    assert got.alarms[0].modes == raised.modes
    text = f"mode {raised.modes[0].mode} ({raised.modes[0].frequency_hz:.3g} Hz)"
    assert text in got.log[0]["message"] and text in alarm_text(raised)


def test_learn_warns_with_numbers_when_a_change_would_be_slow(modal_sig):
    info = modal_sig.thresholds["tests"]["accumulated"]
    from svfdi_stream.detect.accumulate import AccumulatedGLR, whitening

    W = whitening(modal_sig.modal.J, modal_sig.precision, AccumulatedGLR.from_json(info["test"]).groups)
    quick = power_diagnostics(modal_sig.config, info, W, None, modal_sig.modal, warn_s=1e9)["power"]
    assert quick["warnings"] == []
    slow = power_diagnostics(modal_sig.config, info, W, None, modal_sig.modal, warn_s=0.0)["power"]
    assert len(slow["warnings"]) == modal_sig.modal.modes
    times = slow["time_to_detect_s"]["per_mode"]
    for w, (mode, t) in zip(slow["warnings"], times.items(), strict=True):
        assert mode in w and "would help" in w and (t is None or f"{t:.0f} s" in w)
    assert "warning:" not in modal_sig.describe() or modal_sig.diagnostics["power"]["warnings"]


def test_realised_false_alarm_rate_is_within_a_factor_two_of_the_target():
    """The fitted tail gives the target rate within a factor two at its point estimate; the threshold the
    signature uses, an upper confidence bound of it (calibration.py), can only give fewer alarms."""
    import copy

    nom = simulate(PLANT, duration_s=3600, seed=41)
    sig = Signature.learn(nom.y, rate_hz=100.0, channels=nom.channels, false_alarms_per_hour=2.0,
                          surrogate_hours=6)
    fresh = simulate(PLANT, duration_s=8 * 3600, seed=42)

    def alarms(signature) -> int:
        mon = Monitor(signature)
        mon.update(fresh.y, fresh.t_ns)
        return len(mon.summary(0)["alarms"])

    point = copy.copy(sig)
    point.thresholds = copy.deepcopy(sig.thresholds)
    bounded = [t for t in point.thresholds["tests"].values() if "point_estimate" in t]
    assert bounded, "no test's threshold is an upper bound"
    for t in bounded:
        assert t["threshold"] >= t["point_estimate"]
        t["threshold"] = t["point_estimate"]
    at_point, used = alarms(point), alarms(sig)
    assert 8 <= at_point <= 32, at_point  # 16 expected in 8 h
    assert used <= at_point, (used, at_point)


def test_rank_modes_keeps_its_normal_equations_per_precision():
    """The joint fit's operator is kept between calls, but only for the precision it came from; the fit is
    least squares in the directions the precision tests (all of them for a full-rank one, the complement of
    the rejected ones for a projected one), and the mode whose frequency fell most, in units of the fit's
    scale, comes first."""
    import numpy as np

    from svfdi_stream.detect.modal import ModalDirections, rank_modes
    from svfdi_stream.detect.nuisance import project_precision

    rng = np.random.default_rng(7)
    d, n = 12, 3
    modal = ModalDirections(np.array([0.3, 0.6, 0.9]), np.full(n, 0.005), rng.standard_normal((d, 2 * n)),
                            rng.standard_normal((d, 2 * n)), "test")
    A = rng.standard_normal((d, d))
    N = rng.standard_normal((d, 2))
    P1, P2 = A @ A.T + d * np.eye(d), np.eye(d)
    P3 = project_precision(P1, N)
    e = modal.Jp @ np.array([-0.1, 0.0, -2.0, 0.1, -0.5, 0.0]) + 0.01 * rng.standard_normal(d)

    def plain(Q):  # least squares of e on Jp in the metric Q, from the definition
        G = modal.Jp.T @ Q @ modal.Jp
        G = G + 1e-9 * np.trace(G) / G.shape[0] * np.eye(G.shape[0])
        return np.linalg.solve(G, modal.Jp.T @ Q @ e), np.linalg.inv(G)

    Q3 = np.eye(d) - N @ np.linalg.solve(N.T @ N, N.T)  # the projector off the rejected directions
    for P, Q in ((P1, np.eye(d)), (P1, np.eye(d)), (P2, np.eye(d)), (P3, Q3), (P1, np.eye(d))):
        got = rank_modes(modal, P, e)  # the second P1 from the cache, the others recomputed
        theta, Gi = plain(Q)
        z = theta[0::2] / np.sqrt(np.diag(Gi)[0::2])  # each frequency shift in units of its fit's scale
        assert [m.mode for m in got] == (np.argsort(z) + 1).tolist()
        by_mode = {m.mode: m for m in got}
        assert np.allclose([by_mode[i + 1].frequency_shift for i in range(n)], theta[0::2], rtol=1e-8, atol=1e-10)
        assert np.allclose([by_mode[i + 1].damping_shift for i in range(n)], theta[1::2], rtol=1e-8, atol=1e-10)
        assert np.allclose([by_mode[i + 1].score for i in range(n)], (z.max() - z) / (z.max() - z).sum())
    assert got[0].mode == 2 and got[-1].mode == 1


def test_shape_directions_keep_a_spring_drop_visible_past_a_rejected_uniform_stiffness_change():
    # a temperature that scales every spring alike moves the features along the sum of the four spring
    # directions (to first order); once that is rejected, the frequency and damping directions keep little
    # of one spring's drop (it moves the frequencies mostly along that same uniform shift), the mode-shape
    # directions much more: a uniform change leaves the shapes, a local one turns them
    from svfdi_stream.detect.nuisance import project_precision

    nom = simulate(PLANT, duration_s=3600, rate_hz=20, seed=31)
    sig = Signature.learn(nom.y, rate_hz=20, channels=nom.channels, model=PLANT, modal_shapes=True,
                          surrogate_hours=0, model_options={"parameters": ["k1", "k2", "k3", "k4"],
                                                            "duration_s": 900})
    modal, J = sig.modal, sig.directions.J
    assert modal.modes == 4 and modal.per_mode == 5  # frequency, damping, the other three modes' shapes
    P = project_precision(np.linalg.inv(np.asarray(sig.stats["covariance"])), J.sum(axis=1, keepdims=True))

    def captured(A, a):  # the share of a's P-energy in the span of A's columns
        PA = P @ A
        return float(a @ PA @ np.linalg.solve(A.T @ PA, PA.T @ a)) / float(a @ P @ a)

    fd = [c for i in range(modal.modes) for c in modal.columns(i)[:2]]
    for j, name in enumerate(sig.directions.parameters):
        with_shapes, without = captured(modal.J, J[:, j]), captured(modal.J[:, fd], J[:, j])
        assert with_shapes > 0.5 and with_shapes > 2 * without, (name, with_shapes, without)


@pytest.mark.parametrize("spring, moved", [("k1", 4), ("k4", 2)])
def test_the_mode_a_drop_moves_most_is_named_first_under_a_temperature_cycle(cond_modal_sig, spring, moved):
    # chain4 under a compressed (1 h) ±8 °C cycle, every spring -0.4 %/°C, T a condition channel, no model:
    # k1 -5 % moves mode 4 by -1.62 % (the others -0.46, -0.30, -0.18 %), k4 -5 % mode 2 by -1.38 % (mode 3
    # -0.95 %). The share of the deviation a mode's frequency and damping columns explain (the ranking before)
    # named mode 3 for k1 on this seed; on seeds 52-54 it named the most moved mode at the raise in 1 of 6, the
    # falls in 5 of 6 (the sixth, k1 on seed 54: mode 1, the second most moved) and at the end of the run 6 of 6
    sig, env = cond_modal_sig
    true = PLANT.modes().frequency_hz
    run = simulate(PLANT, duration_s=1500, rate_hz=20, seed=52, environment=parse_environment(env + ",start=0.3"),
                   fault=Fault(spring, -0.05, 600.0))
    mon = Monitor(sig)
    mon.update(run.y, run.t_ns)
    after = [a for a in mon.summary(0)["alarms"] if a["raised_s"] >= 600]
    assert after, "the drop was not detected"
    for modes in (after[0]["modes_at_raise"], after[0]["modes"]):
        assert np.argmin(np.abs(true - modes[0]["frequency_hz"])) + 1 == moved, modes


@pytest.fixture(scope="module")
def cond_modal_sig():
    env = "daily=8,period=1,coef=springs:-0.4%,record=T"
    nom = simulate(PLANT, duration_s=4 * 3600, rate_hz=20, seed=51, environment=parse_environment(env))
    sig = Signature.learn(nom.y, rate_hz=20, channels=nom.channels, conditions=("T",), surrogate_hours=1)
    assert sig.modal is not None and sig.modal.modes == 4 and sig.variation is not None
    return sig, env
