"""One browser tab of the viewer: its panels, its scene and its state.

A :class:`Session` is built for every viser client when it connects and only ever draws through that
client's ``client.gui`` and ``client.scene``, so picked points, forces, results and plots belong to
one tab. The GUI is made of one panel per tab of the panel group (:mod:`._path`, :mod:`._simulate`,
:mod:`._optimise`, :mod:`._studies`, :mod:`._export_panel`, plus :mod:`._display` for the anatomy's
scene objects); they share the tab's :class:`~._state.TabState` and its scene handles
(:class:`~._state.SceneHandles`), and reach each other through the session.

Units: the API speaks SI in the anatomy frame (m, N, s); the scene is drawn in mm and the GUI shows
mm and degrees. Every value typed or dragged is validated (:mod:`._validate`) and again by the API;
a refusal or a failed job is shown in the tab's message line (and a notification), never only in a
log.
"""

from __future__ import annotations

import contextlib
import html
from typing import TYPE_CHECKING

import numpy as np
from swabsim.client import Client

from ._controller import ControllerPanel
from ._display import DisplayPanel
from ._export_panel import ExportPanel
from ._jobs import JobRunner
from ._optimise import OptimisePanel
from ._panel import Panel, from_user, guarded
from ._path import PathPanel
from ._population import PopulationPanel
from ._simulate import SimulatePanel
from ._state import SceneHandles, TabState
from ._studies import StudiesPanel
from ._tissue import TissuePanel

if TYPE_CHECKING:
    import viser

    from .app import ViewerApp

__all__ = ["Session"]

_COLOURS = {"info": "#333", "ok": "#17803a", "busy": "#1f5fbf", "error": "#c01818"}


class Session:
    """The viewer of one tab (one viser client)."""

    def __init__(self, app: ViewerApp, client: viser.ClientHandle):
        self.app = app
        self.client = client
        self.api: Client = app.make_client()
        self.limits = app.limits()
        self.state = TabState()
        self.scene = SceneHandles()
        self.jobs: dict[str, JobRunner] = {}
        self.closed = False
        self._build_gui()
        scene = client.scene
        scene.set_up_direction("+z")
        # software WebGL (and modest laptops) render much faster without the HDRI and shadow maps
        scene.configure_environment_map(None)
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.on_click()(self.path.on_scene_click)
        names = [a["name"] for a in self.population.refresh()]
        first = app.default_anatomy if app.default_anatomy in names else (names[0] if names else "phantom")
        self.anatomy_dd.value = first
        self.load_anatomy(first)

    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.configure_theme(control_width="large", show_share_button=False, brand_color=(30, 90, 160))
        self.status = gui.add_html("")
        self.anatomy_dd = gui.add_dropdown("Anatomy", ("phantom",), hint="GET /anatomies")
        self.anatomy_dd.on_update(self._on_anatomy)
        self.anatomy_note = gui.add_html("")
        self.path = PathPanel(self)
        self.display = DisplayPanel(self)
        self.tissue = TissuePanel(self)
        self.controller = ControllerPanel(self)
        self.simulate = SimulatePanel(self)
        self.optimise = OptimisePanel(self)
        self.studies = StudiesPanel(self)
        self.population = PopulationPanel(self)
        self.export = ExportPanel(self)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Path"):
            self.path.build()
            self.display.build()
        with tabs.add_tab("Tissue"):
            self.tissue.build()
        with tabs.add_tab("Controller"):
            self.controller.build()
        with tabs.add_tab("Simulate"):
            self.simulate.build()
        with tabs.add_tab("Optimise"):
            self.optimise.build()
        with tabs.add_tab("Studies"):
            self.studies.build()
        with tabs.add_tab("Population"):
            self.population.build()
        with tabs.add_tab("Export"):
            self.export.build()

    @property
    def panels(self) -> list[Panel]:
        """Every panel of the tab, in GUI order."""
        return [
            self.path,
            self.display,
            self.tissue,
            self.controller,
            self.simulate,
            self.simulate.playback,
            self.optimise,
            self.studies,
            self.population,
            self.population.robust,
            self.export,
        ]

    # ----------------------------------------------------------------------------------- messages
    def say(self, text: str, level: str = "info") -> None:
        """Show ``text`` in the tab's message line (``level``: info, ok, busy, error); errors also
        raise a notification."""
        messages = self.state.messages
        messages.append((level, text))
        del messages[:-50]
        icon = {"error": "&#9888; ", "ok": "&#10003; "}.get(level, "")
        self.status.content = (
            f'<div class="swabsim-status" data-level="{level}" style="color:{_COLOURS.get(level, "#333")};'
            f'font-size:0.85em;padding:2px 0">{icon}{html.escape(text)}</div>'
        )
        if level == "error":
            with contextlib.suppress(Exception):  # a closing tab
                self.client.add_notification("swabsim", text, color="red", auto_close_seconds=8.0)

    # ------------------------------------------------------------------------------------ anatomy
    @guarded
    def _on_anatomy(self, event) -> None:
        if from_user(event) and event.target.value != self.state.anatomy:
            self.load_anatomy(event.target.value)

    def load_anatomy(self, name: str) -> None:
        """Fetch ``name``'s metadata and mesh, redraw the scene and reset the path and results."""
        self.simulate.playback.pause()
        meta = self.app.anatomy(name)
        mesh = self.app.mesh(name) if meta.get("has_mesh") else None
        st = self.state
        with st.lock:
            st.anatomy, st.meta, st.mesh = name, meta, mesh
            st.sim, st.opt, st.studies = None, None, {}
        self.scene.remove("/swab", "/optimum", "/spans")
        for panel in self.panels:
            panel.clear()
        self.display.draw_anatomy(self.path.on_gizmo)
        self.tissue.on_anatomy(meta)
        if mesh is None:
            self.anatomy_note.content = (
                f"<small><i>{html.escape(name)}</i> is {html.escape(str(meta.get('kind', 'analytic')))}: "
                "no mesh to draw (its walls are a formula); the ellipses and planes are shown.</small>"
            )
        else:
            self.anatomy_note.content = f"<small>{html.escape(str(meta.get('provenance', '')))}</small>"
        self.display.set_camera()
        self.path.set_path(
            np.asarray(meta["nostril"]["center"], float), np.asarray(meta["target"]["center"], float)
        )
        self.say(f"anatomy {name} loaded", "ok")

    # --------------------------------------------------------------------------------------- jobs
    def job_params(self, kind: str, time_limit: float) -> dict:
        """The fields every job of the tab carries: the anatomy, the time limit, and the tissue and
        swab of the Tissue tab (JSON names of the API, SI; ``null`` = the preset's or the anatomy's).

        An API that does not declare the tissue fields (an older server, as GET /api/v1/kinds
        says) is sent only those set away from their defaults, so that it runs the paper's law
        as before or names the field it refuses."""
        params = {"anatomy": self.state.anatomy, "time_limit": time_limit}
        for name, value in self.tissue.params().items():
            if self.limits.accepts(kind, name) or value not in (None, "paper"):
                params[name] = value
        for name, value in self.controller.params().items():  # (the same rule for the controller)
            if self.limits.accepts(kind, name) or value != self.limits.default(name):
                params[name] = value
        return params

    def close(self) -> None:
        """The tab went away: stop its threads and cancel its running jobs."""
        self.closed = True
        self.simulate.playback.stop()
        self.path.stop()
        for r in self.jobs.values():
            if r.running:
                r.cancel()
        self.api.close()
