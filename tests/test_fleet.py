"""Fleet replay on a local Dask cluster (2 worker processes, loopback only)."""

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
    """Stand-in for replay_file: a "recording" is a JSON spec {samples, sleep_s}."""
    try:
        spec = json.loads(Path(path).read_text())
    except ValueError:
        raise RecordingError("not a recording", file=path) from None
    if marker_dir is not None:
        Path(marker_dir, f"{Path(path).name}.{os.getpid()}.{time.monotonic_ns()}").touch()
        if len(glob.glob(os.path.join(marker_dir, Path(path).name + ".*"))) <= attempts_to_fail:
            raise RuntimeError("transient\nfailure")
    if output is not None:
        Path(output).write_text("started")
    time.sleep(spec.get("sleep_s", 0))
    if output is not None:
        Path(output).write_text("finished")
    summary = {"recording": path, "samples": spec["samples"], "windows": 1, "first_alarm_s": None, "config": {},
               "alarms": []}
    return SimpleNamespace(summary=summary, error=None, interrupted=False)


@pytest.fixture(scope="module")
def client():
    with fleet.connect(workers=2) as c:
        yield c


@pytest.fixture()
def scheduler(client):
    # tests before this one kill workers; their nannies restart them, which took over 30 s on a loaded
    # 2-core CI machine (numpy, numba and scipy imports in a fresh process): wait long enough for that
    client.wait_for_workers(2, timeout=180)
    return client.scheduler.address


def _specs(folder: Path, sleeps) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, s in enumerate(sleeps):
        p = folder / f"rec{i}.mcap"
        p.write_text(json.dumps({"samples": 100 + i, "sleep_s": s}))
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


def test_report_in_input_order_with_outputs(scheduler, tmp_path):
    paths = _specs(tmp_path / "one", [0.3, 0.0, 0.1]) + _specs(tmp_path / "two", [0.0])
    report = fleet.replay_many(paths, {"sig": 1}, scheduler=scheduler, outdir=tmp_path / "out", replay=fake_replay)
    expected = [fake_replay(p, None).summary for p in paths]
    outs = fleet.output_names(paths, tmp_path / "out")
    assert report == {"recordings": [{**e, "output": o} for e, o in zip(expected, outs, strict=True)]}
    assert all(Path(o).read_text() == "finished" for o in outs)
    assert sorted(os.listdir(tmp_path / "out")) == sorted(os.path.basename(o) for o in outs)


def test_bad_recording_reported_others_finish(scheduler, tmp_path):
    paths = _specs(tmp_path, [0.0, 0.0])
    bad = tmp_path / "bad.mcap"
    bad.write_text("not json")
    report = fleet.replay_many([paths[0], str(bad), str(tmp_path / "missing.mcap"), paths[1]], {"sig": 1},
                               scheduler=scheduler, replay=fake_replay)
    entries = report["recordings"]
    assert [e["recording"] for e in entries] == [paths[0], str(bad), str(tmp_path / "missing.mcap"), paths[1]]
    assert entries[1] == {"recording": str(bad), "error": f"{bad}: not a recording"}
    assert "missing.mcap" in entries[2]["error"] and "\n" not in entries[2]["error"]
    assert "error" not in entries[0] and "error" not in entries[3]
    assert fleet.failed(report) == entries[1:3]


def test_unexpected_exception_retried_then_reported(scheduler, tmp_path):
    paths = _specs(tmp_path / "recs", [0.0])
    flaky = functools.partial(fake_replay, marker_dir=str(tmp_path / "m1"), attempts_to_fail=1)
    (tmp_path / "m1").mkdir()
    ok = fleet.replay_many(paths, {"sig": 1}, scheduler=scheduler, replay=flaky, retries=1)
    assert "error" not in ok["recordings"][0] and len(_markers(tmp_path / "m1", "rec0.mcap")) == 2

    broken = functools.partial(fake_replay, marker_dir=str(tmp_path / "m2"), attempts_to_fail=5)
    (tmp_path / "m2").mkdir()
    failed = fleet.replay_many(paths, {"sig": 1}, scheduler=scheduler, replay=broken, retries=1)
    assert failed["recordings"] == [{"recording": paths[0], "error": f"{paths[0]}: RuntimeError: transient failure"}]
    assert len(_markers(tmp_path / "m2", "rec0.mcap")) == 2


def test_killed_worker_file_is_replayed_again(scheduler, tmp_path):
    marker_dir = tmp_path / "markers"
    marker_dir.mkdir()
    paths = _specs(tmp_path / "recs", [3.0, 0.5, 0.5, 0.5])
    killed: list[int] = []

    def kill_first_worker_on_rec0():
        deadline = time.monotonic() + 30
        while not killed and time.monotonic() < deadline:
            pids = _markers(marker_dir, "rec0.mcap")
            if pids:
                time.sleep(0.5)  # well inside the 3 s replay
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
            time.sleep(0.02)

    threading.Thread(target=kill_first_worker_on_rec0, daemon=True).start()
    replay = functools.partial(fake_replay, marker_dir=str(marker_dir))
    report = fleet.replay_many(paths, {"sig": 1}, scheduler=scheduler, outdir=tmp_path / "out", replay=replay)
    assert killed, "rec0 never started"
    assert report["recordings"] == [{**fake_replay(p, None).summary, "output": o}
                                    for p, o in zip(paths, fleet.output_names(paths, tmp_path / "out"), strict=True)]
    attempts = _markers(marker_dir, "rec0.mcap")
    assert len(attempts) == 2 and killed[0] in attempts  # started, killed, replayed in another worker process
    assert not glob.glob(str(tmp_path / "out" / "*.partial"))


def test_ctrl_c_shuts_down_and_keeps_finished(tmp_path):
    paths = _specs(tmp_path / "recs", [0.2, 0.2, 20.0, 20.0])
    for p in paths[:2]:  # larger files start first: make the short replays the larger ones
        with open(p, "a") as f:
            f.write(" " * 100)
    finished: list[dict] = []

    def on_result(entry):
        finished.append(entry)
        if len(finished) == 2:
            threading.Timer(0.3, _thread.interrupt_main).start()

    t0 = time.monotonic()
    report = fleet.replay_many(paths, {"sig": 1}, workers=2, outdir=tmp_path / "out", replay=fake_replay,
                               on_result=on_result)
    assert time.monotonic() - t0 < 15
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


def test_signature_recomputed_when_every_worker_dies(client, scheduler, tmp_path):
    marker_dir = tmp_path / "markers"
    marker_dir.mkdir()
    paths = _specs(tmp_path / "recs", [2.0, 2.0, 0.2, 0.2])
    workers = sorted(client.run(os.getpid).values())
    killed: list[int] = []

    def kill_every_worker_once():  # every copy of the signature is lost with them
        deadline = time.monotonic() + 30
        while not killed and time.monotonic() < deadline:
            if _markers(marker_dir, "rec0.mcap"):
                time.sleep(0.3)
                for pid in workers:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
            time.sleep(0.02)

    threading.Thread(target=kill_every_worker_once, daemon=True).start()
    replay = functools.partial(fake_replay, marker_dir=str(marker_dir))
    report = fleet.replay_many(paths, {"sig": 1}, scheduler=scheduler, replay=replay)
    assert killed == workers and len(workers) == 2
    assert report["recordings"] == [fake_replay(p, None).summary for p in paths]
    assert set(workers) & set(_markers(marker_dir, "rec0.mcap"))  # rec0 was running when they died
    assert not [k for k in client.who_has() if str(k).startswith("svfdi-signature-")]  # released after the run


def test_real_replays_equal_sequential_replay(scheduler, tmp_path):
    from svfdi_stream.io.writer import write_recording
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.replay import replay_file
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import Fault, simulate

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


def crashing_replay(path, signature, *, topic=None, output=None):
    """A replay that takes its worker process down with it."""
    os._exit(1)


def test_file_that_kills_every_worker_is_reported_not_retried_forever(scheduler, tmp_path):
    paths = _specs(tmp_path / "recs", [0.0])
    t0 = time.monotonic()
    report = fleet.replay_many(paths, {"sig": 1}, scheduler=scheduler, replay=crashing_replay)
    assert report["recordings"] == [
        {"recording": paths[0], "error": f"{paths[0]}: a worker died each time it replayed this recording"}]
    assert time.monotonic() - t0 < 120
