"""``svfdi replay``: a recording through the monitor; a detection summary (or ``--json``) on stdout."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def parse_channels(text: str) -> tuple[str, ...]:
    """``--channels q1,q2,q3`` as a tuple of names."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError("give channel names separated by commas")
    return names


def add_max_gap_argument(parser: argparse.ArgumentParser, default_text: str) -> None:
    """``--max-gap S``: the longest run of dropped samples bridged by interpolation."""
    parser.add_argument("--max-gap", type=float, metavar="S", default=None,
                        help="longest interval of dropped samples bridged by interpolation (counted and reported); "
                             f"longer gaps restart the windows (default {default_text})")


def add_common_monitor_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``replay`` and ``monitor``."""
    parser.add_argument("--signature", required=True, metavar="SIG.json", help="the nominal signature")
    parser.add_argument("--topic", metavar="T", help="input topic (found automatically when only one fits)")
    parser.add_argument("--field", metavar="F",
                        help="ROS 2 JointState: which array holds the samples (position, velocity or effort; "
                             "default position)")
    parser.add_argument("--channels", metavar="A,B,...", type=parse_channels,
                        help="channel names when the recording has none (Float64MultiArray without names)")
    parser.add_argument("-o", "--output", metavar="OUT.mcap",
                        help="write σ, statistic, threshold, alarms and foxglove.Log to this MCAP")
    parser.add_argument("--force", action="store_true",
                        help="replace an output file that exists and was not written by svfdi-stream")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_max_gap_argument(parser, "4 sample periods, at most an eighth of the signature's window")


def add_rerun_options(parser: argparse.ArgumentParser) -> None:
    from svfdi_stream.sinks.rerun import add_rerun_arguments

    add_rerun_arguments(parser)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="REC.mcap")
    add_common_monitor_arguments(parser)
    parser.add_argument("--realtime", action="store_true", help="pace the replay by the recording's clock")
    parser.add_argument("--speed", type=float, default=None, metavar="X",
                        help="with --realtime: play X times faster than real time (default 1)")
    add_rerun_options(parser)


def output_targets(args: argparse.Namespace) -> dict[str, str | None]:
    """The output files the options of ``replay`` / ``monitor`` ask for, by option."""
    return {"-o": args.output, "--rerun-save": getattr(args, "rerun_save", None)}


def with_outputs(args: argparse.Namespace, temps: dict[str, str | None]) -> argparse.Namespace:
    """A copy of ``args`` writing to the temporary names of :func:`safe_output.outputs`; ``rerun_name``
    keeps the Rerun recording named after the final file."""
    from pathlib import Path

    final = getattr(args, "rerun_save", None)
    return argparse.Namespace(**{**vars(args), "output": temps["-o"], "rerun_save": temps["--rerun-save"],
                                 "rerun_name": Path(final).stem if final else None})


def no_ranking_reason(signature: Any) -> str | None:
    """Why alarms of ``signature`` come without a parameter ranking, or None when they come with one."""
    if signature.parameters:
        return None
    return ("no parameter ranking: the signature has no fault directions (learn it with --model PLANT or "
            "--fault-recording PARAM=DRIFT:REC.mcap to rank parameters)")


def format_summary(summary: dict[str, Any], *, no_ranking: str | None = None) -> str:
    """A few human lines: samples, windows, and each alarm with its best hypotheses.

    Each drift is labelled: ``latest`` (pooled over every window since the onset, at the end of the alarm or
    of the run) and ``at raise`` (when the alarm was raised); ``no_ranking`` says why there is no ranking.
    """
    from svfdi_stream.results import drift_text

    bridged = summary.get("bridged_samples") or 0
    lines = [f"{summary.get('recording', '')}: {summary['samples']} samples"
             + (f" ({bridged} dropped ones bridged in {summary.get('bridged_intervals', 0)} intervals)" if bridged
                else "")
             + f", {summary['windows']} windows, {len(summary['alarms'])} alarm(s)"]
    if summary.get("note"):
        lines.append(f"  note: {summary['note']}")
    for alarm in summary["alarms"]:
        cleared = "still raised at the end" if alarm["cleared_s"] is None else f"cleared at {alarm['cleared_s']:.1f} s"
        onset = "" if alarm.get("onset_s") is None else f" (onset ~{alarm['onset_s']:.1f} s)"
        lines.append(f"  alarm raised at {alarm['raised_s']:.1f} s{onset}, {cleared}; statistic "
                     f"{alarm['statistic']:.3g} x threshold")
        ranking = alarm.get("isolation") or []
        at_raise = {h["parameter"]: h["drift"] for h in alarm.get("isolation_at_raise") or []}
        for h in ranking[:3]:
            then = f", {drift_text(at_raise[h['parameter']])} at raise" if h["parameter"] in at_raise else ""
            lines.append(f"    {h['parameter']:>6s}  drift {drift_text(h['drift'])} latest{then}  "
                         f"score {h['score']:.3g}")
        if not ranking and not at_raise and no_ranking:
            lines.append(f"    {no_ranking}")
        for c in (alarm.get("channels") or [])[:3]:
            lines.append(f"    {c['channel']:>10s}  shift {c['shift']:+.4g}  score {c['score']:.3g}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.errors import ConfigError
    from svfdi_stream.io import safe_output
    from svfdi_stream.replay import replay_file
    from svfdi_stream.sinks.rerun import feature_label, sink_from_args

    from svfdi_stream.cli import needs

    needs("--speed", "--realtime", given=args.speed is not None, present=args.realtime)
    args.speed = 1.0 if args.speed is None else args.speed
    if args.speed <= 0:
        raise ConfigError(f"--speed must be positive, got {args.speed}", field="--speed")
    inputs = {"REC.mcap": args.recording, "--signature": args.signature}
    safe_output.claim(output_targets(args), inputs, force=args.force)
    signature = Signature.load(args.signature)

    # outputs record how the run ended: renamed into place on every exit path
    with safe_output.outputs(output_targets(args), inputs, force=args.force, keep_unfinished=True) as temps:
        opts = with_outputs(args, temps)

        def rerun_sink(monitor: Any, recording: Any) -> Any:
            return sink_from_args(opts, channels=recording.channels, rank=monitor.rank,
                                  hankel_rank=monitor.hankel_rank,
                                  parameters=monitor.parameters, live=args.realtime,
                                  feature_label=feature_label(monitor.config), recording_name=opts.rerun_name)

        result = replay_file(args.recording, signature, topic=args.topic, field=args.field,
                             channels=args.channels, output=opts.output, extra_sinks=[rerun_sink],
                             realtime=args.realtime, speed=args.speed, show_progress=True,
                             max_gap_s=args.max_gap)
    if args.json:
        print(json.dumps(result.summary))
    else:
        print(format_summary(result.summary, no_ranking=no_ranking_reason(signature)))
    from svfdi_stream.replay import FIT_WARNING

    for event in result.events:
        if getattr(event, "kind", None) == "warning" and event.message.startswith(FIT_WARNING):
            print(f"svfdi replay: warning: {event.message}", file=sys.stderr)
    if result.error is not None:
        print(f"svfdi replay: error: {result.error}", file=sys.stderr)
        return 2
    if result.interrupted:
        print("svfdi replay: interrupted; outputs finished", file=sys.stderr)
        return 130
    return 0
