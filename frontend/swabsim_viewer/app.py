"""The viewer application: one viser server, one :class:`~swabsim_viewer._session.Session` per
browser tab, and the API client they share the anatomy cache through.

Run it with ``python -m swabsim_viewer --api URL --port P`` (what ``swabsim serve`` starts) or
``swabsim-viewer``. It talks to the service only over HTTP (:class:`swabsim.client.Client`).
"""

from __future__ import annotations

import argparse
import io
import logging
import signal
import threading

import numpy as np
import trimesh
import viser
from swabsim.client import Client
from swabsim.settings import get_settings

from ._geometry import decimate
from ._limits import Limits
from ._session import Session

__all__ = ["ViewerApp", "main"]

log = logging.getLogger(__name__)


class ViewerApp:
    """A viser server on ``host:port`` whose tabs drive the swabsim API at ``api_url``.

    ``sessions`` maps each connected viser client id to its :class:`Session`. Anatomy metadata and
    meshes are fetched once and shared between tabs (they are read-only); everything else is per
    tab. Meshes are drawn with at most ``max_display_faces`` triangles (vertex clustering), which
    keeps a transparent anatomy responsive in software-rendered browsers."""

    def __init__(
        self,
        api_url: str,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
        default_anatomy: str = "phantom",
        verbose: bool = False,
        max_display_faces: int = 30_000,
    ):
        self.api_url, self.token, self.default_anatomy = api_url, token, default_anatomy
        self.max_display_faces = max_display_faces
        self._cache: dict[tuple, object] = {}
        self._cache_lock = threading.Lock()
        self.sessions: dict[int, Session] = {}
        self.server = viser.ViserServer(host=host, port=port, label="swabsim", verbose=verbose)
        self.server.gui.set_panel_label("swabsim")
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.port}"

    def make_client(self, long: bool = False) -> Client:
        """An API client; ``long`` for job waits (the long poll holds a request up to 30 s)."""
        return Client(self.api_url, token=self.token, timeout=60.0 if long else 120.0)

    # --- shared, read-only anatomy data ---
    def _cached(self, key: tuple, fetch):
        with self._cache_lock:
            if key in self._cache:
                return self._cache[key]
        value = fetch()
        with self._cache_lock:
            self._cache[key] = value
        return value

    def limits(self) -> Limits:
        """The inputs' limits and defaults from ``GET /api/v1/kinds`` (fetched once; the fallback
        table of :mod:`._limits` for an API without that route)."""

        def fetch():
            with self.make_client() as c:
                return Limits.from_api(c)

        return self._cached(("kinds",), fetch)

    def anatomies(self) -> list[dict]:
        with self.make_client() as c:
            return c.anatomies()

    def anatomy(self, name: str) -> dict:
        def fetch():
            with self.make_client() as c:
                return c.anatomy(name)

        return self._cached(("meta", name), fetch)

    def mesh(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The tissue surface as (vertices (V, 3) m, faces (F, 3)) for display: the API's mesh,
        lightened to at most ``MAX_DISPLAY_FACES`` faces (see :func:`_geometry.decimate`)."""

        def fetch():
            with self.make_client() as c:
                data = c.mesh(name, format="stl")
            m = trimesh.load(io.BytesIO(data), file_type="stl", force="mesh")
            return decimate(m.vertices, m.faces, self.max_display_faces)

        return self._cached(("mesh", name), fetch)

    # --- tabs ---
    def _connect(self, client) -> None:
        try:
            session = Session(self, client)
        except Exception as exc:
            log.exception("building the tab of client %s", client.client_id)
            client.gui.add_markdown(f"**swabsim viewer could not start this tab:** {exc}")
            return
        self.sessions[client.client_id] = session

    def _disconnect(self, client) -> None:
        session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    def stop(self) -> None:
        for s in list(self.sessions.values()):
            s.close()
        self.sessions.clear()
        self.server.stop()


def main(argv: list[str] | None = None) -> int:
    """``python -m swabsim_viewer [--api URL] [--host H] [--port P]``; runs until SIGINT/SIGTERM."""
    settings = get_settings()
    p = argparse.ArgumentParser(prog="swabsim-viewer", description="interactive swabsim viewer (viser)")
    p.add_argument("--api", default=settings.api_url, help="swabsim API base URL (SWABSIM_API_URL)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="viewer port (default 8080)")
    p.add_argument("--anatomy", default="phantom", help="anatomy shown first (default phantom)")
    args = p.parse_args(argv)
    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s %(message)s"
    )
    app = ViewerApp(
        args.api,
        host=args.host,
        port=args.port,
        token=settings.api_token,
        default_anatomy=args.anatomy,
        verbose=False,
    )
    log.info("swabsim viewer on %s (API %s)", app.url, args.api)
    stop = threading.Event()

    def _signal(signum, _frame):
        stop.set()

    signal.signal(signal.SIGTERM, _signal)
    signal.signal(signal.SIGINT, _signal)
    try:
        stop.wait()
    finally:
        app.stop()
    return 0
