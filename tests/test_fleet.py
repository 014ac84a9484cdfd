"""Fleet replay on local Dask clusters (loopback only), written so that no test depends on how long a worker
takes to start on a loaded machine.

- What kills no worker (report order, bad files, retries of exceptions, real replays, worker settings)
  shares one process cluster, started once for the module and ready when its workers have answered; no
  test kills its workers, so none waits for a restart. (A threaded cluster in the pytest process was tried
  for the tests that need no processes: in a full-suite run with two suites at once it hung once and failed
  once, so they run on the process cluster, as they did before.)
- Every test that kills workers starts a cluster of its own, so no test waits for the workers another test
  killed to come back; where a test needs its own killed workers back, it waits for them as long as they take
  (the scheduler holds the task until a worker is there), and no assertion is a wall-clock limit on that.
"""

from __future__ import annotations

import _thread
import functools
import glob
import json
import os
import signal
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

pytest.importorskip("distributed")

from svfdi_stream import fleet  # noqa: E402
from svfdi_stream.errors import ConfigError, RecordingError  # noqa: E402


def fake_replay(path, signature, *, topic=None, output=None, marker_dir=None, attempts_to_fail=0):
    """Stand-in for replay_file: a "recording" is a JSON spec {samples, sleep_s[, retry_sleep_s]}.

    With ``marker_dir`` every attempt leaves a marker ``NAME.PID.NS``; attempts after the first sleep
    ``retry_sleep_s`` when given (a first attempt that is killed can then take as long as a loaded machine needs
    to kill it, without making the retry as long).
    """
    try:
        spec = json.loads(Path(path).read_text())
    except ValueError:
        raise RecordingError("not a recording", file=path) from None
    if marker_dir is not None:
        Path(marker_dir, f"{Path(path).name}.{os.getpid()}.{time.monotonic_ns()}").touch()
        attempts = len(glob.glob(os.path.join(marker_dir, Path(path).name + ".*")))
        if attempts <= attempts_to_fail:
            raise RuntimeError("transient\nfailure")
        if attempts > 1:
            spec["sleep_s"] = spec.get("retry_sleep_s", spec.get("sleep_s", 0))
    if output is not None:
        Path(output).write_text("started")
    time.sleep(spec.get("sleep_s", 0))
    if output is not None:
        Path(output).write_text("finished")
    return SimpleNamespace(summary=_expected(path), error=None, interrupted=False)


def _expected(path) -> dict:
    """The summary fake_replay gives for ``path`` (read without replaying it)."""
    spec = json.loads(Path(path).read_text())
    return {"recording": path, "samples": spec["samples"], "windows": 1, "first_alarm_s": None, "config": {},
            "alarms": []}


def _ready(client, n: int) -> None:
    """Wait until ``n`` workers are connected and each has run a task: readiness, however long start-up takes.

    The deadline only keeps a broken cluster from hanging the suite; it is far beyond any start-up seen on a
    loaded 2-core machine (tens of seconds), so it is not what a test's result depends on.
    """
    client.wait_for_workers(n, timeout=900)
    assert len(client.run(os.getpid)) >= n


@pytest.fixture(scope="module")
def client():
    """One process cluster for the module's tests that kill none of its workers."""
    with fleet.connect(workers=2) as c:
        _ready(c, 2)
        yield c


@pytest.fixture()
def shared(client):
    """The address of the module's process cluster (see :func:`client`)."""
    return client.scheduler.address


@pytest.fixture()
def own_client():
    """A process cluster of this test alone: it may kill its workers without touching any other test."""
    with fleet.connect(workers=2) as c:
        _ready(c, 2)
        yield c


def _specs(folder: Path, sleeps, retry_sleeps=()) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, s in enumerate(sleeps):
        p = folder / f"rec{i}.mcap"
        spec = {"samples": 100 + i, "sleep_s": s}
        if i < len(retry_sleeps):
            spec["retry_sleep_s"] = retry_sleeps[i]
        p.write_text(json.dumps(spec))
        paths.append(str(p))
    return paths


def _markers(marker_dir: Path, name: str) -> list[int]:
    return [int(m.split(".")[-2]) for m in glob.glob(str(marker_dir / f"{name}.*"))]


def test_output_names_unique_for_same_basenames(tmp_path):
    names = fleet.output_names(["a/rec.mcap", "b/rec.mcap", "c/x/y.mcap", "d/x/y.mcap", "rec2.mcap", "a/rec.mcap"],
                               tmp_path)
    assert [os.path.basename(n) for n in names] == [
        "a__rec.replay.mcap", "b__rec.replay.mcap", "c__x__y.replay.mcap", "d__x__y.replay.mcap",
        "rec2.replay.mcap", "a__rec-2.replay.mcap"]


def test_report_in_input_order_with_outputs(shared, tmp_path):
    paths = _specs(tmp_path / "one", [0.3, 0.0, 0.1]) + _specs(tmp_path / "two", [0.0])
    report = fleet.replay_many(paths, {"sig": 1}, scheduler=shared, outdir=tmp_path / "out", replay=fake_replay)
    expected = [_expected(p) for p in paths]
    outs = fleet.output_names(paths, tmp_path / "out")
    assert report == {"recordings": [{**e, "output": o} for e, o in zip(expected, outs, strict=True)]}
    assert all(Path(o).read_text() == "finished" for o in outs)
    assert sorted(os.listdir(tmp_path / "out")) == sorted(os.path.basename(o) for o in outs)


def test_bad_recording_reported_others_finish(shared, tmp_path):
    paths = _specs(tmp_path, [0.0, 0.0])
    bad = tmp_path / "bad.mcap"
    bad.write_text("not json")
    report = fleet.replay_many([paths[0], str(bad), str(tmp_path / "missing.mcap"), paths[1]], {"sig": 1},
                               scheduler=shared, replay=fake_replay)
    entries = report["recordings"]
    assert [e["recording"] for e in entries] == [paths[0], str(bad), str(tmp_path / "missing.mcap"), paths[1]]
    assert entries[1] == {"recording": str(bad), "error": f"{bad}: not a recording"}
    assert "missing.mcap" in entries[2]["error"] and "\n" not in entries[2]["error"]
    assert "error" not in entries[0] and "error" not in entries[3]
    assert fleet.failed(report) == entries[1:3]


def test_unexpected_exception_retried_then_reported(shared, tmp_path):
    paths = _specs(tmp_path / "recs", [0.0])
    flaky = functools.partial(fake_replay, marker_dir=str(tmp_path / "m1"), attempts_to_fail=1)
    (tmp_path / "m1").mkdir()
    ok = fleet.replay_many(paths, {"sig": 1}, scheduler=shared, replay=flaky, retries=1)
    assert "error" not in ok["recordings"][0] and len(_markers(tmp_path / "m1", "rec0.mcap")) == 2

    broken = functools.partial(fake_replay, marker_dir=str(tmp_path / "m2"), attempts_to_fail=5)
    (tmp_path / "m2").mkdir()
    failed = fleet.replay_many(paths, {"sig": 1}, scheduler=shared, replay=broken, retries=1)
    assert failed["recordings"] == [{"recording": paths[0], "error": f"{paths[0]}: RuntimeError: transient failure"}]
    assert len(_markers(tmp_path / "m2", "rec0.mcap")) == 2


def test_killed_worker_file_is_replayed_again(own_client, tmp_path):
    scheduler = own_client.scheduler.address
    marker_dir = tmp_path / "markers"
    marker_dir.mkdir()
    # rec0's first attempt runs until it is killed (an hour otherwise); its replay on another worker is short
    paths = _specs(tmp_path / "recs", [3600, 0.5, 0.5, 0.5], retry_sleeps=[0.5])
    killed: list[int] = []
    done = threading.Event()

    def kill_first_worker_on_rec0():
        while not killed and not done.is_set():
            pids = _markers(marker_dir, "rec0.mcap")
            if pids:
                time.sleep(0.5)  # its output is open: the kill is mid-file
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
            time.sleep(0.02)

    threading.Thread(target=kill_first_worker_on_rec0, daemon=True).start()
    replay = functools.partial(fake_replay, marker_dir=str(marker_dir))
    try:
        report = fleet.replay_many(paths, {"sig": 1}, scheduler=scheduler, outdir=tmp_path / "out", replay=replay)
    finally:
        done.set()
    assert killed, "rec0 never started"
    assert report["recordings"] == [{**_expected(p), "output": o}
                                    for p, o in zip(paths, fleet.output_names(paths, tmp_path / "out"), strict=True)]
    attempts = _markers(marker_dir, "rec0.mcap")
    assert len(attempts) == 2 and killed[0] in attempts  # started, killed, replayed in another worker process
    assert not glob.glob(str(tmp_path / "out" / "*.partial"))


def test_ctrl_c_shuts_down_and_keeps_finished(tmp_path):
    paths = _specs(tmp_path / "recs", [0.2, 0.2, 3600, 3600])
    for p in paths[:2]:  # larger files start first: make the short replays the larger ones
        with open(p, "a") as f:
            f.write(" " * 100)
    finished: list[dict] = []

    def on_result(entry):
        finished.append(entry)
        if len(finished) == 2:
            interrupted_at.append(time.monotonic() + 0.3)
            threading.Timer(0.3, _thread.interrupt_main).start()

    interrupted_at: list[float] = []
    report = fleet.replay_many(paths, {"sig": 1}, workers=2, outdir=tmp_path / "out", replay=fake_replay,
                               on_result=on_result)
    # rec2 and rec3 run for an hour: returning within minutes of Ctrl-C is not waiting for them
    assert time.monotonic() - interrupted_at[0] < 600
    assert report["interrupted"] is True
    assert [e["recording"] for e in report["recordings"]] == paths[:2]
    assert report["unfinished"] == paths[2:]
    out = tmp_path / "out"
    assert sorted(os.listdir(out)) == ["rec0.replay.mcap", "rec1.replay.mcap"]  # rec2/rec3 partials removed
    assert all((out / n).read_text() == "finished" for n in os.listdir(out))


def test_bad_options():
    with pytest.raises(ConfigError, match="no recordings"):
        fleet.replay_many([], {"sig": 1})
    with pytest.raises(ConfigError, match="--workers"):
        fleet.replay_many(["a.mcap"], {"sig": 1}, workers=0)
    with pytest.raises(ConfigError, match="--workers"):
        fleet.replay_many(["a.mcap"], {"sig": 1}, scheduler="tcp://127.0.0.1:1", workers=2)


def test_signature_recomputed_when_every_worker_dies(own_client, tmp_path):
    client, scheduler = own_client, own_client.scheduler.address
    marker_dir = tmp_path / "markers"
    marker_dir.mkdir()
    # rec0 runs until it is killed (an hour otherwise), rec1 may or may not be running then; retries are short
    paths = _specs(tmp_path / "recs", [3600, 2.0, 0.2, 0.2], retry_sleeps=[0.2, 0.2])
    workers = sorted(client.run(os.getpid).values())
    killed: list[int] = []
    done = threading.Event()

    def kill_every_worker_once():  # every copy of the signature is lost with them
        while not killed and not done.is_set():
            if _markers(marker_dir, "rec0.mcap"):
                time.sleep(0.3)
                for pid in workers:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
            time.sleep(0.02)

    threading.Thread(target=kill_every_worker_once, daemon=True).start()
    replay = functools.partial(fake_replay, marker_dir=str(marker_dir))
    try:  # the replays wait for the nannies to bring the workers back, however long that takes
        report = fleet.replay_many(paths, {"sig": 1}, scheduler=scheduler, replay=replay)
    finally:
        done.set()
    assert killed == workers and len(workers) == 2
    assert report["recordings"] == [_expected(p) for p in paths]
    assert set(workers) & set(_markers(marker_dir, "rec0.mcap"))  # rec0 was running when they died
    assert not [k for k in client.who_has() if str(k).startswith("svfdi-signature-")]  # released after the run


def test_real_replays_equal_sequential_replay(client, tmp_path):
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.io.writer import write_recording
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.models.simulate import Fault, simulate
    from svfdi_stream.replay import replay_file

    scheduler = client.scheduler.address

    plant = get_plant("chain4")
    nominal = simulate(plant, duration_s=300, seed=100)
    signature = Signature.learn(nominal.y, rate_hz=nominal.rate_hz, channels=nominal.channels)
    signature.save(tmp_path / "sig.json")
    paths = []
    for i in range(3):
        sim = simulate(plant, duration_s=90, seed=i, fault=Fault("k2", -0.2, 45) if i == 1 else None)
        paths.append(str(tmp_path / f"unit{i}.mcap"))
        write_recording(paths[-1], sim.t_ns, sim.y, sim.channels)
    report = fleet.replay_many(paths, str(tmp_path / "sig.json"), scheduler=scheduler)
    expected = [replay_file(p, signature).summary for p in paths]
    assert json.dumps(report, sort_keys=True) == json.dumps({"recordings": expected}, sort_keys=True)
    assert all(e["windows"] > 0 for e in expected)


def test_workers_keep_glibc_heap_for_arrays(client):
    # Dask's MALLOC_TRIM_THRESHOLD_ turns every array over 128 kB into a page-faulting mmap (1.5x a replay's
    # CPU time): the local cluster starts without it, and the plugin raises the thresholds where it is set
    assert not any(client.run(lambda: "MALLOC_TRIM_THRESHOLD_" in os.environ).values())
    import subprocess
    import sys

    code = "from svfdi_stream import fleet; print(fleet._heap_for_arrays())"
    for env, expected in (({"MALLOC_TRIM_THRESHOLD_": "65536"}, "True"), ({}, "False")):
        base = {k: v for k, v in os.environ.items() if k != "MALLOC_TRIM_THRESHOLD_"}
        out = subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True, text=True,
                             check=True)
        assert out.stdout.strip() == expected


def test_scaling_benchmark_smoke(capsys, monkeypatch):
    """benchmarks/fleet_scaling.py --quick runs and finds the fleet equal to sequential replay (no timing)."""
    import sys

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    monkeypatch.delitem(sys.modules, "fleet_scaling", raising=False)
    import fleet_scaling

    assert fleet_scaling.main(["--quick"]) == 0
    out = capsys.readouterr().out
    assert "1 worker(s) yes, 2 worker(s) yes" in out


def crashing_replay(path, signature, *, topic=None, output=None, marker_dir=None):
    """A replay that takes its worker process down with it (leaving a marker per attempt)."""
    Path(marker_dir, f"{Path(path).name}.{os.getpid()}.{time.monotonic_ns()}").touch()
    os._exit(1)


def test_file_that_kills_every_worker_is_reported_not_retried_forever(own_client, tmp_path):
    paths = _specs(tmp_path / "recs", [0.0])
    (tmp_path / "m").mkdir()
    crash = functools.partial(crashing_replay, marker_dir=str(tmp_path / "m"))
    report = fleet.replay_many(paths, {"sig": 1}, scheduler=own_client.scheduler.address, replay=crash)
    assert report["recordings"] == [
        {"recording": paths[0], "error": f"{paths[0]}: a worker died each time it replayed this recording"}]
    # tried once and again on each allowed worker death, then given up on (not a count of seconds)
    assert len(_markers(tmp_path / "m", "rec0.mcap")) == fleet.ALLOWED_FAILURES + 1


def test_table_counts_only_files_it_replayed():
    from svfdi_stream.commands.replay_many import format_table

    ok = {"recording": "a.mcap", "samples": 10, "windows": 1, "first_alarm_s": None, "alarms": []}
    alarm = {"isolation": [{"parameter": "k2", "score": 0.9, "drift": -0.052}], "isolation_at_raise": []}
    cut = {**ok, "recording": "c.mcap", "alarms": [alarm], "error": "c.mcap: damaged after 10 samples"}
    report = {"recordings": [ok, {"recording": "b.mcap", "error": "b.mcap: not an MCAP file"}, cut]}
    table = format_table(report)
    assert table.splitlines()[-1] == ("2 recording(s) replayed (1 stopped early by an error), "
                                      "1 not replayed (error above)")
    assert "k2 -5.2% (latest)" in table
    assert format_table({"recordings": [ok]}).splitlines()[-1] == "1 recording(s) replayed"


def test_interrupt_reports_outputs_finished_after_it(shared, tmp_path):
    """A task that completes (its output in place) after Ctrl-C stopped the gathering is not called unfinished."""
    paths = _specs(tmp_path / "recs", [0.0, 1.0])

    out1 = tmp_path / "out" / "rec1.replay.mcap"

    def on_result(entry):
        # wait (on the output itself, not a guess of how long a loaded machine takes) until rec1 has finished and
        # renamed its output; its result is never gathered
        deadline = time.monotonic() + 300
        while not (out1.exists() and out1.read_text() == "finished") and time.monotonic() < deadline:
            time.sleep(0.05)
        raise KeyboardInterrupt

    report = fleet.replay_many(paths, {"sig": 1}, scheduler=shared, outdir=tmp_path / "out", replay=fake_replay,
                               on_result=on_result)
    assert report["interrupted"] is True
    assert [e["recording"] for e in report["recordings"]] == paths[:1]
    assert report["unfinished"] == []
    assert report["finished_unreported"] == [{"recording": paths[1],
                                              "output": str(tmp_path / "out" / "rec1.replay.mcap")}]
    assert (tmp_path / "out" / "rec1.replay.mcap").read_text() == "finished"
