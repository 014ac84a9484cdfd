"""``svfdi replay-many``: many recordings through the monitor on a Dask cluster; a table or ``--json``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="+", metavar="REC.mcap")
    parser.add_argument("--signature", required=True, metavar="SIG.json", help="the nominal signature")
    parser.add_argument("--scheduler", metavar="ADDR",
                        help="address of an existing Dask scheduler (tcp://host:8786); default a local cluster")
    parser.add_argument("--workers", type=int, metavar="N",
                        help="worker processes of the local cluster (default one per core, at most one per recording)")
    parser.add_argument("-o", "--outdir", metavar="OUTDIR",
                        help="write each recording's output MCAP here (REC.replay.mcap)")
    parser.add_argument("--force", action="store_true",
                        help="replace files in OUTDIR that exist and were not written by svfdi-stream")
    parser.add_argument("--topic", metavar="T", help="input topic (found automatically when only one fits)")
    parser.add_argument("--json", action="store_true",
                        help='print one JSON object {"recordings": [...]} in input order')


def _first_alarm(entry: dict[str, Any]) -> str:
    first = entry.get("first_alarm_s")
    return "-" if first is None else f"{first:.1f} s"


def _top_isolation(entry: dict[str, Any]) -> str:
    from svfdi_stream.results import drift_text

    for alarm in entry.get("alarms") or ():
        for key, label in (("isolation", "latest"), ("isolation_at_raise", "at raise")):
            ranking = alarm.get(key) or []
            if ranking:
                return f"{ranking[0]['parameter']} {drift_text(ranking[0]['drift'])} ({label})"
    return "-"


def format_table(report: dict[str, Any]) -> str:
    """One line per recording: samples, windows, alarms, first alarm, top isolation, or the error."""
    entries = report["recordings"]
    width = max([len("recording")] + [len(e["recording"]) for e in entries])
    lines = [f"{'recording':<{width}}  {'samples':>9}  {'windows':>7}  {'alarms':>6}  {'first alarm':>11}  "
             "top isolation"]
    for e in entries:
        if "samples" not in e:
            lines.append(f"{e['recording']:<{width}}  error: {e['error']}")
            continue
        line = (f"{e['recording']:<{width}}  {e['samples']:>9}  {e['windows']:>7}  {len(e['alarms']):>6}  "
                f"{_first_alarm(e):>11}  {_top_isolation(e)}")
        if "error" in e:
            line += f"  (stopped early: {e['error']})"
        lines.append(line)
    replayed = [e for e in entries if "samples" in e]
    stopped = sum("error" in e for e in replayed)
    tail = f"{len(replayed)} recording(s) replayed" + (f" ({stopped} stopped early by an error)" if stopped else "")
    if len(replayed) < len(entries):
        tail += f", {len(entries) - len(replayed)} not replayed (error above)"
    if report.get("interrupted"):
        tail += f"; interrupted, {len(report['unfinished'])} not finished"
        if report.get("finished_unreported"):
            tail += (f", {len(report['finished_unreported'])} finished without their summary: "
                     + ", ".join(e["output"] for e in report["finished_unreported"]))
    lines.append(tail)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from svfdi_stream.errors import ConfigError

    try:
        from svfdi_stream import fleet
    except ImportError as err:
        raise ConfigError(f"replay-many needs Dask: pip install 'svfdi-stream[fleet]' ({err})") from None
    from svfdi_stream.replay import sigterm_as_interrupt

    with sigterm_as_interrupt():
        report = fleet.replay_many(args.recordings, args.signature, scheduler=args.scheduler, workers=args.workers,
                                   outdir=args.outdir, topic=args.topic, force=args.force)
    if args.json:
        print(json.dumps(report))
        for entry in fleet.failed(report):
            print(f"svfdi replay-many: error: {entry['error']}", file=sys.stderr)
    else:
        print(format_table(report))
    if report.get("interrupted"):
        print("svfdi replay-many: interrupted; finished outputs kept", file=sys.stderr)
        return 130
    return 2 if fleet.failed(report) else 0
