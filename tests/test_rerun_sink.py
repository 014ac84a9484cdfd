"""The Rerun sink, read back: what a viewer would show is what was fed (entity paths, rows, values, levels).

The .rrd files are read with ``rerun.chunk.RrdReader`` (the ``catalog`` extra) and checked with the rerun
CLI's ``rrd verify``; the CLI runs with analytics disabled in a private config folder.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
rc = pytest.importorskip("rerun.chunk")

from svfdi_stream.errors import ConfigError, DataError, SvfdiError  # noqa: E402
from svfdi_stream.sinks.rerun import (  # noqa: E402
    DEFAULT_RAW_RATE_HZ,
    ENTITY_ALARM,
    ENTITY_ALARM_LOG,
    ENTITY_ISOLATION,
    ENTITY_ISOLATION_LEGEND,
    ENTITY_RAW,
    ENTITY_SIGMA,
    ENTITY_STATISTIC,
    ENTITY_STREAM_LOG,
    ENTITY_THRESHOLD,
    RerunSink,
    ViewerError,
    add_rerun_arguments,
    rerun_executable,
    sink_from_args,
)
from svfdi_stream.results import AlarmEvent, Hypothesis, StreamEvent, WindowBatch  # noqa: E402

T0_NS = 1_717_171_717_000_000_000  # an absolute log time, as in a real recording
CHANNELS = ("x1", "x2", "x3")
PARAMETERS = ("k1", "k2", "k3", "k4")
RANK = 4


# ---------------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def rerun_cli_env(tmp_path_factory) -> dict[str, str]:
    """Environment for the rerun CLI: analytics disabled in a private config, so no first-run notice waits."""
    exe = rerun_executable()
    if exe is None:
        pytest.skip("the rerun executable of rerun-sdk is not installed")
    home = tmp_path_factory.mktemp("rerun-home")
    env = dict(os.environ, XDG_CONFIG_HOME=str(home / "config"), XDG_DATA_HOME=str(home / "data"),
               RERUN_APP_ONLY="true")
    subprocess.run([exe, "analytics", "disable"], env=env, check=True, capture_output=True, timeout=60)
    return env


def make_run(n_windows: int = 120, hop_ns: int = 1_000_000_000, seed: int = 0):
    """A synthetic replay: σ trends, a statistic that crosses its threshold at window 70 and falls back at 100.

    Returns (batches, events, samples) where samples is (t_ns, y) at 100 Hz over the same span.
    """
    rng = np.random.default_rng(seed)
    idx = np.arange(n_windows, dtype=np.int64)
    t_ns = T0_NS + (idx + 60) * hop_ns
    base = np.array([8.0, 5.0, 2.0, 0.5])
    drift = np.where(idx >= 70, np.minimum((idx - 70) / 10, 1.0), 0.0)
    sigma = base * (1 + 0.02 * rng.standard_normal((n_windows, RANK))) * (1 - 0.05 * drift[:, None] * [0, 1, 0, 0.5])
    statistic = rng.chisquare(4, n_windows) + np.where((idx >= 70) & (idx < 100), 25.0, 0.0)
    threshold = np.full(n_windows, 18.5)
    alarm = (idx >= 70) & (idx < 100)
    scores = np.where(alarm[:, None], rng.dirichlet(np.ones(4) * [1, 8, 1, 1], n_windows), np.nan)
    cuts = [0, 17, 18, 64, 100, n_windows]  # uneven batches, one of a single window
    batches = [
        WindowBatch(t_ns=t_ns[a:b], index=idx[a:b], sigma=sigma[a:b], statistic=statistic[a:b],
                    threshold=threshold[a:b], alarm=alarm[a:b], scores=scores[a:b], parameters=PARAMETERS)
        for a, b in zip(cuts[:-1], cuts[1:], strict=True)
    ]
    isolation = (Hypothesis("k2", 0.81, -0.052), Hypothesis("k4", 0.12, -0.011), Hypothesis("k1", 0.05, 0.003))
    events = [
        AlarmEvent("raised", int(t_ns[70]), 70, float(statistic[70]), 18.5, onset_ns=int(t_ns[68]),
                   isolation=isolation),
        StreamEvent("gap", int(t_ns[80]), "0.35 s without samples"),
        AlarmEvent("cleared", int(t_ns[100]), 100, float(statistic[100]), 18.5, onset_ns=int(t_ns[68]),
                   isolation=isolation),
    ]
    n_samples = int((t_ns[-1] - T0_NS) / 1e7) + 1
    ts = T0_NS + np.arange(n_samples, dtype=np.int64) * 10_000_000
    phase = 2 * np.pi * 0.7 * (ts - T0_NS)[:, None] / 1e9 + np.arange(3)
    y = np.sin(phase) + 0.01 * rng.standard_normal((n_samples, 3))
    return batches, events, (ts, y)


def feed(sink: RerunSink, batches, events, samples, block: int = 250) -> None:
    """Feed samples, windows and events interleaved in time, as a replay does."""
    ts, y = samples
    events = sorted(events, key=lambda e: e.t_ns)
    pos = 0
    for b in batches:
        end = int(np.searchsorted(ts, b.t_ns[-1], side="right"))
        for a in range(pos, end, block):
            sink.on_samples(ts[a:min(a + block, end)], y[a:min(a + block, end)])
        pos = end
        sink.on_windows(b)
        for e in [e for e in events if b.t_ns[0] <= e.t_ns <= b.t_ns[-1]]:
            sink.on_event(e)
    if pos < len(ts):
        sink.on_samples(ts[pos:], y[pos:])


def write_rrd(path: Path, *, live: bool = False, block: int = 250, **kwargs) -> tuple:
    batches, events, samples = make_run()
    with RerunSink(mode="save", target=path, channels=CHANNELS, rank=RANK, parameters=PARAMETERS, live=live,
                   **kwargs) as sink:
        feed(sink, batches, events, samples, block=block)
    return batches, events, samples


def read_entity(path: Path, entity: str, index: str = "window") -> dict[str, list]:
    """Rows of one entity along one timeline, as Python lists by column name."""
    store = rc.RrdReader(path).stream().collect()
    table = store.reader(index=index, contents=f"/{entity}").to_arrow_table()
    return table.to_pydict()


def summary(path: Path) -> str:
    return rc.RrdReader(path).stream().collect().summary()


def cat(batches, name):
    return np.concatenate([np.asarray(getattr(b, name)) for b in batches])


# ---------------------------------------------------------------------- read-back


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("rerun") / "run.rrd"
    batches, events, samples = write_rrd(path)
    return path, batches, events, samples


def test_entity_paths_and_timelines(saved):
    path, *_ = saved
    text = summary(path)
    for entity in (ENTITY_SIGMA, ENTITY_STATISTIC, ENTITY_THRESHOLD, ENTITY_ALARM, ENTITY_ISOLATION,
                   ENTITY_ISOLATION_LEGEND, ENTITY_ALARM_LOG, ENTITY_STREAM_LOG, ENTITY_RAW):
        assert f"/{entity} " in text, entity
    legend = read_entity(path, ENTITY_ISOLATION_LEGEND, index=None)[f"/{ENTITY_ISOLATION_LEGEND}:TextDocument:text"]
    assert legend == [["Isolation bars: **0** k1 · **1** k2 · **2** k3 · **3** k4"]]
    lines = [ln for ln in text.splitlines() if ln.startswith(f"/{ENTITY_SIGMA} ") and "static=False" in ln]
    assert lines and all("'time'" in ln and "'window'" in ln for ln in lines)
    raw = [ln for ln in text.splitlines() if ln.startswith(f"/{ENTITY_RAW} ") and "static=False" in ln]
    assert raw and all("'window'" not in ln for ln in raw)


def test_one_sigma_row_per_window_with_the_fed_values(saved):
    path, batches, _, _ = saved
    rows = read_entity(path, ENTITY_SIGMA)
    got = [(w, s) for w, s in zip(rows["window"], rows[f"/{ENTITY_SIGMA}:Scalars:scalars"], strict=True)
           if s is not None]
    assert [w for w, _ in got] == cat(batches, "index").tolist()
    np.testing.assert_array_equal(np.array([s for _, s in got]), cat(batches, "sigma"))
    by_time = read_entity(path, ENTITY_SIGMA, index="time")
    stamps = [t for t, s in zip(by_time["time"], by_time[f"/{ENTITY_SIGMA}:Scalars:scalars"], strict=True)
              if s is not None]
    ns = np.array([np.datetime64(t, "ns").astype(np.int64) for t in stamps])
    np.testing.assert_array_equal(ns, cat(batches, "t_ns"))


def test_series_names_are_static(saved):
    path, *_ = saved
    rows = read_entity(path, ENTITY_SIGMA)
    names = {tuple(n) for n in rows[f"/{ENTITY_SIGMA}:SeriesLines:names"] if n is not None}
    assert names == {("σ_1", "σ_2", "σ_3", "σ_4")}
    assert "static=True" in [ln for ln in summary(path).splitlines() if "SeriesLines:names" in ln
                             and ln.startswith(f"/{ENTITY_SIGMA} ")][0]
    raw = read_entity(path, ENTITY_RAW, index="time")
    assert {tuple(n) for n in raw[f"/{ENTITY_RAW}:SeriesLines:names"] if n is not None} == {CHANNELS}


@pytest.mark.parametrize("entity, field", [(ENTITY_STATISTIC, "statistic"), (ENTITY_THRESHOLD, "threshold"),
                                           (ENTITY_ALARM, "alarm")])
def test_statistic_threshold_and_alarm_state(saved, entity, field):
    path, batches, _, _ = saved
    rows = read_entity(path, entity)
    values = [(w, v[0]) for w, v in zip(rows["window"], rows[f"/{entity}:Scalars:scalars"], strict=True)
              if v is not None]
    assert [w for w, _ in values] == cat(batches, "index").tolist()
    np.testing.assert_array_equal([v for _, v in values], cat(batches, field).astype(float))


def test_alarms_are_text_logs_with_levels_and_isolation(saved):
    path, *_ = saved
    rows = read_entity(path, ENTITY_ALARM_LOG)
    logged = [(w, lv[0], tx[0]) for w, lv, tx in zip(rows["window"], rows[f"/{ENTITY_ALARM_LOG}:TextLog:level"],
                                                     rows[f"/{ENTITY_ALARM_LOG}:TextLog:text"], strict=True)
              if tx is not None]
    assert [(w, lv) for w, lv, _ in logged] == [(70, "WARN"), (100, "INFO")]
    raised = logged[0][2]
    assert raised.startswith("ALARM raised at 130.0 s (window 70)")
    assert "isolation at raise: k2 -5.2% (score 0.81), k4 -1.1% (score 0.12), k1 +0.3% (score 0.05)" in raised
    assert "onset ≈ 128.0 s" in raised
    assert logged[1][2].startswith("Alarm cleared at 160.0 s (window 100)") and "isolation latest: " in logged[1][2]
    stream = read_entity(path, ENTITY_STREAM_LOG, index="time")
    texts = [(lv[0], tx[0]) for lv, tx in zip(stream[f"/{ENTITY_STREAM_LOG}:TextLog:level"],
                                              stream[f"/{ENTITY_STREAM_LOG}:TextLog:text"], strict=True)
             if tx is not None]
    assert texts == [("WARN", "gap: 0.35 s without samples")]


def test_isolation_scores_as_bar_chart(saved):
    path, batches, _, _ = saved
    rows = read_entity(path, ENTITY_ISOLATION)
    col = f"/{ENTITY_ISOLATION}:BarChart:values"
    got = {w: v[0] for w, v in zip(rows["window"], rows[col], strict=True) if v is not None}
    scores, index = cat(batches, "scores"), cat(batches, "index")
    expected = {int(i): s for i, s in zip(index, scores, strict=True) if np.isfinite(s).any()}
    assert sorted(got) == sorted(expected) == list(range(70, 100))
    for w, tensor in got.items():
        assert tensor["shape"] == [len(PARAMETERS)]
        np.testing.assert_array_equal(np.asarray(tensor["buffer"]), expected[w])


def _bucket_means(ts, y, bucket_ns):
    b = ts // bucket_ns
    out_t, out_y = [], []
    for k in np.unique(b):
        m = b == k
        out_t.append(ts[m][-1])
        out_y.append(y[m].mean(axis=0))
    return np.array(out_t), np.array(out_y)


def test_raw_channels_decimated_to_bucket_means(saved):
    path, _, _, (ts, y) = saved
    rows = read_entity(path, ENTITY_RAW, index="time")
    pairs = [(t, v) for t, v in zip(rows["time"], rows[f"/{ENTITY_RAW}:Scalars:scalars"], strict=True) if v is not None]
    t_ns = np.array([np.datetime64(t, "ns").astype(np.int64) for t, _ in pairs])
    values = np.array([v for _, v in pairs])
    span_s = (ts[-1] - ts[0]) / 1e9
    assert len(t_ns) <= DEFAULT_RAW_RATE_HZ * span_s + 2
    exp_t, exp_y = _bucket_means(ts, y, int(1e9 / DEFAULT_RAW_RATE_HZ))
    np.testing.assert_array_equal(t_ns, exp_t)
    np.testing.assert_allclose(values, exp_y, rtol=1e-12, atol=1e-12)


def test_raw_decimation_does_not_depend_on_block_size(tmp_path):
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    write_rrd(a, block=1000)
    write_rrd(b, block=7)
    ra, rb = (read_entity(p, ENTITY_RAW, index="time") for p in (a, b))
    key = f"/{ENTITY_RAW}:Scalars:scalars"
    va = [v for v in ra[key] if v is not None]
    vb = [v for v in rb[key] if v is not None]
    np.testing.assert_allclose(np.array(va), np.array(vb), rtol=1e-12)


def test_live_logging_records_the_same_values(tmp_path, saved):
    path, batches, _, _ = saved
    live = tmp_path / "live.rrd"
    write_rrd(live, live=True)
    for entity in (ENTITY_SIGMA, ENTITY_STATISTIC, ENTITY_THRESHOLD, ENTITY_ALARM, ENTITY_ISOLATION):
        key = next(k for k in read_entity(path, entity) if k.startswith(f"/{entity}:") and "SeriesLines" not in k)
        a = {w: v for w, v in zip(read_entity(path, entity)["window"], read_entity(path, entity)[key], strict=True)
             if v is not None}
        b = {w: v for w, v in zip(read_entity(live, entity)["window"], read_entity(live, entity)[key], strict=True)
             if v is not None}
        assert a == b, entity


def test_blueprint_is_sent_with_the_recording(saved):
    path, *_ = saved
    reader = rc.RrdReader(path)
    (blueprint,) = reader.blueprints()
    (recording,) = reader.recordings()
    assert blueprint.application_id == recording.application_id == "svfdi-stream"
    table = reader.stream(store=blueprint).collect().reader(index="blueprint").to_arrow_table().to_pydict()

    def values(suffix):
        return sorted(v[0] for k, col in table.items() if k.endswith(suffix) for v in col if v is not None)

    assert values("ViewBlueprint:class_identifier") == ["BarChart", "TextDocument", "TextLog", "TimeSeries",
                                                        "TimeSeries", "TimeSeries"]
    assert values("ViewBlueprint:space_origin") == ["/detection", "/events", "/isolation/legend", "/isolation/scores",
                                                    "/raw", "/sigma"]
    assert "Isolation score per parameter" in values("ViewBlueprint:display_name")
    assert values("TimePanelBlueprint:timeline") == ["time"]


def test_rrd_verify_accepts_the_file(saved, rerun_cli_env):
    path, *_ = saved
    out = subprocess.run([rerun_executable(), "rrd", "verify", str(path)], env=rerun_cli_env,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "verified without error" in out.stdout + out.stderr


def test_recording_name_and_start_time(saved):
    path, batches, _, samples = saved
    props = read_entity(path, "__properties", index=None)
    assert props["property:RecordingInfo:name"] == [["run"]]
    assert props["property:RecordingInfo:start_time"] == [[int(samples[0][0])]]


# ---------------------------------------------------------------------- exit paths and modes


def test_file_is_finished_when_the_replay_fails(tmp_path):
    path = tmp_path / "failed.rrd"
    batches, events, samples = make_run()
    with pytest.raises(RuntimeError, match="decoder died"):
        with RerunSink(mode="save", target=path, channels=CHANNELS, rank=RANK, parameters=PARAMETERS) as sink:
            sink.on_windows(batches[0])
            raise RuntimeError("decoder died")
    rows = read_entity(path, ENTITY_SIGMA)
    assert sum(v is not None for v in rows[f"/{ENTITY_SIGMA}:Scalars:scalars"]) == len(batches[0])


def test_close_is_idempotent_and_rejects_later_data(tmp_path):
    sink = RerunSink(mode="save", target=tmp_path / "x.rrd", channels=CHANNELS, rank=RANK)
    sink.close()
    sink.close()
    with pytest.raises(ConfigError):
        sink.on_windows(make_run()[0][0])


def test_shape_mismatches_are_data_errors(tmp_path):
    with RerunSink(mode="save", target=tmp_path / "x.rrd", channels=CHANNELS, rank=3, parameters=PARAMETERS) as sink:
        with pytest.raises(DataError, match="rank 3"):
            sink.on_windows(make_run()[0][0])
        with pytest.raises(DataError, match="channels"):
            sink.on_samples(np.arange(4), np.zeros((4, 2)))


def test_bad_options_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="mode"):
        RerunSink(mode="bogus", channels=CHANNELS, rank=RANK)
    with pytest.raises(ConfigError, match="does not exist"):
        RerunSink(mode="save", target=tmp_path / "missing" / "x.rrd", channels=CHANNELS, rank=RANK)
    with pytest.raises(ConfigError, match="rerun\\+http"):
        RerunSink(mode="connect", target="http://127.0.0.1:9876", channels=CHANNELS, rank=RANK)


def test_spawn_without_a_display_fails_at_once_with_one_line(monkeypatch):
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is for Linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ViewerError) as info:
        RerunSink(mode="spawn", channels=CHANNELS, rank=RANK)
    assert isinstance(info.value, SvfdiError)
    assert "no display" in str(info.value) and "\n" not in str(info.value)


def _listening_addresses(port: int) -> set[str]:
    """Local addresses with a listening TCP socket on ``port`` (from /proc/net/tcp{,6})."""
    found = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if int(p, 16) == port and state == "0A":
                found.add(addr)
    return found


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs /proc/net/tcp to see bound addresses")
def test_serve_binds_loopback_only_and_stops_at_close(monkeypatch, rerun_cli_env, capsys):
    for key in ("XDG_CONFIG_HOME", "XDG_DATA_HOME"):
        monkeypatch.setenv(key, rerun_cli_env[key])
    batches, events, samples = make_run()
    sink = RerunSink(mode="serve", channels=CHANNELS, rank=RANK, parameters=PARAMETERS, grpc_port=0, web_port=0)
    try:
        feed(sink, batches[:1], [], samples)
        grpc_port = int(sink.url.rsplit(":", 1)[1].split("/")[0])
        web_port = int(sink.web_url.split(":")[2].split("/")[0])
        assert _listening_addresses(grpc_port) == {"0100007F"}
        assert _listening_addresses(web_port) == {"0100007F"}
        html = urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10).read().decode()
        assert "<html" in html.lower()
        assert sink.web_url in capsys.readouterr().err
    finally:
        proc = sink._web_process
        sink.close()
    assert proc.poll() is not None
    assert not _listening_addresses(web_port)


def test_command_line_options():
    parser = argparse.ArgumentParser(exit_on_error=False)
    add_rerun_arguments(parser)
    assert sink_from_args(parser.parse_args([]), channels=CHANNELS, rank=RANK) is None
    assert parser.parse_args(["--rerun-connect"]).rerun_connect == "rerun+http://127.0.0.1:9876/proxy"
    assert parser.parse_args(["--rerun-serve"]).rerun_serve is True
    assert parser.parse_args([]).rerun_raw_hz == DEFAULT_RAW_RATE_HZ
    with pytest.raises((argparse.ArgumentError, SystemExit)):
        parser.parse_args(["--rerun-serve", "--rerun-save", "x.rrd"])


def test_sink_from_args_save(tmp_path):
    parser = argparse.ArgumentParser()
    add_rerun_arguments(parser)
    out = tmp_path / "cli.rrd"
    sink = sink_from_args(parser.parse_args(["--rerun-save", str(out)]), channels=CHANNELS, rank=RANK,
                          parameters=PARAMETERS, live=False)
    assert isinstance(sink, RerunSink) and sink.mode == "save" and not sink.live
    sink.close()
    no_raw = sink_from_args(parser.parse_args(["--rerun-save", str(tmp_path / "no-raw.rrd"), "--rerun-raw-hz", "0"]),
                            channels=CHANNELS, rank=RANK)
    no_raw.on_samples(np.arange(10, dtype=np.int64), np.zeros((10, 3)))
    no_raw.close()
    assert f"/{ENTITY_RAW} " not in summary(tmp_path / "no-raw.rrd")
    assert rc.RrdReader(out).recordings()


# ---------------------------------------------------------------------- a real replay, read back

ROOT = Path(__file__).resolve().parents[1]
K2_DROP = ROOT / "recordings" / "chain4-k2-drop.mcap"
CHAIN4_SIG = ROOT / "recordings" / "chain4.signature.json"


def _rows(path: Path, entity: str, column: str, index: str = "window") -> list[tuple]:
    """(index value, cell) for the rows of ``entity`` that hold ``column``."""
    rows = read_entity(path, entity, index=index)
    return [(i, v) for i, v in zip(rows[index], rows[f"/{entity}:{column}"], strict=True) if v is not None]


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    """``svfdi replay --json -o OUT.mcap --rerun-save OUT.rrd`` on the bundled k2-drop recording."""
    if not (K2_DROP.is_file() and CHAIN4_SIG.is_file()):
        pytest.skip("the bundled chain4 recording and signature are missing")
    import contextlib
    import io
    import json

    from svfdi_stream.cli import main
    from svfdi_stream.io.output import read_output

    out = tmp_path_factory.mktemp("replay")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["replay", str(K2_DROP), "--signature", str(CHAIN4_SIG), "--json",
                     "-o", str(out / "out.mcap"), "--rerun-save", str(out / "out.rrd")])
    assert code == 0
    return out / "out.rrd", json.loads(stdout.getvalue()), read_output(out / "out.mcap")


def test_replay_rrd_has_one_row_per_window_equal_to_the_mcap_output(replayed):
    rrd, summary, output = replayed
    assert summary["windows"] > 10 and len(output.windows) == summary["windows"]
    sigma = _rows(rrd, ENTITY_SIGMA, "Scalars:scalars")
    assert [w for w, _ in sigma] == list(range(summary["windows"])) == output.windows.index.tolist()
    np.testing.assert_array_equal(np.array([v for _, v in sigma]), output.windows.sigma)
    assert np.array([v for _, v in sigma]).shape[1] == summary["config"]["rank"]
    for entity, field in ((ENTITY_STATISTIC, "statistic"), (ENTITY_THRESHOLD, "threshold"), (ENTITY_ALARM, "alarm")):
        values = [v[0] for _, v in _rows(rrd, entity, "Scalars:scalars")]
        np.testing.assert_array_equal(values, getattr(output.windows, field).astype(float), err_msg=entity)
    stamps = [t for t, _ in _rows(rrd, ENTITY_SIGMA, "Scalars:scalars", index="time")]
    ns = np.array([np.datetime64(t, "ns").astype(np.int64) for t in stamps])
    np.testing.assert_array_equal(ns, output.windows.t_ns)


def test_replay_alarms_are_warn_text_logs_at_the_json_times(replayed):
    rrd, summary, output = replayed
    assert summary["alarms"], "the k2 drop should raise an alarm"
    logs = _rows(rrd, ENTITY_ALARM_LOG, "TextLog:text", index="time")
    levels = [lv[0] for _, lv in _rows(rrd, ENTITY_ALARM_LOG, "TextLog:level", index="time")]
    raised = [(t, tx[0]) for (t, tx), lv in zip(logs, levels, strict=True) if lv == "WARN"]
    cleared = [(t, tx[0]) for (t, tx), lv in zip(logs, levels, strict=True) if lv == "INFO"]
    assert len(raised) == len(summary["alarms"])
    assert len(cleared) == sum(a["cleared_s"] is not None for a in summary["alarms"])
    t0_ns = int(output.windows.t_ns[0]) - int(round(summary["config"]["window_s"] * 1e9))  # about the first sample
    for (t, text), alarm in zip(raised, summary["alarms"], strict=True):
        at_s = (np.datetime64(t, "ns").astype(np.int64) - t0_ns) / 1e9
        assert abs(at_s - alarm["raised_s"]) < 1.0
        assert text.startswith(f"ALARM raised at {alarm['raised_s']:.1f} s")
        best = alarm["isolation_at_raise"][0]
        assert f"isolation at raise: {best['parameter']} {best['drift']:+.1%}" in text
    assert [a.t_ns for a in output.alarms if a.kind == "raised"] == [
        int(np.datetime64(t, "ns").astype(np.int64)) for t, _ in raised]


def test_replay_rrd_raw_channels_and_isolation(replayed):
    rrd, summary, output = replayed
    raw = _rows(rrd, ENTITY_RAW, "Scalars:scalars", index="time")
    span_s = summary["samples"] / summary["config"]["rate_hz"]
    assert 0.9 * DEFAULT_RAW_RATE_HZ * span_s <= len(raw) <= DEFAULT_RAW_RATE_HZ * span_s + 2
    assert len(raw[0][1]) == 4  # chain4's four channels
    bars = dict(_rows(rrd, ENTITY_ISOLATION, "BarChart:values"))
    scores = output.windows.scores
    expected = {int(w): s for w, s in zip(output.windows.index, scores, strict=True) if np.isfinite(s).any()}
    assert sorted(bars) == sorted(expected)
    for w, s in expected.items():
        np.testing.assert_array_equal(np.asarray(bars[w][0]["buffer"]), s)
    assert np.all(scores[~output.windows.alarm] == 0) and scores[output.windows.alarm].any()


def test_realtime_replay_logs_live_the_same_values(replayed, tmp_path):
    rrd, summary, _ = replayed
    from svfdi_stream.cli import main

    live = tmp_path / "live.rrd"
    code = main(["replay", str(K2_DROP), "--signature", str(CHAIN4_SIG), "--json", "--realtime", "--speed", "2000",
                 "--rerun-save", str(live)])
    assert code == 0
    for entity in (ENTITY_SIGMA, ENTITY_STATISTIC, ENTITY_ALARM):
        a, b = _rows(live, entity, "Scalars:scalars"), _rows(rrd, entity, "Scalars:scalars")
        assert [w for w, _ in a] == [w for w, _ in b], entity
        # 0.1 s pieces instead of whole blocks: the same windows up to rounding
        np.testing.assert_allclose([v for _, v in a], [v for _, v in b], rtol=1e-9, atol=1e-12, err_msg=entity)


def test_live_example_streams_the_simulator_into_rerun(tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("live_rerun", ROOT / "examples" / "live_rerun.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    out = tmp_path / "live.rrd"
    assert example.main(["--rerun-save", str(out), "--speed", "0", "--duration", "400",
                         "--signature", str(CHAIN4_SIG)]) == 0
    sigma = _rows(out, ENTITY_SIGMA, "Scalars:scalars")
    assert len(sigma) > 20 and [w for w, _ in sigma] == list(range(len(sigma)))
    assert "alarm raised" in capsys.readouterr().err
    assert _rows(out, ENTITY_ALARM_LOG, "TextLog:level", index="time")[0][1] == ["WARN"]


def test_bar_chart_column_matches_the_sdk_layout():
    from svfdi_stream.sinks.rerun import _bar_chart_column

    scores = np.random.default_rng(3).random((5, 4))
    column = _bar_chart_column(rr, scores)  # raises if the SDK's layout moved (the sink then logs row by row)
    one = rr.BarChart(scores[2]).values.as_arrow_array()
    assert column.as_arrow_array()[2].values == one


def test_cost_benchmark_smoke(capsys):
    """benchmarks/rerun_cost.py --quick runs (no timing asserted; the results are committed separately)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("rerun_cost", ROOT / "benchmarks" / "rerun_cost.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--quick"]) == 0
    assert "MB" in capsys.readouterr().out


def test_connect_streams_to_a_running_rerun_server(tmp_path, rerun_cli_env):
    """``--rerun-connect URL``: a ``rerun --save`` server on 127.0.0.1 receives the whole run."""
    import signal
    import socket
    import time
    import warnings

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    got = tmp_path / "received.rrd"
    server = subprocess.Popen([rerun_executable(), "--save", str(got), "--bind", "127.0.0.1", "--port", str(port)],
                              env=rerun_cli_env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while True:
            with socket.socket() as probe:
                if probe.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert server.poll() is None and time.monotonic() < deadline, "rerun --save did not start"
            time.sleep(0.1)
        batches, events, samples = make_run()
        with RerunSink(mode="connect", target=f"rerun+http://127.0.0.1:{port}/proxy", channels=CHANNELS,
                       rank=RANK, parameters=PARAMETERS) as sink:
            feed(sink, batches, events, samples)
        n = sum(len(b) for b in batches)
        with warnings.catch_warnings():  # the file has no footer until the server stops: "legacy format"
            warnings.simplefilter("ignore")
            while time.monotonic() < deadline:  # the server writes as it receives
                try:
                    if len(_rows(got, ENTITY_SIGMA, "Scalars:scalars")) == n:
                        break
                except Exception:  # noqa: BLE001 - the file is still being written
                    pass
                time.sleep(0.2)
            assert [w for w, _ in _rows(got, ENTITY_SIGMA, "Scalars:scalars")] == cat(batches, "index").tolist()
    finally:
        for sig in (signal.SIGINT, signal.SIGKILL):
            try:
                os.killpg(server.pid, sig)
                server.wait(timeout=5)
                break
            except ProcessLookupError:
                break
            except subprocess.TimeoutExpired:
                continue


def test_replay_rrd_has_the_hankel_singular_values_panel(replayed):
    """Every run carries the data Hankel's σ (whatever the feature): its entity holds the output MCAP's
    hankel_sigma row for row, and the default blueprint shows it in a "Hankel singular values" panel."""
    rrd, summary, output = replayed
    from svfdi_stream.sinks.rerun import ENTITY_HANKEL_SIGMA

    hs = output.windows.hankel_sigma
    assert hs is not None and hs.shape == (summary["windows"], summary["config"]["rank"])
    assert np.all(np.diff(hs, axis=1) <= 0) and np.all((hs > 0) & (hs < 1))  # σ_i / ‖H‖_F, largest first
    rows = _rows(rrd, ENTITY_HANKEL_SIGMA, "Scalars:scalars")
    assert [w for w, _ in rows] == output.windows.index.tolist()
    np.testing.assert_array_equal(np.array([v for _, v in rows]), hs)
    reader = rc.RrdReader(rrd)
    (blueprint,) = reader.blueprints()
    table = reader.stream(store=blueprint).collect().reader(index="blueprint").to_arrow_table().to_pydict()
    views = {v[0] for k, col in table.items() if k.endswith("ViewBlueprint:space_origin") for v in col if v}
    names = {v[0] for k, col in table.items() if k.endswith("ViewBlueprint:display_name") for v in col if v}
    assert f"/{ENTITY_HANKEL_SIGMA}" in views and "Hankel singular values" in names
