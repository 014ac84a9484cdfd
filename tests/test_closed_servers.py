"""Local servers stay closed and do not outlive the run: the native Rerun viewer binds 127.0.0.1, a
server child dies with its parent on every exit path (SIGTERM, SIGKILL), and a Foxglove ``--host`` that
is not loopback gets a warning."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from svfdi_stream.sinks import foxglove
from svfdi_stream.sinks.rerun_viewer import free_port, port_in_use, wait_for_port

ROOT = Path(__file__).resolve().parents[1]


def test_the_native_viewer_is_started_on_loopback(monkeypatch):
    """--rerun-spawn runs the viewer with --bind 127.0.0.1 (rr.spawn had no bind address: every interface)."""
    import rerun as rr

    from svfdi_stream.sinks import rerun as rerun_sink

    started = []
    port = free_port()
    monkeypatch.setattr(rerun_sink, "has_display", lambda: True)
    monkeypatch.setattr(rerun_sink, "rerun_executable", lambda: "/opt/rerun")
    monkeypatch.setattr(rerun_sink, "wait_for_port", lambda p, t: True)
    monkeypatch.setattr(rerun_sink, "start_child", lambda argv, **kw: started.append((argv, kw)) or None)
    monkeypatch.setattr(rr.RecordingStream, "connect_grpc", lambda self, url, **kw: started.append(url))
    with rerun_sink.RerunSink(mode="spawn", channels=["a"], rank=1, grpc_port=port):
        pass
    (argv, kw), url = started
    assert argv[0] == "/opt/rerun" and argv[argv.index("--bind") + 1] == "127.0.0.1"
    assert argv[argv.index("--port") + 1] == str(port) and url == f"rerun+http://127.0.0.1:{port}/proxy"
    assert kw == {"die_with_parent": False}  # the viewer window stays after the run, as rr.spawn leaves it


PARENT = textwrap.dedent("""
    import sys, time
    from svfdi_stream.sinks.rerun_viewer import start_child
    port = sys.argv[1]
    serve = "import socket, time; s = socket.socket(); s.bind(('127.0.0.1', %s)); s.listen(); time.sleep(600)"
    child = start_child([sys.executable, "-c", serve % port])
    print(child.pid, flush=True)
    time.sleep(600)
""")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_server_child_dies_with_its_parent(sig):
    """A child server of ours (the web viewer is one) does not keep its port when the process is killed."""
    port = free_port()
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(port)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})
    child_pid = int(parent.stdout.readline())
    try:
        assert wait_for_port(port, 60)
        parent.send_signal(sig)
        parent.wait(timeout=60)
        deadline = time.monotonic() + 30
        while port_in_use(port) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not port_in_use(port)
    finally:
        parent.kill()
        parent.wait()
        try:
            os.killpg(child_pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.parametrize(("host", "warned"), [("127.0.0.1", False), ("localhost", False), ("::1", False),
                                               ("0.0.0.0", True), ("192.168.1.5", True)])
def test_a_foxglove_host_beyond_loopback_is_warned_about(host, warned, capsys, monkeypatch):
    made = []
    monkeypatch.setattr(foxglove, "FoxgloveSink", lambda **kw: made.append(kw) or "sink")
    args = argparse.Namespace(foxglove_server=True, host=host, port=8765)
    assert foxglove.sink_from_args(args, channels=["a"], rank=1) == "sink"
    err = capsys.readouterr().err
    assert (("warning" in err and "readable by anyone" in err and len(err.strip().splitlines()) == 1) if warned
            else err == "")


def _handshake(url: str, origin: str | None):
    """Open a Foxglove WebSocket with ``origin`` (None: none sent); the server's first message or the error."""
    websockets_sync = pytest.importorskip("websockets.sync.client")
    try:
        with websockets_sync.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10,
                                     proxy=None, origin=origin) as ws:
            return ws.recv(timeout=10)
    except Exception as exc:  # noqa: BLE001 - the refusal is the result
        return exc


def test_foxglove_refuses_web_origins_unless_allowed():
    from svfdi_stream.sinks.foxglove import FoxgloveSink

    with FoxgloveSink(channels=["a"], rank=1, port=0, allow_origins=["https://app.foxglove.dev"]) as sink:
        assert "serverInfo" in str(_handshake(sink.url, None))  # a native client (no Origin) connects
        assert "serverInfo" in str(_handshake(sink.url, "https://app.foxglove.dev"))  # an allowed page too
        refused = _handshake(sink.url, "https://evil.example")
        assert isinstance(refused, Exception) and "403" in str(refused)
        assert sink._gate.refused == ["https://evil.example"]
        # round the gate: the SDK server itself speaks only TLS with this run's certificate
        inner = f"ws://127.0.0.1:{sink._server.port}"
        assert isinstance(_handshake(inner, "https://evil.example"), Exception)
    with FoxgloveSink(channels=["a"], rank=1, port=0) as sink:  # default: no web origin at all
        assert isinstance(_handshake(sink.url, "https://app.foxglove.dev"), Exception)
        assert "serverInfo" in str(_handshake(sink.url, None))
