"""``svfdi bench``: per-window latency of the streaming engine against the exact baseline (W1-W3, hard signals)."""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a few-second smoke run with the same output shape (numbers not meaningful)",
    )
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")
    parser.add_argument("-o", "--output", metavar="FILE", help="also write the JSON report to FILE")
    parser.add_argument("--force", action="store_true",
                        help="replace FILE even if it exists and is not a report of svfdi bench")
    parser.add_argument("--workload", action="append", metavar="NAME",
                        help="only this workload (W1, W2, W3); repeatable (default: all)")
    parser.add_argument("--signal", action="append", metavar="NAME",
                        help="only this signal (modes, noise_tone, rank_gt_modes, dead_channel); repeatable "
                             "(default: all)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from svfdi_stream.engine import bench
    from svfdi_stream.io import safe_output

    targets = {"--output": args.output}
    safe_output.claim(targets, {}, force=args.force)
    runs = bench.plan(quick=args.quick, workloads=args.workload, signals=args.signal)

    def progress(res: dict) -> None:
        if not args.json:
            print(
                f"  {res['signal']} {res['workload']} hop {res['hop']} x{res['processes']}: "
                f"{res['median_us']:.1f} us/window, speedup {res['speedup']:.1f}, vs gram {res['vs_gram']:.2f}, "
                f"dense {res['fallback_share']:.0%}, max_rel_err {res['max_rel_err']:.1e}",
                file=sys.stderr,
            )

    report = bench.run_suite(runs, quick=args.quick, progress=progress)
    report["quick"] = bool(args.quick)
    text = json.dumps(report, indent=1)
    if args.output:
        with safe_output.outputs(targets, {}, force=args.force) as temps:
            Path(temps["--output"]).write_text(text + "\n", encoding="utf-8")
    if args.json:
        print(text)
    else:
        print(bench.format_table(report))
    return 0
