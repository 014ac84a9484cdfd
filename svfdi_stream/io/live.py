"""Live sources: an MCAP stream on a pipe (stdin) and a recording that a logger is still writing.

Both give the same items as :meth:`Recording.blocks() <svfdi_stream.io.source.Recording.blocks>`
(``SampleBlock`` and ``StreamEvent``), decoded by the same code: the record framing, CRC checks and the
per-encoding decoders of :mod:`.source` / :mod:`.mcapfile` run unchanged on top of a *blocking input*
defined here, whose ``read(n)`` returns once ``n`` bytes exist (or the input has ended). So a chunk is
processed as soon as its last byte has arrived, and a half-written record at the end of a growing file
is waited for instead of being reported as damage. Messages written outside chunks are handed on as soon
as the input has nothing more for the moment (the reader asks ``ready(n)`` before it would wait).

- :func:`open_stream` reads a pipe or any binary file object (``-`` on the command line). Bytes are taken
  with ``os.read`` as they become available (a buffered ``read(n)`` would wait for a full buffer).
- :func:`follow` reads a file while a logger appends to it, polling every ``poll_s`` seconds when it has
  caught up. It ends at the end of the data section (the logger finished the file), or when the file at
  ``path`` is replaced by another one or truncated (a logger that restarted), or on Ctrl-C / SIGTERM.
  With ``wait=True`` a file that does not exist yet is waited for.

Either input also ends after ``idle_timeout_s`` seconds without new bytes, when set. An input that ends
before the recording is finished (a stream cut in the middle, a logger stopped mid-record, an idle
timeout) yields everything complete before the cut and then raises :class:`LiveSourceError`, one line
saying why; a replaced or truncated file raises it with ``warning=True``.
"""

from __future__ import annotations

import os
import select
import time
from collections.abc import Callable, Iterable, Iterator
from typing import IO

from svfdi_stream.errors import RecordingError
from svfdi_stream.io.source import DEFAULT_BLOCK_SIZE, Recording, SampleBlock
from svfdi_stream.results import StreamEvent

_READ_SIZE = 1 << 20
DEFAULT_POLL_S = 0.02
DEFAULT_NOTICE_S = 10.0


class LiveSourceError(RecordingError):
    """A live input that ended before its recording was finished; everything complete was yielded.

    ``reason`` is ``"cut"`` (the stream or file ended inside the recording), ``"idle"`` (no data for the
    idle timeout), ``"replaced"`` or ``"truncated"`` (another file took its place: a restarted logger).
    ``warning`` is True for the last two, where stopping is the expected outcome rather than a fault.
    """

    def __init__(self, message: str, *, reason: str, file: str | None = None, topic: str | None = None) -> None:
        super().__init__(message, file=file, topic=topic)
        self.reason = reason
        self.warning = reason in ("replaced", "truncated")


class _BlockingInput:
    """Base of the blocking inputs: an internal buffer, exact reads, and why the input ended.

    ``read(n)`` returns ``n`` bytes, or fewer only once the input has ended (``ended`` is then set:
    ``"eof"``, ``"idle"``, ``"replaced"``, ``"truncated"``). Not seekable, so the MCAP reader frames records
    without assuming a file size.
    """

    def __init__(self, name: str, idle_timeout_s: float | None, on_idle: Callable[[float], None] | None,
                 notice_s: float) -> None:
        if idle_timeout_s is not None and idle_timeout_s <= 0:
            raise ValueError("idle_timeout_s must be positive")
        self.name = name
        self.idle_timeout_s = idle_timeout_s
        self.on_idle = on_idle
        self.notice_s = notice_s
        self.ended: str | None = None
        self.bytes_read = 0
        self._buf = bytearray()
        self._last_data = time.monotonic()
        self._noticed = False

    def seekable(self) -> bool:
        return False

    def readable(self) -> bool:
        return True

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            while self.ended is None:
                self._wait_fill()
            out = bytes(self._buf)
            self._buf.clear()
            return out
        while len(self._buf) < n and self.ended is None:
            self._wait_fill()
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _wait_fill(self) -> None:
        """Block until some bytes were appended to the buffer or ``ended`` is set."""
        raise NotImplementedError

    def _poll(self) -> None:
        """Append whatever bytes can be had without waiting (none by default)."""

    def ready(self, n: int) -> bool:
        """Whether ``read(n)`` would return without waiting (when not, the reader hands on what it holds)."""
        if len(self._buf) < n and self.ended is None:
            self._poll()
        return len(self._buf) >= n or self.ended is not None

    def _got(self, data: bytes) -> None:
        self._buf += data
        self.bytes_read += len(data)
        self._last_data = time.monotonic()
        self._noticed = False

    def _idle_check(self) -> float:
        """Seconds left before the idle timeout (inf without one); sets ``ended`` once it has passed."""
        idle = time.monotonic() - self._last_data
        if not self._noticed and self.on_idle is not None and idle >= self.notice_s and (
            self.idle_timeout_s is None or self.idle_timeout_s > self.notice_s
        ):
            self._noticed = True
            self.on_idle(idle)
        if self.idle_timeout_s is None:
            return float("inf")
        left = self.idle_timeout_s - idle
        if left <= 0:
            self.ended = "idle"
        return left


class PipeInput(_BlockingInput):
    """A pipe, socket or any binary file object, read as bytes arrive.

    An object with a file descriptor is read with ``os.read`` on it (bytes already held by a buffered
    reader wrapped around it would not be seen: pass it unread, e.g. ``sys.stdin.buffer``).
    """

    def __init__(self, fileobj: IO[bytes] | int, *, name: str = "<stdin>", idle_timeout_s: float | None = None,
                 on_idle: Callable[[float], None] | None = None, notice_s: float = DEFAULT_NOTICE_S) -> None:
        super().__init__(name, idle_timeout_s, on_idle, notice_s)
        self._file = None
        self._fd: int | None = None
        if isinstance(fileobj, int):
            self._fd = fileobj
        else:
            try:
                self._fd = fileobj.fileno()
            except (AttributeError, OSError, ValueError):
                self._file = fileobj  # e.g. BytesIO: no descriptor, reads never block for long
        self._timeslice = 1.0

    def _wait_fill(self) -> None:
        if self._fd is None:
            reader = getattr(self._file, "read1", None) or self._file.read
            data = reader(_READ_SIZE)
            if data:
                self._got(data)
            else:
                self.ended = "eof"
            return
        while True:
            left = self._idle_check()
            if self.ended:
                return
            ready, _, _ = select.select([self._fd], [], [], min(left, self._timeslice, self.notice_s))
            if ready:
                break
        data = os.read(self._fd, _READ_SIZE)
        if data:
            self._got(data)
        else:
            self.ended = "eof"

    def _poll(self) -> None:
        if self._fd is not None and select.select([self._fd], [], [], 0)[0]:
            data = os.read(self._fd, _READ_SIZE)
            if data:
                self._got(data)
            else:
                self.ended = "eof"


class FollowInput(_BlockingInput):
    """A file that is still being written: reads to its current end, then polls for more."""

    def __init__(self, path: str | os.PathLike, *, idle_timeout_s: float | None = None, poll_s: float = DEFAULT_POLL_S,
                 on_idle: Callable[[float], None] | None = None, notice_s: float = DEFAULT_NOTICE_S,
                 wait: bool = False) -> None:
        if poll_s <= 0:
            raise ValueError("poll_s must be positive")
        self._fd = -1
        self.path = os.fspath(path)
        super().__init__(self.path, idle_timeout_s, on_idle, notice_s)
        self.poll_s = poll_s
        if wait:
            self._wait_for_file()
        try:
            self._fd = os.open(self.path, os.O_RDONLY)
        except OSError as exc:
            raise RecordingError(f"cannot open: {exc.strerror or exc}", file=self.path) from None
        st = os.fstat(self._fd)
        self._identity = (st.st_dev, st.st_ino)
        self._offset = 0

    def _wait_for_file(self) -> None:
        """Until a file exists at ``path`` (a logger about to start); the idle timeout and notices apply."""
        while not os.path.exists(self.path):
            left = self._idle_check()
            if self.ended:
                raise LiveSourceError(f"no file appeared in {self.idle_timeout_s:g} seconds", reason="idle",
                                      file=self.path)
            time.sleep(min(self.poll_s, max(left, 0.0)))
        self._last_data = time.monotonic()
        self._noticed = False

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except OSError:
            pass

    def _poll(self) -> None:
        if self._fd >= 0:
            data = os.read(self._fd, _READ_SIZE)  # a regular file: never waits
            if data:
                self._offset += len(data)
                self._got(data)

    def _wait_fill(self) -> None:
        while True:
            data = os.read(self._fd, _READ_SIZE)
            if data:
                self._offset += len(data)
                self._got(data)
                return
            # caught up with the writer: anything else at this path, or less of the file than read?
            try:
                st = os.stat(self.path)
            except FileNotFoundError:
                st = None
            if st is None or (st.st_dev, st.st_ino) != self._identity:
                # one more read: the last bytes may have landed just before the old file was let go
                data = os.read(self._fd, _READ_SIZE)
                if data:
                    self._offset += len(data)
                    self._got(data)
                    return
                self.ended = "replaced"
                return
            if os.fstat(self._fd).st_size < self._offset:
                self.ended = "truncated"
                return
            left = self._idle_check()
            if self.ended:
                return
            time.sleep(min(self.poll_s, max(left, 0.0)))


class LiveRecording:
    """A :class:`Recording` read from a blocking live input (once), with the input's end explained.

    Attributes
    ----------
    path, topic, encoding, channels, period_ns : as for :class:`Recording` (``path`` is the input's name)
    input : the blocking input (``ended`` says why it ended, ``bytes_read`` how far it got)
    """

    def __init__(self, source: _BlockingInput, *, topic: str | None = None, field: str | None = None,
                 channels: Iterable[str] | None = None) -> None:
        self.input = source
        try:
            self._rec = Recording.from_stream(source, topic=topic, field=field, channels=channels, name=source.name)
        except RecordingError as err:
            raise self._explain(err) from None
        self.path = self._rec.path
        self.topic = self._rec.topic
        self.encoding = self._rec.encoding
        self.channels = self._rec.channels
        self.period_ns = self._rec.period_ns

    def set_max_gap(self, max_gap_s: float | None) -> None:
        """The bridging limit of dropped samples (see :meth:`Recording.set_max_gap`)."""
        self._rec.set_max_gap(max_gap_s)

    def timing(self) -> dict:
        return self._rec.timing()

    def blocks(self, block_size: int = DEFAULT_BLOCK_SIZE) -> Iterator[SampleBlock | StreamEvent]:
        """Items as they arrive; raises :class:`LiveSourceError` after the last complete data of a cut input."""
        try:
            for item in self._rec.blocks(block_size):
                if isinstance(item, StreamEvent) and item.kind == "gap" and self.input.ended:
                    continue  # the unreadable tail of an input that stopped: explained by the error below
                yield item
        except RecordingError as err:
            raise self._explain(err) from None
        finally:
            close = getattr(self.input, "close", None)
            if close is not None:
                close()
        if self.input.ended is not None:  # the data section ended cleanly, yet the input stopped (not expected)
            raise self._explain(RecordingError("ended", file=self.path))

    def _explain(self, err: RecordingError) -> RecordingError:
        """Replace the reader's damage report by what happened to the live input, when it ended early."""
        src = self.input
        at = src.bytes_read
        reason = src.ended
        topic = getattr(err, "topic", None)
        if reason is None:
            return err
        if reason == "idle":
            msg = (f"no data for {src.idle_timeout_s:g} seconds (stopped at byte {at}, "
                   "the recording is not finished); everything before was processed")
        elif reason == "replaced":
            msg = (f"the file was replaced by a new one after byte {at} (a logger that restarted?); "
                   "stopped following, everything before was processed")
        elif reason == "truncated":
            msg = (f"the file was truncated below byte {at} (a logger that restarted?); "
                   "stopped following, everything before was processed")
        else:
            kind = "stream" if isinstance(src, PipeInput) else "file"
            if at == 0:
                msg = f"the {kind} ended before any data"
            else:
                msg = (f"the {kind} ended at byte {at} before the recording was finished (cut off, or the "
                       "writer stopped mid-record); everything before was processed")
            reason = "cut"
        return LiveSourceError(msg, reason=reason, file=src.name, topic=topic)

    def __repr__(self) -> str:
        return f"LiveRecording({self.path!r}, topic={self.topic!r}, channels={self.channels!r})"


def open_stream(
    fileobj: IO[bytes] | int,
    *,
    topic: str | None = None,
    field: str | None = None,
    channels: Iterable[str] | None = None,
    name: str = "<stdin>",
    idle_timeout_s: float | None = None,
    on_idle: Callable[[float], None] | None = None,
) -> LiveRecording:
    """An MCAP stream from a pipe, socket, file descriptor or binary file object, read as it arrives.

    Blocks until the first samples have arrived (they fix the channels and the sample period).

    Examples
    --------
    >>> import sys
    >>> rec = open_stream(sys.stdin.buffer, idle_timeout_s=30)          # doctest: +SKIP
    >>> for item in rec.blocks(): ...                                    # doctest: +SKIP
    """
    return LiveRecording(PipeInput(fileobj, name=name, idle_timeout_s=idle_timeout_s, on_idle=on_idle),
                         topic=topic, field=field, channels=channels)


def follow(
    path: str | os.PathLike,
    *,
    topic: str | None = None,
    field: str | None = None,
    channels: Iterable[str] | None = None,
    idle_timeout_s: float | None = None,
    poll_s: float = DEFAULT_POLL_S,
    on_idle: Callable[[float], None] | None = None,
    wait: bool = False,
) -> LiveRecording:
    """A recording that a logger is still writing, read as its chunks are flushed.

    ``on_idle(seconds)`` is called once per quiet spell of ten seconds (to tell a user it still waits).
    With ``wait``, a file that does not exist yet is waited for (a logger started at the same time).
    """
    return LiveRecording(FollowInput(path, idle_timeout_s=idle_timeout_s, poll_s=poll_s, on_idle=on_idle,
                                     wait=wait), topic=topic, field=field, channels=channels)
