"""Rows of the carry benchmark for one plant, on its seeds, from signatures already learned (a partial run).

On a loaded machine the whole ``benchmarks/detection.py --carry`` run can take hours; this runs the same
tasks (:func:`carry.nominal_task`, :func:`carry.fault_task`, seeds as in :func:`carry.run`) for one plant and
prints one JSON row per run and a summary, from ``DIR/PLANT.labelled.json`` and ``DIR/PLANT.modal.json``
(learned by :func:`carry.learn` if missing)::

    PYTHONPATH=$PWD python benchmarks/carry_rows.py rand-spread --dir /tmp/carry --nominal-hours 24 --repeats 4
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import carry  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plant", choices=carry.PLANTS)
    ap.add_argument("--dir", required=True, help="directory of the learned signatures")
    ap.add_argument("--nominal-hours", type=int, default=24)
    ap.add_argument("--level-hours", type=int, default=0, help="hours at the excitation levels x2 and x0.5")
    ap.add_argument("--repeats", type=int, default=0, help="fault runs per spring")
    a = ap.parse_args(argv)
    i = carry.PLANTS.index(a.plant)
    d = Path(a.dir)
    sigs = {k: str(d / f"{a.plant}.{k}.json") for k in ("labelled", "modal")}
    missing = [k for k, p in sigs.items() if not Path(p).exists()]
    if missing:
        pl = carry.plan(False)
        carry.learn({"plant": a.plant, "kinds": tuple(missing), "dir": str(d), **pl})
    noms, faults = [], []
    for force, hours, base in ((1.0, a.nominal_hours, 70000), (2.0, a.level_hours, 80000), (0.5, a.level_hours, 81000)):
        for h in range(hours):
            rows = carry.nominal_task({"plant": a.plant, "signatures": sigs, "force_std": force, "hours": 1,
                                       "seed": base + 100 * i + h})
            for r in rows:
                noms.append(r)
                print(json.dumps({k: r[k] for k in ("signature", "force_std", "seed", "alarms")}), flush=True)
    for j, k in enumerate(carry.springs(a.plant)):
        if not a.repeats:
            break
        for r in carry.fault_task({"plant": a.plant, "spring": k, "repeats": a.repeats, "signatures": sigs,
                                   "seed": 60000 + 1000 * i + 10 * j, "moved": carry.moved_modes(a.plant, k)}):
            faults.append(r)
            print(json.dumps({x: r.get(x) for x in ("signature", "spring", "seed", "delay_s", "top1", "drift_est",
                                                    "drift_at_raise")}), flush=True)
    for kind in ("labelled", "modal"):
        out = {"plant": a.plant, "signature": kind}
        for force in (1.0, 2.0, 0.5):
            ns = [r for r in noms if r["signature"] == kind and r["force_std"] == force]
            out[f"alarms_x{force:g}"] = [sum(r["alarms"] for r in ns), len(ns)]
        d_ = [r["delay_s"] for r in faults if r["signature"] == kind and r["detected"]]
        if faults:
            out.update(runs=sum(r["signature"] == kind for r in faults), detected=len(d_),
                       delay_median_s=float(np.median(d_)) if d_ else None,
                       delay_max_s=float(max(d_)) if d_ else None, within_150_s=sum(x <= 150 for x in d_))
        print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
