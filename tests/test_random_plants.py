"""Seeded random plants: reproducible, and what they were asked for."""

from __future__ import annotations

import numpy as np
import pytest

from svfdi_stream.errors import ConfigError
from svfdi_stream.models.random_plants import BENCHMARK_PLANTS, benchmark_plant, random_plant


def test_same_seed_same_plant_other_seed_other_plant():
    assert random_plant(5).nominal == random_plant(5).nominal
    assert random_plant(5).nominal != random_plant(6).nominal


@pytest.mark.parametrize("modes", ["spread", "clustered"])
def test_modes_lowest_frequency_and_damping_as_asked(modes):
    p = random_plant(7, masses=5, modes=modes, lowest_hz=0.3, damping=0.0015, cross=True)
    md = p.modes()
    f = md.frequency_hz
    gaps = np.diff(f) / f[:-1]
    assert f[0] == pytest.approx(0.3, rel=2e-3) and md.damping_ratio[0] == pytest.approx(0.0015, rel=1e-6)
    if modes == "spread":
        assert 4.0 <= f[-1] / f[0] <= 7.0 and gaps.min() > 0.15
    else:
        assert 0.02 < gaps.min() < 0.08
    assert "kx" in p.parameters and len(p.channels) == 5


def test_benchmark_plants_are_unlike_chain4():
    from svfdi_stream.models.plants import get_plant

    c4 = get_plant("chain4").modes().frequency_hz
    for name in BENCHMARK_PLANTS:
        f = benchmark_plant(name).modes().frequency_hz
        assert benchmark_plant(name).name == name
        assert len(f) != len(c4) or np.max(np.abs(f / c4 - 1)) > 0.1


def test_bad_requests_are_config_errors():
    with pytest.raises(ConfigError):
        random_plant(1, masses=1)
    with pytest.raises(ConfigError):
        random_plant(1, modes="dense")
    with pytest.raises(ConfigError):
        benchmark_plant("nope")
