"""User plants from a TOML file: parsing and validation, every error one line naming the file and the field.

The format (``examples/plants/`` holds two commented files to start from)::

    name = "bench-rig"
    allow-undamped = false          # optional: accept a plant with a mode no damper acts on
    [[mass]]
    name = "m1"
    value = 2.0
    [[spring]]
    name = "k1"
    value = 100.0
    between = ["ground", "m1"]      # two nodes: mass names or "ground"
    [[damper]]
    name = "d1"
    value = 0.2
    between = ["m1", "m2"]
    [[sensor]]
    mass = "m1"
    quantity = "position"           # or "velocity", "acceleration"
    [excitation]
    masses = ["m1"]                 # default: every mass

Elements with the same ``name`` share one parameter (they must have the same value). Refused, besides values
that are not numbers: keys the format does not have (with the key it probably meant), two sensors giving the
same channel, a plant with no spring to ground, and a plant with an undamped mode (ambient excitation would
make it grow without bound) unless ``allow-undamped = true``.
"""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path

import numpy as np

from svfdi_stream.errors import PlantError
from svfdi_stream.models.plants import _QUANTITY_PREFIX, GROUND, UNDAMPED_RATIO, Element, Plant, Sensor

#: Keys of each table of the format; anything else is refused.
KEYS: dict[str, frozenset[str]] = {
    "": frozenset({"name", "allow-undamped", "mass", "spring", "damper", "sensor", "excitation"}),
    "mass": frozenset({"name", "value"}),
    "spring": frozenset({"name", "value", "between"}),
    "damper": frozenset({"name", "value", "between"}),
    "sensor": frozenset({"mass", "quantity"}),
    "excitation": frozenset({"masses"}),
}
#: Keys that other formats use for one of ours.
_SYNONYMS = {"type": "quantity", "kind": "quantity", "measure": "quantity", "node": "mass", "nodes": "between",
             "mass_name": "mass", "k": "value", "m": "value", "c": "value", "d": "value"}


def _check_keys(table: dict, kind: str, file: str, where: str) -> None:
    for key in table:
        if key in KEYS[kind]:
            continue
        guess = _SYNONYMS.get(key) if _SYNONYMS.get(key) in KEYS[kind] else None
        guess = guess or next(iter(difflib.get_close_matches(key, sorted(KEYS[kind]), n=1)), None)
        hint = f"did you mean {guess!r}? " if guess else ""
        field = f"{where}.{key}" if where else key
        raise PlantError(f"unknown key {key!r}: {hint}{'[[' + kind + ']]' if kind else 'the top level'} takes "
                         f"{', '.join(sorted(KEYS[kind]))}", file=file, field=field)


def load_plant_file(path: str | Path) -> Plant:
    """Read and validate a plant from a TOML file (the format is in this module's docstring)."""
    path = Path(path)
    file = str(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise PlantError("no such plant file", file=file) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise PlantError(f"not a valid TOML file ({err})", file=file) from None

    _check_keys(doc, "", file, "")
    allow_undamped = doc.get("allow-undamped", False)
    if not isinstance(allow_undamped, bool):
        raise PlantError(f"must be true or false, got {allow_undamped!r}", file=file, field="allow-undamped")
    masses_doc = doc.get("mass")
    if not isinstance(masses_doc, list) or not masses_doc:
        raise PlantError("no masses: add at least one [[mass]] table", file=file, field="mass")

    nominal: dict[str, float] = {}
    mass_names: list[str] = []
    for i, m in enumerate(masses_doc):
        where = f"mass[{i}]"
        name = _name(m, file, where)
        _check_keys(m, "mass", file, where)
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
        tables = doc.get(kind, [])
        if not isinstance(tables, list):
            raise PlantError(f"must be a list of tables: write [[{kind}]]", file=file, field=kind)
        for i, e in enumerate(tables):
            where = f"{kind}[{i}]"
            name = _name(e, file, where)
            _check_keys(e, kind, file, where)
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
    first_table: dict[Sensor, int] = {}
    sensor_tables = doc.get("sensor", [])
    if not isinstance(sensor_tables, list):
        raise PlantError("must be a list of tables: write [[sensor]]", file=file, field="sensor")
    for i, s in enumerate(sensor_tables):
        where = f"sensor[{i}]"
        if not isinstance(s, dict):
            raise PlantError("must be a table", file=file, field=where)
        _check_keys(s, "sensor", file, where)
        if "mass" not in s:
            raise PlantError("missing 'mass'", file=file, field=f"{where}.mass")
        mass = node(s["mass"], f"{where}.mass")
        if mass == GROUND:
            raise PlantError("the ground cannot be measured", file=file, field=f"{where}.mass")
        quantity = s.get("quantity", "position")
        if quantity not in _QUANTITY_PREFIX:
            raise PlantError(f"unknown quantity {quantity!r}: use position, velocity or acceleration",
                             file=file, field=f"{where}.quantity")
        sensor = Sensor(mass, quantity)
        if sensor in first_table:
            j = first_table[sensor]
            raise PlantError(f"[[sensor]] {i + 1} measures the {quantity} of {s['mass']}, as [[sensor]] {j + 1} "
                             f"(sensor[{j}]) already does: each channel once", file=file, field=where)
        first_table[sensor] = i
        sensors.append(sensor)
    if not sensors:
        raise PlantError("nothing is measured: add at least one [[sensor]]", file=file, field="sensor")

    excitation = doc.get("excitation", {})
    if isinstance(excitation, dict):
        _check_keys(excitation, "excitation", file, "excitation")
    excited_names = excitation.get("masses", mass_names) if isinstance(excitation, dict) else None
    if not isinstance(excited_names, list) or not excited_names:
        raise PlantError("must list at least one mass", file=file, field="excitation.masses")
    excited = tuple(node(m, "excitation.masses") for m in excited_names)
    if GROUND in excited:
        raise PlantError("the ground cannot be excited", file=file, field="excitation.masses")

    if not any(e.kind == "spring" and GROUND in (e.a, e.b) for e in elements):
        # A free-floating plant has a rigid-body mode: outputs drift without bound under ambient forces.
        raise PlantError("no spring to ground: the plant would float freely", file=file, field="spring")
    plant = Plant(str(doc.get("name", path.stem)), tuple(mass_names), tuple(elements), tuple(sensors),
                  nominal, excited, note=f"from {path.name}")
    if not allow_undamped:
        modes = plant.modes()
        undamped = np.flatnonzero(modes.damping_ratio <= UNDAMPED_RATIO)
        if undamped.size:
            freqs = ", ".join(f"{modes.frequency_hz[i]:.4g} Hz" for i in undamped)
            raise PlantError(f"undamped mode(s) at {freqs} (no damper moves in them; ambient excitation would grow "
                             "without bound): add a [[damper]], or set allow-undamped = true for impulse runs",
                             file=file, field="damper")
    return plant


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


__all__ = ["KEYS", "load_plant_file"]
