"""The Foxglove sink: live σ, statistic, threshold and alarms over foxglove-sdk's WebSocket server.

Topics (the same names and field names as the output MCAP of :mod:`svfdi_stream.io.output`, so one
Foxglove layout works on the live connection and on the output file):

=================  ============  ===============================================================
``/svfdi/windows``  JSON          per window: ``t_ns``, ``index``, ``sigma`` (r values), ``statistic``,
                                  ``threshold``, ``alarm``, ``scores`` (one per parameter),
                                  ``hankel_sigma`` (the data Hankel's normalised σ); a JSON schema lets
                                  the Plot panel offer ``/svfdi/windows.hankel_sigma[0]``, ``.statistic`` ...
``/svfdi/log``      foxglove.Log  alarms (WARNING raised, INFO cleared, with the isolation ranking) and the
                                  input's gaps and warnings (name ``svfdi.input``), for the Log panel
=================  ============  ===============================================================

Message log times are the recording's times (integer ns). The server binds 127.0.0.1 unless told
otherwise, runs in its own threads, and keeps no history: a client sees what is sent after it subscribed.
Nothing is encoded for a topic nobody subscribed to. Note: foxglove-sdk 0.30 speaks the Foxglove WebSocket
protocol under the subprotocol name ``foxglove.sdk.v1``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

from svfdi_stream.errors import ConfigError, SvfdiError
from svfdi_stream.results import DRIFT_LABELS, AlarmEvent, Hypothesis, StreamEvent, WindowBatch, hypothesis_text

WINDOWS_TOPIC = "/svfdi/windows"
LOG_TOPIC = "/svfdi/log"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


class FoxgloveServerError(SvfdiError, RuntimeError):
    """The WebSocket server cannot be started (address in use, bad host)."""


def window_schema(rank: int, parameters: Sequence[str], hankel_rank: int = 0) -> dict[str, Any]:
    """The JSON schema of ``/svfdi/windows`` messages."""
    number = {"type": ["number", "null"]}
    return {
        "title": "svfdi.Window",
        "type": "object",
        "properties": {
            "t_ns": {"type": "integer", "description": "log time of the window's last sample (ns)"},
            "index": {"type": "integer", "description": "running window number from 0"},
            "sigma": {"type": "array", "items": number, "minItems": rank, "maxItems": rank,
                      "description": "the r tracked values (singular values or principal-angle tangents)"},
            "statistic": {**number, "description": "detection statistic"},
            "threshold": {**number, "description": "alarm threshold in force"},
            "alarm": {"type": "boolean", "description": "alarm state after this window"},
            "scores": {"type": "array", "items": number, "description": "isolation score per parameter: "
                       + ", ".join(parameters)},
            "hankel_sigma": {"type": "array", "items": number, "minItems": hankel_rank, "maxItems": hankel_rank,
                             "description": "the data Hankel's largest singular values over its energy ||H||_F"},
        },
    }


def _num(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None  # JSON has no NaN


def describe_isolation(hyps: Sequence[Hypothesis], top: int = 3, *, kind: str = "latest") -> str:
    """``best at raise: k2 -5.0% (score 0.962), ...`` (the drift estimate labelled by when it was made)."""
    if not hyps:
        return "no isolation hypothesis"
    return f"best {DRIFT_LABELS[kind]}: " + ", ".join(hypothesis_text(h, ".3g") for h in hyps[:top])


def alarm_text(event: AlarmEvent) -> str:
    """The Log panel line of an alarm event."""
    if event.kind == "raised":
        rel = ">"
    else:
        rel = "<="
    return (f"alarm {event.kind} at window {event.window}: statistic {event.statistic:.4g} {rel} threshold "
            f"{event.threshold:.4g}; {describe_isolation(event.isolation, kind=event.kind)}")


class FoxgloveSink:
    """Serve monitor outputs to the Foxglove app; implements :class:`~svfdi_stream.results.Sink`.

    Parameters
    ----------
    channels : names of the plant outputs (sent as channel metadata)
    rank : r, the number of σ values per window
    parameters : names of the isolation score columns
    hankel_rank : values per window of ``hankel_sigma`` (0: an empty list)
    host, port : where the WebSocket server listens (port 0: any free port; see :attr:`port`)
    name : the server name shown by Foxglove
    allow_origins : browser origins let in (``--allow-origin``; e.g. ``https://app.foxglove.dev``, ``*`` for
        all); by default only clients that send no ``Origin`` (not web pages), see :mod:`.origin_gate`

    Examples
    --------
    >>> sink = FoxgloveSink(channels=["y0", "y1"], rank=4, port=0)     # doctest: +SKIP
    >>> sink.url                                                        # doctest: +SKIP
    'ws://127.0.0.1:40123'
    """

    def __init__(
        self,
        *,
        channels: Sequence[str],
        rank: int,
        parameters: Sequence[str] = (),
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        name: str = "svfdi monitor",
        hankel_rank: int = 0,
        allow_origins: Sequence[str] = (),
    ) -> None:
        import json

        import foxglove
        from foxglove.channels import LogChannel
        from foxglove.messages import Log, LogLevel, Timestamp

        if rank < 1:
            raise ConfigError(f"rank must be >= 1, not {rank}", field="rank")
        if not 0 <= int(port) <= 65535:
            raise ConfigError(f"port must be in 0..65535, not {port}", field="--port")
        self.channels = tuple(channels)
        self.rank = int(rank)
        self.hankel_rank = max(0, int(hankel_rank))
        self.parameters = tuple(parameters)
        self.host = host
        self._Log, self._LogLevel, self._Timestamp = Log, LogLevel, Timestamp
        self._context = foxglove.Context()  # our own: channels of other code in the process stay out
        from svfdi_stream.sinks.origin_gate import OriginGate, self_signed

        # the SDK server checks no Origin: it listens on loopback behind TLS, the gate where asked
        cert, key = self_signed()
        try:
            self._server = foxglove.start_server(name=name, host="127.0.0.1", port=0, context=self._context,
                                                 tls_cert=cert, tls_key=key)
        except RuntimeError as exc:
            raise FoxgloveServerError(f"cannot start the Foxglove server: {exc}", field="--port") from None
        try:
            self._gate = OriginGate(host, int(port), inner_port=int(self._server.port), cert=cert,
                                    allowed=allow_origins)
        except (OSError, ValueError) as exc:
            self._server.stop()
            reason = getattr(exc, "strerror", None) or str(exc)
            raise FoxgloveServerError(f"cannot start the Foxglove server on {host}:{port}: {reason}",
                                      field="--port") from None
        meta = {"channels": json.dumps(list(self.channels)), "parameters": json.dumps(list(self.parameters)),
                "rank": str(self.rank), "hankel_rank": str(self.hankel_rank)}
        self._windows = foxglove.Channel(WINDOWS_TOPIC,
                                         schema=window_schema(self.rank, self.parameters, self.hankel_rank),
                                         message_encoding="json", context=self._context, metadata=meta)
        self._log = LogChannel(LOG_TOPIC, context=self._context)
        self.port = self._gate.port
        self.windows = 0
        self.log_messages = 0
        self._closed = False

    @property
    def url(self) -> str:
        """The address to open in Foxglove (Open connection → Foxglove WebSocket)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def subscribed_topics(self) -> set[str]:
        """Topics that at least one client subscribed to."""
        return {ch.topic() for ch in (self._windows, self._log) if ch.has_sinks()}

    # Sink protocol ---------------------------------------------------------------------------------

    def on_samples(self, t_ns, y) -> None:  # the raw plant outputs are not served
        pass

    def on_windows(self, batch: WindowBatch) -> None:
        if self._closed or not len(batch) or not self._windows.has_sinks():
            self.windows += len(batch)
            return
        t = batch.t_ns.tolist()
        index = batch.index.tolist()
        sigma = batch.sigma.tolist()
        stat = batch.statistic.tolist()
        thr = batch.threshold.tolist()
        alarm = batch.alarm.tolist()
        scores = batch.scores.tolist() if batch.scores is not None else None
        hs = batch.hankel_sigma.tolist() if self.hankel_rank and batch.hankel_sigma is not None else None
        for i in range(len(t)):
            msg = {"t_ns": int(t[i]), "index": int(index[i]), "sigma": [_num(v) for v in sigma[i]],
                   "statistic": _num(stat[i]), "threshold": _num(thr[i]), "alarm": bool(alarm[i]),
                   "scores": [_num(v) for v in scores[i]] if scores is not None else [],
                   "hankel_sigma": [_num(v) for v in hs[i]] if hs is not None else []}
            self._windows.log(msg, log_time=max(int(t[i]), 0))
        self.windows += len(t)

    def on_event(self, event: AlarmEvent | StreamEvent) -> None:
        if self._closed:
            return
        if isinstance(event, AlarmEvent):
            level = self._LogLevel.Warning if event.kind == "raised" else self._LogLevel.Info
            text, name = alarm_text(event), "svfdi.monitor"
        else:
            level = self._LogLevel.Warning
            text, name = f"{event.kind}: {event.message}", "svfdi.input"
        t_ns = max(int(event.t_ns), 0)
        sec, nsec = divmod(t_ns, 1_000_000_000)
        self._log.log(self._Log(timestamp=self._Timestamp(sec, nsec), level=level, message=text, name=name),
                      log_time=t_ns)
        self.log_messages += 1

    def close(self) -> None:
        """Stop the server (idempotent); connected clients are disconnected."""
        if self._closed:
            return
        self._closed = True
        try:
            self._windows.close()
            self._log.close()
        finally:
            self._gate.close()
            self._server.stop()

    def __enter__(self) -> FoxgloveSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------- command-line options


def add_foxglove_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--foxglove-server [--host H] [--port N]``."""
    group = parser.add_argument_group("Foxglove live view")
    group.add_argument("--foxglove-server", action="store_true",
                       help="serve σ, statistic, threshold and alarms over a Foxglove WebSocket server "
                       f"(open ws://{DEFAULT_HOST}:{DEFAULT_PORT} in Foxglove)")
    group.add_argument("--host", default=DEFAULT_HOST, metavar="H",
                       help=f"with --foxglove-server: address to bind (default {DEFAULT_HOST}, this machine only)")
    group.add_argument("--port", type=int, default=DEFAULT_PORT, metavar="N",
                       help=f"with --foxglove-server: port (default {DEFAULT_PORT}; 0 picks a free one)")
    group.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                       help="with --foxglove-server: a web origin allowed to connect, e.g. https://app.foxglove.dev "
                       "for Foxglove in a browser (repeatable; default none: web pages are refused, native clients "
                       "that send no Origin connect)")


def sink_from_args(
    args: argparse.Namespace, *, channels: Sequence[str], rank: int, parameters: Sequence[str] = (),
    hankel_rank: int = 0,
) -> FoxgloveSink | None:
    """The :class:`FoxgloveSink` the options ask for, or None without ``--foxglove-server``."""
    if not getattr(args, "foxglove_server", False):
        return None
    if not is_loopback(args.host):
        import sys

        print(f"svfdi: warning: the Foxglove server on {args.host}:{args.port} is readable by anyone who can reach "
              "that address (the protocol has no authentication); keep the default 127.0.0.1 and tunnel the port "
              "(ssh -L) to watch from another machine", file=sys.stderr, flush=True)
    return FoxgloveSink(channels=channels, rank=rank, parameters=parameters, host=args.host, port=args.port,
                        hankel_rank=hankel_rank, allow_origins=getattr(args, "allow_origin", None) or ())


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1, localhost)."""
    import ipaddress

    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
