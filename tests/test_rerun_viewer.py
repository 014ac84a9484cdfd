"""Look at the Rerun web viewer: serve a replay, open it in headless Chromium, check it drew.

The bundled chain4 k2-drop recording is replayed the way ``svfdi replay --rerun-serve`` does it
(:class:`RerunSink` in serve mode: gRPC and the web viewer on 127.0.0.1). Chromium renders the viewer with
WebGL on SwiftShader (software). The page is driven through the DevTools protocol (a small client over
``websockets``): the test waits until the viewer has drawn the plots (the statistic's and threshold's series
colours appear on screen) and checks the screenshot is not blank; a blank page is shown to fail the same
check. Without Chromium the tests skip and say why (the reason ``scripts/install-test-deps.sh`` recorded).
``SVFDI_UPDATE_SCREENSHOT=1`` waits for the picture to settle and writes it to ``docs/rerun-viewer.png``.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from svfdi_stream.sinks.rerun import RerunSink, feature_label, rerun_executable  # noqa: E402

pytestmark = pytest.mark.browser

DOCS_PNG = Path(__file__).resolve().parents[1] / "docs" / "rerun-viewer.png"
VIEWPORT = (1280, 800)
STATISTIC_RGB = (31, 119, 180)  # the sink's series colours
THRESHOLD_RGB = (214, 39, 40)

# ---------------------------------------------------------------------- a real replay

ROOT = Path(__file__).resolve().parents[1]
K2_DROP = ROOT / "recordings" / "chain4-k2-drop.mcap"  # chain4, ambient, k2 -5 % at 300 s
CHAIN4_SIG = ROOT / "recordings" / "chain4.signature.json"


class _Held:
    """Passes a replay's outputs on to ``sink`` but only flushes at the end, so the viewer keeps serving."""

    def __init__(self, sink: RerunSink) -> None:
        self.sink = sink

    def on_samples(self, t_ns, y) -> None:
        self.sink.on_samples(t_ns, y)

    def on_windows(self, batch) -> None:
        self.sink.on_windows(batch)

    def on_event(self, event) -> None:
        self.sink.on_event(event)

    def close(self) -> None:
        self.sink.flush()


# ---------------------------------------------------------------------- processes

# Where scripts/install-test-deps.sh writes why it could not provide a browser (the skip says it).
STATUS_FILE = (Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "svfdi-stream"
               / "browser-unavailable.txt")


def _stop(proc: subprocess.Popen) -> None:
    """Stop a process started in its own session and everything it started (shims leave children)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=5)
            break
        except subprocess.TimeoutExpired:
            continue


def find_chromium() -> str | None:
    """``$SVFDI_CHROMIUM``, else the first of chromium, chromium-browser, google-chrome on PATH (not a snap)."""
    names = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
    for path in (os.environ.get("SVFDI_CHROMIUM"), *(shutil.which(n) for n in names)):
        if path and os.access(path, os.X_OK) and not os.path.realpath(path).startswith("/snap/"):
            return path
    return None


def browser_missing(require: bool, status: str | None) -> str | None:
    """What to do without a browser: None to skip, else the failure message.

    ``status`` is what scripts/install-test-deps.sh recorded (None: it did not run or found a browser).
    With ``require`` (``SVFDI_REQUIRE_BROWSER=1``, set by .ci/run) the skip is a failure unless the
    script found that this machine cannot have one (status "unavailable: ...").
    """
    if not require or (status is not None and status.startswith("unavailable:")):
        return None
    return ("SVFDI_REQUIRE_BROWSER=1 but no headless Chromium although this machine could have one: "
            + (status or "scripts/install-test-deps.sh did not run or did not record why"))


@pytest.fixture(scope="module")
def chromium() -> str:
    path = find_chromium()
    if path is None:
        status = STATUS_FILE.read_text().strip() if STATUS_FILE.is_file() else None
        failure = browser_missing(os.environ.get("SVFDI_REQUIRE_BROWSER") == "1", status)
        if failure:
            pytest.fail(failure)
        why = status or "run scripts/install-test-deps.sh to install it"
        pytest.skip(f"no headless Chromium (chromium, chromium-browser, google-chrome or $SVFDI_CHROMIUM): {why}")
    return path


@pytest.fixture(scope="module")
def rerun_config(tmp_path_factory):
    """A private Rerun config with analytics off, in the environment the sink's viewer process inherits."""
    exe = rerun_executable()
    if exe is None:
        pytest.skip("the rerun executable of rerun-sdk is not installed")
    home = tmp_path_factory.mktemp("rerun-home")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CONFIG_HOME", str(home / "config"))
        mp.setenv("XDG_DATA_HOME", str(home / "data"))
        subprocess.run([exe, "analytics", "disable"], check=True, capture_output=True, timeout=60)
        yield


@pytest.fixture(scope="module")
def served_viewer(rerun_config, chromium):
    """``svfdi replay --rerun-serve`` on the bundled k2-drop recording (gRPC and web viewer on 127.0.0.1)."""
    if not (K2_DROP.is_file() and CHAIN4_SIG.is_file()):
        pytest.skip("the bundled chain4 recording and signature are missing")
    from svfdi_stream.replay import replay_file

    served: list[RerunSink] = []

    def serve(monitor, recording):
        served.append(RerunSink(mode="serve", channels=recording.channels, rank=monitor.rank,
                                hankel_rank=monitor.hankel_rank, parameters=monitor.parameters,
                                feature_label=feature_label(monitor.config),
                                recording_name=K2_DROP.stem, grpc_port=0, web_port=0))
        return _Held(served[0])

    try:
        result = replay_file(K2_DROP, CHAIN4_SIG, extra_sinks=[serve])
        assert result.summary["alarms"], "the k2 drop should raise an alarm"
        yield served[0].web_url
    finally:
        for sink in served:
            sink.close()


# ---------------------------------------------------------------------- a small DevTools client


class DevToolsError(RuntimeError):
    """The browser answered a command with an error."""


class DevTools:
    """Just enough of the Chrome DevTools protocol: send a command, wait for its answer."""

    def __init__(self, ws_url: str) -> None:
        from websockets.sync.client import connect

        self._stack = contextlib.ExitStack()
        self._ws = self._stack.enter_context(connect(ws_url, max_size=None, open_timeout=30))
        self._id = 0

    def call(self, method: str, timeout_s: float = 90.0, **params) -> dict:
        self._id += 1
        self._ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout_s
        while True:
            msg = json.loads(self._ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise DevToolsError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")

    def screenshot(self) -> bytes:
        """A PNG of the page; waits for the page's next frame (slow while the viewer's wasm compiles)."""
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        self._stack.close()


@pytest.fixture(scope="module")
def browser(chromium, tmp_path_factory):
    """Headless Chromium with software WebGL (SwiftShader); yields a DevTools client attached to its page."""
    profile = tmp_path_factory.mktemp("chromium") / "profile"
    proc = subprocess.Popen(
        [chromium, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
         "--disable-gpu-sandbox", "--hide-scrollbars", f"--window-size={VIEWPORT[0]},{VIEWPORT[1]}",
         f"--user-data-dir={profile}", "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
         "about:blank"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    client = None
    try:
        active = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (active.exists() and len(active.read_text().split()) >= 2):
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"Chromium did not open its DevTools port (exit code {proc.poll()})")
            time.sleep(0.1)
        port = int(active.read_text().split()[0])
        targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10).read())
        page = next(t for t in targets if t.get("type") == "page")
        client = DevTools(page["webSocketDebuggerUrl"])
        client.call("Page.enable")
        client.call("Emulation.setDeviceMetricsOverride", width=VIEWPORT[0], height=VIEWPORT[1],
                    deviceScaleFactor=1, mobile=False)
        yield client
    finally:
        if client is not None:
            client.close()
        _stop(proc)


# ---------------------------------------------------------------------- looking at pixels


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _colour_share(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> float:
    return float((np.abs(img.astype(int) - rgb).max(axis=2) <= tol).mean())


def picture_stats(img: np.ndarray) -> dict[str, float]:
    flat = img.reshape(-1, 3)
    quantised = np.unique(flat // 8, axis=0)
    return {
        "std": float(flat.std()),
        "colours": float(len(quantised)),
        "statistic": _colour_share(img, STATISTIC_RGB),
        "threshold": _colour_share(img, THRESHOLD_RGB),
    }


def _drew_plots(stats: dict[str, float]) -> bool:
    return stats["statistic"] > 2e-4 and stats["threshold"] > 2e-4 and stats["colours"] > 64


def _navigate(browser: DevTools, url: str) -> None:
    browser.call("Page.navigate", url=url)
    for _ in range(100):  # until the new document is attached (a screenshot before fails)
        try:
            browser.evaluate("document.readyState")
            return
        except DevToolsError:
            time.sleep(0.1)


def test_blank_page_fails_the_check(browser):
    """The check above can fail: a page without the viewer does not pass it."""
    _navigate(browser, "data:text/html,<body style='background:%23101010'>nothing here</body>")
    time.sleep(0.5)
    assert not _drew_plots(picture_stats(_pixels(browser.screenshot())))


def test_web_viewer_draws_the_recording(served_viewer, browser):
    _navigate(browser, served_viewer)
    update_docs = os.environ.get("SVFDI_UPDATE_SCREENSHOT") == "1"
    deadline = time.monotonic() + 150
    previous, png, stats = None, b"", {}
    while time.monotonic() < deadline:
        time.sleep(1.0)
        try:
            png = browser.screenshot()
        except DevToolsError:
            continue
        img = _pixels(png)
        stats = picture_stats(img)
        if _drew_plots(stats):
            # the docs picture waits until the viewer has settled (two equal frames); the check does not need to
            if not update_docs or (previous is not None and np.abs(img.astype(int) - previous).mean() < 0.5):
                break
            previous = img
    canvas = browser.evaluate("(() => { const c = document.querySelector('canvas');"
                              " return c ? [c.width, c.height] : null; })()")
    if update_docs and _drew_plots(stats):
        DOCS_PNG.parent.mkdir(parents=True, exist_ok=True)
        DOCS_PNG.write_bytes(png)
    assert canvas is not None and canvas[0] >= VIEWPORT[0] // 2 and canvas[1] >= VIEWPORT[1] // 2, canvas
    assert stats["std"] > 10, f"the page looks blank: {stats}"
    assert _drew_plots(stats), f"the viewer did not draw the statistic and threshold series: {stats}"


@pytest.mark.parametrize(("require", "status", "fails"), [
    (False, None, False),
    (False, "failed: apt-get install chromium failed", False),
    (True, "unavailable: no apt-get on this machine", False),
    (True, "failed: Chromium was installed but does not start headless", True),
    (True, None, True),  # the script did not run, or a browser it found is gone
])
def test_required_browser_turns_the_skip_into_a_failure(require, status, fails):
    """.ci/run sets SVFDI_REQUIRE_BROWSER=1: a machine that could have had a browser must not skip."""
    assert (browser_missing(require, status) is not None) == fails
