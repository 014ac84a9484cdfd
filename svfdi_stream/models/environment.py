"""Environmental factors on a plant: a temperature that moves its parameters, as a measured channel too.

Real structures are not in one nominal state: temperature moves every stiffness by a fraction of a percent
per degree, so the natural frequencies wander by a few percent over a day. An :class:`Environment` is

    T(t) = T̄ + A cos(2π (h(t) - h_peak) / D) + w(t),      h(t) = h_start + t / 3600   (hours of the day)
    θ_j(t) = θ_j,0 · (1 + c_j (T(t) - T̄))                   for each parameter j with a coefficient c_j

where A is the daily amplitude (°C), D the period of the cycle (24 h; shorter for compressed studies),
h_peak the hour of the daily maximum and w(t) the weather: a stationary
Ornstein-Uhlenbeck process of standard deviation ``walk_c`` and correlation time ``tau_h`` (a random walk
that is pulled back to the mean, so a long run stays plausible). θ_j,0 are the plant's values (at T̄);
a fault acts on top (θ_j,0 · (1 + drift) · (1 + c_j ΔT)). The plant is held constant over pieces of
``step_s`` seconds at the temperature of the piece's middle (a 10 s piece of an 8 °C daily cycle moves T by
< 0.01 °C). ``record`` names a measured channel that carries T(t) sampled with the outputs plus white
sensor noise of ``sensor_noise_c``.

The weather and sensor noise draw from their own generators seeded from the simulation seed, so adding an
environment leaves the forces and the measurement noise of a seeded run unchanged.

Spec (``svfdi simulate --environment SPEC``): comma-separated ``KEY=VALUE``::

    daily=8,walk=0.5,coef=springs:-0.4%,record=T

keys ``mean`` (°C, 15), ``daily`` (°C, 0), ``peak`` (hour of the maximum, 15), ``start`` (hour of day at
t = 0, 0), ``period`` (hours, 24), ``walk`` (°C, 0), ``tau`` (hours, 6), ``coef=WHICH:C`` (relative change per °C, with % for
percent; WHICH is ``springs``, ``dampers``, ``masses`` or a glob of parameter names such as ``k*``;
repeatable, default ``springs:-0.4%``: springs soften as it warms), ``record`` (channel name), ``noise``
(°C, 0.02), ``step`` (s, 10).
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from typing import Any

import numpy as np

from svfdi_stream.errors import ConfigError

__all__ = ["Environment", "parse_environment"]

_STREAM_WEATHER, _STREAM_SENSOR = 0x7E57, 0x5E25  # sub-streams of the simulation seed


@dataclass(frozen=True)
class Environment:
    """A temperature history and the parameters it moves (see the module docstring)."""

    mean_c: float = 15.0
    daily_c: float = 0.0
    peak_h: float = 15.0
    start_h: float = 0.0
    period_h: float = 24.0
    walk_c: float = 0.0
    tau_h: float = 6.0
    coefficients: tuple[tuple[str, float], ...] = (("springs", -0.004),)
    record: str | None = None
    sensor_noise_c: float = 0.02
    step_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("daily_c", "walk_c", "sensor_noise_c"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"environment {name.split('_')[0]} must be >= 0, got {v}", field="--environment")
        for name in ("tau_h", "step_s", "period_h"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"environment {name.split('_')[0]} must be positive, got {v}",
                                  field="--environment")
        if self.record is not None and (not self.record or "," in self.record):
            raise ConfigError(f"bad channel name {self.record!r} for the temperature", field="--environment")

    # ------------------------------------------------------------------ the temperature
    def temperature(self, t_s: np.ndarray, *, seed: int, duration_s: float) -> np.ndarray:
        """T(t) in °C at times ``t_s`` (seconds from the start of a run of ``duration_s``)."""
        t = np.asarray(t_s, float)
        hours = self.start_h + t / 3600.0
        T = self.mean_c + self.daily_c * np.cos(2 * np.pi * (hours - self.peak_h) / self.period_h)
        if self.walk_c > 0:
            grid = np.arange(0.0, duration_s + 2 * self.step_s, self.step_s)
            a = np.exp(-self.step_s / (self.tau_h * 3600.0))
            rng = np.random.default_rng([seed, _STREAM_WEATHER])
            xi = rng.standard_normal(len(grid))
            w = np.empty(len(grid))
            w[0] = self.walk_c * xi[0]  # stationary start
            s = self.walk_c * np.sqrt(1 - a * a)
            for k in range(1, len(grid)):  # exact AR(1) sampling of the Ornstein-Uhlenbeck process
                w[k] = a * w[k - 1] + s * xi[k]
            T = T + np.interp(t, grid, w)
        return T

    def measured(self, t_s: np.ndarray, *, seed: int, duration_s: float) -> np.ndarray:
        """The recorded channel: T(t) plus white sensor noise."""
        T = self.temperature(t_s, seed=seed, duration_s=duration_s)
        if self.sensor_noise_c > 0:
            T = T + np.random.default_rng([seed, _STREAM_SENSOR]).standard_normal(T.shape) * self.sensor_noise_c
        return T

    # ------------------------------------------------------------------ the plant
    def coefficients_for(self, plant) -> dict[str, float]:
        """Relative change per °C of each parameter of ``plant`` that has one (the last matching rule wins)."""
        kinds = {"springs": {e.param for e in plant.elements if e.kind == "spring"},
                 "dampers": {e.param for e in plant.elements if e.kind == "damper"},
                 "masses": set(plant.masses)}
        out: dict[str, float] = {}
        for which, c in self.coefficients:
            names = kinds.get(which) or {p for p in plant.parameters if fnmatch.fnmatchcase(p, which)}
            if not names:
                raise ConfigError(f"environment coefficient {which!r} matches no parameter of {plant.name} "
                                  f"({', '.join(plant.parameters)})", field="--environment")
            out.update(dict.fromkeys(sorted(names), c))
        return out

    def pieces(self, plant, base: list[tuple[int, int, dict[str, float] | None]], *, dt: float, seed: int,
               duration_s: float) -> list[tuple[int, int, dict[str, float]]]:
        """Split the pieces ``(start, stop, values or None for nominal)`` at every ``step_s`` and scale the
        parameters by the temperature at each new piece's middle."""
        coef = self.coefficients_for(plant)
        step = max(1, int(round(self.step_s / dt)))
        out: list[tuple[int, int, dict[str, float]]] = []
        for start, stop, values in base:
            edges = np.unique(np.concatenate([[start], np.arange((start // step + 1) * step, stop, step), [stop]]))
            mids = 0.5 * (edges[:-1] + edges[1:]) * dt
            dT = self.temperature(mids, seed=seed, duration_s=duration_s) - self.mean_c
            v0 = plant.values(values)
            for a, b, d in zip(edges[:-1], edges[1:], dT, strict=True):
                out.append((int(a), int(b), {**v0, **{k: v0[k] * (1.0 + c * d) for k, c in coef.items()}}))
        return out

    def to_json(self) -> dict[str, Any]:
        return {"mean_c": self.mean_c, "daily_c": self.daily_c, "peak_h": self.peak_h, "start_h": self.start_h,
                "period_h": self.period_h, "walk_c": self.walk_c, "tau_h": self.tau_h, "record": self.record,
                "coefficients": [[w, c] for w, c in self.coefficients], "sensor_noise_c": self.sensor_noise_c,
                "step_s": self.step_s}


_KEYS = {"mean": "mean_c", "daily": "daily_c", "peak": "peak_h", "start": "start_h", "period": "period_h",
         "walk": "walk_c",
         "tau": "tau_h", "noise": "sensor_noise_c", "step": "step_s"}


def parse_environment(text: str) -> Environment:
    """Read ``daily=8,walk=0.5,coef=springs:-0.4%,record=T`` (see the module docstring).

    >>> env = parse_environment("daily=8,coef=k*:-0.4%,record=T")
    >>> env.daily_c, env.coefficients, env.record
    (8.0, (('k*', -0.004),), 'T')
    """
    kw: dict[str, Any] = {}
    coefs: list[tuple[str, float]] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        key, eq, value = part.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not value:
            raise ConfigError(f"cannot read {part!r} in the environment: expected KEY=VALUE", field="--environment")
        if key not in (*_KEYS, "coef", "record"):
            raise ConfigError(f"unknown environment key {key!r}: use {', '.join([*_KEYS, 'coef', 'record'])}",
                              field="--environment")
        try:
            if key == "coef":
                which, colon, c = value.rpartition(":")
                if not colon or not which:
                    raise ValueError
                pct = c.endswith("%")
                coefs.append((which, float(c.rstrip("%")) / (100.0 if pct else 1.0)))
            elif key == "record":
                kw["record"] = value
            else:
                kw[_KEYS[key]] = float(value.rstrip("hsC°"))
        except ValueError:
            raise ConfigError(f"cannot read the value of {part!r} in the environment", field="--environment") from None
    if coefs:
        kw["coefficients"] = tuple(coefs)
    return Environment(**kw)
