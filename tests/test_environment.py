"""The simulator's environment: a temperature cycle with weather that moves the parameters, as a channel too."""

from __future__ import annotations

import json

import numpy as np
import pytest

from svfdi_stream.cli import main
from svfdi_stream.errors import ConfigError
from svfdi_stream.io.source import Recording, SampleBlock
from svfdi_stream.models.environment import Environment, parse_environment
from svfdi_stream.models.plants import get_plant
from svfdi_stream.models.simulate import parse_fault, simulate


def test_parse_reads_every_key():
    env = parse_environment("mean=12,daily=8,peak=14h,start=6,period=3,walk=0.5,tau=2,"
                            "coef=springs:-0.4%,coef=d*:+1%,record=T,noise=0.05,step=5s")
    assert env == Environment(mean_c=12, daily_c=8, peak_h=14, start_h=6, period_h=3, walk_c=0.5, tau_h=2,
                              coefficients=(("springs", -0.004), ("d*", 0.01)), record="T",
                              sensor_noise_c=0.05, step_s=5)
    assert parse_environment("daily=8").coefficients == (("springs", -0.004),)


@pytest.mark.parametrize("spec, word", [("daily", "KEY=VALUE"), ("hot=3", "unknown"), ("daily=x", "value"),
                                        ("coef=-0.4%", "value"), ("walk=-1", ">= 0"), ("step=0", "positive"),
                                        ("record=a,b", "KEY=VALUE")])
def test_bad_specs_are_refused_with_the_option(spec, word):
    with pytest.raises(ConfigError, match=word) as err:
        parse_environment(spec)
    assert err.value.field == "--environment"


def test_the_cycle_peaks_at_its_hour_and_the_weather_is_stationary_and_seeded():
    env = Environment(mean_c=15, daily_c=8, peak_h=15, start_h=0)
    t = np.arange(0, 86400, 60.0)
    T = env.temperature(t, seed=0, duration_s=86400)
    assert t[np.argmax(T)] == 15 * 3600 and T.max() == pytest.approx(23) and T.min() == pytest.approx(7)
    walk = Environment(daily_c=0, walk_c=0.5, tau_h=0.5)
    w = walk.temperature(np.arange(0, 40 * 86400, 600.0), seed=3, duration_s=40 * 86400) - 15
    assert 0.4 < w.std() < 0.6 and abs(w.mean()) < 0.1
    again = walk.temperature(np.arange(0, 86400, 600.0), seed=3, duration_s=40 * 86400) - 15
    np.testing.assert_array_equal(again, w[:144])
    other = walk.temperature(np.arange(0, 86400, 600.0), seed=4, duration_s=40 * 86400) - 15
    assert not np.allclose(other, again)


def test_parameters_follow_the_temperature_and_the_fault_acts_on_top():
    plant = get_plant("chain4")
    env = Environment(daily_c=8, peak_h=0.5, start_h=0, period_h=1, coefficients=(("k*", -0.004),), step_s=60)
    dt = 0.05
    base = [(0, 36000, None), (36000, 72000, plant.drifted("k3", -0.05))]
    pieces = env.pieces(plant, base, dt=dt, seed=0, duration_s=3600)
    assert [b - a for a, b, _ in pieces] == [1200] * 60  # 60 s pieces, split at the fault too
    nominal = plant.values()
    for a, b, values in pieces:
        T = env.temperature(np.array([(a + b) / 2 * dt]), seed=0, duration_s=3600)[0]
        fault = 0.95 if a >= 36000 else 1.0
        for k in ("k1", "k2", "k3", "k4"):
            want = nominal[k] * (fault if k == "k3" else 1.0) * (1 - 0.004 * (T - 15))
            assert values[k] == pytest.approx(want, rel=1e-12)
        assert values["m2"] == nominal["m2"] and values["d3"] == nominal["d3"]
    with pytest.raises(ConfigError, match="matches no parameter"):
        Environment(coefficients=(("x*", 0.01),)).coefficients_for(plant)


def test_an_environment_that_moves_nothing_leaves_the_run_unchanged():
    plant = get_plant("chain4")
    plain = simulate(plant, duration_s=120, rate_hz=20, seed=5, fault=parse_fault("k2:-5%@60s"))
    still = simulate(plant, duration_s=120, rate_hz=20, seed=5, fault=parse_fault("k2:-5%@60s"),
                     environment=Environment(daily_c=0, record="T", sensor_noise_c=0.0))
    np.testing.assert_allclose(still.y[:, :4], plain.y, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(still.y[:, 4], 15.0)
    assert still.channels == (*plant.channels, "T") and still.truth()["environment"]["record"] == "T"


def test_a_warm_afternoon_lowers_the_frequencies():
    # springs -0.4 %/°C: 8 °C warmer scales every stiffness by 0.968, every frequency by its square root
    plant = get_plant("chain4")
    env = Environment(daily_c=8, peak_h=15, start_h=15, coefficients=(("springs", -0.004),), step_s=10)
    (_, _, warm), = env.pieces(plant, [(0, 200, None)], dt=0.05, seed=0, duration_s=10)
    ratio = plant.modes(warm).frequency_hz / plant.modes().frequency_hz
    np.testing.assert_allclose(ratio, np.sqrt(1 - 0.004 * 8), rtol=2e-4)


def test_cli_writes_the_temperature_beside_the_outputs_as_ros2_arrays(tmp_path, capsys):
    out = tmp_path / "day.mcap"
    assert main(["simulate", "--plant", "chain4", "--rate", "20", "--duration", "600", "--seed", "2",
                 "--environment", "daily=8,walk=0.5,record=T,start=15", "--fault", "k3:-5%@300s",
                 "--encoding", "ros2-array", "--json", "-o", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["environment"]["daily_c"] == 8 and summary["fault"]["parameter"] == "k3"
    rec = Recording(str(out))
    assert rec.channels == ("q1", "q2", "q3", "q4", "T")
    y = np.vstack([b.y for b in rec.blocks() if isinstance(b, SampleBlock)])
    assert y.shape == (12000, 5) and 21 < y[:, 4].mean() < 25  # near the 23 °C afternoon peak


def test_cli_bad_environment_exits_2_with_one_line(tmp_path, capsys):
    code = main(["simulate", "--plant", "chain4", "--environment", "daily=8,coef=z*:1%", "-o",
                 str(tmp_path / "x.mcap")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--environment" in err[0] and "z*" in err[0]
