"""``svfdi monitor``: the online monitor on a live source, printing events as they happen.

SOURCE ``-`` is an MCAP stream on stdin; a file with ``--follow`` is a recording a logger is still
writing; a file without ``--follow`` is processed like ``svfdi replay``. The same data gives the same
windows and alarms on every path (the same source decoding and :func:`~svfdi_stream.replay.run_monitor`).

``--json-lines`` prints one JSON object a line, flushed as it happens:

- ``{"event": "alarm_raised" | "alarm_cleared", "t_s", "t_ns", "window", "threshold", "event_statistic",
  ...}`` plus the fields of the alarm's entry in ``replay --json`` (``raised_s``, ``cleared_s``, ``onset_s``,
  ``statistic``, ``isolation_at_raise``, ``isolation``) as they stand at that event;
- ``{"event": "gap" | "warning", "t_s", "t_ns", "message"}`` about the input;
- last, ``{"event": "summary", ...}`` with exactly the fields of ``replay --json``.

``t_s`` is seconds from the first sample, ``t_ns`` the recording's log time of the window's last sample.
Outputs (``-o``, Foxglove, Rerun) are finished on every exit path: end of data, a cut input, an error,
Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from svfdi_stream.commands.replay import (
    add_common_monitor_arguments,
    add_rerun_options,
    format_summary,
    no_ranking_reason,
    output_targets,
    with_outputs,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from svfdi_stream.sinks.foxglove import add_foxglove_arguments

    parser.add_argument("source", metavar="SOURCE",
                        help="'-' for an MCAP stream on stdin, or a recording (with --follow: one still being "
                        "written)")
    add_common_monitor_arguments(parser)
    parser.add_argument("--follow", action="store_true",
                        help="SOURCE is being written: process chunks as they are flushed, until the logger "
                        "finishes the file (or Ctrl-C / SIGTERM); a file not there yet is waited for")
    parser.add_argument("--json-lines", action="store_true",
                        help="print one JSON object per event as it happens, and a last {\"event\": \"summary\"}")
    parser.add_argument("--idle-timeout", type=float, metavar="S",
                        help="stdin / --follow: stop with an error after S seconds without new data "
                        "(default: wait, with a notice on stderr every quiet spell)")
    add_foxglove_arguments(parser)
    add_rerun_options(parser)


class _Printer:
    """Turns events into output lines (JSON lines or text) as they happen; tracks the open alarm."""

    def __init__(self, json_lines: bool, text: bool, state: Any, no_ranking: str | None = None) -> None:
        self.no_ranking = no_ranking
        self.json_lines = json_lines
        self.text = text
        self.state = state
        self._open: dict[str, Any] | None = None

    def _t_s(self, t_ns: int) -> float:
        t0 = self.state.t_first_ns
        return 0.0 if t0 is None else (int(t_ns) - int(t0)) / 1e9

    def __call__(self, event: Any) -> None:
        from svfdi_stream.results import DRIFT_LABELS, AlarmEvent, drift_text

        t_s = self._t_s(event.t_ns)
        if isinstance(event, AlarmEvent):
            iso = [h.to_json() for h in event.isolation]
            onset_s = None if event.onset_ns is None else self._t_s(event.onset_ns)
            if event.kind == "raised" or self._open is None:
                self._open = {"raised_s": t_s, "cleared_s": None, "onset_s": onset_s,
                              "statistic": float(event.statistic), "isolation_at_raise": iso, "isolation": iso}
            if event.modes:  # modal isolation: the same fields as replay --json
                modes = [m.to_json() for m in event.modes]
                self._open.setdefault("modes_at_raise", modes)
                self._open["modes"] = modes
            alarm = dict(self._open, isolation=iso)
            if event.kind == "cleared":
                alarm["cleared_s"] = t_s
                self._open = None
            obj = {"event": f"alarm_{event.kind}", "t_s": t_s, "t_ns": int(event.t_ns), "window": int(event.window),
                   "threshold": float(event.threshold), "event_statistic": float(event.statistic), **alarm}
            if not iso and self.no_ranking:
                obj["no_ranking"] = self.no_ranking
            # the event's own estimate: made at the raise, or the latest one when the alarm clears
            best = (f"{DRIFT_LABELS[event.kind]}: " + ", ".join(f"{h['parameter']} {drift_text(h['drift'])}"
                                                               for h in iso[:3])) if iso else (
                self.no_ranking or "no isolation")
            line = (f"{t_s:10.2f} s  alarm {event.kind} (window {event.window}, statistic "
                    f"{event.statistic:.3g}); {best}")
        else:
            obj = {"event": event.kind, "t_s": t_s, "t_ns": int(event.t_ns), "message": event.message}
            line = f"{t_s:10.2f} s  {event.kind}: {event.message}"
        if self.json_lines:
            print(json.dumps(obj), flush=True)
        elif self.text:
            print(line, flush=True)


def _open_source(args: argparse.Namespace, on_idle: Any) -> Any:
    from svfdi_stream.errors import ConfigError

    if args.idle_timeout is not None and not args.idle_timeout > 0:
        raise ConfigError(f"--idle-timeout must be positive, got {args.idle_timeout}", field="--idle-timeout")
    if args.source == "-":
        from svfdi_stream.io.live import open_stream

        if args.follow:
            raise ConfigError("--follow needs a file; '-' (stdin) is always read as it arrives", field="--follow")
        return open_stream(sys.stdin.buffer, topic=args.topic, field=args.field, channels=args.channels,
                           idle_timeout_s=args.idle_timeout, on_idle=on_idle)
    if args.follow:
        from svfdi_stream.io.live import follow

        return follow(args.source, topic=args.topic, field=args.field, channels=args.channels,
                      idle_timeout_s=args.idle_timeout, on_idle=on_idle, wait=True)
    if args.idle_timeout is not None:
        raise ConfigError("--idle-timeout applies to stdin or --follow only", field="--idle-timeout")
    from svfdi_stream.io.source import Recording

    return Recording(args.source, topic=args.topic, field=args.field, channels=args.channels)


def run(args: argparse.Namespace) -> int:
    from svfdi_stream.io import safe_output

    # no output may be the source (stdin included, when it is a file) or the signature; outputs record
    # how the run ended and are renamed into place on every exit path
    inputs = {"SOURCE": args.source, "--signature": args.signature}
    with safe_output.outputs(output_targets(args), inputs, force=args.force, keep_unfinished=True) as temps:
        return _run(with_outputs(args, temps))


def _run(args: argparse.Namespace) -> int:
    from svfdi_stream import replay as rp
    from svfdi_stream.errors import ConfigError, SvfdiError
    from svfdi_stream.io.live import LiveSourceError
    from svfdi_stream.detect.monitor import Monitor
    from svfdi_stream.results import StreamEvent
    from svfdi_stream.detect.signature import Signature

    if args.json and args.json_lines:
        raise ConfigError("choose one of --json and --json-lines", field="--json-lines")
    signature = Signature.load(args.signature)
    name = "<stdin>" if args.source == "-" else args.source

    def missing() -> bool:  # a followed file not created yet (a logger not started yet, or a mistyped name)
        return bool(args.follow) and args.source != "-" and not os.path.exists(args.source)

    def on_idle(seconds: float) -> None:
        what = f"{name} does not exist yet" if missing() else f"no new data for {seconds:.0f} s on {name}"
        print(f"svfdi monitor: {what}; still waiting (Ctrl-C to stop)", file=sys.stderr, flush=True)

    state = rp.RunState()
    last = [0]  # log time of the last sample seen
    args.no_ranking = no_ranking_reason(signature)  # said under each alarm without a ranking
    printer = _Printer(args.json_lines, not args.json, state, args.no_ranking)
    sinks: list[Any] = []
    error: SvfdiError | None = None
    warning: str | None = None
    interrupted = False
    monitor = Monitor(signature)
    with rp.sigterm_as_interrupt():
        try:
            # waiting for the first data of a live source can take long: Ctrl-C/SIGTERM end it cleanly
            recording = _open_source(args, on_idle)
        except KeyboardInterrupt:
            return _report(args, {"recording": name, "samples": 0, **monitor.summary(0), "interrupted": True},
                           None, None)
        except ConfigError:  # bad usage: no summary
            raise
        except SvfdiError as err:  # not MCAP, no such topic, or a live input that ended before its first samples
            return _report(args, {"recording": name, "samples": 0, **monitor.summary(0), "error": str(err)},
                           err, None)
        try:
            signature.check_channels(recording.channels, file=recording.path)
            rp.check_rate(recording, signature, file=recording.path)
            rp.apply_max_gap(recording, signature, args.max_gap)
        except ConfigError:
            raise
        except SvfdiError as err:
            return _report(args, {"recording": name, "samples": 0, **monitor.summary(0), "error": str(err)},
                           err, None)
        try:
            try:
                sinks = _make_sinks(args, signature, monitor, recording)
                if not sinks:  # only the printed events and summary: no window records its data-Hankel σ
                    monitor.skip_hankel_sigma()
                rp.run_monitor(_tracked(recording.blocks(), last), monitor, sinks, state, on_event=printer)
            except LiveSourceError as err:
                if err.warning:
                    warning = str(err)
                    event = StreamEvent("warning", last[0], err.message)
                    state.events.append(event)
                    for sink in sinks:
                        sink.on_event(event)
                    printer(event)
                else:
                    error = err
            except SvfdiError as err:  # damage after readable data, a bad message: keep what was processed
                if state.t_first_ns is None and not sinks:
                    raise
                error = err
            except KeyboardInterrupt:
                interrupted = True
            rp.finish_monitor(monitor, sinks, state, on_event=printer)
        finally:
            rp.close_sinks(sinks, "interrupted" if interrupted else ("failed" if error else "completed"),
                           str(error or ""), timing=recording.timing())

    summary: dict[str, Any] = {"recording": recording.path, "samples": int(state.samples), **recording.timing()}
    summary.update(monitor.summary(state.t_first_ns if state.t_first_ns is not None else 0))
    note = rp.timing_note(summary, signature)
    if note:
        summary["note"] = note
    if error is not None:
        summary["error"] = str(error)
    if interrupted:
        summary["interrupted"] = True
    return _report(args, summary, error, warning)


def _report(args: argparse.Namespace, summary: dict[str, Any], error: Any, warning: str | None) -> int:
    """Print the summary (JSON line, JSON or text) and the one-line warning / error; the exit code."""
    interrupted = bool(summary.get("interrupted"))
    if args.json_lines:
        print(json.dumps({"event": "summary", **summary}), flush=True)
    elif args.json:
        print(json.dumps(summary), flush=True)
    else:
        print(format_summary(summary, no_ranking=getattr(args, "no_ranking", None)), flush=True)
    if warning is not None:
        print(f"svfdi monitor: warning: {warning}", file=sys.stderr)
    if error is not None:
        print(f"svfdi monitor: error: {error}", file=sys.stderr)
        return 2
    if interrupted:
        print("svfdi monitor: interrupted; outputs finished", file=sys.stderr)
        return 130
    return 0


def _tracked(blocks: Any, last: list[int]) -> Any:
    """The source's items, noting the time of the last sample (for events about the input's end)."""
    for item in blocks:
        t = getattr(item, "t_ns", None)
        if t is not None and not isinstance(t, int) and len(t):
            last[0] = int(t[-1])
        yield item


def _make_sinks(args: argparse.Namespace, signature: Any, monitor: Any, recording: Any) -> list[Any]:
    """The sinks the options ask for; the list is filled as they open so that all opened get closed."""
    from svfdi_stream.sinks import foxglove as foxglove_sink
    from svfdi_stream.replay import close_sinks, output_metadata
    from svfdi_stream.sinks.rerun import feature_label
    from svfdi_stream.sinks.rerun import sink_from_args as rerun_sink_from_args

    sinks: list[Any] = []
    try:
        if args.output is not None:
            from svfdi_stream.io.output import OutputRecording

            sinks.append(OutputRecording(args.output, channels=recording.channels, rank=monitor.rank,
                         hankel_rank=monitor.hankel_rank,
                                         parameters=monitor.parameters,
                                         metadata=output_metadata(signature, monitor, recording)))
        fox = foxglove_sink.sink_from_args(args, channels=recording.channels, rank=monitor.rank,
                                           hankel_rank=monitor.hankel_rank,
                                           parameters=monitor.parameters)
        if fox is not None:
            sinks.append(fox)
            print(f"svfdi monitor: Foxglove WebSocket server at {fox.url} (Foxglove: Open connection → "
                  "Foxglove WebSocket)", file=sys.stderr, flush=True)
        rr = rerun_sink_from_args(args, channels=recording.channels, rank=monitor.rank,
                                  hankel_rank=monitor.hankel_rank,
                                  parameters=monitor.parameters, live=True,
                                  feature_label=feature_label(monitor.config), recording_name=args.rerun_name)
        if rr is not None:
            sinks.append(rr)
    except BaseException:
        close_sinks(sinks, "failed", "could not open every output")
        raise
    return sinks
