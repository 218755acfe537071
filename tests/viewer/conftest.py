"""Fixtures of the viewer tests: the real API (``swabsim serve --workers 1 --no-viewer`` on a free
port, a fresh data folder, the machine's cache so the phantom's fields are built once per machine),
the viewer app in this process (so a test can read a tab's server-side state), and Debian's
chromium driven headless by playwright with software WebGL.

Screenshots go to ``artifacts/viewer/``. The main states also refresh ``docs/screenshots/`` (the
README's and docs/viewer.md's pictures), but only when ``SWABSIM_UPDATE_SCREENSHOTS=1`` is set, so an
ordinary run leaves the repository unchanged."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "artifacts" / "viewer"
SCREENSHOTS = ROOT / "docs" / "screenshots"
#: refresh docs/screenshots/ only when asked (SWABSIM_UPDATE_SCREENSHOTS=1)
UPDATE_SCREENSHOTS = os.environ.get("SWABSIM_UPDATE_SCREENSHOTS", "").strip().lower() in (
    "1",
    "true",
    "yes",
    "on",
)
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-gl=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORT = {"width": 1400, "height": 900}
PANEL_WIDTH = 400  #: the GUI panel on the right; the rest of the page is the scene canvas


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def api_url(tmp_path_factory):
    """The swabsim API with one Dask worker; yields its base URL."""
    from swabsim.client import Client
    from swabsim.settings import get_settings

    port = _free_port()
    data = tmp_path_factory.mktemp("viewer-api-data")
    env = {
        **os.environ,
        "SWABSIM_DATA_DIR": str(data),
        "SWABSIM_CACHE_DIR": str(get_settings().resolved_cache_dir),
        "SWABSIM_LOG_JSON": "false",
        "SWABSIM_LOG_LEVEL": "WARNING",
    }
    env.pop("SWABSIM_API_TOKEN", None)
    env.pop("SWABSIM_DASK_SCHEDULER", None)
    log = open(data / "api.log", "wb")
    cmd = [sys.executable, "-c", "from swabsim.cli import main; raise SystemExit(main())"]
    proc = subprocess.Popen(
        cmd + ["serve", "--workers", "1", "--no-viewer", "--port", str(port)],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    with Client(url, timeout=5) as c:
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"swabsim serve exited ({proc.returncode}); see {data / 'api.log'}")
            try:
                c.ready()
                break
            except Exception:
                if time.monotonic() > deadline:
                    proc.terminate()
                    raise
                time.sleep(0.5)
    # warm the phantom's collision fields (built once per machine, then read from the cache)
    with Client(url, timeout=300) as c:
        c.clearance("phantom", (0.0, 0.0, 0.0), (0.09, 0.0, 0.0))
    yield url
    proc.terminate()
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
    log.close()


@pytest.fixture(scope="session")
def viewer(api_url):
    """The viewer app (in this process) on an ephemeral port."""
    from swabsim_viewer import ViewerApp

    app = ViewerApp(api_url, port=0)
    yield app
    app.stop()


@pytest.fixture(scope="session")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="session", autouse=True)
def _folders():
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    if UPDATE_SCREENSHOTS:
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)


class Tab:
    """One browser tab on the viewer and its server-side :class:`Session`."""

    def __init__(self, page, session):
        self.page, self.session = page, session

    def shot(self, name: str, docs: str | None = None) -> bytes:
        """Save a screenshot as artifacts/viewer/<name>.png; with SWABSIM_UPDATE_SCREENSHOTS=1 also
        as docs/screenshots/<docs>.png."""
        png = self.page.screenshot(path=str(ARTIFACTS / f"{name}.png"))
        if docs and UPDATE_SCREENSHOTS:
            (SCREENSHOTS / f"{docs}.png").write_bytes(png)
        return png

    def tab(self, label: str) -> None:
        self.page.get_by_role("tab", name=label).click()
        self.page.wait_for_timeout(300)

    def field(self, label: str, nth: int = 0):
        """The input of the GUI row labelled ``label`` (viser's text inputs are not tied to their
        label element, so this goes through the row)."""
        xpath = (
            f"//label[normalize-space()='{label}']"
            "/ancestor::div[contains(@class,'mantine-Flex-root')][1]//input"
        )
        return self.page.locator(f"xpath={xpath}").nth(nth)

    def handle(self, label: str, nth: int = 0):
        """The tab's server-side GUI input labelled ``label`` (the ``nth`` of that label, in GUI
        order, as :meth:`field` counts them)."""
        import viser

        def handles(panel):
            for v in vars(panel).values():
                yield from v.values() if isinstance(v, dict) else (v,)

        found = {
            id(h): h
            for panel in self.session.panels
            for h in handles(panel)
            if isinstance(h, viser.GuiInputHandle) and h.label == label
        }
        handles = sorted(found.values(), key=lambda h: h.order)
        assert len(handles) > nth, f"no input #{nth} labelled {label!r} in the session"
        return handles[nth]

    def enter(self, label: str, value: str, nth: int = 0, accepted: bool = True) -> None:
        """Type ``value`` into the input labelled ``label``, press Enter, and wait until the tab's
        session on the server has received it: for an ``accepted`` value, until the server-side
        input holds it; for one the viewer should refuse, until the server has seen an update.

        The wait is needed because viser's client sends the GUI updates of a tab through one 50 ms
        throttle shared by every input and button, which keeps only the latest message: when two
        inputs change within 50 ms (as playwright's ``fill`` does, not a hand on a keyboard), the
        deferred update of the first is replaced by the second's and never reaches the server,
        while the browser shows the typed value. Waiting for each value before the next action
        leaves at most one update in flight."""
        h = self.handle(label, nth)
        before = h.update_timestamp
        box = self.field(label, nth)
        box.fill(value)
        box.press("Enter")
        box.blur()
        if not accepted:
            wait_until(lambda: h.update_timestamp > before, 30, what=f"{label!r} = {value!r} sent")
            return
        if isinstance(h.value, str):

            def arrived() -> bool:
                return h.value == value
        else:
            want = float(value)

            def arrived() -> bool:
                return abs(float(h.value) - want) <= 1e-9 * max(1.0, abs(want))

        # on a loaded machine a server push (the inputs the last action changed) can still reach the
        # browser after the fill and put the old text back: type it again until it arrives
        for attempt in range(6):
            try:
                wait_until(arrived, 5, what=f"{label!r} = {value!r} on the server")
                return
            except AssertionError:
                if attempt == 5:
                    raise
                box.fill(value)
                box.press("Enter")
                box.blur()

    def button(self, label: str):
        return self.page.get_by_role("button", name=label, exact=True)


def wait_until(predicate, timeout: float = 60.0, interval: float = 0.1, what: str = "condition"):
    t0 = time.monotonic()
    deadline = t0 + timeout
    while True:
        value = predicate()
        if value:
            print(f"waited {time.monotonic() - t0:.1f} s for {what}")
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


@pytest.fixture
def open_tab(viewer, browser):
    """``open_tab()`` -> a new :class:`Tab` (its own browser context, so its own viser client)."""
    from playwright.sync_api import Error as PlaywrightError

    contexts = []

    def _open() -> Tab:
        ctx = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
        contexts.append(ctx)
        page = ctx.new_page()
        before = set(viewer.sessions)
        page.goto(viewer.url)
        page.wait_for_selector("canvas", timeout=60_000)
        new = wait_until(lambda: set(viewer.sessions) - before, 60, what="the tab's session")
        session = viewer.sessions[new.pop()]
        wait_until(lambda: any("loaded" in m for _, m in session.state.messages), 60, what="the anatomy")
        page.get_by_text("anatomy phantom loaded").wait_for(timeout=30_000)
        close = page.locator(".mantine-Notification-closeButton")
        for i in range(close.count()):  # viser's "software WebGL" notice
            with contextlib.suppress(PlaywrightError):  # already closed by itself
                close.nth(i).click(timeout=2_000)
        page.wait_for_timeout(1500)  # let swiftshader draw
        return Tab(page, session)

    yield _open
    for ctx in contexts:
        ctx.close()


def scene_stats(png: bytes, width: int = VIEWPORT["width"] - PANEL_WIDTH) -> dict:
    """Pixel statistics of the scene region (left of the GUI panel) of a screenshot: how many
    pixels differ from the white background, how many distinct colours, how many are tissue-pink."""
    import io

    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))[:, :width].astype(int)
    non_bg = np.any(np.abs(img - 255) > 12, axis=-1)
    colours = len(np.unique((img // 8).reshape(-1, 3), axis=0))
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    pink = (r > 180) & (r - b > 12) & (r - g > 8) & (g > 120)
    return {
        "non_background": int(non_bg.sum()),
        "colours": colours,
        "pink": int(pink.sum()),
        "fraction": float(non_bg.mean()),
    }


def assert_scene_drawn(png: bytes, min_fraction: float = 0.03, min_colours: int = 40) -> dict:
    stats = scene_stats(png)
    assert stats["fraction"] >= min_fraction, f"the scene looks blank: {stats}"
    assert stats["colours"] >= min_colours, f"the scene has too few colours: {stats}"
    return stats
