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
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def add_rerun_options(parser: argparse.ArgumentParser) -> None:
    from svfdi_stream.sinks.rerun import add_rerun_arguments

    add_rerun_arguments(parser)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="REC.mcap")
    add_common_monitor_arguments(parser)
    parser.add_argument("--realtime", action="store_true", help="pace the replay by the recording's clock")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="with --realtime: play X times faster than real time (default 1)")
    add_rerun_options(parser)


def format_summary(summary: dict[str, Any]) -> str:
    """A few human lines: samples, windows, and each alarm with its best hypotheses."""
    lines = [f"{summary.get('recording', '')}: {summary['samples']} samples, {summary['windows']} windows, "
             f"{len(summary['alarms'])} alarm(s)"]
    for alarm in summary["alarms"]:
        cleared = "still raised at the end" if alarm["cleared_s"] is None else f"cleared at {alarm['cleared_s']:.1f} s"
        onset = "" if alarm.get("onset_s") is None else f" (onset ~{alarm['onset_s']:.1f} s)"
        lines.append(f"  alarm raised at {alarm['raised_s']:.1f} s{onset}, {cleared}; statistic "
                     f"{alarm['statistic']:.3g} x threshold")
        ranking = alarm.get("isolation") or []
        for h in ranking[:3]:
            lines.append(f"    {h['parameter']:>6s}  drift {h['drift']:+.1%}  score {h['score']:.3g}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from svfdi_stream.errors import ConfigError
    from svfdi_stream.replay import replay_file
    from svfdi_stream.sinks.rerun import feature_label, sink_from_args
    from svfdi_stream.detect.signature import Signature

    if args.speed <= 0:
        raise ConfigError(f"--speed must be positive, got {args.speed}", field="--speed")
    signature = Signature.load(args.signature)

    def rerun_sink(monitor: Any, recording: Any) -> Any:
        return sink_from_args(args, channels=recording.channels, rank=monitor.rank,
                              hankel_rank=monitor.hankel_rank,
                              parameters=monitor.parameters, live=args.realtime,
                              feature_label=feature_label(monitor.config))

    result = replay_file(args.recording, signature, topic=args.topic, field=args.field, channels=args.channels,
                         output=args.output, extra_sinks=[rerun_sink],
                         realtime=args.realtime, speed=args.speed, show_progress=True)
    if args.json:
        print(json.dumps(result.summary))
    else:
        print(format_summary(result.summary))
    if result.error is not None:
        print(f"svfdi replay: error: {result.error}", file=sys.stderr)
        return 2
    if result.interrupted:
        print("svfdi replay: interrupted; outputs finished", file=sys.stderr)
        return 130
    return 0
