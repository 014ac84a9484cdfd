"""Model-free isolation offline: which mode an alarm names first, under the ranking rules, on the same raises.

The environment benchmark's model-free signatures (``benchmarks/environment.py``: q1..q4 without rejection,
and ``--condition T``) learned from one day of a plant under the ±8 °C cycle, then its 16 drops (4 springs
× 4 phases, 5 %); at each drop's first alarm the deviation the isolation ranks (pooled since the onset, per
unit cover) is kept, at the raise and at the end of the run, and every ranking rule is applied to the same
deviations: which rule names one of the two modes whose true frequency the drop moves most. Rules:

- ``fall z`` (the package's, :func:`svfdi_stream.detect.modal.rank_modes`): the frequency coefficient of the
  joint fit in the directions the precision tests, most negative in units of the fit's scale first;
- ``share``: the ranking before it, the share θ_iᵀ G_ii θ_i / eᵀ P e of the P-weighted fit (mode i's
  frequency and damping columns);
- ``size``: the largest absolute frequency coefficient of the same fit as ``fall z``.

Usage: ``python benchmarks/modal_ranking.py [--plants chain4,chain4-other] [--learn-seeds 11,21]
[-o benchmarks/results/modal_ranking]`` (learning day seed s, drop seeds 100 + 200 (s - 11) / 10 + 1...:
the benchmark's own for seed 11; minutes per plant and day).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import environment as E  # noqa: E402

NAMES = ("outputs, model-free", "condition T, model-free")


def share_rule(modal, P, e):
    """The earlier ranking, from its definition: shares of the P-weighted joint fit."""
    Jp = modal.Jp
    G = Jp.T @ P @ Jp
    G = G + 1e-9 * np.trace(G) / G.shape[0] * np.eye(G.shape[0])
    th = np.linalg.solve(G, Jp.T @ P @ e)
    return [float(th[c] @ G[np.ix_(c, c)] @ th[c]) for c in (modal.columns(i)[:2] for i in range(modal.modes))]


def firsts(modal, P, e) -> dict[str, int]:
    from svfdi_stream.detect.modal import mode_fit, rank_modes

    th, _ = mode_fit(modal, P, e)
    return {"fall z": rank_modes(modal, P, e)[0].mode, "share": int(np.argmax(share_rule(modal, P, e))) + 1,
            "size": int(np.argmax(np.abs(th[:, 0]))) + 1}


def run(plant_name: str, learn_seed: int) -> list[dict]:
    from svfdi_stream.detect.monitor import Monitor
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import parse_fault, simulate

    plant = E.get(plant_name)
    learn = simulate(plant, duration_s=86400.0, rate_hz=E.RATE_HZ, seed=learn_seed, environment=E._env())
    sigs = {}
    for name in NAMES:
        with_t, conditions, reject, _, extra = E.SIGNATURES[name]
        cols = E._columns(E.SIGNATURES[name], learn.channels)
        sigs[name] = Signature.learn(learn.y[:, cols], rate_hz=E.RATE_HZ, channels=learn.channels[cols],
                                     conditions=conditions, nominal_variation=reject, **extra)
    del learn
    f0 = plant.modes().frequency_hz
    rows, seed = [], 100 + 20 * (learn_seed - 11)
    for spring in E.SPRINGS:
        shift = plant.modes(plant.drifted(spring, -0.05)).frequency_hz / f0 - 1
        moved = (np.argsort(-np.abs(shift))[:2] + 1).tolist()
        for phase, hour in E.PHASES.items():
            seed += 1
            run_ = simulate(plant, duration_s=E.BEFORE_S + E.AFTER_S, rate_hz=E.RATE_HZ, seed=seed,
                            environment=E._env(f",start={(hour - E.BEFORE_S / 3600) % 24:g}"),
                            fault=parse_fault(f"{spring}:-5%@{E.BEFORE_S:g}s"))
            t_ns = np.arange(len(run_.y), dtype=np.int64) * int(1e9 / E.RATE_HZ)
            for name, sig in sigs.items():
                mon = Monitor(sig)
                mon.skip_hankel_sigma()
                mon.update(run_.y[:, E._columns(E.SIGNATURES[name], run_.channels)], t_ns)
                after = [a for a in mon._alarms if a.raised_ns >= E.BEFORE_S * 1e9]
                row = {"plant": plant.name, "learn_seed": learn_seed, "seed": seed, "spring": spring, "phase": phase,
                       "signature": name, "most_moved_modes": moved, "detected": bool(after)}
                if after:
                    for when, rk in (("raise", after[0].first), ("end", after[0].last)):
                        P, e, _ = rk._fit
                        row[when] = firsts(sig.modal, P, e)
                rows.append(row)
        print(f"[{plant.name} day {learn_seed}] {spring} done", file=sys.stderr, flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="chain4,chain4-other")
    ap.add_argument("--learn-seeds", default="11,21")
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results" / "modal_ranking"))
    args = ap.parse_args(argv)
    t0 = time.time()
    rows = [r for p in args.plants.split(",") for s in map(int, args.learn_seeds.split(",")) for r in run(p, s)]
    rules = ("fall z", "share", "size")
    lines = ["# Model-free isolation: the mode named first under each ranking rule, on the same raises", "",
             f"Command: `python benchmarks/modal_ranking.py {' '.join(argv if argv is not None else sys.argv[1:])}`",
             "", "One of the two most moved modes named first (see the script's docstring):", "",
             "| plant | learning day | signature | detected | " + " | ".join(f"{r} (raise / end)" for r in rules)
             + " |", "|---|---|---|---|" + "---|" * len(rules)]
    keys = sorted({(r["plant"], r["learn_seed"], r["signature"]) for r in rows}, key=str)
    total = {r: [0, 0] for r in rules}
    for k in keys:
        det = [r for r in rows if (r["plant"], r["learn_seed"], r["signature"]) == k and r["detected"]]
        n = len([r for r in rows if (r["plant"], r["learn_seed"], r["signature"]) == k])
        cells = []
        for rule in rules:
            a = sum(r["raise"][rule] in r["most_moved_modes"] for r in det)
            b = sum(r["end"][rule] in r["most_moved_modes"] for r in det)
            total[rule][0] += a
            total[rule][1] += b
            cells.append(f"{a} / {b}")
        lines.append(f"| {k[0]} | {k[1]} | {k[2]} | {len(det)}/{n} | " + " | ".join(cells) + " |")
    ndet = sum(r["detected"] for r in rows)
    lines += ["", "All: " + "; ".join(f"{r} {a} / {b} of {ndet}" for r, (a, b) in total.items()) + ".", "",
              f"Elapsed {time.time() - t0:.0f} s.", ""]
    from svfdi_stream.engine.bench import machine_info, write_results

    result = {"command": lines[2], "rows": rows, "totals": total, "elapsed_s": round(time.time() - t0, 1),
              "machine": machine_info()}
    text = "\n".join(lines)
    write_results(args.output, result, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
