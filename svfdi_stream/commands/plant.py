"""``svfdi plant``: a plant (preset or TOML file) as it was parsed, with its modes.

Prints the masses, springs and dampers with their values and the nodes they join, the measured channels,
where the ambient forces act, and the modes from the eigenvalues of A (natural frequency, damping ratio).
With ``--json``: ``{"name", "parameters": {name: value}, "masses", "springs", "dampers": [{"name", "value",
"between"}], "channels", "excited", "modes": [{"frequency_hz", "damping_ratio"}]}``. A file that does not
describe a valid plant is one line naming the file and the field at fault (the same validation as
``svfdi simulate --plant FILE``).
"""

from __future__ import annotations

import argparse
import json
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plant", metavar="NAME|FILE",
                        help="preset (paper-uncoupled, paper-coupled, chain4) or a plant TOML file")
    parser.add_argument("--json", action="store_true", help="print the plant as one JSON object")


def describe(plant: Any) -> dict[str, Any]:
    """The plant as plain data (the ``--json`` object)."""
    from svfdi_stream.models.plants import GROUND

    def node(i: int) -> str:
        return "ground" if i == GROUND else plant.masses[i]

    values = plant.values()
    modes = plant.modes()
    elements = {"spring": [], "damper": []}
    for e in plant.elements:
        elements[e.kind].append({"name": e.param, "value": values[e.param], "between": [node(e.a), node(e.b)]})
    return {
        "name": plant.name,
        "parameters": {p: values[p] for p in plant.parameters},
        "masses": [{"name": m, "value": values[m]} for m in plant.masses],
        "springs": elements["spring"],
        "dampers": elements["damper"],
        "channels": [{"channel": c, "mass": plant.masses[s.mass], "quantity": s.quantity}
                     for c, s in zip(plant.channels, plant.sensors, strict=True)],
        "excited": [plant.masses[i] for i in plant.excited],
        "modes": [{"frequency_hz": float(f), "damping_ratio": float(z)}
                  for f, z in zip(modes.frequency_hz, modes.damping_ratio, strict=True)],
    }


def run(args: argparse.Namespace) -> int:
    from svfdi_stream.models.plants import get_plant

    plant = get_plant(args.plant)
    d = describe(plant)
    if args.json:
        print(json.dumps(d))
        return 0
    print(f"{d['name']}: {len(d['masses'])} masses, {len(d['parameters'])} parameters, "
          f"{len(d['channels'])} channels, {len(d['modes'])} modes")
    print("  masses   " + "  ".join(f"{m['name']} = {m['value']:g}" for m in d["masses"]))
    for kind in ("springs", "dampers"):
        items = [f"{e['name']} = {e['value']:g} ({e['between'][0]}-{e['between'][1]})" for e in d[kind]]
        print(f"  {kind:<8} " + ("  ".join(items) if items else "none"))
    print("  channels " + "  ".join(f"{c['channel']} ({c['quantity']} of {c['mass']})" for c in d["channels"]))
    print("  excited  " + ", ".join(d["excited"]))
    print("  modes    frequency Hz  damping %")
    for i, m in enumerate(d["modes"], 1):
        print(f"    {i:>3}    {m['frequency_hz']:>10.4g}  {100 * m['damping_ratio']:>9.3g}")
    return 0
