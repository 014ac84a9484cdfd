"""Fleet replay: many recordings replayed on a Dask cluster, each with the same code as ``svfdi replay``.

The work is divided one task per recording: a task runs :func:`svfdi_stream.replay.replay_file` on one
file in one worker thread (workers have one thread each, so a worker replays one recording at a time and
its memory is that of one streaming replay). The report lists the recordings in input order whatever the
order they finished in, and each entry is exactly the ``replay --json`` object of that file (plus
``output`` when outputs are written), so a fleet run and a loop of ``svfdi replay`` give the same dicts.

Faults, one file at a time:

- bad input (a file that is not a recording, no such topic, channels that do not fit the signature) gives
  ``{"recording", "error"}`` with the one-line error and is not retried: it would fail the same way again;
- damage after readable data gives the replayed fields and ``error``, as ``replay`` does;
- a worker that dies mid-file (killed, out of memory) makes the scheduler run the file again on another
  worker, up to its ``allowed-failures``; a file that kills that many workers is reported as an error;
- any other exception in a task is retried ``retries`` times (a flaky shared filesystem), then reported;
- Ctrl-C cancels what has not finished, shuts a local cluster down (an existing cluster lets tasks already
  running go on to their end) and returns what had finished.

Output MCAPs are written under a temporary name and renamed into place when finished, so ``outdir`` holds
only complete files, also after a killed worker or Ctrl-C.

The signature is loaded once, here in the client, and submitted once as a task of its own that every
replay task depends on: it is read and validated once (a bad signature is one error before any cluster
starts, not one per file), every worker uses the same version of it even if the file changes during the
run, and workers need no access to the signature file. A signature is up to a megabyte (the default
subspace feature carries its CVA weights and covariance): shipped inside every task it cost 20-130 ms per
file on a 2-core machine, as a shared dependency each worker fetches it once. Because it is a task and not
scattered data, the scheduler holds its spec and computes it again if the worker holding it dies, so no
worker's death can lose it.
"""

from __future__ import annotations

import contextlib
import glob
import logging
import os
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from distributed import Client, LocalCluster, as_completed
from distributed.diagnostics.plugin import WorkerPlugin

from svfdi_stream.errors import ConfigError, SvfdiError
from svfdi_stream.io import safe_output

#: Times a task that raised an unexpected exception is run again (``retries=`` of ``Client.submit``).
DEFAULT_RETRIES = 1

#: Worker deaths a task may cause before the scheduler gives up on it (``distributed.scheduler.allowed-failures``
#: of a local cluster; an existing cluster uses its scheduler's own setting).
ALLOWED_FAILURES = 3

#: Suffix of output MCAPs in ``outdir``: ``rec.mcap`` gives ``rec.replay.mcap``, never the input's own name.
OUTPUT_SUFFIX = ".replay.mcap"

_BLAS_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


#: glibc ``mallopt`` parameters and the values a replay worker gets (see :class:`ReplayWorkerSettings`).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD = 32 << 20  # glibc's largest: blocks and windows come from the heap and are reused
_TRIM_THRESHOLD = 64 << 20


def _heap_for_arrays() -> bool:
    """Undo the effect of Dask's ``MALLOC_TRIM_THRESHOLD_`` in this process (glibc only); True when done.

    Dask starts workers with ``MALLOC_TRIM_THRESHOLD_=65536`` to give memory back to the OS. Setting it
    also switches off glibc's dynamic mmap threshold, so every array over 128 kB (a source block, a
    window) is a fresh ``mmap`` whose pages fault in one by one: a replay took 1.5x the CPU time it takes
    in a plain process (measured on chain4 at the default configuration). Raising both thresholds gives
    back what the dynamic threshold would do.
    """
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        return False
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)) and bool(
            libc.mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD))
    except (OSError, AttributeError):  # not glibc
        return False


class ReplayWorkerSettings(WorkerPlugin):
    """Worker settings for replays: single-threaded BLAS, and glibc's heap back for numpy arrays.

    Multithreaded OpenBLAS spins on small problems with one replay per core; Dask's
    ``MALLOC_TRIM_THRESHOLD_`` makes every array allocation a page-faulting ``mmap`` (see
    :func:`_heap_for_arrays`). A local cluster is started without that variable and with the BLAS
    variables set; on an existing cluster this plugin sets them in each worker (present and future): the
    BLAS variables for anything that loads BLAS later, the malloc thresholds through ``mallopt``.
    """

    name = "svfdi-replay-worker-settings"

    def setup(self, worker: Any) -> None:
        self._previous = {k: os.environ.get(k) for k in _BLAS_ENV}
        os.environ.update(_BLAS_ENV)
        _heap_for_arrays()

    def teardown(self, worker: Any) -> None:
        """Put the BLAS variables back (the malloc thresholds stay: glibc cannot say what they were)."""
        for k, v in getattr(self, "_previous", {}).items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def output_names(paths: Sequence[str | os.PathLike], outdir: str | os.PathLike) -> list[str]:
    """Output MCAP paths in ``outdir`` for ``paths``, unique even for equal basenames in different folders.

    A recording keeps its basename (``rec.mcap`` → ``rec.replay.mcap``) unless another one has the same;
    then enough of the parent folders are prefixed to tell them apart (``a/rec.mcap`` → ``a__rec.replay.mcap``),
    and a recording given twice gets ``-2``, ``-3`` ...

    >>> output_names(["x/a/rec.mcap", "x/b/rec.mcap", "y/other.mcap"], "out")
    ['out/a__rec.replay.mcap', 'out/b__rec.replay.mcap', 'out/other.replay.mcap']
    """
    parts = [Path(os.path.abspath(p)).parts[1:] for p in paths]
    stems = [ps[:-1] + (ps[-1][:-5] if ps[-1].endswith(".mcap") else ps[-1],) for ps in parts]
    depth = [1] * len(stems)

    def name(i: int) -> str:
        return "__".join(stems[i][-depth[i]:])

    while True:
        names = [name(i) for i in range(len(stems))]
        groups: dict[str, set[tuple[str, ...]]] = {}
        for i, n in enumerate(names):
            groups.setdefault(n, set()).add(stems[i])
        # grow a name while another recording (not the same one given twice) has it too
        grow = [i for i, n in enumerate(names) if len(groups[n]) > 1 and depth[i] < len(stems[i])]
        if not grow:
            break
        for i in grow:
            depth[i] += 1
    taken: set[str] = set()
    out = []
    for n in names:
        unique, k = n, 1
        while unique in taken:
            k += 1
            unique = f"{n}-{k}"
        taken.add(unique)
        out.append(os.path.join(os.fspath(outdir), unique + OUTPUT_SUFFIX))
    return out


def _replay_task(path: str, signature: Any, output: str | None, topic: str | None,
                 replay: Callable[..., Any] | None) -> dict[str, Any]:
    """Run in a worker: replay one recording; bad input becomes ``{"recording", "error"}``."""
    if replay is None:
        from svfdi_stream.replay import replay_file as replay
    partial = None
    if output is not None:
        os.makedirs(os.path.dirname(output) or ".", exist_ok=True)
        partial = safe_output.partial_name(output)
    try:
        try:
            result = replay(path, signature, topic=topic, output=partial)
        except SvfdiError as err:
            return {"recording": path, "error": str(err)}
        except (FileNotFoundError, IsADirectoryError, PermissionError) as err:  # as `svfdi replay` prints them
            return {"recording": path, "error": f"{err.filename}: {err.strerror}"}
        entry = dict(result.summary)
        if partial is not None and os.path.exists(partial):
            os.replace(partial, output)
            entry["output"] = output
        return entry
    finally:
        if partial is not None and os.path.exists(partial):
            os.remove(partial)


def _signature_task(signature: Any) -> Any:
    """The signature as a task result: shared by every replay task, recomputed if its holder dies."""
    return signature


def _load_signature(signature: Any) -> Any:
    if isinstance(signature, str | os.PathLike):
        from svfdi_stream.detect.signature import Signature

        return Signature.load(signature)
    return signature


#: Credentials of the local clusters this process started, by scheduler address: a second client of one
#: (``replay_many(scheduler=client.scheduler.address)``) must present them too.
_LOCAL_SECURITY: dict[str, Any] = {}


def _security() -> Any:
    """A per-run TLS identity for a local cluster (``distributed.security.Security.temporary``).

    The scheduler, workers and nannies listen on ``tls://127.0.0.1`` only and require a client certificate
    signed by this run's throwaway certificate authority, held in memory by this process and its workers:
    another local user (or a web page) that finds the port cannot submit or run code on the workers.
    Needs the ``cryptography`` package.
    """
    from distributed.security import Security

    try:
        return Security.temporary()  # require_encryption=True
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ConfigError(f"a local cluster needs the cryptography package for TLS ({err})") from None


@contextlib.contextmanager
def connect(scheduler: str | None = None, workers: int | None = None) -> Iterator[Client]:
    """A client of the cluster at ``scheduler``, or of a new local one that is shut down on exit.

    The local cluster has ``workers`` (default 2) worker processes of one thread each, on 127.0.0.1 only,
    no dashboard, TLS with a per-run certificate (see :func:`_security`), BLAS single-threaded, glibc's
    malloc left at its defaults. On an existing cluster the worker-settings plugin is registered for the
    run and removed again at its end (the workers' BLAS variables are put back; see
    :class:`ReplayWorkerSettings`).
    """
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}", field="--workers")
    if scheduler is not None:
        if workers is not None:
            raise ConfigError("--workers sizes a local cluster; an existing cluster has its own workers",
                              field="--workers")
        try:
            client = Client(scheduler, timeout="10s", set_as_default=False, security=_LOCAL_SECURITY.get(scheduler))
        except (OSError, TimeoutError, ValueError, TypeError) as err:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {err}".splitlines()[0],
                              field="--scheduler") from None
        with client:
            client.register_plugin(ReplayWorkerSettings())
            try:
                yield client
            finally:  # a shared cluster is left as it was found
                with contextlib.suppress(Exception):
                    client.unregister_worker_plugin(ReplayWorkerSettings.name)
        return
    import dask

    security = _security()
    # no MALLOC_TRIM_THRESHOLD_ in the workers' environment (see _heap_for_arrays)
    with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                          "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        cluster = LocalCluster(n_workers=workers or 2, threads_per_worker=1, processes=True, host="127.0.0.1",
                               protocol="tls", security=security,
                               dashboard_address=None, env=dict(_BLAS_ENV), silence_logs=logging.ERROR,
                               # no dashboard; its bare HTTP endpoint (/health) on any free loopback port
                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    _LOCAL_SECURITY[cluster.scheduler_address] = security
    try:
        with Client(cluster, set_as_default=False, security=security) as client:
            client.register_plugin(ReplayWorkerSettings())
            yield client
    finally:
        _LOCAL_SECURITY.pop(cluster.scheduler_address, None)
        cluster.close()


def _failure(path: str, exc: BaseException) -> dict[str, Any]:
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        return {"recording": path, "error": f"{path}: a worker died each time it replayed this recording"}
    text = " ".join(str(exc).split()) or "no message"
    return {"recording": path, "error": f"{path}: {type(exc).__name__}: {text}"}


def _priorities(paths: Sequence[str]) -> list[int]:
    """Larger files first (when their sizes can be seen here): the last task to finish is then a short one."""
    sizes = []
    for p in paths:
        try:
            sizes.append(os.path.getsize(p))
        except OSError:
            sizes.append(0)
    order = sorted(range(len(paths)), key=lambda i: (sizes[i], -i))
    priority = [0] * len(paths)
    for rank, i in enumerate(order):
        priority[i] = rank
    return priority


def replay_many(
    paths: Sequence[str | os.PathLike],
    signature_path: Any,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    outdir: str | os.PathLike | None = None,
    topic: str | None = None,
    retries: int = DEFAULT_RETRIES,
    replay: Callable[..., Any] | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    force: bool = False,
) -> dict[str, Any]:
    """Replay every recording in ``paths`` on a Dask cluster; the report in input order.

    Parameters
    ----------
    paths : recordings, as the workers see them (on an existing cluster: on a filesystem they share)
    signature_path : signature JSON path (or a loaded Signature); loaded once here, shipped once to each worker
    scheduler : address of an existing Dask scheduler (``tcp://host:8786``); default a new local cluster
    workers : worker processes of the local cluster (default one per core, at most one per recording)
    outdir : folder for the output MCAPs (see :func:`output_names`); none written when not given
    topic : input topic, as ``replay --topic``
    retries : reruns of a task that raised an unexpected exception (worker deaths are the scheduler's
        ``allowed-failures``)
    replay : the replay function, ``replay(path, signature, topic=, output=) -> ReplayResult``; default
        :func:`~svfdi_stream.replay.replay_file` (another one must be importable by the workers)
    on_result : called in the client with each entry as it finishes (progress)
    force : replace existing files in ``outdir`` that svfdi-stream did not write (see :mod:`.io.safe_output`)

    Returns
    -------
    dict
        ``{"recordings": [entry, ...]}`` in input order; an entry is the ``replay --json`` object of that
        recording (with ``output`` when written) or ``{"recording", "error"}``. After Ctrl-C the entries
        are those that finished, and ``"interrupted": true`` and ``"unfinished": [paths]`` are added, and
        ``"finished_unreported": [{"recording", "output"}]`` for tasks that wrote their (complete) output
        after the interrupt but whose summary was not received.
    """
    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise ConfigError("no recordings to replay")
    if retries < 0:
        raise ConfigError(f"retries must be >= 0, got {retries}", field="retries")
    signature = _load_signature(signature_path)
    outputs: list[str | None] = [None] * len(paths)
    if outdir is not None:
        outputs = list(output_names(paths, os.path.abspath(outdir)))
        with contextlib.suppress(OSError):  # a folder that cannot be made is reported by the check
            os.makedirs(outdir, exist_ok=True)
        # each output: not an input, not a file of somebody else's unless forced (see io.safe_output)
        safe_output.claim({"-o": outputs}, {"REC.mcap": paths, "--signature": signature_path
                                            if isinstance(signature_path, str | os.PathLike) else None},
                          force=force)
    entries: list[dict[str, Any] | None] = [None] * len(paths)
    started_ns = time.time_ns()
    interrupted = False
    if scheduler is None and workers is None:  # a replay keeps one core busy
        workers = max(1, min(os.cpu_count() or 1, len(paths)))
    with connect(scheduler, workers) as client:
        run_id = uuid.uuid4().hex[:8]
        priority = _priorities(paths)
        shared = client.submit(_signature_task, signature, key=f"svfdi-signature-{run_id}", pure=False,
                               retries=retries, priority=len(paths))
        futures = [
            client.submit(_replay_task, p, shared, out, topic, replay, key=f"svfdi-replay-{run_id}-{i}",
                          retries=retries, priority=priority[i], pure=False)
            for i, (p, out) in enumerate(zip(paths, outputs, strict=True))
        ]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            # results are gathered in the client's event loop as tasks finish, not one round trip at a time here
            for future, result in as_completed(futures, loop=client.loop, with_results=True, raise_errors=False):
                i = index[future.key]
                if future.status == "finished":
                    entries[i] = result
                else:  # an error comes as (type, exception, traceback); a cancelled task as the exception
                    exc = result[1] if isinstance(result, tuple) else result
                    entries[i] = _failure(paths[i], exc if isinstance(exc, BaseException) else future.exception())
                if on_result is not None:
                    on_result(entries[i])
        except KeyboardInterrupt:
            interrupted = True
            with contextlib.suppress(Exception):
                client.cancel([f for i, f in enumerate(futures) if entries[i] is None], force=True)
    for i, out in enumerate(outputs):  # a task stopped mid-file (killed worker, Ctrl-C) leaves a temporary file
        # after Ctrl-C on an existing cluster, running tasks go on to their end: leave theirs to be renamed
        if out is not None and (entries[i] is not None or scheduler is None):
            for partial in glob.glob(glob.escape(out) + ".*.partial"):
                with contextlib.suppress(OSError):
                    os.remove(partial)
    report: dict[str, Any] = {"recordings": [e for e in entries if e is not None]}
    if interrupted:
        report["interrupted"] = True
        # a task can finish (its output renamed into place) after the interrupt stopped the gathering:
        # such files are complete and listed as such, not counted as unfinished
        done = [i for i, e in enumerate(entries) if e is None and outputs[i] is not None
                and _written_since(outputs[i], started_ns)]
        report["unfinished"] = [p for i, p in enumerate(paths) if entries[i] is None and i not in done]
        if done:
            report["finished_unreported"] = [{"recording": paths[i], "output": outputs[i]} for i in done]
    return report


def _written_since(path: str, t_ns: int) -> bool:
    try:
        return os.stat(path).st_mtime_ns >= t_ns
    except OSError:
        return False


def failed(report: dict[str, Any]) -> list[dict[str, Any]]:
    """The entries of ``report`` that hold an error."""
    return [e for e in report["recordings"] if "error" in e]
