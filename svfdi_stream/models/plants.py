"""Lumped mass-spring-damper plants with named physical parameters.

A plant has n masses joined to each other or to the ground by springs and dampers. Its equations of
motion are ``M q'' + D q' + K q = F u`` and its continuous state space, with x = [q; q'] (2n states),

    A = [[0, I], [-M⁻¹K, -M⁻¹D]]     (2n × 2n)
    B = [[0], [M⁻¹ F]]               (2n × m), one input per excited mass (a force on it)
    C, D                             (p × 2n), (p × m): positions, velocities or accelerations

Every mass, spring and damper carries a parameter name (``m1``, ``k2``, ``d3``); several elements may share
one name (the paper's coupled example needs it, see :func:`paper_coupled`). A parameter fault is a change
of one named value.

Presets: ``paper-uncoupled`` (the paper's Example I), ``paper-coupled`` (Example II), ``chain4`` (a
lightly damped 4-mass chain with modes 0.3-1.2 Hz). User plants come from a small TOML file, see
:mod:`svfdi_stream.models.plant_file` and ``examples/plants/``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from svfdi_stream.errors import PlantError

GROUND = -1
Quantity = Literal["position", "velocity", "acceleration"]
_QUANTITY_PREFIX = {"position": "q", "velocity": "dq", "acceleration": "ddq"}
#: A mode whose damping ratio is at or below this is undamped (round-off of an exactly undamped one is ~1e-16).
UNDAMPED_RATIO = 1e-9


@dataclass(frozen=True)
class Element:
    """A spring or damper of parameter ``param`` joining masses ``a`` and ``b`` (``GROUND`` = -1)."""

    kind: Literal["spring", "damper"]
    param: str
    a: int
    b: int


@dataclass(frozen=True)
class Sensor:
    """A measured output: ``quantity`` of mass number ``mass`` (0-based)."""

    mass: int
    quantity: Quantity = "position"


@dataclass(frozen=True)
class StateSpace:
    """Continuous-time (A, B, C, D); B has one column per excited mass."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


@dataclass(frozen=True)
class Modes:
    """Modal parameters sorted by frequency: ``frequency_hz`` (undamped natural), ``damping_ratio``."""

    frequency_hz: np.ndarray
    damping_ratio: np.ndarray
    eigenvalues: np.ndarray


@dataclass(frozen=True)
class Plant:
    """A mass-spring-damper plant.

    Parameters
    ----------
    name : str
    masses : sequence of str
        The parameter name of each mass, in node order.
    elements : sequence of Element
    sensors : sequence of Sensor
    nominal : mapping of str to float
        Nominal value of every parameter name used by ``masses`` and ``elements``.
    excited : sequence of int
        The masses on which the input forces act (ambient excitation: independent white forces;
        impulse excitation: one common input on all of them, the paper's ``u1 = u2 = u3 = u``).
    note : str
        Provenance of the preset, shown by ``svfdi paper``.

    Examples
    --------
    >>> plant = get_plant("paper-uncoupled")
    >>> plant.parameters
    ('m1', 'd1', 'k1', 'm2', 'd2', 'k2', 'm3', 'd3', 'k3')
    >>> plant.state_space().A.shape
    (6, 6)
    """

    name: str
    masses: tuple[str, ...]
    elements: tuple[Element, ...]
    sensors: tuple[Sensor, ...]
    nominal: Mapping[str, float]
    excited: tuple[int, ...]
    note: str = ""
    parameter_order: tuple[str, ...] = field(default=())

    @property
    def n(self) -> int:
        """Number of masses (degrees of freedom)."""
        return len(self.masses)

    @property
    def parameters(self) -> tuple[str, ...]:
        """Parameter names, in the order the paper's tables list them when given, else declaration order."""
        if self.parameter_order:
            return self.parameter_order
        seen: dict[str, None] = dict.fromkeys(self.masses)
        for e in self.elements:
            seen.setdefault(e.param, None)
        return tuple(seen)

    @property
    def channels(self) -> tuple[str, ...]:
        """Output channel names, e.g. ``q1`` (position of mass 1), ``dq2`` (velocity), ``ddq3``."""
        return tuple(f"{_QUANTITY_PREFIX[s.quantity]}{s.mass + 1}" for s in self.sensors)

    def values(self, overrides: Mapping[str, float] | None = None) -> dict[str, float]:
        """Nominal parameter values with ``overrides`` applied (unknown names are refused)."""
        vals = {k: float(v) for k, v in self.nominal.items()}
        for k, v in (overrides or {}).items():
            if k not in vals:
                raise PlantError(f"unknown parameter {k!r}; this plant has {', '.join(self.parameters)}",
                                 field=k)
            vals[k] = float(v)
        return vals

    def drifted(self, parameter: str, drift: float) -> dict[str, float]:
        """Values with ``parameter`` changed by the relative ``drift`` (-0.05 = -5 %)."""
        return self.values({parameter: self.values()[parameter] * (1.0 + drift)})

    def matrices(self, values: Mapping[str, float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, D, K), each n × n, for the given (or nominal) parameter values."""
        v = self.values() if values is None else {**self.values(), **values}
        n = self.n
        M = np.diag([v[m] for m in self.masses])
        D = np.zeros((n, n))
        K = np.zeros((n, n))
        for e in self.elements:
            target = K if e.kind == "spring" else D
            c = v[e.param]
            for i, j, s in ((e.a, e.a, 1.0), (e.b, e.b, 1.0), (e.a, e.b, -1.0), (e.b, e.a, -1.0)):
                if i != GROUND and j != GROUND:
                    target[i, j] += s * c
        return M, D, K

    def state_space(self, values: Mapping[str, float] | None = None) -> StateSpace:
        """Continuous (A, B, C, D) with x = [q; q'] and one force input per excited mass."""
        M, Dm, K = self.matrices(values)
        n = self.n
        Minv = np.diag(1.0 / np.diag(M))
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ Dm]])
        F = np.zeros((n, len(self.excited)))
        for col, mass in enumerate(self.excited):
            F[mass, col] = 1.0
        B = np.vstack([np.zeros((n, F.shape[1])), Minv @ F])
        C = np.zeros((len(self.sensors), 2 * n))
        Dd = np.zeros((len(self.sensors), F.shape[1]))
        for row, s in enumerate(self.sensors):
            if s.quantity == "position":
                C[row, s.mass] = 1.0
            elif s.quantity == "velocity":
                C[row, n + s.mass] = 1.0
            else:  # acceleration = row of A's lower half, plus the force feedthrough
                C[row] = A[n + s.mass]
                Dd[row] = B[n + s.mass]
        return StateSpace(A, B, C, Dd)

    def modes(self, values: Mapping[str, float] | None = None) -> Modes:
        """The true modes from the eigenvalues of A: one per complex-conjugate pair, sorted by frequency."""
        lam = np.linalg.eigvals(self.state_space(values).A)
        lam = lam[lam.imag > 0]
        wn = np.abs(lam)
        order = np.argsort(wn)
        lam, wn = lam[order], wn[order]
        return Modes(wn / (2 * np.pi), -lam.real / wn, lam)


def observability_matrix(A: np.ndarray, C: np.ndarray, order: int | None = None) -> np.ndarray:
    """O = [C; CA; ...; CA^(order-1)] (order defaults to the state dimension)."""
    order = A.shape[0] if order is None else order
    blocks, CA = [], C
    for _ in range(order):
        blocks.append(CA)
        CA = CA @ A
    return np.vstack(blocks)


# ----------------------------------------------------------------------------------------------- presets

_PAPER_VALUES = {"m1": 1.0, "m2": 1.0, "m3": 1.0, "d1": 0.06, "d2": 0.02, "d3": 0.002,
                 "k1": 16.0, "k2": 6.0, "k3": 0.4}
_PAPER_ORDER = ("m1", "d1", "k1", "m2", "d2", "k2", "m3", "d3", "k3")
_POSITIONS3 = tuple(Sensor(i) for i in range(3))


def paper_uncoupled() -> Plant:
    """The paper's Example I: three masses, each on its own spring and damper to ground (Table 1 values).

    Reproduces the paper's Table 3 eigenvalues and Table 2's cond(O) = 249.2320.
    """
    elements = []
    for i in range(3):
        elements += [Element("spring", f"k{i + 1}", GROUND, i), Element("damper", f"d{i + 1}", GROUND, i)]
    return Plant("paper-uncoupled", ("m1", "m2", "m3"), tuple(elements), _POSITIONS3, dict(_PAPER_VALUES),
                 (0, 1, 2), note="Example I of the paper, as printed.", parameter_order=_PAPER_ORDER)


def paper_coupled() -> Plant:
    """The paper's Example II: a three-mass chain, built as the paper's *printed A matrix* has it.

    The paper's text gives K33 = k3 and D33 = d3 (mass 3 free), but those equations do not reproduce its own
    Table 3 (they give modes near 2.0964 and 0.6028 rad/s). Its printed numeric A matrix does: its last row
    is [0, 0.4, -0.8, 0, 0.002, -0.004], i.e. K33 = 2 k3 and D33 = 2 d3. This preset therefore adds a second
    spring k3 and damper d3 from mass 3 to ground; both carry the parameter names ``k3``/``d3``, so a
    k3 fault changes both. With it, Table 3 and Table 2's cond(O) = 454.7896 follow.
    """
    elements = [
        Element("spring", "k1", GROUND, 0), Element("damper", "d1", GROUND, 0),
        Element("spring", "k2", 0, 1), Element("damper", "d2", 0, 1),
        Element("spring", "k3", 1, 2), Element("damper", "d3", 1, 2),
        Element("spring", "k3", 2, GROUND), Element("damper", "d3", 2, GROUND),
    ]
    return Plant("paper-coupled", ("m1", "m2", "m3"), tuple(elements), _POSITIONS3, dict(_PAPER_VALUES),
                 (0, 1, 2), note=paper_coupled.__doc__.split("\n\n")[1].replace("\n    ", " ").strip(),
                 parameter_order=_PAPER_ORDER)


def chain4() -> Plant:
    """A lightly damped 4-mass chain fixed to ground at one end, all four positions measured.

    Spring k1 joins the ground and m1, k_i joins m_(i-1) and m_i; a damper d_i sits beside each spring.
    Values chosen (and rounded) for modes at 0.299, 0.603, 0.901 and 1.199 Hz with damping ratios 0.21,
    0.35, 0.50 and 0.71 %. Ambient forces act on every
    mass. This is the plant of DESIGN.md's measured subspace study.
    """
    values = {"m1": 1.0, "m2": 1.1, "m3": 0.55, "m4": 0.26,
              "k1": 41.0, "k2": 12.0, "k3": 8.2, "k4": 3.6,
              "d1": 0.061, "d2": 0.032, "d3": 0.015, "d4": 0.0062}
    elements = [Element("spring", "k1", GROUND, 0), Element("damper", "d1", GROUND, 0)]
    for i in range(1, 4):
        elements += [Element("spring", f"k{i + 1}", i - 1, i), Element("damper", f"d{i + 1}", i - 1, i)]
    order = ("m1", "d1", "k1", "m2", "d2", "k2", "m3", "d3", "k3", "m4", "d4", "k4")
    return Plant("chain4", ("m1", "m2", "m3", "m4"), tuple(elements), tuple(Sensor(i) for i in range(4)),
                 values, (0, 1, 2, 3), note="A 4-mass chain with modes 0.3-1.2 Hz.", parameter_order=order)


PRESETS = {"paper-uncoupled": paper_uncoupled, "paper-coupled": paper_coupled, "chain4": chain4}


def get_plant(name_or_file: str | Path) -> Plant:
    """A preset by name, or a plant from a TOML file (see :func:`load_plant_file`)."""
    key = str(name_or_file)
    if key in PRESETS:
        return PRESETS[key]()
    path = Path(key)
    if path.suffix.lower() == ".toml" or path.exists():
        return load_plant_file(path)
    raise PlantError(f"unknown plant {key!r}: use a preset ({', '.join(PRESETS)}) or a .toml file")


def load_plant_file(path: str | Path) -> Plant:
    """Read and validate a plant from a TOML file (format: :mod:`svfdi_stream.models.plant_file`)."""
    from svfdi_stream.models.plant_file import load_plant_file as load

    return load(path)


def paper_input(plant: Plant) -> np.ndarray:
    """The paper's single input u1 = u2 = ... = u as a weight vector on the plant's inputs (all ones)."""
    return np.ones(len(plant.excited))


__all__: Sequence[str] = [
    "Element", "Sensor", "StateSpace", "Modes", "Plant", "GROUND", "PRESETS", "UNDAMPED_RATIO", "get_plant",
    "load_plant_file", "observability_matrix", "paper_uncoupled", "paper_coupled", "chain4", "paper_input",
]
