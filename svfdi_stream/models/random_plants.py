"""Seeded random mass-spring-damper plants unlike the presets, for tests and benchmarks.

Detection tuned on one plant (chain4) need not carry to others; these generators draw plants the
project did not design. :func:`random_plant` draws n masses (log-uniform over a decade), springs to ground
and between neighbours (log-uniform), optionally a cross spring that skips a mass, and dampers
proportional to their springs with a random factor (stiffness-proportional damping, so the damping ratio
grows with frequency, times the random scatter); the whole plant is then rescaled in time so that its
lowest mode sits at ``lowest_hz`` and its dampers so that the lowest mode's damping ratio is
``damping``. ``modes`` asks for spread modes (highest / lowest 4-7, neighbours ≥ 15 % apart) or clustered
ones (two modes within 2-8 % of each other); draws are repeated, from the same seeded generator, until
the request is met.

>>> p = random_plant(1, modes="clustered")
>>> f = p.modes().frequency_hz
>>> bool(abs(f[0] - 0.25) < 1e-3) and bool(np.min(np.diff(f) / f[:-1]) < 0.08)
True
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from svfdi_stream.errors import ConfigError
from svfdi_stream.models.plants import GROUND, Element, Plant, Sensor

__all__ = ["random_plant", "BENCHMARK_PLANTS"]

#: the random plants the detection benchmark uses (name → keyword arguments of :func:`random_plant`)
BENCHMARK_PLANTS = {
    "rand-spread": {"seed": 11, "masses": 4, "modes": "spread", "lowest_hz": 0.25, "damping": 0.0015},
    "rand-clustered": {"seed": 23, "masses": 5, "modes": "clustered", "lowest_hz": 0.3, "damping": 0.002,
                       "cross": True},
}


def _spread_ok(f: np.ndarray, kind: str) -> bool:
    if kind == "spread":
        return bool(4.0 <= f[-1] / f[0] <= 7.0 and np.min(np.diff(f) / f[:-1]) > 0.15)
    return bool(np.min(np.diff(f) / f[:-1]) < 0.08 and np.min(np.diff(f) / f[:-1]) > 0.02)


def random_plant(seed: int, *, masses: int = 4, modes: Literal["spread", "clustered"] = "spread",
                 lowest_hz: float = 0.25, damping: float = 0.002, cross: bool = False,
                 sensors: int | None = None, max_draws: int = 2000) -> Plant:
    """A random plant (see the module docstring); ``sensors`` positions are measured (default: all masses).

    Parameters are named ``m1..mn``, ``k1..kn`` (k1 to ground, k_i between m_(i-1) and m_i), ``kx`` for
    the cross spring (m1-m3), and ``d*`` beside each spring.
    """
    if masses < 2:
        raise ConfigError("a random plant needs at least 2 masses", field="masses")
    if modes not in ("spread", "clustered"):
        raise ConfigError(f"modes must be spread or clustered, got {modes!r}", field="modes")
    if not (lowest_hz > 0 and 0 < damping < 0.2):
        raise ConfigError("lowest_hz must be positive and damping in (0, 0.2)", field="damping")
    rng = np.random.default_rng(seed)
    n = int(masses)
    for _ in range(max_draws):
        m = np.exp(rng.uniform(np.log(0.2), np.log(2.0), n))
        k = np.exp(rng.uniform(np.log(2.0), np.log(60.0), n))
        kx = float(np.exp(rng.uniform(np.log(1.0), np.log(10.0)))) if cross and n >= 3 else None
        scatter = rng.uniform(0.6, 1.6, n + (kx is not None))
        values = {f"m{i + 1}": float(m[i]) for i in range(n)} | {f"k{i + 1}": float(k[i]) for i in range(n)}
        elements = [Element("spring", "k1", GROUND, 0), Element("damper", "d1", GROUND, 0)]
        for i in range(1, n):
            elements += [Element("spring", f"k{i + 1}", i - 1, i), Element("damper", f"d{i + 1}", i - 1, i)]
        springs = [f"k{i + 1}" for i in range(n)]
        if kx is not None:
            values["kx"] = kx
            elements += [Element("spring", "kx", 0, 2), Element("damper", "dx", 0, 2)]
            springs.append("kx")
        for s, c in zip(springs, scatter, strict=True):
            values["d" + s[1:]] = 1e-3 * values[s] * float(c)
        plant = Plant(f"random-{modes}-{seed}", tuple(f"m{i + 1}" for i in range(n)), tuple(elements),
                      tuple(Sensor(i) for i in range(n if sensors is None else int(sensors))), values,
                      tuple(range(n)))
        f = plant.modes().frequency_hz
        if not _spread_ok(f, modes):
            continue
        # time scale: springs × a² put the lowest mode at lowest_hz; dampers × a keep the damping ratios
        a = lowest_hz / float(f[0])
        for key in values:
            if key.startswith("k"):
                values[key] *= a * a
            elif key.startswith("d"):
                values[key] *= a
        plant = Plant(plant.name, plant.masses, plant.elements, plant.sensors, dict(values), plant.excited,
                      note=f"random_plant({seed}, masses={n}, modes={modes!r}, lowest_hz={lowest_hz}, "
                           f"damping={damping}, cross={cross})")
        z0 = float(plant.modes().damping_ratio[0])
        b = damping / z0
        for key in values:
            if key.startswith("d"):
                values[key] *= b
        return Plant(plant.name, plant.masses, plant.elements, plant.sensors, dict(values), plant.excited,
                     note=plant.note)
    raise ConfigError(f"no {modes} plant found in {max_draws} draws", field="modes")


def benchmark_plant(name: str) -> Plant:
    """One of :data:`BENCHMARK_PLANTS` by name."""
    if name not in BENCHMARK_PLANTS:
        raise ConfigError(f"unknown random plant {name!r}: {', '.join(BENCHMARK_PLANTS)}", field="plant")
    p = random_plant(**BENCHMARK_PLANTS[name])
    from dataclasses import replace

    return replace(p, name=name)
