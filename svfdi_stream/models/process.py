"""A process plant as a real logger records it: a pump loop with 8 mixed-unit sensors at 1 Hz.

The loop: a centrifugal pump draws water from a tank through an inlet line and pushes it through a control
valve and back. Latent states (seeded AR(1) processes with time constants of 10-60 s, well inside the
nominal part) drive it: pump speed ``s`` (per unit, ≈ 1), valve opening ``v`` (≈ 0.7), demand/supply
pressure ``d`` and the ambient temperature. From them, with first-order lags and sensor noise, the
sensors (their own units, very different scales):

=========  ======  ==================================================  ==============
channel    unit    model                                               nominal level
=========  ======  ==================================================  ==============
p_in       bar     1.2 - 0.3 q² + d                                    ≈ 1.05
p_out      bar     4 s² - 1.0 q² + d                                   ≈ 3.5
p_valve    bar     p_out - 0.78 q² / v² (after the valve)              ≈ 2.7
flow       L/min   120 v s (3 s lag)                                   ≈ 84
current    A       8 + 6 s q                                           ≈ 12.2
t_water    °C      35 + 0.2 (current - 12) + ambient (20 s lag)        ≈ 35
t_motor    °C      52 + 0.5 (current - 12) (30 s lag), to 0.1 °C      ≈ 52
vibration  mm/s    1.5 + 0.5 s + |noise|                               ≈ 2.2
=========  ======  ==================================================  ==============

with q = flow / 120. Anomalies (:data:`ANOMALIES`), each on for a while then off again:

- ``valve``: the valve closes by 30-60 % (flow, pressures, current and temperatures move together);
- ``cavitation``: inlet pressure falls and noise bursts appear on vibration, flow and inlet pressure
  (spread, not level);
- ``bias``: one sensor reads off by 3-6 of its noise standard deviations (level of one channel);
- ``leak``: water leaves between pump and flow meter: flow and valve pressure fall while the pump works
  as before (the coupling between p_out, current and flow changes);
- ``imbalance``: vibration level and spread rise.

Logger timing like a real one: about ``drop_rate`` of the sample intervals are 2 s (a sample dropped),
and ``long_gaps`` gaps of 1-4 min are cut out of the abnormal part. Everything is seeded
(``numpy.random.default_rng(seed)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from svfdi_stream.errors import ConfigError

__all__ = ["ANOMALIES", "CHANNELS", "UNITS", "ProcessRun", "simulate_process"]

CHANNELS = ("p_in", "p_out", "p_valve", "flow", "current", "t_water", "t_motor", "vibration")
UNITS = ("bar", "bar", "bar", "L/min", "A", "degC", "degC", "mm/s")
ANOMALIES = ("valve", "cavitation", "bias", "leak", "imbalance")
_NOISE = np.array([0.01, 0.02, 0.02, 0.6, 0.05, 0.05, 0.05, 0.08])  # sensor noise std, own units


@dataclass(frozen=True)
class Anomaly:
    """``kind`` on from ``start_s`` to ``end_s`` (seconds from the first sample), of relative ``size``."""

    kind: str
    start_s: float
    end_s: float
    size: float
    channel: str | None = None

    def to_json(self) -> dict:
        return {"kind": self.kind, "start_s": self.start_s, "end_s": self.end_s, "size": self.size,
                "channel": self.channel}


@dataclass
class ProcessRun:
    """A simulated experiment: ``t_ns`` (n,) as logged (with dropped samples and gaps), ``y`` (n, 8),
    ``label`` (n,) bool (inside an anomaly), the anomalies, and the nominal prefix length in rows."""

    t_ns: np.ndarray
    y: np.ndarray
    label: np.ndarray
    anomalies: list[Anomaly]
    nominal_rows: int
    channels: tuple[str, ...] = CHANNELS
    units: tuple[str, ...] = UNITS
    rate_hz: float = 1.0
    seed: int = 0
    meta: dict = field(default_factory=dict)

    def truth(self) -> dict:
        return {"plant": "pump-loop", "seed": self.seed, "rate_hz": self.rate_hz, "nominal_rows": self.nominal_rows,
                "units": dict(zip(self.channels, self.units, strict=True)),
                "anomalies": [a.to_json() for a in self.anomalies]}


def _ar1(rng: np.random.Generator, n: int, tau_s: float, std: float, dt: float) -> np.ndarray:
    a = float(np.exp(-dt / tau_s))
    e = rng.standard_normal(n) * std * np.sqrt(1 - a * a)
    x = np.empty(n)
    x[0] = rng.standard_normal() * std
    for k in range(1, n):
        x[k] = a * x[k - 1] + e[k]
    return x


def _lag(u: np.ndarray, tau_s: float, dt: float) -> np.ndarray:
    a = float(np.exp(-dt / tau_s))
    x = np.empty_like(u)
    x[0] = u[0]
    for k in range(1, len(u)):
        x[k] = a * x[k - 1] + (1 - a) * u[k]
    return x


def _schedule(rng: np.random.Generator, nominal_s: float, duration_s: float, kinds: tuple[str, ...],
              count: int, size_scale: float = 1.0) -> list[Anomaly]:
    """``count`` anomalies of 60-240 s in the abnormal part, separated by at least 120 s of normal running."""
    out: list[Anomaly] = []
    t = nominal_s + rng.uniform(60, 180)
    for _ in range(count):
        length = float(rng.uniform(60, 240))
        if t + length > duration_s - 30:
            break
        kind = str(kinds[int(rng.integers(len(kinds)))])
        size = float(rng.uniform(0.5, 1.0)) * size_scale
        channel = str(CHANNELS[int(rng.integers(len(CHANNELS)))]) if kind == "bias" else None
        out.append(Anomaly(kind, round(t, 1), round(t + length, 1), round(size, 3), channel))
        t += length + float(rng.uniform(120, 300))
    return out


def simulate_process(*, seed: int = 0, nominal_rows: int = 400, duration_s: float = 1800.0,
                     anomalies: list[Anomaly] | None = None, kinds: tuple[str, ...] = ANOMALIES, count: int = 4,
                     drop_rate: float = 0.05, long_gaps: int = 2, rate_hz: float = 1.0,
                     size_scale: float = 1.0) -> ProcessRun:
    """Simulate one experiment of the pump loop (see the module docstring).

    Parameters
    ----------
    seed : the random seed
    nominal_rows : logged rows of nominal running at the start (no anomaly, no long gap)
    duration_s : total seconds before samples are dropped
    anomalies : the anomalies; default ``count`` drawn at random of ``kinds``
    drop_rate : fraction of sample intervals that lose one sample
    long_gaps : gaps of 1-4 min cut out after the nominal part
    rate_hz : the logger's rate
    size_scale : factor on the drawn anomaly sizes (0.5-1.0 by default; 0.3 gives subtle anomalies)

    Examples
    --------
    >>> run = simulate_process(seed=3)
    >>> run.y.shape[1], run.nominal_rows
    (8, 400)
    """
    if not (rate_hz > 0 and np.isfinite(rate_hz)) or not 0 <= drop_rate < 0.5:
        raise ConfigError("rate must be positive and drop_rate in [0, 0.5)", field="rate_hz")
    # the nominal part lasts long enough for ``nominal_rows`` logged rows whatever is dropped
    nominal_s = nominal_rows / rate_hz / (1 - drop_rate) + 30.0 / rate_hz
    if not 0 < nominal_s < duration_s:
        raise ConfigError("need 0 < nominal_rows and the nominal part shorter than duration_s", field="nominal_rows")
    for k in kinds:
        if k not in ANOMALIES:
            raise ConfigError(f"unknown anomaly {k!r}; choose from {', '.join(ANOMALIES)}", field="kinds")
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz))
    t_s = np.arange(n) * dt
    if anomalies is None:
        anomalies = _schedule(rng, nominal_s, duration_s, kinds, count, size_scale)
    # latent time constants well inside the nominal part, whose rows then cover the normal variation
    s = 1.0 + _ar1(rng, n, 20.0, 0.01, dt)
    v = 0.7 + _ar1(rng, n, 30.0, 0.02, dt)
    d = _ar1(rng, n, 10.0, 0.01, dt)
    ambient = _ar1(rng, n, 60.0, 0.05, dt)
    leak = np.zeros(n)
    cav = np.zeros(n)
    imb = np.zeros(n)
    bias = np.zeros((n, len(CHANNELS)))
    label = np.zeros(n, bool)
    for a in anomalies:
        on = (t_s >= a.start_s) & (t_s < a.end_s)
        label |= on
        if a.kind == "valve":
            v = np.where(on, v * (1 - 0.6 * a.size), v)
        elif a.kind == "cavitation":
            cav = np.where(on, a.size, cav)
        elif a.kind == "leak":
            leak = np.where(on, 0.25 * a.size, leak)
        elif a.kind == "imbalance":
            imb = np.where(on, a.size, imb)
        elif a.kind == "bias":
            j = CHANNELS.index(a.channel or CHANNELS[0])
            bias[on, j] += 6 * a.size * _NOISE[j]
    v_lag = _lag(v, 3.0, dt)
    pump_q = 120.0 * v_lag * s / 120.0  # pump flow / 120
    q_meas = pump_q * (1 - leak)  # leak upstream of the flow meter
    p_in = 1.2 - 0.3 * pump_q ** 2 + d - 0.25 * cav
    p_out = 4.0 * s ** 2 - 1.0 * pump_q ** 2 + d - 0.1 * leak
    p_valve = p_out - 0.78 * q_meas ** 2 / np.maximum(v_lag, 0.05) ** 2
    current = 8.0 + 6.0 * s * pump_q
    t_water = _lag(35.0 + 0.2 * (current - 12.0) + ambient, 20.0, dt)
    t_motor = _lag(52.0 + 0.5 * (current - 12.0) + 0.5 * ambient, 30.0, dt)
    burst = cav * (rng.random(n) < 0.3) * rng.standard_normal(n)
    vib = 1.5 + 0.5 * s + 0.8 * imb + np.abs(rng.standard_normal(n)) * 0.1 * (1 + 2 * imb) + 1.5 * np.abs(burst)
    y = np.column_stack([p_in, p_out, p_valve, 120.0 * q_meas, current, t_water, t_motor, vib])
    y = y + rng.standard_normal(y.shape) * _NOISE
    y[:, 3] += 8.0 * burst  # flow meter turbulence
    y[:, 0] += 0.05 * burst
    y = y + bias
    y[:, 6] = np.round(y[:, 6], 1)  # a logger that keeps 0.1 °C
    nominal_end = int(round(nominal_s * rate_hz))
    # logger timing: dropped samples everywhere, long gaps after the nominal part
    keep = np.ones(n, bool)
    keep[1:] = rng.random(n - 1) >= drop_rate
    for _ in range(long_gaps):
        length = int(rng.uniform(60, 240) * rate_hz)
        start = int(rng.integers(nominal_end + 60, max(nominal_end + 61, n - length - 60)))
        keep[start:start + length] = False
    t_ns = np.rint(t_s[keep] * 1e9).astype(np.int64)
    return ProcessRun(t_ns, y[keep], label[keep], list(anomalies), int(nominal_rows), rate_hz=float(rate_hz),
                      seed=seed)
