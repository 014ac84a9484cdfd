"""``svfdi paper``: the paper's Tables 2-6 recomputed beside the printed values, and an isolability analysis.

``--json`` prints ``{"tables": [{"table": "2", "rows": [{"label", "printed", "computed", "abs_err"}]}, ...],
"notes": [...]}`` with complex values as ``[re, im]`` (built by :func:`svfdi_stream.models.paper.reproduce`); without
it the same content is printed as side-by-side tables.
"""

from __future__ import annotations

import argparse
import json
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the tables as one JSON object")
    parser.add_argument("--runs", type=int, default=200, metavar="N",
                        help="seeded noise runs for the singular values' covariance (default 200)")
    parser.add_argument("--snr-db", type=float, default=40.0, metavar="DB",
                        help="noise level on the impulse response for the isolability analysis (default 40)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")


def run(args: argparse.Namespace) -> int:
    from svfdi_stream.errors import ConfigError
    from svfdi_stream.models.paper import reproduce

    if args.runs < 10:
        raise ConfigError(f"--runs must be at least 10 for a covariance of six values, got {args.runs}",
                          field="--runs")
    doc = reproduce(runs=args.runs, snr_db=args.snr_db, seed=args.seed)
    if args.json:
        print(json.dumps(doc, allow_nan=False))
    else:
        print(format_text(doc), end="")
    return 0


def _fmt(v: Any, nd: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, list) and len(v) == 2 and all(isinstance(x, float) for x in v):
        return f"{v[0]:+.{nd}f}{v[1]:+.{nd}f}j"
    if isinstance(v, list):
        return " ".join(f"{x:.{nd}f}" if isinstance(x, float) else str(x) for x in v)
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def format_text(doc: dict[str, Any]) -> str:
    """Human-readable side-by-side tables (the same content as the JSON)."""
    out: list[str] = [f"note: {doc['notes'][0]}", ""]
    for t in doc["tables"]:
        head = f"Table {t['table']}: {t['title']}"
        if "match" in t:
            head += f"  [{'matches' if t['match'] else 'DIFFERS'}]"
        out.append(head)
        for key in ("recipe", "method"):
            if key in t:
                out.append(f"  {key}: {t[key]}")
        if t["table"] in ("2", "3", "4"):
            out.append(f"  {'':28s} {'printed':>20s} {'computed':>22s} {'abs err':>9s}")
            for r in t["rows"]:
                nd = 6 if t["table"] == "4" else 4
                out.append(f"  {r['label']:28s} {_fmt(r['printed']):>20s} {_fmt(r['computed'], nd):>22s} "
                           f"{r['abs_err']:9.1e}")
        elif t["table"] in ("5", "6"):
            nd = 4 if t["table"] == "5" else 0
            out.append(f"  {'':22s} {'printed SV1..SV6':<{6 * (nd + 3)}s}  computed SV1..SV6")
            for r in t["rows"]:
                pr = " ".join(f"{x:.{nd}f}" for x in r["printed"])
                co = " ".join(f"{x:.{nd}f}" for x in r["computed"])
                out.append(f"  {r['label']:22s} {pr}   {co}{'   (moves no σ)' if r.get('invisible') else ''}")
            if t["table"] == "5":
                for name, c in t["closeness"].items():
                    out.append(f"  {name}: mean |diff| {c['mean_abs_err']:.3f}, max {c['max_abs_err']:.3f}; "
                               f"binarised at 0.95, {100 * c['table6_cells_agreeing']:.0f} % of Table 6 cells agree")
                out.append("  other drift designs (mean |diff|, max, cells within 0.01, rows within 0.01):")
                for label, per in t["other_designs"].items():
                    out.append(f"    {label:26s} " + "; ".join(
                        f"{n} {c['mean_abs_err']:.3f}, {c['max_abs_err']:.3f}, {100 * c['cells_within_0.01']:.0f} %, "
                        f"{' '.join(c['rows_within_0.01']) or '-'}" for n, c in per.items()))
            else:
                iv = t["printed_threshold_interval"]
                out.append("  thresholds turning the printed Table 5 into the printed Table 6: "
                           + ", ".join(f"{n} ({_fmt(v[0])}, {_fmt(v[1])}]" for n, v in iv.items() if v)
                           + f"; {t['threshold']:g} {'does' if t['reproduces_printed'] else 'does not'}")
                for name, tw in t["identical_rows"].items():
                    out.append(f"  identical rows (a binary table cannot isolate them), {name}: printed "
                               + (", ".join("~".join(x) for x in tw["printed"]) or "none") + "; computed "
                               + (", ".join("~".join(x) for x in tw["computed"]) or "none"))
                for name, b in t["computed_best_threshold"].items():
                    out.append(f"  computed Table 5 of {name}: best threshold {_fmt(b['threshold'])} agrees on "
                               f"{100 * b['cells_agreeing']:.0f} % of the printed Table 6 cells")
        else:
            for c in t["configs"]:
                det = ", ".join(f"{p} {_pct(v)}" for p, v in c["detect"].items() if v is not None)
                if c["invisible"]:
                    det += f"; moving no σ: {', '.join(c['invisible'])}"
                out.append(f"  {c['plant']} outputs {c['outputs']} ({c['sigma_used']} σ above the noise): "
                           f"detectable drift {det}")
                hard = "; ".join(f"{h['pair'][0]}~{h['pair'][1]} ({_fmt(h['angle_deg'], 0)}°: "
                                 f"{_pct(h['isolate'][0])}/{_pct(h['isolate'][1])})"
                                 for h in c["hard_pairs"])
                out.append(f"    pairs of detectable parameters not isolable within 20 %: {hard or 'none'}")
                close = ", ".join("~".join(pq) for pq in c["cos_above_0.9"])
                out.append(f"    pairs with |cos φ| > 0.9 (the monitor's not-isolable criterion): {close or 'none'}")
            for r in t["rows"]:
                c = r["computed"]
                a, b = r["label"].split()[-1].split("~")
                out.append(f"  {r['label']:28s} angle {_fmt(c['angle_deg'], 1):>5s}° "
                           f"(first order {_fmt(c['angle_deg_first_order'], 1):>5s}°)  isolate {a} from {b} at "
                           f"{_pct(c[f'isolate_{a}_from_{b}'])}, {b} from {a} at {_pct(c[f'isolate_{b}_from_{a}'])}")
        if t.get("note"):
            out.append(f"  note: {t['note']}")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def _pct(v: float | None) -> str:
    return "never" if v is None else f"{100 * v:.2g} %"
