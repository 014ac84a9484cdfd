"""The monitor's output recording (an MCAP :class:`~svfdi_stream.results.Sink`) and reading it back.

Topics (all protobuf, zstd chunks):

- ``/svfdi/windows`` ``svfdi.Window``: per window its time, index, the feature trend ``sigma`` (σ_1..σ_r
  or tan θ), statistic, threshold, alarm state, isolation scores and ``hankel_sigma``, the data Hankel's
  normalised σ_1..σ_r (whatever the feature; channel metadata ``parameters`` names the score columns,
  ``channels`` the plant outputs, ``hankel_rank`` the number of Hankel σ); plottable in Foxglove as
  ``/svfdi/windows.sigma[0]``, ``.hankel_sigma[0]``, ``.statistic``, ... Windows that held a NaN or inf
  sample have NaN values; the ``svfdi.status`` record counts them (``nan_windows``).
- ``/svfdi/alarms`` ``svfdi.Alarm``: raised / cleared, with the isolation ranking;
- ``/svfdi/log`` ``foxglove.Log``: the same alarms as text for Foxglove's Log panel (WARNING when raised,
  INFO when cleared) and the input's gaps and warnings (name ``svfdi.input``);
- ``/svfdi/events`` ``svfdi.StreamEvent``: gaps and warnings about the input stream.

Metadata record ``svfdi``: the caller's configuration (values that are not strings are stored as JSON),
the package version, the channel names, rank and parameters; a second record ``svfdi.status`` written at
the end says whether the run completed or how it ended.

The file is finished on every exit path: ``close()`` (idempotent), the context manager (also on
exceptions and KeyboardInterrupt), and a finalizer if the object is dropped unclosed. Use
:func:`signals_to_interrupt` so that SIGTERM ends a run like Ctrl-C does.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import weakref
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from svfdi_stream import __version__
from svfdi_stream.errors import ConfigError, RecordingError
from svfdi_stream.io.schema import ALARM, STREAM_EVENT, WINDOW, message_class, schema_data, timestamp
from svfdi_stream.results import DRIFT_LABELS, AlarmEvent, Hypothesis, StreamEvent, WindowBatch, hypothesis_text

WINDOWS_TOPIC = "/svfdi/windows"
ALARMS_TOPIC = "/svfdi/alarms"
LOG_TOPIC = "/svfdi/log"
EVENTS_TOPIC = "/svfdi/events"


@contextmanager
def signals_to_interrupt(signals: Sequence[int] = (signal.SIGTERM,)) -> Iterator[None]:
    """Turn SIGTERM (by default) into ``KeyboardInterrupt`` inside the block, so sinks finish cleanly.

    Only the main thread can install signal handlers; elsewhere this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt(f"signal {signum}")

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _log_time(t_ns: int) -> int:
    return max(int(t_ns), 0)


def _describe_isolation(hyps: Sequence[Hypothesis], kind: str, top: int = 3) -> str:
    if not hyps:
        return "no isolation"
    return f"most likely ({DRIFT_LABELS[kind]}) " + ", then ".join(hypothesis_text(h) for h in hyps[:top])


class _Finisher:
    """Holds the open writer; called once, by ``close`` or by the finalizer."""

    def __init__(self, f, writer) -> None:
        self.f = f
        self.writer = writer
        self.done = False

    def __call__(self, status: dict[str, str] | None = None) -> None:
        if self.done:
            return
        self.done = True
        try:
            self.writer.add_metadata("svfdi.status", status or {"status": "finished without close()"})
            self.writer.finish()
        finally:
            self.f.close()


class OutputRecording:
    """MCAP sink for the monitor's outputs (implements :class:`~svfdi_stream.results.Sink`).

    Parameters
    ----------
    path : the output file (overwritten)
    channels : names of the plant outputs monitored
    rank : r, the number of σ values per window
    hankel_rank : the number of ``hankel_sigma`` values per window (0: none)
    parameters : names of the isolation score columns
    metadata : configuration to record (signature hash, Hankel configuration, ...)

    Examples
    --------
    >>> with OutputRecording("out.mcap", channels=["y0"], rank=2) as out:   # doctest: +SKIP
    ...     out.on_windows(batch)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        channels: Sequence[str],
        rank: int,
        parameters: Sequence[str] = (),
        metadata: dict[str, Any] | None = None,
        hankel_rank: int = 0,
    ) -> None:
        from foxglove.messages import Log, LogLevel, Timestamp
        from mcap.writer import CompressionType, Writer

        from svfdi_stream.io.writer import LIBRARY

        if rank < 1:
            raise ConfigError(f"rank must be >= 1, not {rank}", field="rank")
        self.path = os.fspath(path)
        self.channels = tuple(channels)
        self.rank = int(rank)
        self.hankel_rank = int(hankel_rank)
        self.parameters = tuple(parameters)
        self._Log, self._LogLevel, self._Timestamp = Log, LogLevel, Timestamp
        self._Window = message_class(WINDOW)
        self._Alarm = message_class(ALARM)
        self._Event = message_class(STREAM_EVENT)
        try:
            f = open(self.path, "wb")  # noqa: SIM115 - closed by the finisher
        except OSError as exc:
            raise RecordingError(f"cannot write: {exc.strerror or exc}", file=self.path) from None
        w = Writer(f, chunk_size=1 << 20, compression=CompressionType.ZSTD, enable_data_crcs=True)
        self._writer = w
        self._finish = _Finisher(f, w)
        self._finalizer = weakref.finalize(self, self._finish)
        w.start(profile="", library=LIBRARY)
        meta = {"version": __version__, "channels": json.dumps(list(self.channels)), "rank": str(self.rank),
                "parameters": json.dumps(list(self.parameters))}
        for k, v in (metadata or {}).items():
            meta[str(k)] = v if isinstance(v, str) else json.dumps(v, default=str)
        w.add_metadata("svfdi", meta)
        ch_meta = {"channels": json.dumps(list(self.channels)), "parameters": json.dumps(list(self.parameters)),
                   "rank": str(self.rank), "hankel_rank": str(self.hankel_rank)}
        sid = w.register_schema(WINDOW, "protobuf", schema_data(WINDOW))
        self._ch_windows = w.register_channel(WINDOWS_TOPIC, "protobuf", sid, ch_meta)
        sid = w.register_schema(ALARM, "protobuf", schema_data(ALARM))
        self._ch_alarms = w.register_channel(ALARMS_TOPIC, "protobuf", sid, {"parameters": ch_meta["parameters"]})
        log_schema = Log.get_schema()
        sid = w.register_schema(log_schema.name, log_schema.encoding, bytes(log_schema.data))
        self._ch_log = w.register_channel(LOG_TOPIC, "protobuf", sid)
        sid = w.register_schema(STREAM_EVENT, "protobuf", schema_data(STREAM_EVENT))
        self._ch_events = w.register_channel(EVENTS_TOPIC, "protobuf", sid)
        self.samples = 0
        self.windows = 0
        self.nan_windows = 0
        self.alarms = 0

    # Sink protocol ---------------------------------------------------------------------------------

    def on_samples(self, t_ns: np.ndarray, y: np.ndarray) -> None:
        self.samples += int(len(t_ns))

    def on_windows(self, batch: WindowBatch) -> None:
        n = len(batch)
        if n == 0:
            return
        self._check_open()
        if batch.sigma.shape[1:] != (self.rank,):
            raise ConfigError(f"windows have {batch.sigma.shape[1:]} sigma values, the output rank is {self.rank}")
        t = np.asarray(batch.t_ns, np.int64).tolist()
        index = np.asarray(batch.index, np.int64).tolist()
        sigma = np.asarray(batch.sigma, np.float64).tolist()
        stat = np.asarray(batch.statistic, np.float64).tolist()
        thr = np.asarray(batch.threshold, np.float64).tolist()
        alarm = np.asarray(batch.alarm, bool).tolist()
        scores = None if batch.scores is None or batch.scores.size == 0 else np.asarray(batch.scores).tolist()
        hs = batch.hankel_sigma
        if hs is not None and hs.shape[1:] != (self.hankel_rank,):
            raise ConfigError(f"windows have {hs.shape[1:]} hankel_sigma values, the output has {self.hankel_rank}")
        hs = None if hs is None or self.hankel_rank == 0 else np.asarray(hs, np.float64).tolist()
        self.nan_windows += int(np.count_nonzero(~np.isfinite(np.asarray(batch.statistic, np.float64))))
        Window = self._Window
        add = self._writer.add_message
        cid = self._ch_windows
        for i in range(n):
            msg = Window(t_ns=t[i], index=index[i], sigma=sigma[i], statistic=stat[i], threshold=thr[i],
                         alarm=alarm[i], scores=scores[i] if scores is not None else (),
                         hankel_sigma=hs[i] if hs is not None else ())
            msg.timestamp.seconds, msg.timestamp.nanos = timestamp(t[i])
            lt = _log_time(t[i])
            add(channel_id=cid, log_time=lt, publish_time=lt, data=msg.SerializeToString(), sequence=index[i])
        self.windows += n

    def on_event(self, event: AlarmEvent | StreamEvent) -> None:
        self._check_open()
        lt = _log_time(event.t_ns)
        sec, nsec = timestamp(event.t_ns)
        if isinstance(event, AlarmEvent):
            msg = self._Alarm(kind=event.kind, t_ns=int(event.t_ns), window=int(event.window),
                              statistic=float(event.statistic), threshold=float(event.threshold),
                              onset_ns=int(event.onset_ns or 0), has_onset=event.onset_ns is not None)
            msg.timestamp.seconds, msg.timestamp.nanos = sec, nsec
            for h in event.isolation:
                msg.isolation.add(parameter=h.parameter, score=float(h.score), drift=float(h.drift))
            self._writer.add_message(channel_id=self._ch_alarms, log_time=lt, publish_time=lt,
                                     data=msg.SerializeToString(), sequence=self.alarms)
            self.alarms += 1
            if event.kind == "raised":
                level = self._LogLevel.Warning
                text = (f"alarm raised at window {event.window}: statistic {event.statistic:.4g} > threshold "
                        f"{event.threshold:.4g}; {_describe_isolation(event.isolation, event.kind)}")
            else:
                level = self._LogLevel.Info
                text = (f"alarm cleared at window {event.window}: statistic {event.statistic:.4g} <= threshold "
                        f"{event.threshold:.4g}; {_describe_isolation(event.isolation, event.kind)}")
            self._log(lt, sec, nsec, level, text, "svfdi.monitor")
        else:
            msg = self._Event(kind=event.kind, t_ns=int(event.t_ns), message=event.message)
            msg.timestamp.seconds, msg.timestamp.nanos = sec, nsec
            self._writer.add_message(channel_id=self._ch_events, log_time=lt, publish_time=lt,
                                     data=msg.SerializeToString())
            level = self._LogLevel.Warning if event.kind == "warning" else self._LogLevel.Info
            self._log(lt, sec, nsec, level, f"{event.kind}: {event.message}", "svfdi.input")

    def _log(self, lt: int, sec: int, nsec: int, level, text: str, name: str) -> None:
        log = self._Log(timestamp=self._Timestamp(sec, nsec), level=level, message=text, name=name)
        self._writer.add_message(channel_id=self._ch_log, log_time=lt, publish_time=lt, data=log.encode())

    def close(self, status: str = "completed", detail: str = "", extra: dict[str, Any] | None = None) -> None:
        """Finish the file (idempotent). ``status`` is recorded in the ``svfdi.status`` metadata, with the
        ``extra`` items (e.g. the source's bridged samples) as strings."""
        if self._finish.done:
            return
        self._finalizer.detach()
        self._finish({"status": status, "detail": detail, "samples": str(self.samples),
                      "windows": str(self.windows), "nan_windows": str(self.nan_windows),
                      "alarm_events": str(self.alarms),
                      **{str(k): str(v) for k, v in (extra or {}).items()}})

    @property
    def closed(self) -> bool:
        return self._finish.done

    def _check_open(self) -> None:
        if self._finish.done:
            raise RecordingError("the output recording is already closed", file=self.path)

    def __enter__(self) -> OutputRecording:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close("interrupted", str(exc) or "KeyboardInterrupt")
        else:
            self.close("failed", f"{exc_type.__name__}: {exc}".splitlines()[0])


# --------------------------------------------------------------------------------------------------
# reading back


@dataclass
class Output:
    """An output recording read back: what the sink was given, in the shared types."""

    windows: WindowBatch
    alarms: list[AlarmEvent]
    events: list[StreamEvent]
    log: list[dict[str, Any]]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def read_output(path: str | os.PathLike) -> Output:
    """Read an output recording written by :class:`OutputRecording` back into arrays and events."""
    from foxglove.messages import Log  # noqa: F401 - only checks the SDK is there
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    path = os.fspath(path)
    Window, Alarm, Event = message_class(WINDOW), message_class(ALARM), message_class(STREAM_EVENT)
    rows: dict[str, list] = {k: [] for k in ("t_ns", "index", "sigma", "statistic", "threshold", "alarm", "scores",
                                             "hankel_sigma")}
    alarms: list[AlarmEvent] = []
    events: list[StreamEvent] = []
    log: list[dict[str, Any]] = []
    parameters: tuple[str, ...] = ()
    rank = 0
    hankel_rank = 0
    log_class = None
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if channel.topic == WINDOWS_TOPIC:
                    parameters = tuple(json.loads(channel.metadata.get("parameters", "[]")))
                    rank = int(channel.metadata.get("rank", "0"))
                    hankel_rank = int(channel.metadata.get("hankel_rank", "0"))
                    m = Window.FromString(message.data)
                    rows["t_ns"].append(m.t_ns)
                    rows["index"].append(m.index)
                    rows["sigma"].append(list(m.sigma))
                    rows["statistic"].append(m.statistic)
                    rows["threshold"].append(m.threshold)
                    rows["alarm"].append(m.alarm)
                    rows["scores"].append(list(m.scores))
                    rows["hankel_sigma"].append(list(m.hankel_sigma))
                elif channel.topic == ALARMS_TOPIC:
                    m = Alarm.FromString(message.data)
                    alarms.append(AlarmEvent(
                        kind=m.kind, t_ns=m.t_ns, window=m.window, statistic=m.statistic, threshold=m.threshold,
                        onset_ns=m.onset_ns if m.has_onset else None,
                        isolation=tuple(Hypothesis(h.parameter, h.score, h.drift) for h in m.isolation)))
                elif channel.topic == EVENTS_TOPIC:
                    m = Event.FromString(message.data)
                    events.append(StreamEvent(kind=m.kind, t_ns=m.t_ns, message=m.message))
                elif channel.topic == LOG_TOPIC:
                    if log_class is None:
                        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                        pool = descriptor_pool.DescriptorPool()
                        for fd in fds.file:
                            pool.Add(fd)
                        log_class = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                    m = log_class.FromString(message.data)
                    log.append({"t_ns": message.log_time, "level": int(m.level), "message": m.message,
                                "name": m.name})
    except (OSError, ValueError, EOFError) as exc:
        raise RecordingError(f"cannot read the output recording: {exc}", file=path) from None
    except Exception as exc:  # mcap's own errors (McapError) and struct errors on damaged files
        raise RecordingError(f"cannot read the output recording: {type(exc).__name__}: {exc}", file=path) from None
    if not rank:
        rank = int(metadata.get("svfdi", {}).get("rank", "0") or 0)
        parameters = tuple(json.loads(metadata.get("svfdi", {}).get("parameters", "[]")))
    q = len(parameters)
    n = len(rows["t_ns"])
    windows = WindowBatch(
        t_ns=np.asarray(rows["t_ns"], np.int64),
        index=np.asarray(rows["index"], np.int64),
        sigma=np.asarray(rows["sigma"], np.float64).reshape(n, rank),
        statistic=np.asarray(rows["statistic"], np.float64),
        threshold=np.asarray(rows["threshold"], np.float64),
        alarm=np.asarray(rows["alarm"], bool),
        scores=np.array([r if len(r) == q else [np.nan] * q for r in rows["scores"]], np.float64).reshape(n, q)
        if q else None,
        parameters=parameters,
        hankel_sigma=np.array([r if len(r) == hankel_rank else [np.nan] * hankel_rank for r in rows["hankel_sigma"]],
                              np.float64).reshape(n, hankel_rank) if hankel_rank else None,
    )
    return Output(windows, alarms, events, log, metadata)
