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
:func:`load_plant_file`.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from svfdi_stream.errors import PlantError

GROUND = -1
Quantity = Literal["position", "velocity", "acceleration"]
_QUANTITY_PREFIX = {"position": "q", "velocity": "dq", "acceleration": "ddq"}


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


# ----------------------------------------------------------------------------------------------- TOML files

_TOP_KEYS = {"name", "mass", "spring", "damper", "sensor", "excitation"}


def load_plant_file(path: str | Path) -> Plant:
    """Read a plant from a TOML file.

    The format::

        name = "bench-rig"
        [[mass]]
        name = "m1"
        value = 2.0
        [[spring]]
        name = "k1"
        value = 100.0
        between = ["ground", "m1"]     # two nodes: mass names or "ground"
        [[damper]]
        name = "d1"
        value = 0.2
        between = ["m1", "m2"]
        [[sensor]]
        mass = "m1"
        quantity = "position"          # or "velocity", "acceleration"
        [excitation]
        masses = ["m1"]                # default: every mass

    Elements with the same ``name`` share one parameter (they must have the same value). Every error names
    the file and the field at fault.
    """
    path = Path(path)
    file = str(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise PlantError("no such plant file", file=file) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise PlantError(f"not a valid TOML file ({err})", file=file) from None

    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise PlantError(f"unknown key; expected {', '.join(sorted(_TOP_KEYS))}", file=file,
                         field=sorted(unknown)[0])
    masses_doc = doc.get("mass")
    if not isinstance(masses_doc, list) or not masses_doc:
        raise PlantError("no masses: add at least one [[mass]] table", file=file, field="mass")

    nominal: dict[str, float] = {}
    mass_names: list[str] = []
    for i, m in enumerate(masses_doc):
        where = f"mass[{i}]"
        name = _name(m, file, where)
        value = _value(m, file, where, positive=True)
        if name in nominal:
            raise PlantError(f"duplicate parameter name {name!r}", file=file, field=f"{where}.name")
        nominal[name] = value
        mass_names.append(name)
    index = {name: i for i, name in enumerate(mass_names)}

    def node(value: object, where: str) -> int:
        if value == "ground":
            return GROUND
        if isinstance(value, str) and value in index:
            return index[value]
        raise PlantError(f"unknown node {value!r}: use a mass name or 'ground'", file=file, field=where)

    elements: list[Element] = []
    for kind in ("spring", "damper"):
        for i, e in enumerate(doc.get(kind, [])):
            where = f"{kind}[{i}]"
            if not isinstance(e, dict):
                raise PlantError("must be a table", file=file, field=where)
            name = _name(e, file, where)
            value = _value(e, file, where, positive=False)
            between = e.get("between")
            if not isinstance(between, list) or len(between) != 2:
                raise PlantError("'between' must list two nodes", file=file, field=f"{where}.between")
            a, b = node(between[0], f"{where}.between"), node(between[1], f"{where}.between")
            if a == b:
                raise PlantError(f"joins node {between[0]!r} to itself", file=file, field=f"{where}.between")
            if name in nominal and (name in index or nominal[name] != value):
                raise PlantError(f"parameter {name!r} is already defined with another value or kind",
                                 file=file, field=f"{where}.name")
            nominal[name] = value
            elements.append(Element(kind, name, a, b))  # type: ignore[arg-type]

    sensors: list[Sensor] = []
    for i, s in enumerate(doc.get("sensor", [])):
        where = f"sensor[{i}]"
        if not isinstance(s, dict):
            raise PlantError("must be a table", file=file, field=where)
        if "mass" not in s:
            raise PlantError("missing 'mass'", file=file, field=f"{where}.mass")
        mass = node(s["mass"], f"{where}.mass")
        if mass == GROUND:
            raise PlantError("the ground cannot be measured", file=file, field=f"{where}.mass")
        quantity = s.get("quantity", "position")
        if quantity not in _QUANTITY_PREFIX:
            raise PlantError(f"unknown quantity {quantity!r}: use position, velocity or acceleration",
                             file=file, field=f"{where}.quantity")
        sensors.append(Sensor(mass, quantity))
    if not sensors:
        raise PlantError("nothing is measured: add at least one [[sensor]]", file=file, field="sensor")

    excitation = doc.get("excitation", {})
    excited_names = excitation.get("masses", mass_names) if isinstance(excitation, dict) else None
    if not isinstance(excited_names, list) or not excited_names:
        raise PlantError("must list at least one mass", file=file, field="excitation.masses")
    excited = tuple(node(m, "excitation.masses") for m in excited_names)
    if GROUND in excited:
        raise PlantError("the ground cannot be excited", file=file, field="excitation.masses")

    if not any(e.kind == "spring" and GROUND in (e.a, e.b) for e in elements):
        # A free-floating plant has a rigid-body mode: outputs drift without bound under ambient forces.
        raise PlantError("no spring to ground: the plant would float freely", file=file, field="spring")
    return Plant(str(doc.get("name", path.stem)), tuple(mass_names), tuple(elements), tuple(sensors),
                 nominal, excited, note=f"from {path.name}")


def _name(table: object, file: str, where: str) -> str:
    if not isinstance(table, dict):
        raise PlantError("must be a table", file=file, field=where)
    name = table.get("name")
    if not isinstance(name, str) or not name.isidentifier() or name == "ground":
        raise PlantError("missing or invalid 'name' (an identifier such as k1)", file=file,
                         field=f"{where}.name")
    return name


def _value(table: dict, file: str, where: str, *, positive: bool) -> float:
    if "value" not in table:
        raise PlantError("missing 'value'", file=file, field=f"{where}.value")
    value = table["value"]
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise PlantError(f"value must be a finite number, got {value!r}", file=file, field=f"{where}.value")
    if value < 0 or (positive and value == 0):
        need = "positive" if positive else "non-negative"
        raise PlantError(f"value must be {need}, got {value!r}", file=file, field=f"{where}.value")
    return float(value)


def paper_input(plant: Plant) -> np.ndarray:
    """The paper's single input u1 = u2 = ... = u as a weight vector on the plant's inputs (all ones)."""
    return np.ones(len(plant.excited))


__all__: Sequence[str] = [
    "Element", "Sensor", "StateSpace", "Modes", "Plant", "GROUND", "PRESETS", "get_plant",
    "load_plant_file", "observability_matrix", "paper_uncoupled", "paper_coupled", "chain4", "paper_input",
]
