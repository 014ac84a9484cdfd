"""Replay: a recording through the monitor into sinks, with nothing lost on errors or interruption.

``replay_file`` is the one code path behind ``svfdi replay``, ``svfdi replay-many`` (each worker) and the
offline half of ``svfdi monitor``: source blocks go to :class:`~svfdi_stream.detect.monitor.Monitor`, its
windows and events to every sink, and the summary (the ``replay --json`` object) comes back. Sinks are
closed on every exit path, so output files are always finished; damage in the recording after readable
data is reported after everything readable has been replayed and written.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from svfdi_stream import __version__
from svfdi_stream.errors import SvfdiError
from svfdi_stream.results import AlarmEvent, Sink, StreamEvent


@dataclass
class ReplayResult:
    """The replay summary (``replay --json``) and, when the recording was damaged or the run stopped, why."""

    summary: dict[str, Any]
    error: SvfdiError | None = None
    interrupted: bool = False
    events: list[AlarmEvent | StreamEvent] = field(default_factory=list)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into KeyboardInterrupt for the duration (main thread only), so outputs get finished."""
    try:
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


class _Pacer:
    """Sleeps so that recording time advances at ``speed`` times wall-clock time."""

    def __init__(self, speed: float) -> None:
        self.speed = speed
        self.t0_ns: int | None = None
        self.wall0 = 0.0

    def wait_until(self, t_ns: int) -> None:
        if self.t0_ns is None:
            self.t0_ns, self.wall0 = t_ns, time.monotonic()
            return
        due = self.wall0 + (t_ns - self.t0_ns) / 1e9 / self.speed
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def _pieces(t_ns: np.ndarray, y: np.ndarray, max_span_ns: int | None) -> Iterable[tuple[np.ndarray, np.ndarray]]:
    """Split a block into pieces of at most ``max_span_ns`` (for smooth real-time pacing)."""
    if max_span_ns is None or len(t_ns) < 2 or t_ns[-1] - t_ns[0] <= max_span_ns:
        yield t_ns, y
        return
    edges = np.searchsorted(t_ns, np.arange(t_ns[0], t_ns[-1] + 1, max_span_ns)[1:])
    start = 0
    for stop in [*edges.tolist(), len(t_ns)]:
        if stop > start:
            yield t_ns[start:stop], y[start:stop]
            start = stop


@dataclass
class RunState:
    """What a run has seen so far: kept up to date while it runs, so partial runs can be summarised.

    ``windows`` counts the windows, ``scored_windows`` those with a finite statistic (a window of missing
    data has none), ``far_windows`` those whose statistic was over :data:`FAR_RATIO` times its threshold,
    ``log_ratio_sum`` sums ln(statistic / threshold) over the scored windows (for the fit warning).
    """

    samples: int = 0
    t_first_ns: int | None = None
    events: list[AlarmEvent | StreamEvent] = field(default_factory=list)
    windows: int = 0
    scored_windows: int = 0
    far_windows: int = 0
    log_ratio_sum: float = 0.0
    t_last_ns: int = 0

    def count(self, w: Any) -> None:
        """Take in one update's windows (their ``statistic``, ``threshold`` and ``t_ns`` arrays)."""
        ratio = np.asarray(w.statistic, dtype=float) / np.asarray(w.threshold, dtype=float)
        finite = ratio[np.isfinite(ratio)]
        self.windows += len(ratio)
        self.scored_windows += len(finite)
        self.far_windows += int(np.count_nonzero(finite > FAR_RATIO))
        self.log_ratio_sum += float(np.sum(np.log(np.maximum(finite, 1e-300))))
        self.t_last_ns = int(w.t_ns[-1])


#: A window whose statistic is this many times its threshold is far from what the faults the signature is
#: for do (the bundled chain4 -5 % k2 drop: 90 % of its windows under 12x, none over 15x); on most windows
#: it means other data: another plant, other sensors or units, or a change far beyond the drifts it can
#: estimate (a paper-uncoupled recording against the paper-coupled signature: 90 % over 50x, median 92x).
FAR_RATIO = 30.0
#: Share of the windows that must be that far (and the fewest windows) before the warning is given.
FAR_SHARE, FAR_MIN_WINDOWS = 0.5, 5
#: How the fit warning begins (``replay`` prints it on stderr, ``monitor`` as a warning event).
FIT_WARNING = "this does not look like the plant the signature was learned on"


def fit_warning(state: RunState) -> StreamEvent | None:
    """The warning that the data do not look like the signature's plant, when most windows are far off."""
    scored = state.scored_windows
    if scored < FAR_MIN_WINDOWS or state.far_windows <= FAR_SHARE * scored:
        return None
    typical = float(np.exp(state.log_ratio_sum / scored))
    return StreamEvent("warning", state.t_last_ns,
                       f"{FIT_WARNING}: the statistic was over {FAR_RATIO:g}x its threshold on {state.far_windows} "
                       f"of {scored} windows with a statistic (geometric mean {typical:.3g}x); check that the recording and "
                       "the signature are of the same plant, sensors and units; drift estimates this far out "
                       "mean little")


def check_rate(recording: Any, signature: Any, *, file: str | None = None) -> None:
    """Refuse a recording whose sample rate differs from the signature's (1 % apart or more)."""
    from svfdi_stream.errors import SignatureError

    period_ns = int(getattr(recording, "period_ns", 0) or 0)
    want = float(signature.config.rate_hz)
    if period_ns <= 0 or not want > 0:
        return
    got = 1e9 / period_ns
    if abs(got - want) > 0.01 * want:
        raise SignatureError(f"recorded at {got:.4g} Hz, but the signature was learned at {want:.4g} Hz: replay "
                             f"it against a signature learned from {got:.4g} Hz data, or resample it",
                             file=file or getattr(recording, "path", None))


def _emit(event: AlarmEvent | StreamEvent, sinks: Sequence[Sink], state: RunState, on_event: Any) -> None:
    state.events.append(event)
    for sink in sinks:
        sink.on_event(event)
    if on_event is not None:
        on_event(event)


def finish_monitor(monitor: Any, sinks: Sequence[Sink], state: RunState, on_event: Any = None) -> None:
    """Close out the monitor (alarms still raised) and pass its last events on, with the fit warning."""
    for event in monitor.finish() or ():
        _emit(event, sinks, state, on_event)
    warning = fit_warning(state)
    if warning is not None:
        _emit(warning, sinks, state, on_event)


def run_monitor(
    blocks: Iterable[Any],
    monitor: Any,
    sinks: Sequence[Sink],
    state: RunState,
    *,
    realtime: bool = False,
    speed: float = 1.0,
    progress: Any = None,
    on_event: Any = None,
) -> None:
    """Feed source blocks (``SampleBlock`` or ``StreamEvent``) through ``monitor`` into ``sinks``.

    ``state`` is updated as blocks go through; ``on_event`` is called with each event as it happens (the
    online monitor prints them). Errors propagate: the caller finishes the monitor and closes the sinks.
    """
    pacer = _Pacer(speed) if realtime else None
    span = 100_000_000 if realtime else None  # 0.1 s pieces keep a live view smooth
    for item in blocks:
        if isinstance(item, StreamEvent):
            if item.kind == "gap":
                monitor.reset()
            _emit(item, sinks, state, on_event)
            continue
        t_ns, y = item.t_ns, item.y
        if len(t_ns) == 0:
            continue
        if state.t_first_ns is None:
            state.t_first_ns = int(t_ns[0])
        for t_piece, y_piece in _pieces(t_ns, y, span):
            if pacer is not None:
                pacer.wait_until(int(t_piece[-1]))
            update = monitor.update(y_piece, t_piece)
            if len(update.windows):
                state.count(update.windows)
            for sink in sinks:
                sink.on_samples(t_piece, y_piece)
                if len(update.windows):
                    sink.on_windows(update.windows)
            for event in update.events:
                _emit(event, sinks, state, on_event)
            state.samples += len(t_piece)
        if progress is not None:
            progress.update(len(t_ns))


def output_metadata(signature: Any, monitor: Any, recording: Any) -> dict[str, str]:
    """The metadata record of an output MCAP: configuration, signature hash, package version, source."""
    import json

    return {
        "package_version": __version__,
        "signature_sha256": signature.sha256,
        "config": json.dumps(monitor.config, sort_keys=True),
        "source": str(recording.path),
        "topic": str(recording.topic),
        "channels": ",".join(recording.channels),
    }


def replay_file(
    path: str | Path,
    signature: Any,
    *,
    topic: str | None = None,
    field: str | None = None,
    channels: Sequence[str] | None = None,
    output: str | Path | None = None,
    extra_sinks: Sequence[Sink | Callable[[Any, Any], Sink | None]] = (),
    realtime: bool = False,
    speed: float = 1.0,
    show_progress: bool = False,
    max_gap_s: float | None = None,
) -> ReplayResult:
    """Replay one recording through a monitor built from ``signature`` (a Signature or a path to one).

    Parameters
    ----------
    path : recording to replay
    signature : Signature or path of a signature JSON file
    topic : the input topic (found automatically when only one fits)
    field, channels : which JointState array holds the samples; channel names for a recording without them
    output : optional output MCAP path (finished on every exit path)
    extra_sinks : further sinks (Rerun, Foxglove), or factories ``f(monitor, recording) -> Sink | None``
        called once the monitor exists (a sink that needs the rank or parameter names); closed here too
    realtime, speed : pace the replay by the recording's clock
    show_progress : a progress bar on stderr (only drawn when stderr is a terminal)
    max_gap_s : longest run of dropped samples bridged by interpolation (default: a few periods, at most
        an eighth of the signature's window; see :func:`~svfdi_stream.io.source.max_gap_limit`)

    Returns
    -------
    ReplayResult
        ``summary`` holds the ``replay --json`` fields; ``error`` is set (and ``summary["error"]`` too)
        when the recording was damaged after readable data, which was then replayed in full.
    """
    from svfdi_stream.io.source import Recording
    from svfdi_stream.detect.monitor import Monitor
    from svfdi_stream.detect.signature import Signature

    if not isinstance(signature, Signature):
        signature = Signature.load(signature)
    recording = Recording(path, topic=topic, field=field, channels=channels)
    signature.check_channels(recording.channels, file=str(path))
    check_rate(recording, signature, file=str(path))
    apply_max_gap(recording, signature, max_gap_s)
    monitor = Monitor(signature)

    sinks: list[Sink] = []
    progress = None
    error: SvfdiError | None = None
    interrupted = False
    state = RunState()
    status, detail = "failed", "stopped by an unexpected error"
    try:
        if output is not None:
            from svfdi_stream.io.writer import OutputRecording

            sinks.append(OutputRecording(output, channels=recording.channels, rank=monitor.rank,
                         hankel_rank=monitor.hankel_rank,
                                         parameters=monitor.parameters,
                                         metadata=output_metadata(signature, monitor, recording)))
        for extra in extra_sinks:
            sink = extra(monitor, recording) if callable(extra) and not hasattr(extra, "on_windows") else extra
            if sink is not None:
                sinks.append(sink)
        if not sinks:  # nothing records windows: their data-Hankel σ would be computed for nobody
            monitor.skip_hankel_sigma()
        if show_progress and sys.stderr.isatty():
            from tqdm import tqdm

            progress = tqdm(total=getattr(recording, "n_samples", None), unit="sample", unit_scale=True,
                            file=sys.stderr, desc=Path(path).name, leave=False)
        try:
            with sigterm_as_interrupt():
                run_monitor(recording.blocks(), monitor, sinks, state, realtime=realtime, speed=speed,
                            progress=progress)
        except SvfdiError as err:  # damage after readable data: keep what was replayed
            error = err
        except KeyboardInterrupt:
            interrupted = True
        finish_monitor(monitor, sinks, state)
        status, detail = ("interrupted", "interrupted") if interrupted else \
            ("failed", str(error)) if error is not None else ("completed", "")
    finally:
        if progress is not None:
            progress.close()
        close_sinks(sinks, status, detail, timing=recording.timing())
    summary = {"recording": str(path), "samples": int(state.samples), **recording.timing()}
    summary.update(monitor.summary(state.t_first_ns if state.t_first_ns is not None else 0))
    if error is not None:
        summary["error"] = str(error)
    if interrupted:
        summary["interrupted"] = True
    note = timing_note(summary, signature)
    if note:
        summary["note"] = note
    return ReplayResult(summary, error, interrupted, state.events)


def timing_note(summary: dict[str, Any], signature: Any) -> str | None:
    """Why a recording with samples gave no window: its timing cannot hold the signature's window."""
    if summary.get("windows") or not summary.get("samples"):
        return None
    return (f"no window: the recording holds at most {summary.get('longest_stretch_s', 0):g} s without a gap over "
            f"the --max-gap of {summary.get('max_gap_s', 0):g} s ({summary.get('gaps', 0)} such gaps); the "
            f"signature's window needs {signature.config.window_s:g} s")


def apply_max_gap(recording: Any, signature: Any, max_gap_s: float | None) -> None:
    """Set the recording's bridging limit of dropped samples for this signature's window."""
    from svfdi_stream.io.source import max_gap_limit

    recording.set_max_gap(max_gap_limit(recording.period_ns, signature.config.window_s, max_gap_s))


def close_sinks(sinks: Sequence[Sink], status: str = "completed", detail: str = "",
                timing: dict[str, Any] | None = None) -> None:
    """Close every sink even if one fails, then re-raise the first failure.

    Output recordings also record how the run ended (``status``: completed, interrupted or failed, with a
    ``detail`` line), so a reader can tell a finished file of a cut run from one of a whole run, and what
    the source did with the timing (``timing``: bridged samples and intervals, gaps, the limit).
    """
    from svfdi_stream.io.output import OutputRecording

    first: BaseException | None = None
    for sink in sinks:
        try:
            if isinstance(sink, OutputRecording):
                sink.close(status, detail, extra=timing)
            else:
                sink.close()
        except BaseException as exc:  # noqa: BLE001 - keep closing the others
            first = first or exc
    if first is not None:
        raise first
