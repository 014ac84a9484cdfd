"""The fleet's cluster is closed to other users: the local cluster speaks TLS with a per-run certificate,
so a second process that finds the scheduler's port cannot run code on the workers; on a shared cluster
the worker-settings plugin is removed after the run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import pytest

pytest.importorskip("distributed")
pytest.importorskip("cryptography")

from distributed import Client, LocalCluster  # noqa: E402

from svfdi_stream import fleet  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

INTRUDER = textwrap.dedent("""
    import json, sys
    from distributed import Client
    from distributed.security import Security

    marker = sys.argv[2]
    for address, how in json.loads(sys.argv[1]):
        kwargs = {"security": Security.temporary()} if how == "own-certificate" else {}
        if how == "tcp":
            address = address.replace("tls://", "tcp://")
        try:
            client = Client(address, timeout="5s", set_as_default=False, **kwargs)
            client.run(lambda: open(marker, "w").write("ran on a worker"))
            client.submit(lambda: open(marker, "a").write(" and a task"), pure=False).result(timeout=10)
            print(address, how, "connected")
        except Exception as exc:
            print(address, how, "refused:", type(exc).__name__)
""")


def test_a_second_client_cannot_run_code_on_the_local_cluster(tmp_path):
    """Another local process, without the run's certificate (none, plain TCP, or its own), reaches neither the
    scheduler nor a worker."""
    marker = tmp_path / "intruder-was-here"
    with fleet.connect(workers=1) as client:
        client.wait_for_workers(1, timeout=300)
        address = client.scheduler.address
        assert address.startswith("tls://127.0.0.1:")
        assert client.submit(lambda: 41 + 1, pure=False).result(timeout=60) == 42  # the run's own client works
        targets = [address] + list(client.scheduler_info()["workers"])  # the scheduler and each worker
        tries = [(t, how) for t in targets for how in ("no-credentials", "tcp", "own-certificate")]
        out = subprocess.run([sys.executable, "-c", INTRUDER, json.dumps(tries), str(marker)], capture_output=True,
                             text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines = out.stdout.strip().splitlines()
    assert len(lines) == len(tries) and all("refused" in line for line in lines), (out.stdout, out.stderr[-2000:])
    assert not marker.exists()


def _replay(path, signature, *, topic=None, output=None):
    return SimpleNamespace(summary={"recording": path, "samples": 1, "windows": 0, "alarms": []}, error=None,
                           interrupted=False)


def test_the_worker_plugin_is_removed_from_a_shared_cluster(tmp_path, monkeypatch):
    for k in fleet._BLAS_ENV:
        monkeypatch.delenv(k, raising=False)
    paths = []
    for i in range(2):
        p = tmp_path / f"rec{i}.mcap"
        p.write_text("{}")
        paths.append(str(p))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster, set_as_default=False) as client:
        client.wait_for_workers(1, timeout=300)

        def plugins(dask_scheduler=None):
            return sorted(dask_scheduler.worker_plugins)

        before = client.run_on_scheduler(plugins)
        seen = []
        report = fleet.replay_many(paths, {"sig": 1}, scheduler=cluster.scheduler_address, replay=_replay,
                                   on_result=lambda e: seen.append(client.run_on_scheduler(plugins)))
        assert len(report["recordings"]) == 2
        assert fleet.ReplayWorkerSettings.name in seen[0]  # registered during the run
        assert client.run_on_scheduler(plugins) == before  # and gone after it
        # the threaded workers share this process's environment: the BLAS variables are put back
        assert not any(k in os.environ for k in fleet._BLAS_ENV)
