"""Output files that never destroy an input: the checks every command makes before writing, and the
temporary-name-then-rename protocol every output file is written with.

Rules (each command applies them to all its outputs before it opens anything for writing):

1. **No output is an input.** An output path is refused when it is the same file as one of the command's
   inputs (recordings, signature, plant file, stdin when it is a file) or as another of its outputs: the
   same resolved path (``os.path.realpath``, so symlinks count) or, for files that exist, the same
   ``(st_dev, st_ino)`` (so hard links count). The error is one line naming both.
2. **Only our own files are replaced without asking.** An existing output file is replaced only when it
   is empty or was written by svfdi-stream, recognised by its content (never by its name):

   - MCAP: the header's ``library`` field starts with ``svfdi-stream/`` (every writer of the package sets
     it: recordings from ``simulate``, the monitor's output recording);
   - Rerun ``.rrd``: the ``RRF2`` magic and the application id ``svfdi-stream`` in the store info at the
     start of the file;
   - JSON: a signature (``"format": "svfdi-signature"``) or a ``bench`` report (``"machine"`` and
     ``"results"`` keys).

   Anything else (somebody's logger recording, a text file) needs ``--force``.
3. **Outputs are written under a temporary name** in the destination's folder
   (``NAME.<8 hex>.partial``) and renamed onto ``NAME`` when finished: a reader never sees a torn file
   and an interrupted run never leaves a half-written one where the old file was. Outputs that record
   how their run ended (the monitor's MCAP and Rerun files, finished with an ``interrupted`` / ``failed``
   status) are renamed into place on every exit path, so nothing computed is lost; the others (a
   simulated recording, a signature, a report) only when complete, else the old file stays. A process
   killed with SIGKILL can leave a ``.partial`` file beside the old one, never in its place. A path that
   is a symlink is written through: the file it points to is replaced.

:func:`claim` applies rules 1-2, :func:`replacing` rule 3 for one file and :func:`outputs` both for a
command's whole set of outputs.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import struct
import sys
import uuid
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

from svfdi_stream.errors import ConfigError

#: What the package writes as the MCAP header's ``library`` (``io.writer.LIBRARY`` starts with it).
LIBRARY_PREFIX = "svfdi-stream/"
#: Application id of the Rerun recordings the package writes (``sinks.rerun.RerunSink``'s default).
RERUN_APPLICATION = b"svfdi-stream"
PARTIAL_SUFFIX = ".partial"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_JSON_LIMIT = 64 << 20  # a signature is up to a few MB; a larger JSON file is not one of ours

Path = str | os.PathLike


def partial_name(path: Path) -> str:
    """A fresh temporary name beside ``path``: ``path.<8 hex>.partial``."""
    return f"{os.fspath(path)}.{uuid.uuid4().hex[:8]}{PARTIAL_SUFFIX}"


def _identity(path: str) -> tuple[str, tuple[int, int] | None]:
    """(resolved path, (st_dev, st_ino) when it exists)."""
    if path == "-":
        try:
            st = os.fstat(sys.stdin.fileno())
        except (OSError, ValueError, AttributeError):
            return "-", None
        return "-", (st.st_dev, st.st_ino) if stat.S_ISREG(st.st_mode) else None
    try:
        st = os.stat(path)
        ino = (st.st_dev, st.st_ino)
    except OSError:
        ino = None
    return os.path.realpath(path), ino


def _same(a: tuple[str, tuple[int, int] | None], b: tuple[str, tuple[int, int] | None]) -> bool:
    return (a[0] == b[0] and a[0] != "-") or (a[1] is not None and a[1] == b[1])


def _mcap_library(head: bytes) -> str | None:
    """The ``library`` of an MCAP header record (magic, opcode 0x01, u64 length, profile, library)."""
    if not head.startswith(_MCAP_MAGIC) or len(head) < 21 or head[8] != 0x01:
        return None
    try:
        (n_profile,) = struct.unpack_from("<I", head, 17)
        at = 21 + n_profile
        (n_lib,) = struct.unpack_from("<I", head, at)
        return head[at + 4 : at + 4 + n_lib].decode("utf-8", "replace")
    except struct.error:
        return None


def is_ours(path: Path) -> bool:
    """Whether the existing file at ``path`` is empty or was written by svfdi-stream (see the module doc)."""
    path = os.fspath(path)
    size = os.path.getsize(path)
    if size == 0:
        return True
    with open(path, "rb") as f:
        head = f.read(4096)
        lib = _mcap_library(head)
        if lib is not None:
            return lib.startswith(LIBRARY_PREFIX)
        if head.startswith(b"RRF2"):
            return RERUN_APPLICATION in head
        if head.lstrip()[:1] == b"{" and size <= _JSON_LIMIT:
            f.seek(0)
            try:
                doc = json.loads(f.read())
            except (ValueError, RecursionError):
                return False
            return isinstance(doc, dict) and (doc.get("format") == "svfdi-signature"
                                              or {"machine", "results"} <= doc.keys())
    return False


def _as_pairs(items: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``{label: path | [paths] | None}`` as (label, path) pairs, without the missing ones."""
    out = []
    for label, value in items.items():
        if value is None:
            continue
        values = value if isinstance(value, list | tuple) else [value]
        out += [(label, os.fspath(v)) for v in values if v is not None]
    return out


def claim(outputs: Mapping[str, Any], inputs: Mapping[str, Any], *, force: bool = False) -> None:
    """Refuse outputs that are inputs, that collide with each other, or that would replace a foreign file.

    Parameters
    ----------
    outputs, inputs : ``{label: path}`` (a label is the option, e.g. ``"-o"``, ``"--signature"``,
        ``"recording"``; a value may be a list of paths or None). ``"-"`` is stdout as an output (not
        checked) and stdin as an input (checked when it is a regular file).
    force : allow replacing an existing file that is not ours (rule 2); rules 1 and the folder checks stay.

    Raises
    ------
    ConfigError
        One line naming the output and what it collides with (``field`` is the output's option).
    """
    ins = [(label, p, _identity(p)) for label, p in _as_pairs(inputs)]
    seen: list[tuple[str, str, tuple]] = []
    for label, p in _as_pairs(outputs):
        if p == "-":
            continue
        ident = _identity(p)
        for ilabel, ip, iident in ins:
            if _same(ident, iident):
                what = "stdin" if ip == "-" else ip
                raise ConfigError(f"{label} {p} is the same file as the input {ilabel} {what}: "
                                  "refusing to overwrite an input")
        for olabel, op, oident in seen:
            if _same(ident, oident):
                raise ConfigError(f"{label} {p} is the same file as {olabel} {op}: give each output its own path")
        seen.append((label, p, ident))
        if os.path.isdir(p):
            raise ConfigError(f"{label} {p} is a directory")
        folder = os.path.dirname(ident[0]) or "."
        if not os.path.isdir(folder):
            raise ConfigError(f"{label} {p}: the folder {folder} does not exist")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise ConfigError(f"{label} {p}: cannot write in {folder}")
        if ident[1] is not None and not force:
            try:
                ours = is_ours(p)
            except OSError as exc:
                raise ConfigError(f"{label} {p}: cannot read the existing file ({exc.strerror or exc})") from None
            if not ours:
                raise ConfigError(f"{label} {p} exists and was not written by svfdi-stream: "
                                  "give --force to replace it")


@contextlib.contextmanager
def replacing(path: Path, *, keep_unfinished: bool = False) -> Iterator[str]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block ends.

    On an exception (Ctrl-C included) the temporary file is renamed into place only with
    ``keep_unfinished`` (outputs finished with their own status, see the module doc) and otherwise
    removed, leaving the old file. A symlink ``path`` is replaced at the file it points to. The new file
    keeps the permission bits of the file it replaces.
    """
    final = os.path.realpath(path) if os.path.islink(path) else os.fspath(path)
    tmp = partial_name(final)
    try:
        yield tmp
    except BaseException:
        if keep_unfinished and os.path.exists(tmp):
            _commit(tmp, final)
        else:
            with contextlib.suppress(OSError):
                os.remove(tmp)
        raise
    if os.path.exists(tmp):
        _commit(tmp, final)


def _commit(tmp: str, final: str) -> None:
    with contextlib.suppress(OSError):
        os.chmod(tmp, stat.S_IMODE(os.stat(final).st_mode))
    os.replace(tmp, final)


@contextlib.contextmanager
def outputs(out: Mapping[str, Any], inputs: Mapping[str, Any], *, force: bool = False,
            keep_unfinished: bool = False) -> Iterator[dict[str, str | None]]:
    """:func:`claim` the outputs, then :func:`replacing` each: yields ``{label: temporary path}``.

    ``None`` and ``"-"`` (stdout) pass through unchanged.

    Examples
    --------
    >>> with outputs({"-o": "sig.json"}, {"recording": "rec.mcap"}) as tmp:  # doctest: +SKIP
    ...     signature.save(tmp["-o"])
    """
    claim(out, inputs, force=force)
    with contextlib.ExitStack() as stack:
        temps: dict[str, str | None] = {}
        for label, p in out.items():
            temps[label] = p if p is None or p == "-" else stack.enter_context(
                replacing(p, keep_unfinished=keep_unfinished))
        yield temps


def existing_files(paths: Iterable[Path]) -> list[str]:
    """The paths that exist (for messages about what a run left in place)."""
    return [os.fspath(p) for p in paths if os.path.exists(p)]
