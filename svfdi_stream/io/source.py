"""Plant outputs from one topic of an MCAP recording, as sample blocks with integer-ns time.

A :class:`Recording` picks the topic (automatically when only one topic holds plant outputs in one of
the supported encodings), learns the channel names and the nominal sample period ``period_ns`` from the
first messages, and then streams :class:`SampleBlock` objects ``(t_ns (n,) int64, y (n, p) float64)``
with :class:`~svfdi_stream.results.StreamEvent` items in between:

- ``gap``: an interval over ``max_gap_ns``, time going backwards, or unreadable data in between; the
  consumer restarts its windows there;
- ``warning``: duplicated time stamps (the later sample is dropped), intervals under half a period
  (irregular sampling; kept), NaN/inf samples (kept: the engine handles them), empty messages (skipped),
  and dropped samples bridged (below).

Intervals within [0.5, 1.5] periods are accepted as jitter. An interval over 1.5 periods but at most
``max_gap_ns`` (default :data:`DEFAULT_MAX_GAP_PERIODS` periods) is a logger's dropped samples: the
``round(interval / period) - 1`` missing samples are *bridged*, linearly interpolated between the samples
either side at evenly spaced times, so the windows go on as if they had been recorded; each bridged sample
is counted (``bridged_samples``, ``bridged_intervals``) and every block that needed it carries a warning.
Bridging depends only on the two samples around the interval, so it is the same however the stream is
cut into messages or blocks. Blocks hold at most ``block_size`` samples and the times inside a block
strictly increase.

The data is read in file order by a non-seeking reader with every CRC checked (:mod:`.mcapfile`), so a
damaged file gives every message before the damage; then :class:`RecordingError` names the file and the
byte offset where the damage starts. :meth:`Recording.from_stream` reads a stream such as stdin.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import IO

import numpy as np

from svfdi_stream.errors import ConfigError, RecordingError
from svfdi_stream.io import decode as _decode
from svfdi_stream.io.mcapfile import ChannelInfo, Damage, McapFormatError, Messages, read_items, read_summary
from svfdi_stream.results import StreamEvent

DEFAULT_BLOCK_SIZE = 8192
GAP_FACTOR = 1.5  # an interval above GAP_FACTOR periods has dropped samples (bridged up to max_gap_ns)
DEFAULT_MAX_GAP_PERIODS = 4  # default max_gap_ns: up to 3 missing samples in a row are bridged
EARLY_FACTOR = 0.5  # an interval below EARLY_FACTOR periods is irregular sampling
MAX_GAP_WINDOW_FRACTION = 0.125  # the default limit never exceeds this fraction of the window
_PEEK_SAMPLES = 256


def max_gap_limit(period_ns: int, window_s: float | None = None, max_gap_s: float | None = None) -> float | None:
    """The bridging limit in seconds for a stream of period ``period_ns`` watched with windows of ``window_s``.

    Given ``max_gap_s`` is kept when it is at most half a window (a longer bridge would make up a good part
    of a window: :class:`ConfigError`); by default :data:`DEFAULT_MAX_GAP_PERIODS` periods, but never more
    than :data:`MAX_GAP_WINDOW_FRACTION` of the window. None when nothing limits it (no window, no
    option): the recording's own default then applies.
    """
    if max_gap_s is not None:
        if window_s is not None and max_gap_s > 0.5 * window_s:
            raise ConfigError(f"--max-gap {max_gap_s:g} s is longer than half the {window_s:g} s window: bridged "
                              "samples would make up much of a window", field="--max-gap")
        return float(max_gap_s)
    if window_s is None:
        return None
    return float(min(DEFAULT_MAX_GAP_PERIODS * period_ns / 1e9, MAX_GAP_WINDOW_FRACTION * window_s))


@dataclass(frozen=True)
class SampleBlock:
    """Consecutive samples: ``t_ns`` (n,) int64 strictly increasing, ``y`` (n, p) float64."""

    t_ns: np.ndarray
    y: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


def _decoder_class(encoding: str) -> type[_decode.Decoder]:
    if encoding == "batch":
        return _decode.BatchDecoder
    if encoding == "json":
        return _decode.JsonDecoder
    from svfdi_stream.io import cdr

    return cdr.JointStateDecoder if encoding == "ros2-jointstate" else cdr.ArrayDecoder


class Recording:
    """One topic of an MCAP recording as plant-output samples.

    Parameters
    ----------
    path : str or path-like
        The MCAP file.
    topic : str, optional
        The topic; found automatically when only one topic carries plant outputs.
    field : str, optional
        Which field holds the samples: for JointState ``position`` (default), ``velocity`` or
        ``effort``; for JSON the key of the values (default ``values``). Other encodings have one.
    channels : sequence of str, optional
        For recordings that name their channels: the channels to take, in this order (a selection).
        For ``Float64MultiArray`` without names: the names of its columns.
    max_gap_s : float, optional
        Longest interval bridged by interpolation (dropped samples); longer ones split the stream. Default
        :data:`DEFAULT_MAX_GAP_PERIODS` periods; 0 bridges nothing. Can be changed (``max_gap_ns``) before
        :meth:`blocks`.

    Attributes
    ----------
    path, topic : str
    encoding : str
        One of ``"batch"``, ``"ros2-jointstate"``, ``"ros2-array"``, ``"json"``.
    channels : tuple of str
        Channel names in column order.
    period_ns : int
        Nominal sample period (carried by the batch and JSON-batch schemas, else the median interval of
        the first samples); 0 when the topic has a single sample.
    max_gap_ns : int
        The bridging limit in force.
    bridged_samples, bridged_intervals, gaps : int
        Samples interpolated, intervals they filled, and stream splits, counted by the last :meth:`blocks`.

    Examples
    --------
    >>> rec = Recording("run.mcap")                                      # doctest: +SKIP
    >>> for item in rec.blocks():                                        # doctest: +SKIP
    ...     if isinstance(item, SampleBlock): monitor.update(item.y, item.t_ns)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        topic: str | None = None,
        field: str | None = None,
        channels: Iterable[str] | None = None,
        max_gap_s: float | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self._damage: Damage | None = None  # first damage seen before the data was read
        try:
            f = open(self.path, "rb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise RecordingError(f"cannot open: {exc.strerror or exc}", file=self.path) from None
        with f:
            summary = read_summary(f)
            if summary is not None:
                found = list(summary.channels.values())
                counts = summary.message_counts
            else:  # not finished or damaged: find the channels by reading it through
                found = []
                for item in self._guarded(read_items(f)):
                    if isinstance(item, ChannelInfo):
                        found.append(item)
                    elif isinstance(item, Damage) and self._damage is None:
                        self._damage = item
                counts = None
        self._counts = counts
        self._stream = False
        self._setup(found, topic, field, channels)
        self._peek(self._items())
        self.set_max_gap(max_gap_s)

    @classmethod
    def from_stream(
        cls,
        fileobj: IO[bytes],
        *,
        topic: str | None = None,
        field: str | None = None,
        channels: Iterable[str] | None = None,
        name: str = "<stdin>",
        max_gap_s: float | None = None,
    ) -> Recording:
        """A recording read once, in file order, from a binary stream (e.g. ``sys.stdin.buffer``).

        Without ``topic``, the candidates are the channels announced before the first message.
        :meth:`blocks` can then be iterated once.
        """
        self = cls.__new__(cls)
        self.path = name
        self._counts = None
        self._damage = None
        self._stream = True
        self._once: Iterator | None = None
        live = self._guarded(read_items(fileobj))
        seen: list = []
        found: list[ChannelInfo] = []
        for item in live:
            seen.append(item)
            if isinstance(item, ChannelInfo):
                found.append(item)
            elif isinstance(item, Messages | Damage):
                self._damage = item if isinstance(item, Damage) else None
                break
        replay = iter(seen)

        def items() -> Iterator:
            yield from replay
            yield from live

        rest = items()
        self._setup(found, topic, field, channels)
        buffered: list = []

        def tee() -> Iterator:
            for item in rest:
                buffered.append(item)
                yield item

        self._peek(tee())

        def again() -> Iterator:
            yield from buffered
            yield from rest

        self._once = again()
        self.set_max_gap(max_gap_s)
        return self

    def set_max_gap(self, max_gap_s: float | None) -> None:
        """Set the bridging limit (seconds; None: :data:`DEFAULT_MAX_GAP_PERIODS` periods; 0: none)."""
        if max_gap_s is None:
            self.max_gap_ns = DEFAULT_MAX_GAP_PERIODS * self.period_ns
        else:
            if not (isinstance(max_gap_s, int | float) and np.isfinite(max_gap_s) and max_gap_s >= 0):
                raise ConfigError(f"--max-gap must be a non-negative number of seconds, got {max_gap_s!r}",
                                  field="--max-gap")
            self.max_gap_ns = int(round(max_gap_s * 1e9))
        self._check: _TimeCheck | None = None

    # ----------------------------------------------------------------------------------------------

    def _guarded(self, items: Iterator) -> Iterator:
        try:
            yield from items
        except McapFormatError as exc:
            raise RecordingError(str(exc), file=self.path) from None

    def _items(self) -> Iterator:
        if self._stream:
            if self._once is None:
                raise RecordingError("a stream can be read only once", file=self.path)
            once, self._once = self._once, None
            return once

        def gen() -> Iterator:
            with open(self.path, "rb") as f:
                yield from self._guarded(read_items(f))

        return gen()

    def _unreadable(self, what: str, topic: str | None = None) -> RecordingError:
        if self._damage is not None:
            what = f"{what} before the damage at byte {self._damage.offset}: {self._damage.message}"
        return RecordingError(what, file=self.path, topic=topic)

    def _setup(self, found: list[ChannelInfo], topic: str | None, field: str | None, channels) -> None:
        if not found:
            raise self._unreadable("the recording holds no channels")
        supported = [c for c in found if _decode.encoding_of(c)]
        if topic is None:
            topics = sorted({c.topic for c in supported})
            if len(topics) != 1:
                if topics:
                    raise RecordingError(
                        f"{len(topics)} topics hold plant outputs, choose one: {_listed(topics)}",
                        file=self.path,
                    )
                listed = _listed([_decode.describe(c) for c in found])
                raise RecordingError(
                    f"no topic in a supported encoding ({', '.join(_decode.ENCODINGS)}); topics: {listed}",
                    file=self.path,
                )
            topic = topics[0]
        mine = [c for c in found if c.topic == topic]
        if not mine:
            listed = _listed(sorted({c.topic for c in found}))
            raise RecordingError(f"no such topic; topics: {listed}", file=self.path, topic=topic)
        ch = mine[0]
        encoding = _decode.encoding_of(ch)
        if encoding is None:
            raise RecordingError(
                f"unsupported message encoding {ch.message_encoding!r} with schema "
                f"{ch.schema_name or 'none'!r} ({ch.schema_encoding or 'no schema encoding'}); supported: "
                "svfdi.SampleBatch (protobuf), sensor_msgs/msg/JointState and std_msgs/msg/Float64MultiArray "
                "(cdr), json",
                file=self.path,
                topic=topic,
            )
        self.topic = topic
        self.encoding = encoding
        self._ids = {c.id for c in mine if _decode.encoding_of(c) == encoding}
        cls = _decoder_class(encoding)
        if field is not None and cls.default_field and field != cls.default_field and encoding != "json":
            allowed = getattr(cls, "fields", (cls.default_field,))
            if field not in allowed:
                raise RecordingError(
                    f"no field {field!r} in {ch.schema_name or encoding} (fields: {', '.join(allowed)})",
                    file=self.path,
                    topic=topic,
                    field=field,
                )
        self._channel = ch
        self._field = field
        self._select = tuple(channels) if channels is not None else None
        self._decoder = self._new_decoder()

    def _new_decoder(self) -> _decode.Decoder:
        dec = _decoder_class(self.encoding)(self.path, self._channel, self._field)
        if self.encoding == "ros2-array" and self._select is not None:
            dec.arg_channels = self._select
        return dec

    def _peek(self, items: Iterator) -> None:
        """Decode the first samples: channel names and the nominal period."""
        dec = self._decoder
        times: list[np.ndarray] = []
        n = 0
        messages = 0
        for item in items:
            if isinstance(item, Messages) and item.channel_id in self._ids:
                head = item.take(slice(0, _PEEK_SAMPLES))
                messages += len(head)
                try:
                    t, _ = dec.decode(head)
                except RecordingError:
                    if dec.channels is None:
                        raise
                    if not n:  # raises when the first message itself is bad
                        self._new_decoder().decode(head.take(slice(0, 1)))
                    break  # a later message is bad: blocks() yields what comes before it, then raises
                times.append(t)
                n += len(t)
                if n >= _PEEK_SAMPLES and dec.channels is not None:
                    break
            elif isinstance(item, Damage):
                self._damage = self._damage or item
                if item.fatal:
                    break
        if dec.channels is None:
            if messages:
                raise RecordingError(f"all {messages} messages are empty", file=self.path, topic=self.topic)
            raise self._unreadable("the topic has no messages", self.topic)
        self._columns = self._column_index(dec.channels)
        self.channels = tuple(dec.channels[i] for i in self._columns) if self._columns is not None else dec.channels
        t = np.concatenate(times) if times else np.empty(0, np.int64)
        if dec.period_ns:
            self.period_ns = int(dec.period_ns)
        else:
            d = np.diff(t)
            d = d[d > 0]
            self.period_ns = int(np.median(d)) if d.size else 0
        self._decoder = self._new_decoder()

    def _column_index(self, names: tuple[str, ...]) -> list[int] | None:
        if self._select is None or getattr(self._decoder, "named_by_argument", False):
            return None
        missing = [c for c in self._select if c not in names]
        if missing:
            raise RecordingError(
                f"no channel {', '.join(missing)} in the recording (channels: {', '.join(names)})",
                file=self.path,
                topic=self.topic,
                field="channels",
            )
        idx = [names.index(c) for c in self._select]
        return None if idx == list(range(len(names))) else idx

    # ----------------------------------------------------------------------------------------------

    def blocks(self, block_size: int = DEFAULT_BLOCK_SIZE) -> Iterator[SampleBlock | StreamEvent]:
        """Stream the topic as :class:`SampleBlock` items with :class:`StreamEvent` items between them.

        Raises
        ------
        RecordingError
            After everything readable was yielded, when the file is damaged (naming the byte offset),
            or at the first message that contradicts the earlier ones (channel count or names).
        """
        if block_size < 1:
            raise ValueError("block_size must be >= 1")
        dec = self._new_decoder()
        check = _TimeCheck(self.period_ns, block_size, self.max_gap_ns)
        self._check = check
        damage: Damage | None = None
        seen = 0
        for item in self._items():
            if isinstance(item, Messages):
                if item.channel_id not in self._ids:
                    continue
                seen += len(item)
                try:
                    yield from self._decoded(dec, item, check)
                except RecordingError:
                    # yield the messages before the offending one, then raise its error
                    for i in range(len(item)):
                        yield from self._decoded(dec, item.take(slice(i, i + 1)), check)
                    raise
            elif isinstance(item, ChannelInfo):
                if item.topic == self.topic and _decode.encoding_of(item) == self.encoding:
                    self._ids.add(item.id)
            elif isinstance(item, Damage):
                damage = damage or item
                at = item.lost_from_ns if item.lost_from_ns is not None else check.last_ns
                yield StreamEvent("gap", int(at or 0), f"unreadable data in {self.path}: {item.message}")
                check.restart()
                check.gaps += 1
                if item.fatal:
                    break
        if damage is None and self._counts is not None:
            expected = sum(self._counts.get(i, 0) for i in self._ids)
            if seen != expected:
                damage = Damage(0, f"{seen} messages read where the summary lists {expected}", True)
        if damage is not None:
            raise RecordingError(
                f"damaged from byte {damage.offset}: {damage.message}; everything before it was read",
                file=self.path,
                topic=self.topic,
            )

    def _count(self, name: str) -> int:
        check = getattr(self, "_check", None)
        return 0 if check is None else int(getattr(check, name))

    @property
    def bridged_samples(self) -> int:
        return self._count("bridged_samples")

    @property
    def bridged_intervals(self) -> int:
        return self._count("bridged_intervals")

    @property
    def gaps(self) -> int:
        return self._count("gaps")

    def timing(self) -> dict:
        """What the last :meth:`blocks` did with the timing (for summaries and output metadata)."""
        return {"period_s": self.period_ns / 1e9, "max_gap_s": self.max_gap_ns / 1e9,
                "bridged_samples": self.bridged_samples, "bridged_intervals": self.bridged_intervals,
                "longest_bridged_s": self._count("longest_bridge_ns") / 1e9, "gaps": self.gaps,
                "longest_stretch_s": self._count("longest_run") * self.period_ns / 1e9}

    def _decoded(self, dec: _decode.Decoder, msgs: Messages, check: _TimeCheck) -> Iterator:
        empty_before = dec.empty
        t, y = dec.decode(msgs)
        if dec.empty > empty_before:
            n_empty = dec.empty - empty_before
            yield StreamEvent("warning", int(msgs.log_time[0]), f"{n_empty} empty messages skipped on {self.topic}")
        if len(t):
            if self._columns is not None:
                y = y[:, self._columns]
            yield from check.feed(t, y)

    def read_all(self) -> tuple[np.ndarray, np.ndarray, list[StreamEvent]]:
        """All samples and events at once: ``(t_ns (N,), y (N, p), events)`` (raises like :meth:`blocks`)."""
        ts, ys, events = [], [], []
        for item in self.blocks():
            if isinstance(item, SampleBlock):
                ts.append(item.t_ns)
                ys.append(item.y)
            else:
                events.append(item)
        p = len(self.channels)
        t = np.concatenate(ts) if ts else np.empty(0, np.int64)
        return t, np.concatenate(ys) if ys else np.empty((0, p)), events

    def __repr__(self) -> str:
        return (
            f"Recording({self.path!r}, topic={self.topic!r}, encoding={self.encoding!r}, "
            f"channels={self.channels!r}, period_ns={self.period_ns})"
        )


class _TimeCheck:
    """Splits decoded samples into strictly increasing blocks, bridges dropped samples, and reports what is
    wrong with the times."""

    def __init__(self, period_ns: int, block_size: int, max_gap_ns: int = 0) -> None:
        self.period_ns = period_ns
        self.block_size = block_size
        self.max_gap_ns = max_gap_ns
        self.last_ns: int | None = None
        self.last_y: np.ndarray | None = None
        self.bridged_samples = 0
        self.bridged_intervals = 0
        self.longest_bridge_ns = 0
        self.gaps = 0
        self.run = 0  # samples since the last gap
        self.longest_run = 0

    def restart(self) -> None:
        self.last_ns = None
        self.last_y = None
        self.run = 0

    def _bridge(self, t: np.ndarray, y: np.ndarray, d: np.ndarray, fill: np.ndarray):
        """Insert the missing samples of the intervals ``fill`` (bool per sample: the interval before it)."""
        per = self.period_ns
        at = np.flatnonzero(fill)
        missing = np.maximum(np.rint(d[at] / per).astype(np.int64) - 1, 1)
        ts, ys = [], []
        start = 0
        for i, m in zip(at.tolist(), missing.tolist(), strict=True):
            t0 = int(t[i - 1]) if i > 0 else int(self.last_ns)
            y0 = y[i - 1] if i > 0 else self.last_y
            ts.append(t[start:i])
            ys.append(y[start:i])
            frac = np.arange(1, m + 1) / (m + 1)
            step = int(d[i])
            ts.append(t0 + np.rint(frac * step).astype(np.int64))
            ys.append(y0[None, :] + frac[:, None] * (y[i] - y0)[None, :])
            start = i
        ts.append(t[start:])
        ys.append(y[start:])
        n = int(missing.sum())
        self.longest_bridge_ns = max(self.longest_bridge_ns, int(d[at].max()))
        self.bridged_samples += n
        self.bridged_intervals += len(at)
        return np.concatenate(ts), np.concatenate(ys), n, len(at)

    def _intervals(self, t: np.ndarray) -> np.ndarray:
        """Each sample's interval from the one before (the first of a stream gets one period)."""
        if self.last_ns is None:
            d = np.empty_like(t)
            d[1:] = np.diff(t)
            d[:1] = self.period_ns or 1
            return d
        return np.diff(t, prepend=np.int64(self.last_ns))

    def feed(self, t: np.ndarray, y: np.ndarray) -> Iterator[SampleBlock | StreamEvent]:
        t = np.asarray(t, np.int64)
        d = self._intervals(t)
        dup = d == 0
        if dup.any():
            msg = f"{int(dup.sum())} samples with a repeated time stamp dropped"
            yield StreamEvent("warning", int(t[dup.argmax()]), msg)
            keep = ~dup
            t, y, d = t[keep], y[keep], d[keep]
            if not len(t):
                return
        bad = ~np.isfinite(y)
        if bad.any():
            rows = bad.any(axis=1)
            yield StreamEvent(
                "warning", int(t[rows.argmax()]), f"{int(rows.sum())} samples with NaN or inf values"
            )
        per = self.period_ns
        if per > 0:
            long = d > GAP_FACTOR * per
            fill = long & (d <= self.max_gap_ns)
            if self.last_ns is None and len(fill):
                fill[0] = False
            if fill.any():
                t0 = int(t[fill.argmax()])
                t, y, n, k = self._bridge(t, y, d, fill)
                d = self._intervals(t)
                yield StreamEvent("warning", t0, f"{n} dropped samples bridged by interpolation in {k} intervals "
                                                 f"of at most {self.max_gap_ns / 1e9:g} s")
                long = d > GAP_FACTOR * per
            brk = (d < 0) | long
            early = (d > 0) & (d < EARLY_FACTOR * per)
            if early.any():
                yield StreamEvent(
                    "warning",
                    int(t[early.argmax()]),
                    f"irregular sampling: {int(early.sum())} intervals under half the period of {per} ns",
                )
        else:
            brk = d < 0
        if self.last_ns is None and len(brk):
            brk[0] = False
        cuts = np.flatnonzero(brk)
        start = 0
        for c in [*cuts.tolist(), len(t)]:
            if c > start:
                yield from self._blocks(t[start:c], y[start:c])
            if c < len(t):
                step = int(d[c])
                if step < 0:
                    msg = f"time goes backwards by {-step} ns; windows restart"
                else:
                    msg = (f"gap of {step} ns ({step / per:.1f} periods, over the {self.max_gap_ns / 1e9:g} s "
                           "bridged); windows restart")
                self.gaps += 1
                self.run = 0
                yield StreamEvent("gap", int(t[c]), msg)
            start = c
        self.last_ns = int(t[-1])
        self.last_y = np.array(y[-1], float)

    def _blocks(self, t: np.ndarray, y: np.ndarray) -> Iterator[SampleBlock]:
        self.run += len(t)
        self.longest_run = max(self.longest_run, self.run)
        bs = self.block_size
        for i in range(0, len(t), bs):
            yield SampleBlock(t[i : i + bs], np.ascontiguousarray(y[i : i + bs]))


def _listed(names: list[str], most: int = 20) -> str:
    """Names for a one-line message: the first ``most`` and how many more (a file may have 65 536)."""
    more = len(names) - most
    return ", ".join(names[:most]) + (f" and {more} more" if more > 0 else "")
