"""The simulator against closed forms: stationarity, ZOH exactness, noise level, faults, seeding."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_lyapunov
from scipy.signal import cont2discrete

from svfdi_stream.errors import ConfigError
from svfdi_stream.models.plants import get_plant
from svfdi_stream.models.simulate import Fault, discretize, markov_parameters, parse_fault, simulate


def test_zoh_matches_scipy():
    ss = get_plant("paper-coupled").state_space()
    Ad, Bd = discretize(ss, 0.01)
    ref = cont2discrete((ss.A, ss.B, ss.C, ss.D), 0.01, method="zoh")
    np.testing.assert_allclose(Ad, ref[0], atol=1e-14)
    np.testing.assert_allclose(Bd, ref[1], atol=1e-14)
    np.testing.assert_allclose(Ad, expm(ss.A * 0.01), atol=1e-14)


def test_impulse_response_is_the_markov_sequence():
    plant = get_plant("paper-uncoupled")
    sim = simulate(plant, duration_s=5, rate_hz=100, excitation="impulse", snr_db=None)
    Y = markov_parameters(plant, dt=0.01, count=499)
    np.testing.assert_allclose(sim.y[0], 0.0)
    np.testing.assert_allclose(sim.y[1:], Y, rtol=1e-10, atol=1e-14)


def test_ambient_starts_stationary():
    # Output variance of the first samples across seeds equals the long-run variance: no start-up transient.
    plant = get_plant("chain4")
    first = np.array([simulate(plant, duration_s=0.05, seed=s, snr_db=None).y[0] for s in range(400)])
    long = simulate(plant, duration_s=3000, seed=1, snr_db=None).y
    ratio = first.var(0) / long.var(0)
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio


def test_snr_sets_the_noise_level():
    # SNR is relative to the stationary output rms (a single run of a lightly damped plant wanders).
    plant = get_plant("chain4")
    clean = simulate(plant, duration_s=200, seed=3, snr_db=None).y
    noisy = simulate(plant, duration_s=200, seed=3, snr_db=20)
    noise = noisy.y - clean
    ss = plant.state_space()
    Ad, Bd = discretize(ss, 0.01)
    P = solve_discrete_lyapunov(Ad, Bd @ Bd.T)
    stationary_rms = np.sqrt(np.diag(ss.C @ P @ ss.C.T))
    np.testing.assert_allclose(noisy.noise_std, stationary_rms / 10.0, rtol=1e-9)
    np.testing.assert_allclose(noise.std(0), noisy.noise_std, rtol=0.03)
    assert np.all(np.abs(noise.mean(0)) < 4 * noisy.noise_std / np.sqrt(len(noise)))


def test_seeding_is_reproducible_and_local():
    plant = get_plant("chain4")
    a = simulate(plant, duration_s=5, seed=7).y
    np.random.seed(0)  # noqa: NPY002 - global state must not matter
    b = simulate(plant, duration_s=5, seed=7).y
    c = simulate(plant, duration_s=5, seed=8).y
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_abrupt_fault_switches_the_plant_at_onset():
    plant = get_plant("paper-coupled")
    kw = dict(duration_s=30, rate_hz=50, excitation="impulse", snr_db=None, impulse_period_s=10)
    nominal = simulate(plant, **kw).y
    faulty = simulate(plant, fault=Fault("k2", -0.2, onset_s=10.0), **kw).y
    np.testing.assert_array_equal(nominal[:500], faulty[:500])
    assert np.abs(nominal[500:] - faulty[500:]).max() > 1e-3


def test_ramp_fault_is_gradual():
    f = parse_fault("k3:-5%@100s:ramp=50s")
    assert f == Fault("k3", -0.05, 100.0, 50.0)
    np.testing.assert_allclose(f.fraction([50, 100, 125, 150, 300]), [0, 0, 0.5, 1, 1])
    sim = simulate(get_plant("chain4"), duration_s=200, fault=f, seed=2)
    assert sim.truth()["fault"] == f.to_json()


@pytest.mark.parametrize("text", ["k3", "k3:-5%", "k3:-5%@", "k3:five@10s", "k3:-100%@10s"])
def test_bad_fault_text(text):
    with pytest.raises(ConfigError):
        parse_fault(text)


def test_unknown_fault_parameter():
    with pytest.raises(ConfigError, match="unknown parameter"):
        simulate(get_plant("chain4"), duration_s=1, fault=Fault("k9", 0.1, 0.0))


def test_time_stamps_are_integer_ns():
    sim = simulate(get_plant("chain4"), duration_s=1, rate_hz=300)
    assert sim.t_ns.dtype == np.int64 and sim.t_ns[1] == 3333333 and sim.t_ns[-1] == round(299e9 / 300)


def test_several_faults_apply_together():
    plant = get_plant("paper-coupled")
    kw = dict(duration_s=30, rate_hz=50, excitation="impulse", snr_db=None, impulse_period_s=10)
    k2, k3 = Fault("k2", -0.2, onset_s=10.0), Fault("k3", 0.3, onset_s=20.0, ramp_s=4.0)
    both = simulate(plant, fault=[k2, k3], **kw)
    only_k2 = simulate(plant, fault=k2, **kw).y
    np.testing.assert_array_equal(both.y[:1000], only_k2[:1000])  # k3 has not started before 20 s
    assert np.abs(both.y[1000:] - only_k2[1000:]).max() > 1e-3
    only_k3 = simulate(plant, fault=k3, **kw).y
    np.testing.assert_array_equal(both.y[:500], only_k3[:500])  # nor k2 before 10 s
    np.testing.assert_array_equal(simulate(plant, fault=[k3, k2], **kw).y, both.y)  # order does not matter
    assert both.truth()["faults"] == [k2.to_json(), k3.to_json()] and both.truth()["fault"] == k2.to_json()
    assert both.faults == (k2, k3)


def test_several_fault_flags_in_the_cli(tmp_path, capsys):
    from svfdi_stream.cli import main

    out = tmp_path / "two.mcap"
    assert main(["simulate", "--plant", "chain4", "--duration", "60", "--fault", "k2:-5%@20s",
                 "--fault", "k3:+10%@30s:ramp=10s", "--json", "-o", str(out)]) == 0
    truth = __import__("json").loads(capsys.readouterr().out)
    assert [f["parameter"] for f in truth["faults"]] == ["k2", "k3"]
    assert truth["faults"][1] == {"parameter": "k3", "drift": 0.1, "onset_s": 30.0, "ramp_s": 10.0}


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--duration", "600", "--fault", "k3:-5%@2000s"], ["after the end of the 600 s run", "PARAM:+5%@120s"]),
        (["--duration", "60", "--fault", "k3:-5@20s"], ["needs a %", "k3:-5%@20s", "PARAM:+5%@120s"]),
        (["--duration", "60", "--fault", "k3:-0.05@20s"], ["needs a %", "k3:-0.05%@20s"]),
        (["--duration", "60", "--fault", "k3:-5%@20s", "--fault", "k3:+1%@30s"], ["two faults on k3"]),
        (["--duration", "60", "--fault", "k3:-150%@20s"], ["vanish", "PARAM:+5%@120s"]),
    ],
)
def test_fault_spec_errors_show_the_expected_form(tmp_path, capsys, args, needles):
    from svfdi_stream.cli import main

    out = tmp_path / "x.mcap"
    assert main(["simulate", "--plant", "chain4", *args, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--fault" in err
    for n in needles:
        assert n in err, err
    assert not out.exists()
