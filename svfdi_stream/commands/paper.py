"""``svfdi paper``: the paper's Tables 2-6 recomputed beside the printed values, and an isolability analysis.

``--json`` prints ``{"tables": [{"table": "2", "rows": [{"label", "printed", "computed", "abs_err"}]}, ...],
"notes": [...]}`` with complex values as ``[re, im]`` (see :mod:`svfdi_stream.paper`).
"""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the tables as one JSON object")
    parser.add_argument("--runs", type=int, default=200, metavar="N",
                        help="seeded noise runs for the singular values' covariance (default 200)")
    parser.add_argument("--snr-db", type=float, default=40.0, metavar="DB",
                        help="noise level on the impulse response for the isolability analysis (default 40)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")


def run(args: argparse.Namespace) -> int:
    from svfdi_stream.errors import ConfigError
    from svfdi_stream.paper import format_text, reproduce

    if args.runs < 10:
        raise ConfigError(f"--runs must be at least 10 for a covariance of six values, got {args.runs}",
                          field="--runs")
    doc = reproduce(runs=args.runs, snr_db=args.snr_db, seed=args.seed)
    print(json.dumps(doc) if args.json else format_text(doc), end="\n" if args.json else "")
    return 0
