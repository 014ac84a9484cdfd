"""Look at the Rerun web viewer: serve a replay-like run, open it in headless Chromium, check it drew.

The run is served the way ``svfdi replay --rerun-serve`` serves it (:class:`RerunSink` in serve mode: gRPC
and the web viewer on 127.0.0.1). Chromium renders the viewer with WebGL on SwiftShader (software). The page
is driven through the DevTools protocol (a small client over ``websockets``): the test waits until the
viewer has drawn the plots (the statistic's and threshold's series colours appear on screen) and checks the
screenshot is not blank; a blank page is shown to fail the same check. Without Chromium the tests skip and
say why (the reason ``scripts/install-test-deps.sh`` recorded). ``SVFDI_UPDATE_SCREENSHOT=1`` waits for
the picture to settle and writes it to ``docs/rerun-viewer.png``.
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

from svfdi_stream.rerun_sink import RerunSink, rerun_executable  # noqa: E402
from svfdi_stream.results import AlarmEvent, Hypothesis, WindowBatch  # noqa: E402

pytestmark = pytest.mark.browser

DOCS_PNG = Path(__file__).resolve().parents[1] / "docs" / "rerun-viewer.png"
VIEWPORT = (1280, 800)
STATISTIC_RGB = (31, 119, 180)  # the sink's series colours
THRESHOLD_RGB = (214, 39, 40)

# ---------------------------------------------------------------------- a replay-like recording
#
# A lightly damped 4-mode structure struck by an impulse every PERIOD_S seconds (the paper's setting). Each
# period's free response is one window: its block Hankel (p = 4 channels, L = 10 block rows, 20 Hz) gives
# σ_1..σ_8. Spring k2 drops by 5 % over two minutes from ONSET_S; the statistic is the sum of squared
# z-scores of σ against the first NOMINAL windows; isolation compares Δσ with each spring's direction.

RATE_HZ = 100.0
PERIOD_S = 5.0
DURATION_S = 1200.0
ONSET_S, RAMP_S, DRIFT = 600.0, 120.0, -0.05
NOMINAL = 60
RANK = 8
CHANNELS = ("q1", "q2", "q3", "q4")
PARAMETERS = ("k1", "k2", "k3", "k4")
FREQ_HZ = np.array([0.31, 0.62, 0.93, 1.18])
ZETA = np.array([0.004, 0.005, 0.006, 0.007])
PHI = np.array([[0.23, 0.58, 0.66, 0.42], [0.45, 0.66, -0.23, -0.58],
                [0.62, -0.02, -0.51, 0.60], [0.60, -0.49, 0.51, -0.37]])
SENS = np.array([[0.45, 0.10, 0.05, 0.02], [0.20, 0.40, 0.15, 0.10],  # d ln f_mode / d ln k_param
                 [0.10, 0.15, 0.45, 0.25], [0.05, 0.20, 0.15, 0.50]])


def _free_response(theta: np.ndarray, n: int, rng: np.random.Generator | None) -> np.ndarray:
    f = FREQ_HZ * (1 + SENS.T @ theta)
    w = 2 * np.pi * f
    t = np.arange(n) / RATE_HZ
    modal = np.exp(-ZETA[:, None] * w[:, None] * t) * np.sin(w[:, None] * np.sqrt(1 - ZETA[:, None] ** 2) * t)
    y = (PHI @ (modal / w[:, None])).T
    if rng is not None:  # 40 dB measurement noise
        y = y + rng.standard_normal(y.shape) * y.std(axis=0) * 10 ** (-40 / 20)
    return y


def _hankel_sigma(y: np.ndarray, rows: int = 10) -> np.ndarray:
    y = y[::5]
    cols = len(y) - rows + 1
    H = np.vstack([y[i:i + cols].T for i in range(rows)])
    return np.linalg.svd(H, compute_uv=False)[:RANK]


RECORDING_NAME = "chain4 k2 -5% (impulse, 40 dB)"


def replay_like_recording(path: Path, *, seed: int = 7) -> dict:
    """Write a 20-minute replay-like .rrd (σ trends, an alarm with isolation) and return what was fed."""
    with RerunSink(mode="save", target=path, channels=CHANNELS, rank=RANK, parameters=PARAMETERS,
                   recording_name=RECORDING_NAME) as sink:
        return feed_replay_like(sink, seed=seed)


def feed_replay_like(sink: RerunSink, *, seed: int = 7) -> dict:
    """Feed a 20-minute replay-like run (σ trends, an alarm with isolation) to ``sink``; return what was fed."""
    rng = np.random.default_rng(seed)
    t0_ns = 1_717_000_000_000_000_000
    n_per = int(PERIOD_S * RATE_HZ)
    n_win = int(DURATION_S / PERIOD_S)
    nominal_sigma = _hankel_sigma(_free_response(np.zeros(4), n_per, None))
    directions = np.array([_hankel_sigma(_free_response(0.01 * e, n_per, None)) - nominal_sigma
                           for e in np.eye(4)]) / 0.01  # ∂σ/∂θ_j, one row per spring
    sigmas, ys = [], []
    for w in range(n_win):
        start_s = w * PERIOD_S
        theta = np.zeros(4)
        theta[1] = DRIFT * np.clip((start_s - ONSET_S) / RAMP_S, 0.0, 1.0)
        y = _free_response(theta, n_per, rng)
        ys.append(y)
        sigmas.append(_hankel_sigma(y))
    sigma = np.array(sigmas)
    y_all = np.concatenate(ys)
    mu, sd = sigma[:NOMINAL].mean(axis=0), sigma[:NOMINAL].std(axis=0, ddof=1)
    statistic = (((sigma - mu) / sd) ** 2).sum(axis=1)
    threshold = np.full(n_win, 1.5 * statistic[:NOMINAL].max())
    alarm = np.zeros(n_win, bool)
    scores = np.full((n_win, 4), np.nan)
    events, raised, below = [], False, 0
    index = np.arange(n_win, dtype=np.int64)
    t_win_ns = t0_ns + ((index + 1) * PERIOD_S * 1e9).astype(np.int64)  # a window ends with its period
    for w in range(n_win):
        delta = sigma[w] - mu
        cos = np.abs(directions @ delta) / (np.linalg.norm(directions, axis=1) * np.linalg.norm(delta))
        drift = directions @ delta / (directions ** 2).sum(axis=1)
        hyps = tuple(sorted((Hypothesis(p, float(s / cos.sum()), float(d))
                             for p, s, d in zip(PARAMETERS, cos, drift, strict=True)), key=lambda h: -h.score))
        if not raised and statistic[w] > threshold[w]:
            raised, below = True, 0
            events.append(AlarmEvent("raised", int(t_win_ns[w]), w, float(statistic[w]), float(threshold[w]),
                                     onset_ns=int(t0_ns + ONSET_S * 1e9), isolation=hyps))
        elif raised:
            below = below + 1 if statistic[w] <= threshold[w] else 0
            if below >= 5:
                raised = False
                events.append(AlarmEvent("cleared", int(t_win_ns[w]), w, float(statistic[w]),
                                         float(threshold[w]), isolation=hyps))
        alarm[w] = raised
        if raised:
            scores[w] = [next(h.score for h in hyps if h.parameter == p) for p in PARAMETERS]
    t_samples = t0_ns + (np.arange(len(y_all)) * 1e9 / RATE_HZ).astype(np.int64)
    for w in range(0, n_win, 12):  # a replay hands over a minute at a time
        sl = slice(w, w + 12)
        s = slice(w * n_per, min(w + 12, n_win) * n_per)
        sink.on_samples(t_samples[s], y_all[s])
        sink.on_windows(WindowBatch(t_ns=t_win_ns[sl], index=index[sl], sigma=sigma[sl],
                                    statistic=statistic[sl], threshold=threshold[sl], alarm=alarm[sl],
                                    scores=scores[sl], parameters=PARAMETERS))
        for e in events:
            if t_win_ns[sl][0] <= e.t_ns <= t_win_ns[sl][-1]:
                sink.on_event(e)
    sink.flush()
    return {"events": events, "statistic": statistic, "threshold": threshold}


def test_replay_like_recording_has_an_isolated_alarm(tmp_path):
    fed = replay_like_recording(tmp_path / "run.rrd")
    raised = [e for e in fed["events"] if e.kind == "raised"]
    assert raised, "the synthetic fault should raise an alarm"
    assert raised[0].t_ns > 1_717_000_000_000_000_000 + ONSET_S * 1e9
    assert raised[0].isolation[0].parameter == "k2"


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


@pytest.fixture(scope="module")
def chromium() -> str:
    path = find_chromium()
    if path is None:
        why = (STATUS_FILE.read_text().strip() if STATUS_FILE.is_file()
               else "run scripts/install-test-deps.sh to install it")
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
    """What ``--rerun-serve`` runs (gRPC and web viewer on 127.0.0.1) holding a replay-like run; yields the URL."""
    sink = RerunSink(mode="serve", channels=CHANNELS, rank=RANK, parameters=PARAMETERS,
                     recording_name=RECORDING_NAME, grpc_port=0, web_port=0)
    try:
        feed_replay_like(sink)
        yield sink.web_url
    finally:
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
