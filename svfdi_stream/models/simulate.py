"""Simulate a plant's outputs: exact zero-order-hold discretisation, ambient or impulse excitation, noise, faults.

Discrete model at period dt (exact for inputs held constant over each period)::

    x[k+1] = Ad x[k] + Bd u[k],   Ad = e^(A dt),  Bd = ∫_0^dt e^(A s) ds B
    y[k]   = C x[k] + D u[k] + v[k]

Ambient excitation: u[k] ~ N(0, I) independent forces on the excited masses, and x[0] drawn from the
stationary distribution (P = Ad P Adᵀ + Bd Bdᵀ) so there is no start-up transient. Impulse excitation: the
paper's common input u1 = u2 = ... = u, one discrete impulse of area 1 (u[k0] = 1/dt) every ``impulse_period_s``
seconds; between impulses the plant rings down freely. Measurement noise v is white with, per channel,
std = rms(noise-free nominal output) · 10^(-SNR/20).

A fault changes one parameter by a relative amount at ``onset_s``, abruptly or as a linear ramp over
``ramp_s`` (the ramp is applied in steps of at most 1 % of the drift or 1 s, whichever is finer). Several
faults (on different parameters) apply together, each on its own schedule.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numba import njit
from scipy.linalg import expm, solve_discrete_lyapunov

from svfdi_stream.config import JIT
from svfdi_stream.errors import ConfigError
from svfdi_stream.models.plants import UNDAMPED_RATIO, Plant, StateSpace

Excitation = Literal["ambient", "impulse"]
MAX_VALUES = 100_000_000  # samples × (outputs + inputs + states) one simulation may hold (~0.8 GB of float64)


@dataclass(frozen=True)
class Fault:
    """``parameter`` changes by ``drift`` (relative: -0.05 = -5 %) from ``onset_s``, over ``ramp_s`` seconds."""

    parameter: str
    drift: float
    onset_s: float
    ramp_s: float = 0.0

    def fraction(self, t_s: np.ndarray | float) -> np.ndarray:
        """How much of the drift has happened at time(s) ``t_s`` (0 before onset, 1 once complete)."""
        t = np.asarray(t_s, float)
        if self.ramp_s <= 0:
            return (t >= self.onset_s).astype(float)
        return np.clip((t - self.onset_s) / self.ramp_s, 0.0, 1.0)

    def to_json(self) -> dict[str, float | str]:
        return {"parameter": self.parameter, "drift": self.drift, "onset_s": self.onset_s,
                "ramp_s": self.ramp_s}


_FAULT_RE = re.compile(
    r"^(?P<param>[A-Za-z_]\w*):(?P<drift>[+-]?\d+(?:\.\d*)?|[+-]?\.\d+)(?P<pct>%?)"
    r"@(?P<onset>\d+(?:\.\d*)?)s?(?::ramp=(?P<ramp>\d+(?:\.\d*)?)s?)?$"
)
#: The form of a fault spec, shown in every error about one.
FAULT_FORM = "PARAM:+5%@120s[:ramp=30s]"


def parse_fault(text: str) -> Fault:
    """Parse ``PARAM:+5%@120s[:ramp=30s]``: the drift in percent (the ``%`` is required), onset and ramp in s.

    >>> parse_fault("k3:-5%@120s:ramp=30s")
    Fault(parameter='k3', drift=-0.05, onset_s=120.0, ramp_s=30.0)
    """
    m = _FAULT_RE.match(text.strip())
    if not m:
        raise ConfigError(f"cannot read fault {text!r}: expected {FAULT_FORM}", field="--fault")
    if not m["pct"]:  # -5 would be a fraction (-500 %), -0.05 a percent nobody means: say it in percent
        raise ConfigError(f"fault {text!r}: the drift needs a %, e.g. {m['param']}:{m['drift']}%@{m['onset']}s "
                          f"(expected {FAULT_FORM})", field="--fault")
    drift = float(m["drift"]) / 100.0
    if drift <= -1.0:
        raise ConfigError(f"fault {text!r}: a drift of {drift:+.0%} would make {m['param']} vanish "
                          f"(drifts are above -100%; expected {FAULT_FORM})", field="--fault")
    return Fault(m["param"], drift, float(m["onset"]), float(m["ramp"] or 0.0))


@dataclass
class Simulation:
    """A simulated recording.

    Attributes
    ----------
    t_ns : (N,) int64, sample times in ns from 0
    y : (N, p) float64, the noisy outputs
    channels : tuple of str
    rate_hz : float
    plant : str
    excitation : str
    snr_db : float or None
    seed : int
    fault : Fault or None, the first of ``faults``
    noise_std : (p,) float64, the measurement noise added per channel
    faults : tuple of Fault, every fault of the run
    """

    t_ns: np.ndarray
    y: np.ndarray
    channels: tuple[str, ...]
    rate_hz: float
    plant: str
    excitation: str
    snr_db: float | None
    seed: int
    fault: Fault | None = None
    noise_std: np.ndarray = field(default_factory=lambda: np.zeros(0))
    environment: dict | None = None
    faults: tuple[Fault, ...] = ()

    def truth(self) -> dict[str, object]:
        """What the recording holds, for manifests and scoring (``faults`` too when there are several)."""
        out: dict[str, object] = {
            "plant": self.plant, "excitation": self.excitation, "rate_hz": self.rate_hz, "snr_db": self.snr_db,
            "seed": self.seed, "samples": int(self.y.shape[0]), "channels": list(self.channels),
            "fault": None if self.fault is None else self.fault.to_json()}
        if len(self.faults) > 1:
            out["faults"] = [f.to_json() for f in self.faults]
        if self.environment is not None:
            out["environment"] = self.environment
        return out


def discretize(ss: StateSpace, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold (Ad, Bd) from one matrix exponential of [[A, B], [0, 0]] dt."""
    n, m = ss.B.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = ss.A
    big[:n, n:] = ss.B
    e = expm(big * dt)
    return e[:n, :n], e[:n, n:]


@njit(**JIT)
def _propagate(Ad, Bd, C, D, x0, u, y_out):  # pragma: no cover - compiled
    """y_out[k] = C x[k] + D u[k]; x[k+1] = Ad x[k] + Bd u[k]. Returns the state after the last sample."""
    n = Ad.shape[0]
    x = x0.copy()
    xn = np.empty(n)
    for k in range(u.shape[0]):
        for i in range(C.shape[0]):
            s = 0.0
            for j in range(n):
                s += C[i, j] * x[j]
            for j in range(u.shape[1]):
                s += D[i, j] * u[k, j]
            y_out[k, i] = s
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += Ad[i, j] * x[j]
            for j in range(u.shape[1]):
                s += Bd[i, j] * u[k, j]
            xn[i] = s
        x[:] = xn
    return x


def _pieces(faults: Sequence[Fault], n_samples: int, dt: float) -> list[tuple[int, int, tuple[float, ...]]]:
    """(start, stop, fraction of each fault's drift) pieces over which the plant is held constant."""
    per_fault = [_segments(f, n_samples, dt) for f in faults]
    cuts = sorted({0, n_samples} | {b for segs in per_fault for seg in segs for b in seg[:2]})
    out = []
    for start, stop in zip(cuts[:-1], cuts[1:], strict=True):
        if stop > start:
            out.append((start, stop, tuple(next((fr for a, b, fr in segs if a <= start < b), 0.0)
                                           for segs in per_fault)))
    return out


def _segments(fault: Fault | None, n_samples: int, dt: float) -> list[tuple[int, int, float]]:
    """(start, stop, fraction of the drift) pieces over which the plant is held constant under one fault."""
    if fault is None or fault.drift == 0:
        return [(0, n_samples, 0.0)]
    onset = min(n_samples, max(0, int(np.ceil(fault.onset_s / dt - 1e-9))))
    pieces = [(0, onset, 0.0)] if onset > 0 else []
    if fault.ramp_s > 0:
        steps = max(1, int(np.ceil(abs(fault.drift) / 0.01)), int(np.ceil(fault.ramp_s / 1.0)))
        step_len = fault.ramp_s / steps
        t = onset
        for s in range(steps):
            stop = min(n_samples, int(np.ceil((fault.onset_s + (s + 1) * step_len) / dt - 1e-9)))
            if stop > t:
                pieces.append((t, stop, (s + 0.5) / steps))
                t = stop
        if t < n_samples:
            pieces.append((t, n_samples, 1.0))
    elif onset < n_samples:
        pieces.append((onset, n_samples, 1.0))
    return pieces


def simulate(
    plant: Plant,
    *,
    duration_s: float,
    rate_hz: float = 100.0,
    excitation: Excitation = "ambient",
    snr_db: float | None = 40.0,
    fault: Fault | Sequence[Fault] | None = None,
    seed: int = 0,
    force_std: float = 1.0,
    impulse_period_s: float | None = None,
    environment=None,
) -> Simulation:
    """Simulate ``duration_s`` seconds of the plant's outputs.

    Parameters
    ----------
    plant : Plant
    duration_s, rate_hz : float
    excitation : "ambient" or "impulse"
    snr_db : float or None
        Signal-to-noise ratio of the measurement noise; None for noise-free outputs.
    fault : Fault or sequence of Fault, optional
        Several faults (on different parameters) apply together; each must start before the end of the run.
    seed : int
        Seed of the ``numpy.random.default_rng`` that draws forces, initial state and noise.
    force_std : float
        Standard deviation of each ambient force sample (scales every output alike).
    impulse_period_s : float, optional
        Impulse excitation: time between impulses (default: one impulse at t = 0).
    environment : :class:`~svfdi_stream.models.environment.Environment`, optional
        A temperature that moves the parameters (the fault acts on top); its ``record`` channel, if any,
        is appended to the outputs.

    Returns
    -------
    Simulation

    Examples
    --------
    >>> from svfdi_stream.models.plants import get_plant
    >>> sim = simulate(get_plant("chain4"), duration_s=10, rate_hz=100, seed=1)
    >>> sim.y.shape, sim.channels
    ((1000, 4), ('q1', 'q2', 'q3', 'q4'))
    """
    if rate_hz <= 0 or not np.isfinite(rate_hz):
        raise ConfigError(f"rate must be positive, got {rate_hz}", field="--rate")
    if duration_s <= 0 or not np.isfinite(duration_s):
        raise ConfigError(f"duration must be positive, got {duration_s}", field="--duration")
    if excitation not in ("ambient", "impulse"):
        raise ConfigError(f"unknown excitation {excitation!r}: use ambient or impulse", field="--excitation")
    faults = () if fault is None else (fault,) if isinstance(fault, Fault) else tuple(fault)
    if rate_hz > 1e9:
        raise ConfigError(f"rate {rate_hz:g} Hz is above 1 GHz: sample times are integer nanoseconds",
                          field="--rate")
    dt = 1.0 / rate_hz
    n_samples = int(round(duration_s * rate_hz))
    if n_samples < 1:
        raise ConfigError("duration shorter than one sample", field="--duration")
    _check_faults(plant, faults, n_samples * dt)
    if excitation == "ambient":
        _check_damped(plant)
    nominal = plant.state_space()
    width = nominal.C.shape[0] + nominal.B.shape[1] + nominal.A.shape[0]
    if n_samples * width > MAX_VALUES:
        raise ConfigError(f"{duration_s:g} s at {rate_hz:g} Hz is {n_samples:.3g} samples: with {width} values each "
                          f"that exceeds the simulator's {MAX_VALUES:.0e} values; give a lower --rate or a shorter "
                          "--duration", field="--rate")
    rng = np.random.default_rng(seed)
    Ad0, Bd0 = discretize(nominal, dt)
    m = nominal.B.shape[1]

    if excitation == "ambient":
        u = rng.standard_normal((n_samples, m)) * force_std
        P = solve_discrete_lyapunov(Ad0, (Bd0 @ Bd0.T) * force_std**2)
        P = 0.5 * (P + P.T)
        x0 = rng.multivariate_normal(np.zeros(Ad0.shape[0]), P, method="cholesky")
        # Nominal output rms: stationary C P Cᵀ + D Dᵀ
        rms = np.sqrt(np.diag(nominal.C @ P @ nominal.C.T + nominal.D @ nominal.D.T * force_std**2))
    else:
        common = np.ones(m)  # the paper's u1 = u2 = u3 = u
        u = np.zeros((n_samples, m))
        period = n_samples if impulse_period_s is None else max(1, int(round(impulse_period_s * rate_hz)))
        u[::period] = common / dt
        x0 = np.zeros(Ad0.shape[0])
        rms = None

    y = np.empty((n_samples, len(plant.channels)))
    clean_nominal = None
    x = x0
    base = plant.values()
    pieces = [(a, b, None if not any(fracs) else
               {**base, **{f.parameter: base[f.parameter] * (1.0 + f.drift * fr)
                           for f, fr in zip(faults, fracs, strict=True)}})
              for a, b, fracs in _pieces(faults, n_samples, dt)]
    if environment is not None:
        pieces = environment.pieces(plant, pieces, dt=dt, seed=seed, duration_s=duration_s)
    for start, stop, values in pieces:
        if stop <= start:
            continue
        if values is None:
            Ad, Bd, ss = Ad0, Bd0, nominal
        else:
            ss = plant.state_space(values)
            Ad, Bd = discretize(ss, dt)
        x = _propagate(Ad, Bd, ss.C, ss.D, x, np.ascontiguousarray(u[start:stop]), y[start:stop])
        if values is None and clean_nominal is None:
            clean_nominal = y[start:stop]

    if rms is None:  # impulse: rms of the noise-free nominal response
        ref = clean_nominal if clean_nominal is not None and len(clean_nominal) else y
        rms = np.sqrt(np.mean(ref**2, axis=0))
    noise_std = np.zeros(y.shape[1]) if snr_db is None else rms * 10.0 ** (-snr_db / 20.0)
    if snr_db is not None:
        y = y + rng.standard_normal(y.shape) * noise_std
    t_ns = np.round(np.arange(n_samples) * (1e9 / rate_hz)).astype(np.int64)
    channels, env = plant.channels, None
    if environment is not None:
        env = environment.to_json()
        if environment.record:
            if environment.record in channels:
                raise ConfigError(f"the temperature channel {environment.record!r} is already an output",
                                  field="--environment")
            y = np.column_stack([y, environment.measured(t_ns / 1e9, seed=seed, duration_s=duration_s)])
            channels, noise_std = (*channels, environment.record), np.append(noise_std, environment.sensor_noise_c)
    return Simulation(t_ns, y, channels, float(rate_hz), plant.name, excitation, snr_db, seed,
                      faults[0] if faults else None, noise_std, env, faults)


def _check_faults(plant: Plant, faults: Sequence[Fault], end_s: float) -> None:
    """Each fault names a parameter of the plant, once, and starts before the end of the run."""
    seen: set[str] = set()
    for f in faults:
        if f.parameter not in plant.nominal:
            raise ConfigError(f"unknown parameter {f.parameter!r}; {plant.name} has "
                              f"{', '.join(plant.parameters)}", field="--fault")
        if f.parameter in seen:
            raise ConfigError(f"two faults on {f.parameter}: give each parameter one --fault", field="--fault")
        seen.add(f.parameter)
        if f.onset_s >= end_s:
            raise ConfigError(f"fault on {f.parameter} at {f.onset_s:g} s starts after the end of the {end_s:g} s "
                              f"run (the recording would hold no fault): expected {FAULT_FORM} with an onset "
                              f"below {end_s:g} s", field="--fault")


def _check_damped(plant: Plant) -> None:
    """Ambient forces need every mode damped: an undamped one has no stationary state to start from."""
    modes = plant.modes()
    undamped = modes.frequency_hz[modes.damping_ratio <= UNDAMPED_RATIO]
    if undamped.size:
        raise ConfigError(f"{plant.name} has undamped mode(s) at {', '.join(f'{f:.4g} Hz' for f in undamped)}: "
                          "ambient excitation would grow without bound; use --excitation impulse",
                          field="--excitation")


def markov_parameters(plant: Plant, *, dt: float, count: int, values: dict[str, float] | None = None,
                      outputs: list[int] | None = None, inputs: np.ndarray | None = None) -> np.ndarray:
    """Y_k = C Ad^(k-1) Bd w / dt for k = 1..count: the discrete impulse response (area-1 impulse) at dt.

    ``w`` weights the inputs (default the paper's common input, all ones). Returns (count, p) for the chosen
    outputs. This is the sequence the paper's Table 4 Hankel is built from (see PAPER_NOTES / ``svfdi paper``).
    """
    ss = plant.state_space(values)
    Ad, Bd = discretize(ss, dt)
    w = np.ones(Bd.shape[1]) if inputs is None else np.asarray(inputs, float)
    C = ss.C if outputs is None else ss.C[outputs]
    out = np.empty((count, C.shape[0]))
    x = Bd @ w / dt
    for k in range(count):
        out[k] = C @ x
        x = Ad @ x
    return out
