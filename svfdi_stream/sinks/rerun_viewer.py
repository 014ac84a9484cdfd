"""Starting and reaching Rerun viewers: the ``rerun`` binary, loopback ports, the web viewer process.

Everything listens on 127.0.0.1 only. The SDK's own web-viewer server binds every interface, so
:func:`start_web_viewer` runs the ``rerun`` CLI (which binds where it is told) to serve the viewer's files,
pointed at a gRPC endpoint this process hosts. Processes are started in their own session and stopped as a
group: the ``rerun`` in a venv is a Python shim whose real binary would outlive it.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

from svfdi_stream.errors import SvfdiError

__all__ = ["ViewerError", "rerun_executable", "web_viewer_url", "start_web_viewer", "start_child", "stop_process",
           "viewer_command", "free_port", "port_in_use", "wait_for_port", "has_display"]


class ViewerError(SvfdiError, RuntimeError):
    """A Rerun viewer or server that cannot be started or reached (no display, port in use, no binary)."""


def rerun_executable() -> str | None:
    """Path of the real ``rerun`` binary shipped with rerun-sdk (not the venv's Python shim), or None."""
    try:
        import rerun_cli
    except ImportError:  # pragma: no cover - rerun-sdk always ships it
        return shutil.which("rerun")
    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    return str(exe) if exe.is_file() else shutil.which("rerun")


def web_viewer_url(web_port: int, grpc_url: str) -> str:
    """The address that opens the web viewer on ``grpc_url``."""
    return f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(grpc_url, safe='')}"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (now)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_in_use(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_for_port(port: int, timeout_s: float) -> bool:
    """True once something listens on 127.0.0.1:``port``, False after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if port_in_use(port):
            return True
        time.sleep(0.05)
    return False


def has_display() -> bool:
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def start_web_viewer(grpc_url: str, web_port: int, *, field: str = "--rerun-serve") -> subprocess.Popen:
    """``rerun --serve-web`` on 127.0.0.1:``web_port`` for the data at ``grpc_url``; waits until it listens."""
    exe = rerun_executable()
    if exe is None:
        raise ViewerError("cannot serve the Rerun web viewer: no rerun executable found", field=field)
    proc = start_child([exe, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web_port), grpc_url])
    if not wait_for_port(web_port, 15.0):
        stop_process(proc)
        raise ViewerError(f"the Rerun web viewer did not start on 127.0.0.1:{web_port}", field=field)
    return proc


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM when this process ends, however it ends (SIGTERM, SIGKILL, a crash)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start_child(argv: list[str], *, die_with_parent: bool = True) -> subprocess.Popen:
    """A viewer or server process of ours, in its own session (stopped as a group by :func:`stop_process`).

    ``die_with_parent`` (Linux): the kernel stops it when this process dies without stopping it (SIGTERM's
    default action, SIGKILL), so no server of ours keeps its port after we are gone. Off for the native
    viewer, a window the user keeps after the run (as ``rr.spawn`` detaches it).
    """
    env = dict(os.environ, RERUN_APP_ONLY="true")
    linux = sys.platform.startswith("linux")
    return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=env, start_new_session=True,
                            preexec_fn=_die_with_parent if die_with_parent and linux else None)


def viewer_command(exe: str, port: int) -> list[str]:
    """The native viewer on 127.0.0.1:``port`` (Rerun's own default would bind every interface)."""
    return [exe, "--port", str(port), "--bind", "127.0.0.1", "--memory-limit", "75%"]


def stop_process(proc: subprocess.Popen) -> None:
    """Stop a process started in its own session, and everything it started (SIGTERM, then SIGKILL)."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=5)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
