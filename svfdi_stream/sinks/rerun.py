"""The Rerun sink: singular-value trends, detection statistic, alarms and isolation, live or saved.

What goes where (entity paths are part of what users and tests rely on):

========================  =================================================================
``sigma``                 the feature trend per window (σ_1..σ_r, or tan θ of the subspace
                          feature), one entity, series named by static SeriesLines
``hankel/sigma``          the data Hankel's r largest singular values over ‖H‖_F per window
                          (``WindowBatch.hankel_sigma``, on every run whatever the feature)
``detection/statistic``   the detection statistic per window
``detection/threshold``   the alarm threshold in force per window
``detection/alarm``       alarm state per window (1 raised, 0 not)
``isolation/scores``      isolation score per parameter (BarChart, one bar per parameter)
``isolation/legend``      which parameter each bar is (static TextDocument)
``events/alarms``         alarm raised (WARN) / cleared (INFO), with the isolation ranking
``events/stream``         stream events (gaps, warnings), WARN
``raw``                   the p raw channels, decimated for display (bucket means)
========================  =================================================================

Timelines: ``time`` (recording time, a timestamp from the integer-ns log times) and ``window`` (the
running window index, a sequence); the raw channels have only ``time``. During a replay (``live=False``)
windows are buffered and sent as columns; live (``live=True``) every window is logged as it comes.
A default blueprint lays out the views; it is sent with the recording so a viewer opens on it.

Modes: ``save`` writes an .rrd file; ``spawn`` starts the native viewer (needs a display); ``serve``
hosts a gRPC server and a web viewer on 127.0.0.1 only and prints the URL to open; ``connect`` streams
to a running viewer or server at a ``rerun+http://…/proxy`` URL. Starting viewers and reaching them:
:mod:`svfdi_stream.sinks.rerun_viewer`.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import urllib.parse
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from svfdi_stream.errors import ConfigError, DataError
from svfdi_stream.sinks.rerun_viewer import (
    ViewerError,
    free_port,
    has_display,
    port_in_use,
    rerun_executable,
    start_child,
    start_web_viewer,
    stop_process,
    viewer_command,
    wait_for_port,
    web_viewer_url,
)
from svfdi_stream.results import DRIFT_LABELS, AlarmEvent, StreamEvent, WindowBatch, hypothesis_text

Mode = Literal["save", "spawn", "serve", "connect"]
MODES: tuple[str, ...] = ("save", "spawn", "serve", "connect")
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
# Display rate of the raw channels: a context trace, not the data (the monitor sees every sample). At 20 Hz
# the traces were 95 % of an hour's .rrd and most of the sink's cost (benchmarks/rerun_cost.py).
DEFAULT_RAW_RATE_HZ = 10.0

ENTITY_SIGMA = "sigma"
ENTITY_HANKEL_SIGMA = "hankel/sigma"
ENTITY_STATISTIC = "detection/statistic"
ENTITY_THRESHOLD = "detection/threshold"
ENTITY_ALARM = "detection/alarm"
ENTITY_ISOLATION = "isolation/scores"
ENTITY_ISOLATION_LEGEND = "isolation/legend"
ENTITY_ALARM_LOG = "events/alarms"
ENTITY_STREAM_LOG = "events/stream"
ENTITY_RAW = "raw"
TIMELINE_TIME = "time"
TIMELINE_WINDOW = "window"


def feature_label(config: dict) -> str:
    """How the tracked feature is named in series names, from a monitor's ``config``: σ or tan θ."""
    return "tan θ" if config.get("feature") == "subspace" else "σ"


def _timestamps(t_ns: np.ndarray) -> np.ndarray:
    """Integer-ns log times as ``datetime64[ns]`` (Rerun reads plain numbers as seconds)."""
    return np.asarray(t_ns, dtype=np.int64).astype("datetime64[ns]")


class _ArrowBatch:
    """A ready Arrow array as a component batch (what ``ComponentColumn`` partitions)."""

    def __init__(self, array) -> None:
        self._array = array

    def as_arrow_array(self):
        return self._array


def _bar_chart_column(rr, scores: np.ndarray):
    """A ``BarChart:values`` column of n 1-D tensors (one per row of ``scores``, (n, q) float64).

    The Python SDK builds tensors one at a time (``TensorDataBatch`` refuses batches), so the Arrow array
    is assembled here in the layout of a one-row ``BarChart`` (shape, names, a dense union buffer whose F64
    member holds the values); checked against row-by-row logging in the tests.
    """
    import pyarrow as pa

    n, q = scores.shape
    template = rr.BarChart(np.zeros(q)).values
    (described,) = rr.BarChart(np.zeros(q)).as_component_batches()
    struct_type = template.as_arrow_array().type
    union_type = struct_type.field("buffer").type
    f64 = union_type.type_codes[[union_type.field(i).name for i in range(union_type.num_fields)].index("F64")]
    row_offsets = pa.array(np.arange(0, (n + 1) * q, q, dtype=np.int32))
    children = []
    for i in range(union_type.num_fields):
        f = union_type.field(i)
        if union_type.type_codes[i] == f64:
            children.append(pa.ListArray.from_arrays(row_offsets, pa.array(scores.reshape(-1), pa.float64()),
                                                     type=f.type))
        else:
            children.append(pa.array([], type=f.type))
    type_ids = pa.py_buffer(np.full(n, f64, np.int8).tobytes())
    value_offsets = pa.py_buffer(np.arange(n, dtype=np.int32).tobytes())
    buffer = pa.Array.from_buffers(union_type, n, [None, type_ids, value_offsets], children=children)
    shape = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32)), pa.array(np.full(n, q, np.uint64)),
                                     type=struct_type.field("shape").type)
    names = pa.nulls(n, struct_type.field("names").type)
    array = pa.StructArray.from_arrays([shape, names, buffer], fields=list(struct_type))
    if array.type != struct_type:
        raise TypeError(f"bar chart column type {array.type} differs from the SDK's {struct_type}")
    return rr.ComponentColumn(described.component_descriptor(), _ArrowBatch(array))


def _format_isolation(isolation: Sequence, top: int = 4) -> str:
    """The best ``top`` hypotheses, best first (the bar chart shows every parameter's score)."""
    if not isolation:
        return "no hypothesis"
    text = ", ".join(hypothesis_text(h) for h in isolation[:top])
    return text + (f", … {len(isolation) - top} more" if len(isolation) > top else "")


class RerunSink:
    """Send monitor outputs to Rerun; implements the :class:`~svfdi_stream.results.Sink` protocol.

    Parameters
    ----------
    mode : "save", "spawn", "serve" or "connect"
    target : str or None
        save: the .rrd path (required); connect: a ``rerun+http://HOST:PORT/proxy`` URL (default
        ``rerun+http://127.0.0.1:9876/proxy``); spawn, serve: unused.
    channels : sequence of str
        Names of the p raw channels, in column order of ``on_samples``' ``y``.
    rank : int
        r, the number of tracked features per window (columns of ``WindowBatch.sigma``).
    hankel_rank : int
        Columns of ``WindowBatch.hankel_sigma`` (0: no "Hankel singular values" panel).
    parameters : sequence of str
        Names of the q isolation hypotheses (columns of ``WindowBatch.scores``).
    feature_label : str
        Label of the tracked feature in series names: "σ" for singular values, e.g. "tan θ" for the
        principal-angle tangents of the subspace feature.
    live : bool
        Log every window as it comes (a live loop, ``--realtime``); otherwise buffer windows and send
        them as columns (a replay).
    application_id, recording_name : str
        How the recording is named in the viewer (default name: the .rrd's stem, else the application).
    raw_rate_hz : float
        Display rate of the raw channels: the mean over each 1/raw_rate_hz bucket of the absolute time grid
        is logged (a boxcar low-pass, so faster content is attenuated, not aliased); default 10 Hz. 0 logs no
        raw data.
    grpc_port, web_port : int
        serve: ports on 127.0.0.1 for the gRPC server and the web viewer (0 picks free ones);
        spawn: ``grpc_port`` is the native viewer's port.
    keep_serving : bool
        serve: ``close()`` (after a clean end of the stream) keeps the process serving until Ctrl-C, so the
        viewer can still be opened; False (tests, embedding) stops serving at ``close()``.
    flush_windows, flush_interval_s : int, float
        Replay mode: send the buffered windows once this many are waiting or this long has passed.

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> from svfdi_stream.results import WindowBatch
    >>> path = os.path.join(tempfile.mkdtemp(), "run.rrd")
    >>> with RerunSink(mode="save", target=path, channels=["y1"], rank=2) as sink:
    ...     sink.on_windows(WindowBatch(t_ns=np.array([10**9]), index=np.array([0]), sigma=np.ones((1, 2)),
    ...         statistic=np.array([0.5]), threshold=np.array([3.0]), alarm=np.array([False])))
    >>> os.path.getsize(path) > 0
    True
    """

    def __init__(
        self,
        *,
        mode: Mode,
        target: str | os.PathLike | None = None,
        channels: Sequence[str],
        rank: int,
        parameters: Sequence[str] = (),
        feature_label: str = "σ",
        hankel_rank: int = 0,
        live: bool = False,
        application_id: str = "svfdi-stream",
        recording_name: str | None = None,
        raw_rate_hz: float = DEFAULT_RAW_RATE_HZ,
        grpc_port: int = 9876,
        web_port: int = 9090,
        keep_serving: bool = False,
        flush_windows: int = 512,
        flush_interval_s: float = 1.0,
    ) -> None:
        if mode not in MODES:
            raise ConfigError(f"unknown Rerun mode {mode!r}; expected one of {', '.join(MODES)}", field="mode")
        if int(rank) < 1:
            raise ConfigError(f"rank must be >= 1, got {rank}", field="rank")
        if not np.isfinite(raw_rate_hz) or raw_rate_hz < 0:
            raise ConfigError(f"raw_rate_hz must be >= 0, got {raw_rate_hz}", field="raw_rate_hz")
        if flush_windows < 1:
            raise ConfigError(f"flush_windows must be >= 1, got {flush_windows}", field="flush_windows")
        self.mode: Mode = mode
        self.channels = tuple(str(c) for c in channels)
        self.rank = int(rank)
        self.hankel_rank = max(0, int(hankel_rank))
        self.parameters = tuple(str(p) for p in parameters)
        self.feature_label = feature_label
        self.live = bool(live)
        self.keep_serving = bool(keep_serving)
        self.flush_windows = int(flush_windows)
        self.flush_interval_s = float(flush_interval_s)
        self.url: str | None = None  # serve/connect/spawn: the gRPC URL; serve: also web_url
        self.web_url: str | None = None
        self.path: Path | None = None
        self._closed = False
        self._web_process: subprocess.Popen | None = None
        self.viewer_process: subprocess.Popen | None = None  # spawn: the native viewer, left running
        self._bucket_ns = int(round(1e9 / raw_rate_hz)) if raw_rate_hz > 0 else 0
        self._raw_carry: tuple[int, np.ndarray, int, int] | None = None  # bucket, sum, count, last t_ns
        self._raw_t: list[np.ndarray] = []
        self._raw_y: list[np.ndarray] = []
        self._pending: list[WindowBatch] = []
        self._pending_n = 0
        self._last_flush = time.monotonic()
        self._t0_ns: int | None = None
        self._recording_started = False

        import rerun as rr

        self._rr = rr
        if recording_name is None:
            recording_name = Path(target).stem if mode == "save" and target else application_id
        self.recording_name = recording_name
        self.blueprint = self.default_blueprint()
        self.rec = rr.RecordingStream(application_id, make_default=False, make_thread_default=False)
        try:
            self._open(target, grpc_port=grpc_port, web_port=web_port)
            self.rec.send_recording_name(recording_name)
            self._log_static()
        except BaseException:
            self._shutdown()
            raise

    # ------------------------------------------------------------------ setup

    def _open(self, target, *, grpc_port: int, web_port: int) -> None:
        if self.mode == "save":
            if not target:
                raise ConfigError("Rerun save mode needs an output .rrd path", field="--rerun-save")
            path = Path(target)
            if not path.parent.is_dir():
                raise ConfigError("the folder of the .rrd output does not exist", file=str(path))
            if path.is_dir():
                raise ConfigError("the .rrd output is a folder", file=str(path))
            self.path = path
            self.rec.save(path, default_blueprint=self.blueprint)
        elif self.mode == "connect":
            url = str(target) if target else DEFAULT_CONNECT_URL
            parsed = urllib.parse.urlparse(url)
            if parsed.scheme not in ("rerun", "rerun+http", "rerun+https") or not parsed.netloc:
                raise ConfigError(
                    f"cannot connect to {url!r}: expected rerun+http://HOST:PORT/proxy", field="--rerun-connect"
                )
            self.url = url
            self.rec.connect_grpc(url, default_blueprint=self.blueprint)
        elif self.mode == "spawn":
            self._spawn(grpc_port)
        else:
            self._serve(grpc_port, web_port)

    def _spawn(self, port: int) -> None:
        if not has_display():
            raise ViewerError(
                "cannot start the native Rerun viewer: no display (DISPLAY and WAYLAND_DISPLAY are unset); "
                "use --rerun-serve for a browser or --rerun-save OUT.rrd",
                field="--rerun-spawn",
            )
        exe = rerun_executable()
        if exe is None:
            raise ViewerError("cannot start the native Rerun viewer: no rerun executable found", field="--rerun-spawn")
        # started here, not by rr.spawn: that one gives the viewer no bind address (Rerun's default is every
        # interface); a viewer already on the port is reused as rr.spawn does
        if not port_in_use(port):
            self.viewer_process = start_child(viewer_command(exe, port), die_with_parent=False)
            if not wait_for_port(port, 10.0):
                raise ViewerError(f"the native Rerun viewer did not start (nothing listens on port {port})",
                                  field="--rerun-spawn")
        self.url = f"rerun+http://127.0.0.1:{port}/proxy"
        self.rec.connect_grpc(self.url, default_blueprint=self.blueprint)

    def _serve(self, grpc_port: int, web_port: int) -> None:
        rr = self._rr
        grpc_port = grpc_port or free_port()
        web_port = web_port or free_port()
        if web_port == grpc_port:
            web_port = free_port()
        for port, what in ((grpc_port, "gRPC"), (web_port, "web viewer")):
            if port_in_use(port):
                raise ViewerError(f"cannot serve the Rerun {what} on 127.0.0.1:{port}: the port is in use",
                                  field="--rerun-serve")
        # The SDK's own web-viewer server binds every interface; the CLI's binds where it is told. So the
        # data are served from this process (gRPC, loopback) and the viewer's files by a `rerun` child.
        self.rec.set_sinks(rr.GrpcServerSink(bind_ip="127.0.0.1", port=grpc_port), default_blueprint=self.blueprint)
        self.url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        self._web_process = start_web_viewer(self.url, web_port)
        self.web_url = web_viewer_url(web_port, self.url)
        print(f"Rerun web viewer: open {self.web_url}", file=sys.stderr)
        print(f"  (native viewer: rerun {self.url}; both on 127.0.0.1 only — tunnel the two ports, e.g. "
              f"ssh -L {web_port}:127.0.0.1:{web_port} -L {grpc_port}:127.0.0.1:{grpc_port}, to watch from "
              f"another machine)", file=sys.stderr)

    def default_blueprint(self):
        """The layout a viewer opens on: trends and statistic on the left, alarms and isolation on the right."""
        import rerun.blueprint as rrb

        # the whole run on the time axis, not a window behind the cursor; all plots share it
        everything = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())

        def plot(origin: str, name: str):
            return rrb.TimeSeriesView(origin=origin, name=name, axis_x=rrb.TimeAxis(view_range=everything),
                                      plot_legend=rrb.PlotLegend(corner="LeftTop"))

        left = [
            plot(f"/{ENTITY_SIGMA}", f"{self.feature_label} per window"),
            plot("/detection", "Detection statistic, threshold and alarm"),
        ]
        shares = [3.0, 2.0]
        if self.hankel_rank:  # beside the feature trend, on every run
            left.insert(1, plot(f"/{ENTITY_HANKEL_SIGMA}", "Hankel singular values"))
            shares = [2.5, 2.5, 2.0]
        if self._bucket_ns:
            left.append(plot(f"/{ENTITY_RAW}", "Raw channels (display rate)"))
            shares.append(2.0)
        right = [
            rrb.TextLogView(origin="/events", name="Alarms and stream events"),
            rrb.BarChartView(origin=f"/{ENTITY_ISOLATION}", name="Isolation score per parameter"),
        ]
        if self.parameters:  # the title is cut short with many parameters: the legend stays readable
            right.append(rrb.TextDocumentView(origin=f"/{ENTITY_ISOLATION_LEGEND}", name="Bars", titlebar=False))
        right = rrb.Vertical(*right, row_shares=[3.0, 2.0, 0.45][:len(right)])
        return rrb.Blueprint(
            rrb.Horizontal(rrb.Vertical(*left, row_shares=shares), right, column_shares=[3.0, 2.0]),
            rrb.TimePanel(timeline=TIMELINE_TIME, state="collapsed"),
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
        )

    def _log_static(self) -> None:
        rr = self._rr
        names = [f"{self.feature_label}_{i + 1}" for i in range(self.rank)]
        self.rec.log(ENTITY_SIGMA, rr.SeriesLines(names=names, widths=[1.5] * self.rank), static=True)
        if self.hankel_rank:
            self.rec.log(ENTITY_HANKEL_SIGMA, rr.SeriesLines(names=[f"σ_{i + 1}/‖H‖" for i in range(self.hankel_rank)],
                                                             widths=[1.5] * self.hankel_rank), static=True)
        self.rec.log(ENTITY_STATISTIC, rr.SeriesLines(names=["statistic"], colors=[[31, 119, 180]], widths=[1.5]),
                     static=True)
        self.rec.log(ENTITY_THRESHOLD, rr.SeriesLines(names=["threshold"], colors=[[214, 39, 40]], widths=[2.0]),
                     static=True)
        self.rec.log(ENTITY_ALARM, rr.SeriesLines(names=["alarm (1 = raised)"], colors=[[255, 127, 14]],
                                                  widths=[1.5]), static=True)
        if self._bucket_ns and self.channels:
            self.rec.log(ENTITY_RAW, rr.SeriesLines(names=list(self.channels)), static=True)
        if self.parameters:
            bars = " · ".join(f"**{i}** {p}" for i, p in enumerate(self.parameters))
            self.rec.log(ENTITY_ISOLATION_LEGEND, rr.TextDocument(f"Isolation bars: {bars}",
                                                                  media_type=rr.MediaType.MARKDOWN), static=True)

    def _note_start(self, t_ns: int) -> None:
        if self._t0_ns is None:
            self._t0_ns = int(t_ns)
        if not self._recording_started:
            self._recording_started = True
            self.rec.send_recording_start_time_nanos(int(t_ns))

    # ------------------------------------------------------------------ Sink protocol

    def on_samples(self, t_ns: np.ndarray, y: np.ndarray) -> None:
        """Raw samples (n,) int64 ns and (n, p): decimated to bucket means and buffered for display."""
        self._check_open()
        t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        y = np.asarray(y, dtype=np.float64)
        if y.ndim == 1:
            y = y.reshape(-1, 1)
        if y.shape != (t_ns.shape[0], len(self.channels)):
            raise DataError(f"samples of shape {y.shape} do not match {t_ns.shape[0]} times × "
                            f"{len(self.channels)} channels", field="y")
        if t_ns.size == 0:
            return
        self._note_start(t_ns[0])
        if not self._bucket_ns:
            return
        bucket = t_ns // self._bucket_ns
        starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
        sums = np.add.reduceat(y, starts, axis=0)
        counts = np.diff(np.r_[starts, t_ns.size])
        last_t = t_ns[np.r_[starts[1:], t_ns.size] - 1]
        ids = bucket[starts]
        if self._raw_carry is not None:
            c_id, c_sum, c_count, c_last = self._raw_carry
            if ids[0] == c_id:
                sums[0] += c_sum
                counts[0] += c_count
            else:
                self._raw_t.append(np.array([c_last], np.int64))
                self._raw_y.append((c_sum / c_count)[None, :])
        done = slice(0, len(ids) - 1)  # the last bucket may continue in the next block
        if len(ids) > 1:
            self._raw_t.append(last_t[done])
            self._raw_y.append(sums[done] / counts[done, None])
        self._raw_carry = (int(ids[-1]), sums[-1].copy(), int(counts[-1]), int(last_t[-1]))
        self._maybe_flush()

    def on_windows(self, batch: WindowBatch) -> None:
        """Per-window outputs: buffered and sent as columns (replay) or logged one by one (live)."""
        self._check_open()
        n = len(batch)
        if n == 0:
            return
        sigma = np.asarray(batch.sigma, dtype=np.float64)
        if sigma.shape != (n, self.rank):
            raise DataError(f"sigma of shape {sigma.shape} does not match {n} windows × rank {self.rank}",
                            field="sigma")
        if self.hankel_rank and (batch.hankel_sigma is None or np.shape(batch.hankel_sigma) != (n, self.hankel_rank)):
            raise DataError(f"hankel_sigma of shape {np.shape(batch.hankel_sigma)} does not match {n} windows × "
                            f"{self.hankel_rank}", field="hankel_sigma")
        if batch.scores is not None and np.shape(batch.scores) != (n, len(self.parameters)):
            raise DataError(f"scores of shape {np.shape(batch.scores)} do not match {n} windows × "
                            f"{len(self.parameters)} parameters", field="scores")
        self._note_start(int(batch.t_ns[0]))
        if self.live:
            self._log_windows_live(batch)
        else:
            self._pending.append(batch)
            self._pending_n += n
            self._maybe_flush()

    def on_event(self, event: AlarmEvent | StreamEvent) -> None:
        """An alarm raised (WARN) or cleared (INFO), or a stream event (WARN), as a TextLog row."""
        self._check_open()
        rr = self._rr
        self._note_start(event.t_ns)
        t0 = self._t0_ns if self._t0_ns is not None else event.t_ns
        # sent as a one-row column, so the row has only the recording's timelines (no wall-clock log_time)
        indexes = [rr.TimeColumn(TIMELINE_TIME, timestamp=_timestamps(np.array([event.t_ns])))]
        if isinstance(event, AlarmEvent):
            indexes.append(rr.TimeColumn(TIMELINE_WINDOW, sequence=[int(event.window)]))
            at = (event.t_ns - t0) / 1e9
            onset = "" if event.onset_ns is None else f"; onset ≈ {(event.onset_ns - t0) / 1e9:.1f} s"
            if event.kind == "raised":
                text = (f"ALARM raised at {at:.1f} s (window {event.window}): statistic {event.statistic:.3g} "
                        f"> threshold {event.threshold:.3g}{onset}; isolation {DRIFT_LABELS[event.kind]}: "
                        f"{_format_isolation(event.isolation)}")
                level = rr.TextLogLevel.WARN
            else:
                text = (f"Alarm cleared at {at:.1f} s (window {event.window}): statistic {event.statistic:.3g} "
                        f"≤ threshold {event.threshold:.3g}{onset}; isolation {DRIFT_LABELS[event.kind]}: "
                        f"{_format_isolation(event.isolation)}")
                level = rr.TextLogLevel.INFO
            entity = ENTITY_ALARM_LOG
        else:
            text, level, entity = f"{event.kind}: {event.message}", rr.TextLogLevel.WARN, ENTITY_STREAM_LOG
        self.rec.send_columns(entity, indexes=indexes, columns=rr.TextLog.columns(text=[text], level=[level]),
                              strict=True)

    def flush(self) -> None:
        """Send everything buffered (windows and complete raw buckets)."""
        self._send_pending()
        self._send_raw()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Send what is buffered and finish the recording (the .rrd footer); safe to call more than once.

        In serve mode with ``keep_serving``, after a clean end this blocks, serving, until Ctrl-C.
        """
        if self._closed:
            return
        clean_end = sys.exc_info()[0] is None
        try:
            if self._raw_carry is not None:
                _, c_sum, c_count, c_last = self._raw_carry
                self._raw_t.append(np.array([c_last], np.int64))
                self._raw_y.append((c_sum / c_count)[None, :])
                self._raw_carry = None
            self.flush()
            self.rec.flush()
            if self.mode == "serve" and self.keep_serving and clean_end:
                self._serve_until_interrupted()
        finally:
            self._shutdown()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _check_open(self) -> None:
        if self._closed:
            raise ConfigError("the Rerun sink is closed", field="rerun")

    def _maybe_flush(self) -> None:
        if self._pending_n >= self.flush_windows or time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def _send_pending(self) -> None:
        if not self._pending:
            return
        batches, self._pending, self._pending_n = self._pending, [], 0
        rr = self._rr
        t_ns = np.concatenate([b.t_ns for b in batches])
        index = np.concatenate([b.index for b in batches]).astype(np.int64)
        indexes = [rr.TimeColumn(TIMELINE_TIME, timestamp=_timestamps(t_ns)),
                   rr.TimeColumn(TIMELINE_WINDOW, sequence=index)]
        cat = np.concatenate
        series = (
            (ENTITY_SIGMA, cat([np.asarray(b.sigma, np.float64) for b in batches])),
            (ENTITY_STATISTIC, cat([np.asarray(b.statistic, np.float64) for b in batches])),
            (ENTITY_THRESHOLD, cat([np.asarray(b.threshold, np.float64) for b in batches])),
            (ENTITY_ALARM, cat([np.asarray(b.alarm, np.float64) for b in batches])),
        )
        if self.hankel_rank:
            series += ((ENTITY_HANKEL_SIGMA, cat([np.asarray(b.hankel_sigma, np.float64) for b in batches])),)
        for path, values in series:
            self.rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=values), strict=True)
        with_scores = [b for b in batches if b.scores is not None]
        if with_scores:
            scores = cat([np.asarray(b.scores, np.float64) for b in with_scores])
            keep = np.isfinite(scores).any(axis=1)
            if keep.any():
                t_s = cat([b.t_ns for b in with_scores])[keep]
                i_s = cat([b.index for b in with_scores]).astype(np.int64)[keep]
                self._send_scores(t_s, i_s, scores[keep])

    def _send_scores(self, t_ns: np.ndarray, index: np.ndarray, scores: np.ndarray) -> None:
        """One BarChart per window, sent as one column (row-by-row logging cost ~1 ms a window)."""
        rr = self._rr
        try:
            column = _bar_chart_column(rr, scores)
        except Exception:  # noqa: BLE001 - another SDK layout: fall back to logging row by row
            self._log_scores(t_ns, index, scores)
            return
        indexes = [rr.TimeColumn(TIMELINE_TIME, timestamp=_timestamps(t_ns)),
                   rr.TimeColumn(TIMELINE_WINDOW, sequence=index)]
        self.rec.send_columns(ENTITY_ISOLATION, indexes=indexes, columns=[column], strict=True)

    def _log_scores(self, t_ns: np.ndarray, index: np.ndarray, scores: np.ndarray) -> None:
        rr = self._rr
        for t, i, row in zip(t_ns, index, scores, strict=True):
            if not np.isfinite(row).any():
                continue
            self.rec.set_time(TIMELINE_TIME, timestamp=np.datetime64(int(t), "ns"))
            self.rec.set_time(TIMELINE_WINDOW, sequence=int(i))
            self.rec.log(ENTITY_ISOLATION, rr.BarChart(row), strict=True)
        self.rec.reset_time()

    def _log_windows_live(self, batch: WindowBatch) -> None:
        rr = self._rr
        scores = None if batch.scores is None else np.asarray(batch.scores, np.float64)
        for k in range(len(batch)):
            self.rec.set_time(TIMELINE_TIME, timestamp=np.datetime64(int(batch.t_ns[k]), "ns"))
            self.rec.set_time(TIMELINE_WINDOW, sequence=int(batch.index[k]))
            self.rec.log(ENTITY_SIGMA, rr.Scalars(np.asarray(batch.sigma[k], np.float64)), strict=True)
            if self.hankel_rank:
                self.rec.log(ENTITY_HANKEL_SIGMA, rr.Scalars(np.asarray(batch.hankel_sigma[k], np.float64)),
                             strict=True)
            self.rec.log(ENTITY_STATISTIC, rr.Scalars(float(batch.statistic[k])), strict=True)
            self.rec.log(ENTITY_THRESHOLD, rr.Scalars(float(batch.threshold[k])), strict=True)
            self.rec.log(ENTITY_ALARM, rr.Scalars(float(bool(batch.alarm[k]))), strict=True)
            if scores is not None and np.isfinite(scores[k]).any():
                self.rec.log(ENTITY_ISOLATION, rr.BarChart(scores[k]), strict=True)
        self.rec.reset_time()

    def _send_raw(self) -> None:
        if not self._raw_t:
            return
        rr = self._rr
        t_ns = np.concatenate(self._raw_t)
        y = np.concatenate(self._raw_y)
        self._raw_t, self._raw_y = [], []
        self.rec.send_columns(ENTITY_RAW, indexes=[rr.TimeColumn(TIMELINE_TIME, timestamp=_timestamps(t_ns))],
                              columns=rr.Scalars.columns(scalars=y), strict=True)

    def _serve_until_interrupted(self) -> None:
        import signal
        import threading

        print(f"Replay finished; serving the Rerun viewer at {self.web_url} until Ctrl-C", file=sys.stderr)

        def interrupt(signum, frame):  # noqa: ARG001 - SIGTERM ends the serving like Ctrl-C
            raise KeyboardInterrupt

        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGTERM, interrupt) if main else None
        try:
            while self._web_process is None or self._web_process.poll() is None:
                time.sleep(0.5)
        except KeyboardInterrupt:
            print("stopped serving the Rerun viewer", file=sys.stderr)
        finally:
            if main:
                signal.signal(signal.SIGTERM, previous)

    def _shutdown(self) -> None:
        self._closed = True
        try:
            self.rec.disconnect()  # flushes and finishes the sink (writes the .rrd footer)
        finally:
            proc, self._web_process = self._web_process, None
            if proc is not None:
                stop_process(proc)


# ---------------------------------------------------------------------- command-line options


def add_rerun_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the mutually exclusive ``--rerun-save | --rerun-connect | --rerun-serve | --rerun-spawn`` options."""
    group = parser.add_argument_group("Rerun viewing")
    mx = group.add_mutually_exclusive_group()
    mx.add_argument("--rerun-save", metavar="OUT.rrd", help="write singular values, statistic and alarms to an "
                    ".rrd file (open it with `rerun OUT.rrd`)")
    mx.add_argument("--rerun-connect", metavar="URL", nargs="?", const=DEFAULT_CONNECT_URL,
                    help=f"stream to a running Rerun viewer or server (default {DEFAULT_CONNECT_URL})")
    mx.add_argument("--rerun-serve", action="store_true",
                    help="serve a web viewer on 127.0.0.1 (prints the URL to open; keeps serving after the "
                    "end until Ctrl-C)")
    mx.add_argument("--rerun-spawn", action="store_true", help="start the native Rerun viewer (needs a display)")
    group.add_argument("--rerun-raw-hz", type=float, default=DEFAULT_RAW_RATE_HZ, metavar="HZ",
                       help="display rate of the raw channels in Rerun (bucket means; default "
                       f"{DEFAULT_RAW_RATE_HZ:g}, 0: none)")


def sink_from_args(
    args: argparse.Namespace,
    *,
    channels: Sequence[str],
    rank: int,
    parameters: Sequence[str] = (),
    live: bool = False,
    feature_label: str = "σ",
    recording_name: str | None = None,
    hankel_rank: int = 0,
) -> RerunSink | None:
    """The :class:`RerunSink` the parsed options ask for, or None when no ``--rerun-*`` option was given."""
    raw_rate_hz = getattr(args, "rerun_raw_hz", None)
    common = dict(channels=channels, rank=rank, parameters=parameters, live=live, feature_label=feature_label,
                  recording_name=recording_name, hankel_rank=hankel_rank,
                  raw_rate_hz=DEFAULT_RAW_RATE_HZ if raw_rate_hz is None else raw_rate_hz)
    if getattr(args, "rerun_save", None):
        return RerunSink(mode="save", target=args.rerun_save, **common)
    if getattr(args, "rerun_connect", None):
        return RerunSink(mode="connect", target=args.rerun_connect, **common)
    if getattr(args, "rerun_serve", False):
        return RerunSink(mode="serve", keep_serving=True, **common)
    if getattr(args, "rerun_spawn", False):
        return RerunSink(mode="spawn", **common)
    return None
