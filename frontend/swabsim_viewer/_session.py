"""One browser tab of the viewer: its GUI, its scene and its state.

A :class:`Session` is built for every viser client when it connects and only ever draws through that
client's ``client.gui`` and ``client.scene``, so picked points, forces, results and plots belong to
one tab. Every scene object and GUI element is a handle kept on the session; assigning to a handle's
attribute pushes the change to that tab.

Units: the API speaks SI in the anatomy frame (m, N, s); the scene is drawn in mm and the GUI shows
mm and degrees. Every value typed or dragged is validated here (:mod:`._validate`) and again by the
API; a refusal or a failed job is shown in the tab's message line (and a notification), never only
in a log.
"""

from __future__ import annotations

import functools
import html
import io
import logging
import re
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from swabsim.client import ApiError, Client

from . import _geometry as geo
from ._export import playback_recording, strain_legend, trajectory_json
from ._jobs import JobCallbacks, JobRunner, LatestWorker, api_message
from ._plots import (
    contour_figure,
    objective_history_png,
    plotly_available,
    sweep_force_box_figure,
    sweep_success_figure,
    time_history_png,
    uplot_series,
)
from ._validate import InputError, checked, parse_list, parse_vec3_mm

if TYPE_CHECKING:
    import viser

    from .app import ViewerApp

__all__ = ["Session", "Simulation", "Optimum"]

log = logging.getLogger(__name__)

MESH_RGB = (232, 176, 164)
START_RGB = (30, 110, 255)
END_RGB = (255, 130, 0)
OPT_RGB = (200, 0, 200)
CUT_RGB = (180, 20, 20)
SPEEDS = ("0.1x", "0.25x", "0.5x", "1x", "2x")
CLIP_MODES = ("none", "sagittal (y)", "axial (z)", "coronal (x)")
_EVAL_RE = re.compile(r"evaluation (\d+), best objective ([-+0-9.eE]+)")


@dataclass
class Simulation:
    """A finished simulate job as the tab shows it."""

    job_id: str
    summary: dict
    trace: dict
    nodes_mm: np.ndarray  #: (F, N, 3) scene mm
    contact: np.ndarray  #: (F, N) bool
    strain: np.ndarray  #: (F, N) bending strain
    curvature: np.ndarray  #: (F, N) 1/m
    path: dict | None = None  #: POST /paths/resolve of its line
    samples_mm: np.ndarray | None = None  #: (F, P, 3) contact sample points, scene mm
    sample_contact: np.ndarray | None = None  #: (F, P) bool


@dataclass
class Optimum:
    job_id: str
    summary: dict
    start: np.ndarray
    end: np.ndarray
    objective: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _guarded(fn):
    """A GUI/scene callback that never raises into viser: refusals and API errors become the tab's
    message; anything else is logged and shown too."""

    @functools.wraps(fn)
    def wrapper(self: Session, *args, **kwargs):
        try:
            return fn(self, *args, **kwargs)
        except InputError as exc:
            self.say(str(exc), "error")
        except ApiError as exc:
            self.say(api_message(exc), "error")
        except Exception as exc:  # the tab keeps working
            log.exception("viewer callback %s", fn.__name__)
            self.say(f"{fn.__name__}: {api_message(exc)}", "error")

    return wrapper


def _user(event) -> bool:
    """Whether a GUI event came from the browser (programmatic assignments have no client)."""
    return getattr(event, "client", None) is not None


class Session:
    """The viewer of one tab (one viser client)."""

    def __init__(self, app: ViewerApp, client: viser.ClientHandle):
        self.app = app
        self.client = client
        self.api: Client = app.make_client()
        self.lock = threading.RLock()
        self.closed = False
        # state
        self.anatomy: str = ""
        self.meta: dict = {}
        self.mesh: tuple[np.ndarray, np.ndarray] | None = None
        self.start: np.ndarray = np.zeros(3)
        self.end: np.ndarray = np.zeros(3)
        self.path: dict = {}
        self.clearance: dict | None = None
        self.sim: Simulation | None = None
        self.opt: Optimum | None = None
        self.studies: dict[str, dict] = {}
        self.jobs: dict[str, JobRunner] = {}
        self.messages: list[tuple[str, str]] = []
        self.last_export: dict[str, int] = {}
        self.nodes: dict[str, Any] = {}
        self._frame = 0
        self._playing = threading.Event()
        self._player: threading.Thread | None = None
        self._clearance_worker = LatestWorker(self._compute_clearance, "swabsim-viewer-clearance")
        self._drag_worker = LatestWorker(self._drag, "swabsim-viewer-drag")
        self._opt_live: list[tuple[int, float]] = []
        self._build_gui()
        self.client.scene.set_up_direction("+z")
        # software WebGL (and modest laptops) render much faster without the HDRI and shadow maps
        self.client.scene.configure_environment_map(None)
        self.client.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.client.scene.on_click()(self._on_scene_click)
        names = [a["name"] for a in app.anatomies()]
        self.anatomy_dd.options = tuple(names) or ("phantom",)
        first = app.default_anatomy if app.default_anatomy in names else (names[0] if names else "phantom")
        self.anatomy_dd.value = first
        self.load_anatomy(first)

    # ----------------------------------------------------------------------------------- messages
    def say(self, text: str, level: str = "info") -> None:
        """Show ``text`` in the tab's message line (``level``: info, ok, busy, error); errors also
        raise a notification."""
        colours = {"info": "#333", "ok": "#17803a", "busy": "#1f5fbf", "error": "#c01818"}
        self.messages.append((level, text))
        del self.messages[:-50]
        icon = {"error": "&#9888; ", "ok": "&#10003; "}.get(level, "")
        self.status.content = (
            f'<div class="swabsim-status" data-level="{level}" style="color:{colours.get(level, "#333")};'
            f'font-size:0.85em;padding:2px 0">{icon}{html.escape(text)}</div>'
        )
        if level == "error":
            try:
                self.client.add_notification("swabsim", text, color="red", auto_close_seconds=8.0)
            except Exception:  # pragma: no cover - a closing tab
                pass

    # ------------------------------------------------------------------------------------- GUI
    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.configure_theme(control_width="large", show_share_button=False, brand_color=(30, 90, 160))
        self.status = gui.add_html("")
        self.anatomy_dd = gui.add_dropdown("Anatomy", ("phantom",), hint="GET /anatomies")
        self.anatomy_dd.on_update(self._on_anatomy)
        self.anatomy_note = gui.add_html("")
        tabs = gui.add_tab_group()

        with tabs.add_tab("Path"):
            gui.add_markdown(
                "Click the **nostril ellipse S** (blue) or the **target ellipse E** (orange) in the "
                "scene, or drag the gizmos. Angles are clinical: pitch from the palate plane "
                "(negative = down), yaw from the septum plane (positive = toward the septum)."
            )
            self.pitch = gui.add_number("Pitch (deg)", 0.0, step=0.1, hint="-89 to 89 deg")
            self.yaw = gui.add_number("Yaw (deg)", 0.0, step=0.1, hint="-89 to 89 deg")
            self.offset = gui.add_number(
                "Entry offset (mm)", 0.0, step=0.1, hint="distance of S from the columella, 0 to 50 mm"
            )
            self.s_text = gui.add_text(
                "S (mm)", "0, 0, 0", hint="start on the nostril ellipse: x, y, z in mm"
            )
            self.e_text = gui.add_text("E (mm)", "0, 0, 0", hint="end on the target ellipse: x, y, z in mm")
            self.path_info = gui.add_html("")
            self.clearance_html = gui.add_html("")
            self.reset_btn = gui.add_button("Reset to the ellipse centres")
            with gui.add_folder("Display", expand_by_default=False):
                self.show_mesh = gui.add_checkbox("Mesh", True)
                self.opacity = gui.add_slider("Mesh opacity", 0.05, 1.0, 0.05, 0.3)
                self.clip_mode = gui.add_dropdown("Clip / section", CLIP_MODES, initial_value="none")
                self.clip_pos = gui.add_number("Clip at (mm)", 0.0, step=0.5)
                self.show_palate = gui.add_checkbox("Palate plane", True)
                self.show_septum = gui.add_checkbox("Septum plane", True)
                self.show_gizmos = gui.add_checkbox("Gizmos", True)
                self.show_grid = gui.add_checkbox("mm grid and axes", True)
        self.pitch.on_update(self._on_angles)
        self.yaw.on_update(self._on_angles)
        self.offset.on_update(self._on_offset)
        self.s_text.on_update(self._on_point_text)
        self.e_text.on_update(self._on_point_text)
        self.reset_btn.on_click(self._on_reset)
        for h in (self.show_mesh, self.opacity, self.clip_mode, self.clip_pos):
            h.on_update(self._on_mesh_display)
        for h in (self.show_palate, self.show_septum, self.show_gizmos, self.show_grid):
            h.on_update(self._on_toggles)

        with tabs.add_tab("Simulate"):
            self.force = gui.add_slider(
                "Force (N)", 0.001, 0.2, 0.001, 0.05, hint="insertion force, 0.001 to 0.2 N"
            )
            self.time_limit = gui.add_number("Time limit (s)", 5.0, step=0.5, hint="0.1 to 60 s")
            self.run_btn = gui.add_button("Run", color="green", icon=None)
            self.sim_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.sim_status = gui.add_html("")
            self.sim_cancel = gui.add_button("Cancel", color="red", visible=False)
            self.sim_summary = gui.add_html("")
            self.playback = gui.add_folder("Playback", visible=False)
            with self.playback:
                self.timeline = gui.add_slider("Frame", 0, 1, 1, 0)
                self.play_btn = gui.add_button("Play")
                self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="0.25x")
                self.colour_by = gui.add_dropdown("Colour by", ("bending strain", "curvature"))
                self.frame_info = gui.add_html("")
                self.legend = gui.add_html("")
            self.plots = gui.add_folder("Plots", visible=False)
        self.run_btn.on_click(self._on_run)
        self.sim_cancel.on_click(lambda _: self._cancel("simulate"))
        self._watch(self.force, "force", "Force")
        self._watch(self.time_limit, "time_limit", "Time limit")
        self.timeline.on_update(self._on_timeline)
        self.play_btn.on_click(self._on_play)
        self.colour_by.on_update(lambda _: self._draw_frame(self._frame))
        self.energy_plot = None
        self.force_plot = None

        with tabs.add_tab("Optimise"):
            gui.add_markdown("COBYLA over the start and end points at the force set in *Simulate*.")
            self.max_evals = gui.add_number("Max evaluations", 60, step=1, hint="10 to 5000")
            self.starts = gui.add_number("Starts", 1, step=1, hint="1 to 64")
            self.opt_time = gui.add_number("Time limit per run (s)", 3.0, step=0.5)
            self.opt_btn = gui.add_button("Optimise", color="violet")
            self.opt_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.opt_status = gui.add_html("")
            self.opt_cancel = gui.add_button("Cancel", color="red", visible=False)
            self.opt_plot = gui.add_uplot(
                (np.array([0.0, 1.0]), np.array([np.nan, np.nan])),
                uplot_series("evaluation", ("log10 best objective", "#c800c8")),
                title="objective history (log10 of the best so far)",
                scales={"x": {"time": False, "auto": True}},
                aspect=1.6,
                visible=False,
            )
            self.opt_summary = gui.add_html("")
            self.use_opt = gui.add_button("Use this path", visible=False)
        self._watch(self.max_evals, "max_evaluations", "Max evaluations")
        self._watch(self.starts, "starts", "Starts")
        self._watch(self.opt_time, "time_limit", "Time limit per run")
        self.opt_btn.on_click(self._on_optimise)
        self.opt_cancel.on_click(lambda _: self._cancel("optimize"))
        self.use_opt.on_click(self._on_use_optimum)

        with tabs.add_tab("Studies"):
            self.pert_folder = gui.add_folder("Perturbation contours")
            with self.pert_folder:
                self.pert_grid = gui.add_number("Grid (per axis)", 5, step=1)
                self.pert_deg = gui.add_number("Rotation span (deg)", 3.0, step=0.5)
                self.pert_mm = gui.add_number("Translation span (mm)", 3.0, step=0.5)
                self.pert_btn = gui.add_button("Run perturbation around the path")
                self.pert_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
                self.pert_status = gui.add_html("")
                self.pert_panels: list[Any] = []
            self.sweep_folder = gui.add_folder("Force sweep")
            with self.sweep_folder:
                self.sweep_samples = gui.add_number("Samples", 40, step=1)
                self.sweep_bins = gui.add_number("Bins", 5, step=1)
                self.sweep_btn = gui.add_button("Run sweep")
                self.sweep_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
                self.sweep_status = gui.add_html("")
                self.sweep_panels: list[Any] = []
            with gui.add_folder("Spans"):
                self.spans_samples = gui.add_number("Samples", 40, step=1)
                self.spans_thresholds = gui.add_text("Force bounds (N)", "0.015, 0.025, 0.05")
                self.spans_btn = gui.add_button("Run spans")
                self.spans_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
                self.spans_status = gui.add_html("")
                self.show_spans = gui.add_checkbox("Show hulls", True)
            self.study_time = gui.add_number("Time limit per insertion (s)", 2.0, step=0.5)
        for handle, name, label in (
            (self.pert_grid, "grid", "Grid"),
            (self.pert_deg, "span_deg", "Rotation span"),
            (self.pert_mm, "span_mm", "Translation span"),
            (self.sweep_samples, "samples", "Samples"),
            (self.sweep_bins, "bins", "Bins"),
            (self.spans_samples, "samples", "Samples"),
            (self.study_time, "time_limit", "Time limit per insertion"),
        ):
            self._watch(handle, name, label)
        self.pert_btn.on_click(self._on_perturb)
        self.sweep_btn.on_click(self._on_sweep)
        self.spans_btn.on_click(self._on_spans)
        self.show_spans.on_update(self._on_toggles)

        with tabs.add_tab("Export"):
            gui.add_markdown(
                "**Trajectory** (JSON, SI): start, direction, force and the predicted contact-force "
                "profile of the last simulation, for a robot controller. **Figures**: every plot as "
                "PNG. **Recording**: the last playback as a `.viser` file."
            )
            self.exp_traj = gui.add_button("Trajectory (JSON)")
            self.exp_figs = gui.add_button("Figures (PNG)")
            self.exp_rec = gui.add_button("Playback recording (.viser)")
            self.exp_status = gui.add_html("")
        self.exp_traj.on_click(self._on_export_trajectory)
        self.exp_figs.on_click(self._on_export_figures)
        self.exp_rec.on_click(self._on_export_recording)

    # --------------------------------------------------------------------------------- anatomy
    @_guarded
    def _on_anatomy(self, event) -> None:
        if _user(event) and event.target.value != self.anatomy:
            self.load_anatomy(event.target.value)

    def load_anatomy(self, name: str) -> None:
        """Fetch ``name``'s metadata and mesh, redraw the scene and reset the path and results."""
        self._pause()
        meta = self.app.anatomy(name)
        mesh = self.app.mesh(name) if meta.get("has_mesh") else None
        with self.lock:
            self.anatomy, self.meta, self.mesh = name, meta, mesh
            self.sim, self.opt, self.studies = None, None, {}
        self._clear_results()
        self._draw_anatomy()
        if mesh is None:
            self.anatomy_note.content = (
                f"<small><i>{html.escape(name)}</i> is {html.escape(str(meta.get('kind', 'analytic')))}: "
                "no mesh to draw (its walls are a formula); the ellipses and planes are shown.</small>"
            )
        else:
            self.anatomy_note.content = f"<small>{html.escape(str(meta.get('provenance', '')))}</small>"
        self._set_camera()
        self.set_path(
            np.asarray(meta["nostril"]["center"], float), np.asarray(meta["target"]["center"], float)
        )
        self.say(f"anatomy {name} loaded", "ok")

    def _set_camera(self) -> None:
        position, look, up = geo.camera_pose(self.meta)
        cam = self.client.camera
        cam.up_direction = tuple(up)
        cam.position = tuple(position)
        cam.look_at = tuple(look)

    def _node(self, name: str, handle):
        old = self.nodes.pop(name, None)
        if old is not None and old is not handle:
            try:
                old.remove()
            except Exception:
                pass
        self.nodes[name] = handle
        return handle

    def _remove(self, *prefixes: str) -> None:
        for name in [n for n in self.nodes if n.startswith(prefixes)]:
            try:
                self.nodes.pop(name).remove()
            except Exception:
                pass

    def _draw_anatomy(self) -> None:
        scene = self.client.scene
        self._remove("/anatomy", "/path", "/swab", "/optimum", "/spans")
        meta = self.meta
        s_c = np.asarray(meta["nostril"]["center"], float)
        e_c = np.asarray(meta["target"]["center"], float)
        centre = 0.5 * (s_c + e_c)
        size = max(float(np.linalg.norm(e_c - s_c)), 0.02)
        if self.mesh is not None:
            lo, hi = self.mesh[0].min(axis=0), self.mesh[0].max(axis=0)
            centre, size = 0.5 * (lo + hi), float(np.max(hi - lo))
        self._extent = (centre, size)
        self._draw_mesh()
        for key, label, rgb in (("nostril", "S nostril", START_RGB), ("target", "E target", END_RGB)):
            ell = meta[key]
            rim = geo.to_scene(geo.ellipse_outline(ell))
            self._node(
                f"/anatomy/{key}/rim",
                scene.add_line_segments(
                    f"/anatomy/{key}/rim",
                    geo.polyline_segments(np.vstack([rim, rim[:1]])),
                    rgb,
                    thickness=3.0,
                    thickness_units="screen",
                ),
            )
            v, f = geo.ellipse_disk(ell)
            self._node(
                f"/anatomy/{key}/disk",
                scene.add_mesh_simple(
                    f"/anatomy/{key}/disk",
                    geo.to_scene(v),
                    f.astype(np.uint32),
                    color=rgb,
                    opacity=0.35,
                    side="double",
                    cast_shadow=False,
                    receive_shadow=False,
                ),
            )
            up = np.asarray(meta.get("palate_plane", {}).get("normal", (0.0, 0.0, 1.0)), float)
            top = np.asarray(ell["center"], float) + up * (max(ell["semi_axes"]) + 4e-3)
            self._node(
                f"/anatomy/{key}/label",
                scene.add_label(
                    f"/anatomy/{key}/label",
                    label,
                    position=tuple(geo.to_scene(top)),
                    font_screen_scale=0.8,
                    anchor="bottom-center",
                ),
            )
        half = 0.55 * size
        for key, rgb in (("palate_plane", (90, 180, 90)), ("septum_plane", (150, 110, 210))):
            plane = meta.get(key)
            if not plane:
                continue
            v, f = geo.plane_quad(plane["point"], plane["normal"], centre, half)
            self._node(
                f"/anatomy/{key}",
                scene.add_mesh_simple(
                    f"/anatomy/{key}",
                    geo.to_scene(v),
                    f.astype(np.uint32),
                    color=rgb,
                    opacity=0.18,
                    side="double",
                    cast_shadow=False,
                    receive_shadow=False,
                    visible=(self.show_palate if key == "palate_plane" else self.show_septum).value,
                ),
            )
        # mm grid (10 mm sections, 1 mm... cells of 5 mm) on the palate plane, axes of 10 mm, a scale bar
        floor = np.asarray(meta.get("palate_plane", {}).get("point", centre), float)
        extent_mm = float(np.ceil(size * geo.MM / 10.0) * 10.0 + 20.0)
        grid_at = geo.to_scene([centre[0], centre[1], floor[2]])
        self._node(
            "/anatomy/grid",
            scene.add_grid(
                "/anatomy/grid",
                extent_mm,
                extent_mm,
                plane="xy",
                cell_size=5.0,
                section_size=10.0,
                position=tuple(grid_at),
                visible=self.show_grid.value,
                shadow_opacity=0.0,
            ),
        )
        self._node(
            "/anatomy/axes",
            scene.add_frame(
                "/anatomy/axes",
                axes_length=10.0,
                axes_radius=0.25,
                origin_radius=0.6,
                position=tuple(geo.to_scene(s_c)),
                visible=self.show_grid.value,
            ),
        )
        bar0 = grid_at + np.array([-extent_mm / 2 + 5, -extent_mm / 2 + 5, 0.0], np.float32)
        bar = np.array([[bar0, bar0 + np.array([10.0, 0, 0], np.float32)]])
        self._node(
            "/anatomy/scalebar",
            scene.add_line_segments(
                "/anatomy/scalebar",
                bar,
                (20, 20, 20),
                thickness=4.0,
                thickness_units="screen",
                visible=self.show_grid.value,
            ),
        )
        self._node(
            "/anatomy/scalebar_label",
            scene.add_label(
                "/anatomy/scalebar_label",
                "10 mm",
                position=tuple(bar0 + np.array([0, -3.0, 0], np.float32)),
                font_screen_scale=0.7,
                visible=self.show_grid.value,
            ),
        )
        # path markers and gizmos
        self._node("/path/S", scene.add_icosphere("/path/S", radius=0.7, color=START_RGB, cast_shadow=False))
        self._node("/path/E", scene.add_icosphere("/path/E", radius=0.7, color=END_RGB, cast_shadow=False))
        for which in ("S", "E"):
            g = scene.add_transform_controls(
                f"/path/gizmo_{which}",
                scale=7.0,
                disable_rotations=True,
                disable_sliders=True,
                depth_test=False,
                opacity=0.85,
                visible=self.show_gizmos.value,
            )
            g.on_update(functools.partial(self._on_gizmo, which))
            self._node(f"/path/gizmo_{which}", g)

    def _draw_mesh(self) -> None:
        scene = self.client.scene
        self._remove("/anatomy/mesh", "/anatomy/section")
        if self.mesh is None:
            return
        v, f = self.mesh
        mode = self.clip_mode.value
        keep = np.ones(len(f), bool)
        if mode != "none":
            axis = {"sagittal (y)": 1, "axial (z)": 2, "coronal (x)": 0}[mode]
            at = checked("clip", "Clip at", self.clip_pos.value) / geo.MM
            keep = v[f].mean(axis=1)[:, axis] <= at
            try:
                import trimesh

                normal = np.eye(3)[axis]
                origin = np.zeros(3)
                origin[axis] = at
                segs = trimesh.intersections.mesh_plane(trimesh.Trimesh(v, f, process=False), normal, origin)
                if len(segs):
                    self._node(
                        "/anatomy/section",
                        scene.add_line_segments(
                            "/anatomy/section",
                            geo.to_scene(segs),
                            CUT_RGB,
                            thickness=2.5,
                            thickness_units="screen",
                        ),
                    )
            except Exception as exc:  # the clipped mesh is still drawn
                log.info("section: %s", exc)
        if keep.any():
            self._node(
                "/anatomy/mesh",
                scene.add_mesh_simple(
                    "/anatomy/mesh",
                    geo.to_scene(v),
                    f[keep].astype(np.uint32),
                    color=MESH_RGB,
                    opacity=float(self.opacity.value),
                    side="double",
                    cast_shadow=False,
                    receive_shadow=False,
                    visible=self.show_mesh.value,
                ),
            )

    @_guarded
    def _on_mesh_display(self, event) -> None:
        if not _user(event):
            return
        if event.target is self.opacity:
            op = checked("opacity", "Mesh opacity", self.opacity.value)
            if "/anatomy/mesh" in self.nodes:
                self.nodes["/anatomy/mesh"].opacity = op
            return
        if event.target is self.show_mesh:
            if "/anatomy/mesh" in self.nodes:
                self.nodes["/anatomy/mesh"].visible = self.show_mesh.value
            return
        self._draw_mesh()

    @_guarded
    def _on_toggles(self, event) -> None:
        vis = {
            "/anatomy/palate_plane": self.show_palate.value,
            "/anatomy/septum_plane": self.show_septum.value,
            "/path/gizmo_S": self.show_gizmos.value,
            "/path/gizmo_E": self.show_gizmos.value,
            "/anatomy/grid": self.show_grid.value,
            "/anatomy/axes": self.show_grid.value,
            "/anatomy/scalebar": self.show_grid.value,
            "/anatomy/scalebar_label": self.show_grid.value,
        }
        for name, v in vis.items():
            if name in self.nodes:
                self.nodes[name].visible = v
        for name, h in self.nodes.items():
            if name.startswith("/spans/"):
                h.visible = self.show_spans.value

    # ------------------------------------------------------------------------------------ path
    def set_path(self, start, end, info: dict | None = None) -> dict:
        """Make (start, end) m the tab's path: resolve it on the API (refused with a message when
        not on the ellipses), sync the clinical inputs, redraw and ask for its clearance."""
        start, end = np.asarray(start, float), np.asarray(end, float)
        if info is None:
            info = self.api.resolve_path(self.anatomy, start, end=end)
        with self.lock:
            self.start, self.end, self.path = np.asarray(info["start"]), np.asarray(info["end"]), info
        self.pitch.value = round(float(info["pitch_deg"]), 3)
        self.yaw.value = round(float(info["yaw_deg"]), 3)
        self.offset.value = round(float(info["offset_mm"]), 3)
        self.s_text.value = ", ".join(f"{x * 1e3:.2f}" for x in self.start)
        self.e_text.value = ", ".join(f"{x * 1e3:.2f}" for x in self.end)
        frac = info.get("offset_fraction_to_ala")
        self.path_info.content = (
            f"<small>length {info['length_m'] * 1e3:.1f} mm"
            + (f"; entry {frac * 100:.0f} % of the way columella to ala" if frac is not None else "")
            + "</small>"
        )
        self._draw_path(self.start, self.end, None)
        for which, p in (("S", self.start), ("E", self.end)):
            g = self.nodes.get(f"/path/gizmo_{which}")
            if g is not None:
                g.position = tuple(geo.to_scene(p))
        self.clearance_html.content = "<small>clearance: computing...</small>"
        self._clearance_worker.submit((self.anatomy, tuple(self.start), tuple(self.end)))
        return info

    def _draw_path(self, start, end, clearance: dict | None, n: int = 80) -> None:
        scene = self.client.scene
        s_mm, e_mm = geo.to_scene(start), geo.to_scene(end)
        pts = np.linspace(s_mm, e_mm, n + 1)
        seg = geo.polyline_segments(pts)
        base = geo.clearance_colour(None if clearance is None else clearance.get("clearance_m"))
        cols = np.tile(np.array(base, np.uint8), (n, 2, 1))
        if clearance and clearance.get("contact_intervals_m"):
            length = float(np.linalg.norm(np.asarray(end) - np.asarray(start)))
            mid = (np.arange(n) + 0.5) / n * length
            for a, b in clearance["contact_intervals_m"]:
                cols[(mid >= a) & (mid <= b)] = geo.CLEAR_RED
        h = self.nodes.get("/path/line")
        if h is None:
            self._node(
                "/path/line",
                scene.add_line_segments("/path/line", seg, cols, thickness=4.0, thickness_units="screen"),
            )
        else:
            h.points, h.colors = seg, cols
        self.nodes["/path/S"].position = tuple(s_mm)
        self.nodes["/path/E"].position = tuple(e_mm)

    def _compute_clearance(self, request) -> None:
        anatomy, start, end = request
        try:
            out = self.api.clearance(anatomy, start, end)
        except Exception as exc:
            if not self.closed:
                self.clearance_html.content = (
                    f"<small>clearance unavailable: {html.escape(api_message(exc))}</small>"
                )
            return
        with self.lock:
            current = (
                anatomy == self.anatomy and np.allclose(start, self.start) and np.allclose(end, self.end)
            )
            if current:
                self.clearance = out
        if self.closed:
            return
        self._draw_path(start, end, out)
        c = out.get("clearance_m")
        rgb = geo.clearance_colour(c)
        word = (
            "clear" if c is not None and c >= 0.5e-3 else ("tight" if c is not None and c >= 0 else "blocked")
        )
        intervals = out.get("contact_intervals_m") or []
        where = ", ".join(f"{a * 1e3:.1f}-{b * 1e3:.1f}" for a, b in intervals[:4])
        self.clearance_html.content = (
            f'<div class="swabsim-clearance" data-state="{word}" style="font-size:0.85em">'
            f'<span style="display:inline-block;width:10px;height:10px;border-radius:5px;'
            f'background:rgb{rgb}"></span> rigid-line clearance <b>{(c or 0) * 1e3:+.2f} mm</b> ({word}'
            + (f"; tissue at {where} mm along the line" if where else "")
            + f") <span style='color:#888'>{out.get('time_ms', 0):.0f} ms</span></div>"
        )

    @_guarded
    def _on_scene_click(self, event) -> None:
        """A click anywhere: cast the ray on both ellipses' planes (on the server) and take the
        ellipse it lands in (the nearer one if both); the point is projected into that ellipse."""
        origin = geo.from_scene(event.ray_origin)
        direction = np.asarray(event.ray_direction, float)
        hits = []
        for key in ("nostril", "target"):
            try:
                p = self.api.pick(self.anatomy, origin, direction, ellipse=key)
            except ApiError as exc:
                continue  # parallel to that plane, or pointing away from it
            raw = geo.ellipse_radius(self.meta[key], p["hit"])
            hits.append((not p["inside"], raw if not p["inside"] else p["distance"], key, p))
        hits = [h for h in hits if h[0] is False or h[1] < 1.6]
        if not hits:
            self.say(
                "the click missed both ellipses: click on S (blue, nostril) or E (orange, target)", "info"
            )
            return
        hits.sort(key=lambda h: (h[0], h[1]))
        _, _, key, p = hits[0]
        point = np.asarray(p["point"], float)
        if key == "nostril":
            info = self.set_path(point, self.end)
            self.say(
                f"S picked: pitch {info['pitch_deg']:.1f} deg, yaw {info['yaw_deg']:.1f} deg, "
                f"offset {info['offset_mm']:.1f} mm",
                "ok",
            )
        else:
            info = self.set_path(self.start, point)
            self.say(f"E picked: pitch {info['pitch_deg']:.1f} deg, yaw {info['yaw_deg']:.1f} deg", "ok")

    def _project(self, key: str, p_m: np.ndarray) -> np.ndarray:
        """Project a point onto an ellipse on the server: a ray along the plane normal."""
        ell = self.meta[key]
        n = np.asarray(ell["normal"], float)
        side = float((np.asarray(ell["center"], float) - p_m) @ n)
        out = self.api.pick(self.anatomy, p_m, n if side >= 0 else -n, ellipse=key)
        return np.asarray(out["point"], float)

    def _on_gizmo(self, which: str, event) -> None:
        self._drag_worker.submit((which, np.asarray(event.target.position, float), event.phase))

    def _drag(self, request) -> None:
        which, pos_mm, phase = request
        try:
            key = "nostril" if which == "S" else "target"
            p = self._project(key, geo.from_scene(pos_mm))
            start, end = (p, self.end) if which == "S" else (self.start, p)
            if phase == "end":
                self.set_path(start, end)
                return
            self._draw_path(start, end, None)
            self._clearance_worker.submit((self.anatomy, tuple(start), tuple(end)))
        except Exception as exc:
            self.say(f"dragging {which}: {api_message(exc)}", "error")

    @_guarded
    def _on_angles(self, event) -> None:
        if not _user(event):
            return
        try:
            pitch = checked("pitch", "Pitch", self.pitch.value)
            yaw = checked("yaw", "Yaw", self.yaw.value)
            info = self.api.resolve_path(self.anatomy, self.start, pitch_deg=pitch, yaw_deg=yaw)
        except (InputError, ApiError):
            self._restore_inputs()
            raise
        self.set_path(info["start"], info["end"], info)
        self.say(f"path set from pitch {pitch:g} deg, yaw {yaw:g} deg", "ok")

    @_guarded
    def _on_offset(self, event) -> None:
        if not _user(event):
            return
        try:
            off = checked("offset", "Entry offset", self.offset.value) / geo.MM
            col = np.asarray(self.meta.get("columella", self.meta["nostril"]["center"]), float)
            ala = np.asarray(self.meta.get("ala", col), float)
            d = self.start - col
            if np.linalg.norm(d) < 1e-6:
                d = ala - col
            if np.linalg.norm(d) < 1e-9:
                raise InputError("Entry offset: this anatomy has no columella-ala direction")
            start = col + off * d / np.linalg.norm(d)
            info = self.api.resolve_path(
                self.anatomy,
                start,
                pitch_deg=float(self.path.get("pitch_deg", 0.0)),
                yaw_deg=float(self.path.get("yaw_deg", 0.0)),
            )
        except (InputError, ApiError):
            self._restore_inputs()
            raise
        self.set_path(info["start"], info["end"], info)
        self.say(f"entry moved to {off * 1e3:g} mm from the columella (angles kept)", "ok")

    @_guarded
    def _on_point_text(self, event) -> None:
        if not _user(event):
            return
        try:
            start = parse_vec3_mm("S", self.s_text.value)
            end = parse_vec3_mm("E", self.e_text.value)
            self.set_path(start, end)
        except (InputError, ApiError):
            self._restore_inputs()
            raise
        self.say("path set from the coordinates", "ok")

    def _restore_inputs(self) -> None:
        """Put the clinical inputs back to the current (valid) path after a refusal."""
        info = self.path
        if not info:
            return
        self.pitch.value = round(float(info["pitch_deg"]), 3)
        self.yaw.value = round(float(info["yaw_deg"]), 3)
        self.offset.value = round(float(info["offset_mm"]), 3)
        self.s_text.value = ", ".join(f"{x * 1e3:.2f}" for x in self.start)
        self.e_text.value = ", ".join(f"{x * 1e3:.2f}" for x in self.end)

    @_guarded
    def _on_reset(self, _event) -> None:
        self.set_path(np.asarray(self.meta["nostril"]["center"]), np.asarray(self.meta["target"]["center"]))
        self.say("path reset to the ellipse centres", "ok")

    def _watch(self, handle, name: str, label: str) -> None:
        """Check ``handle``'s value (``LIMITS[name]``) whenever the user changes it; a refused value
        is reported and the input goes back to its last accepted value."""
        good = {"value": handle.value}

        def on_update(event) -> None:
            if not _user(event):
                return
            try:
                good["value"] = checked(name, label, handle.value)
            except InputError as exc:
                handle.value = good["value"]
                self.say(str(exc), "error")

        handle.on_update(on_update)

    # -------------------------------------------------------------------------------- simulate
    def _good_force(self) -> float:
        return checked("force", "Force", self.force.value)

    def _start_job(self, kind: str, params: dict, bar, status, button, cancel=None, done=None) -> None:
        running = self.jobs.get(kind)
        if running is not None and running.running:
            raise InputError(f"a {kind} job is already running in this tab; wait or cancel it")
        button.disabled = True
        bar.value, bar.visible = 0.0, True
        if cancel is not None:
            cancel.visible = True
        status.content = f"<small>{kind}: submitting...</small>"

        def progress(fraction: float, message: str) -> None:
            bar.value = float(min(max(fraction, 0.0), 1.0) * 100.0)
            status.content = f"<small>{kind}: {html.escape(message)} ({fraction * 100:.0f} %)</small>"
            if kind == "optimize":
                self._opt_progress_message(message)

        def finish() -> None:
            button.disabled = False
            bar.visible = False
            if cancel is not None:
                cancel.visible = False

        def ok(job_id: str, job: dict) -> None:
            try:
                done(job_id, job)
                status.content = (
                    f"<small style='color:#17803a'>{kind} {job_id[:8]} succeeded "
                    f"in {job.get('run_s') or 0:.1f} s</small>"
                )
            finally:
                finish()

        def failed(message: str) -> None:
            finish()
            status.content = (
                f"<div style='color:#c01818;font-size:0.85em'>&#9888; {html.escape(message)}</div>"
            )
            self.say(message, "error")

        runner = JobRunner(
            self.app.make_client(long=True),
            kind,
            params,
            JobCallbacks(progress=progress, done=ok, failed=failed),
        )
        self.jobs[kind] = runner
        runner.start()

    def _cancel(self, kind: str) -> None:
        r = self.jobs.get(kind)
        if r is not None and r.running:
            r.cancel()
            self.say(f"{kind}: cancel requested", "info")

    def _engine(self, time_limit: float) -> dict:
        return {"anatomy": self.anatomy, "time_limit": time_limit}

    @_guarded
    def _on_run(self, _event) -> None:
        force = self._good_force()
        tl = checked("time_limit", "Time limit", self.time_limit.value)
        params = {**self._engine(tl), "start": list(self.start), "end": list(self.end), "force": force}
        path = dict(self.path)
        self._pause()
        self._start_job(
            "simulate",
            params,
            self.sim_progress,
            self.sim_status,
            self.run_btn,
            self.sim_cancel,
            done=lambda job_id, job: self._show_simulation(job_id, path),
        )
        self.say(f"simulating at {force:g} N", "busy")

    def _show_simulation(self, job_id: str, path: dict | None = None) -> None:
        summary = self.api.result(job_id)
        trace = self.api.trace(job_id)
        nodes = np.asarray(trace["nodes"], float)
        contact = np.asarray(trace.get("contact_nodes", np.zeros(nodes.shape[:2], bool)), bool)
        sim = Simulation(
            job_id,
            summary,
            trace,
            geo.to_scene(nodes),
            contact,
            geo.bending_strain(nodes),
            geo.curvature(nodes),
            path,
        )
        if "sample_x" in trace and "node_sample_index" in trace and "contact" in trace:
            # the contact samples lie between the nodes: place them by their material coordinate
            xs = np.asarray(trace["sample_x"], float)
            xn = xs[np.asarray(trace["node_sample_index"], int)]
            sim.samples_mm = geo.to_scene(
                np.stack(
                    [
                        np.stack([np.interp(xs, xn, nodes[f, :, k]) for k in range(3)], axis=-1)
                        for f in range(len(nodes))
                    ]
                )
            )
            sim.sample_contact = np.asarray(trace["contact"], bool)
        with self.lock:
            self.sim = sim
        s = summary
        reached = s.get("reached")
        self.sim_summary.content = (
            "<table class='swabsim-summary' style='font-size:0.85em'>"
            f"<tr><td>reached</td><td><b style='color:{'#17803a' if reached else '#c01818'}'>"
            f"{'yes' if reached else 'no'}</b>"
            + (f" at {s['time_to_reach_s']:.2f} s" if s.get("time_to_reach_s") is not None else "")
            + "</td></tr>"
            f"<tr><td>mean strain energy</td><td>{s.get('mean_strain_energy_J', float('nan')) * 1e6:.3f} uJ</td></tr>"
            f"<tr><td>objective</td><td>{s.get('objective', float('nan')):.4g}</td></tr>"
            f"<tr><td>max contact force</td><td>{s.get('max_contact_force_N', float('nan')):.4f} N</td></tr>"
            f"<tr><td>force</td><td>{s.get('force_N', float('nan')):g} N, {s.get('steps', 0)} steps</td></tr>"
            "</table>"
        )
        t = np.asarray(trace["t"], float)
        energy_uj = np.asarray(trace["energy"], float) * 1e6
        cforce = np.asarray(trace["contact_force"], float)
        gui = self.client.gui
        if self.energy_plot is None:
            with self.plots:
                self.energy_plot = gui.add_uplot(
                    (t, energy_uj),
                    uplot_series("t (s)", ("strain energy (uJ)", "#2a7fbf")),
                    title="strain energy vs time",
                    scales={"x": {"time": False, "auto": True}},
                    aspect=1.8,
                )
                self.force_plot = gui.add_uplot(
                    (t, cforce),
                    uplot_series("t (s)", ("contact force (N)", "#d62828")),
                    title="contact force vs time",
                    scales={"x": {"time": False, "auto": True}},
                    aspect=1.8,
                )
        else:
            self.energy_plot.data = (t, energy_uj)
            self.force_plot.data = (t, cforce)
        self.plots.visible = True
        self.timeline.max = max(len(t) - 1, 1)
        self.timeline.value = 0
        self.playback.visible = True
        _, label = strain_legend(trace)
        self.legend.content = f"<small>{html.escape(label)}; contact nodes red</small>"
        self._draw_frame(0)
        self.say(f"simulation {job_id[:8]}: {'reached' if reached else 'did not reach'} the target", "ok")

    def _draw_frame(self, frame: int) -> None:
        sim = self.sim
        if sim is None:
            return
        f = int(min(max(frame, 0), len(sim.nodes_mm) - 1))
        self._frame = f
        pts = sim.nodes_mm[f]
        if self.colour_by.value == "curvature":
            values, vmax = sim.curvature[f], float(np.percentile(sim.curvature, 99)) or 1.0
        else:
            values, vmax = sim.strain[f], float(np.percentile(sim.strain, 99)) or 1e-6
        seg_cols = np.repeat(geo.colormap(0.5 * (values[1:] + values[:-1]), vmax)[:, None, :], 2, axis=1)
        node_cols = np.where(
            sim.contact[f][:, None], np.array([230, 20, 20], np.uint8), np.array([60, 60, 60], np.uint8)
        )
        scene = self.client.scene
        with self.client.atomic():
            shaft, dots = self.nodes.get("/swab/shaft"), self.nodes.get("/swab/nodes")
            if shaft is None:
                self._node(
                    "/swab/shaft",
                    scene.add_line_segments(
                        "/swab/shaft",
                        geo.polyline_segments(pts),
                        seg_cols,
                        thickness=5.0,
                        thickness_units="screen",
                    ),
                )
                self._node(
                    "/swab/nodes",
                    scene.add_point_cloud(
                        "/swab/nodes",
                        pts,
                        node_cols,
                        point_size=0.8,
                        point_shape="circle",
                        point_shading="flat",
                    ),
                )
            else:
                shaft.points, shaft.colors = geo.polyline_segments(pts), seg_cols
                dots.points, dots.colors = pts, node_cols
            if sim.samples_mm is not None:
                hit = sim.sample_contact[f]
                cpts = sim.samples_mm[f][hit] if hit.any() else sim.samples_mm[f][:1]
                contacts = self.nodes.get("/swab/contacts")
                if contacts is None:
                    contacts = self._node(
                        "/swab/contacts",
                        scene.add_point_cloud(
                            "/swab/contacts",
                            cpts,
                            (235, 20, 20),
                            point_size=1.4,
                            point_shape="circle",
                            point_shading="flat",
                        ),
                    )
                else:
                    contacts.points = cpts
                contacts.visible = bool(hit.any())
        t = sim.trace["t"][f]
        n_contact = int(sim.contact[f].sum())
        if sim.sample_contact is not None:
            n_contact = max(n_contact, int(sim.sample_contact[f].sum()))
        self.frame_info.content = (
            f"<small>t = {t:.3f} s; contact force {sim.trace['contact_force'][f]:.4f} N; "
            f"{n_contact} point{'s' if n_contact != 1 else ''} in contact (red)</small>"
        )

    @_guarded
    def _on_timeline(self, event) -> None:
        self._draw_frame(int(event.target.value))

    @_guarded
    def _on_play(self, _event) -> None:
        if self._playing.is_set():
            self._pause()
        else:
            self._play()

    def _play(self) -> None:
        if self.sim is None:
            raise InputError("Play: run a simulation first")
        if self._frame >= len(self.sim.nodes_mm) - 1:
            self.timeline.value = 0
        self._playing.set()
        self.play_btn.label = "Pause"
        if self._player is None or not self._player.is_alive():
            self._player = threading.Thread(target=self._play_loop, name="swabsim-viewer-player", daemon=True)
            self._player.start()

    def _pause(self) -> None:
        self._playing.clear()
        if hasattr(self, "play_btn"):
            self.play_btn.label = "Play"

    def _play_loop(self) -> None:
        tick = 1.0 / 20.0
        clock = None
        while self._playing.is_set() and not self.closed:
            sim = self.sim
            if sim is None:
                break
            t = np.asarray(sim.trace["t"], float)
            if clock is None:
                clock = float(t[self._frame])
            speed = float(self.speed.value.rstrip("x"))
            clock += tick * speed
            f = int(np.searchsorted(t, clock, side="right") - 1)
            if f >= len(t) - 1:
                self.timeline.value = len(t) - 1
                break
            if f != self._frame:
                self.timeline.value = f
            time.sleep(tick)
        self._pause()

    # -------------------------------------------------------------------------------- optimise
    @_guarded
    def _on_optimise(self, _event) -> None:
        force = self._good_force()
        params = {
            **self._engine(checked("time_limit", "Time limit per run", self.opt_time.value)),
            "force": force,
            "max_evaluations": checked("max_evaluations", "Max evaluations", self.max_evals.value),
            "starts": checked("starts", "Starts", self.starts.value),
            "initial": {"start": list(self.start), "end": list(self.end)},
        }
        self._opt_live = []
        self.opt_plot.visible = True
        self.opt_plot.data = (np.array([0.0, 1.0]), np.array([np.nan, np.nan]))
        self._start_job(
            "optimize",
            params,
            self.opt_progress,
            self.opt_status,
            self.opt_btn,
            self.opt_cancel,
            done=self._show_optimum,
        )
        self.say(f"optimising at {force:g} N", "busy")

    def _opt_progress_message(self, message: str) -> None:
        m = _EVAL_RE.search(message or "")
        if not m:
            return
        k, best = int(m.group(1)), float(m.group(2))
        if self._opt_live and self._opt_live[-1][0] >= k:
            return
        self._opt_live.append((k, best))
        if len(self._opt_live) >= 2:
            k_arr, b_arr = (np.array(v, float) for v in zip(*self._opt_live))
            self.opt_plot.data = (k_arr, np.log10(np.maximum(b_arr, 1e-300)))

    def _show_optimum(self, job_id: str, _job: dict) -> None:
        s = self.api.result(job_id)
        arrays = self.api.arrays(job_id)
        obj = np.asarray(arrays.get("history_objective", []), float)
        opt = Optimum(job_id, s, np.asarray(s["start"], float), np.asarray(s["end"], float), obj)
        with self.lock:
            self.opt = opt
        if len(obj) >= 2:
            k = np.arange(1, len(obj) + 1, dtype=float)
            best = np.minimum.accumulate(np.where(np.isfinite(obj) & (obj > 0), obj, np.inf))
            self.opt_plot.data = (k, np.log10(np.where(np.isfinite(best), best, np.nan)))
        scene = self.client.scene
        s_mm, e_mm = geo.to_scene(opt.start), geo.to_scene(opt.end)
        self._node(
            "/optimum/line",
            scene.add_line_segments(
                "/optimum/line", np.array([[s_mm, e_mm]]), OPT_RGB, thickness=3.0, thickness_units="screen"
            ),
        )
        self._node(
            "/optimum/S", scene.add_icosphere("/optimum/S", radius=0.6, color=OPT_RGB, position=tuple(s_mm))
        )
        self._node(
            "/optimum/E", scene.add_icosphere("/optimum/E", radius=0.6, color=OPT_RGB, position=tuple(e_mm))
        )
        label = f"optimum: pitch {s['pitch_deg']:.1f} deg, yaw {s['yaw_deg']:.1f} deg, offset {s['offset_mm']:.1f} mm"
        self._node(
            "/optimum/label",
            scene.add_label(
                "/optimum/label",
                label,
                position=tuple(0.5 * (s_mm + e_mm) + np.array([0, 0, 4.0], np.float32)),
                font_screen_scale=0.75,
            ),
        )
        self.opt_summary.content = (
            "<table class='swabsim-optimum' style='font-size:0.85em'>"
            f"<tr><td>pitch</td><td><b>{s['pitch_deg']:.2f} deg</b></td></tr>"
            f"<tr><td>yaw</td><td><b>{s['yaw_deg']:.2f} deg</b></td></tr>"
            f"<tr><td>entry offset</td><td>{s['offset_mm']:.2f} mm</td></tr>"
            f"<tr><td>objective</td><td>{s['objective']:.4g}</td></tr>"
            f"<tr><td>reached</td><td>{'yes' if s.get('reached') else 'no'}</td></tr>"
            f"<tr><td>evaluations</td><td>{s.get('evaluations')}</td></tr></table>"
        )
        self.use_opt.visible = True
        self.say(
            f"optimum found ({s.get('evaluations')} evaluations): pitch {s['pitch_deg']:.1f} deg, "
            f"yaw {s['yaw_deg']:.1f} deg",
            "ok",
        )

    @_guarded
    def _on_use_optimum(self, _event) -> None:
        if self.opt is None:
            raise InputError("Use this path: optimise first")
        self.set_path(self.opt.start, self.opt.end)
        self.say("the optimum is now the path", "ok")

    # --------------------------------------------------------------------------------- studies
    @_guarded
    def _on_perturb(self, _event) -> None:
        params = {
            **self._engine(checked("time_limit", "Time limit per insertion", self.study_time.value)),
            "force": self._good_force(),
            "grid": checked("grid", "Grid", self.pert_grid.value),
            "span_deg": checked("span_deg", "Rotation span", self.pert_deg.value),
            "span_mm": checked("span_mm", "Translation span", self.pert_mm.value),
            "center": {"start": list(self.start), "end": list(self.end)},
        }
        self._start_job(
            "perturb", params, self.pert_progress, self.pert_status, self.pert_btn, done=self._show_perturb
        )

    def _show_perturb(self, job_id: str, job: dict) -> None:
        s = self.api.result(job_id)
        arrays = self.api.arrays(job_id)
        self.studies["perturb"] = {
            "job_id": job_id,
            "summary": s,
            "figures": job.get("result", {}).get("figures", []),
        }
        for h in self.pert_panels:
            h.remove()
        self.pert_panels = []
        gui = self.client.gui
        with self.pert_folder:
            for mode, info in s["modes"].items():
                if plotly_available():
                    fig = contour_figure(
                        mode,
                        arrays[f"{mode}_x"],
                        arrays[f"{mode}_y"],
                        arrays[f"{mode}_objective"],
                        arrays[f"{mode}_reached"],
                        info.get("unit", ""),
                    )
                    self.pert_panels.append(gui.add_plotly(fig, aspect=1.3))
                else:
                    self.pert_panels.append(self._png_panel(job_id, f"contour_{mode}"))
        self.say(f"perturbation {job_id[:8]}: three contour panels", "ok")

    def _png_panel(self, job_id: str, name: str):
        from PIL import Image

        img = np.asarray(Image.open(io.BytesIO(self.api.figure(job_id, name))).convert("RGB"))
        return self.client.gui.add_image(img, label=name, format="png")

    @_guarded
    def _on_sweep(self, _event) -> None:
        params = {
            **self._engine(checked("time_limit", "Time limit per insertion", self.study_time.value)),
            "samples": checked("samples", "Samples", self.sweep_samples.value),
            "bins": checked("bins", "Bins", self.sweep_bins.value),
            "force_min": 0.001,
            "force_max": 0.2,
        }
        self._start_job(
            "sweep", params, self.sweep_progress, self.sweep_status, self.sweep_btn, done=self._show_sweep
        )

    def _show_sweep(self, job_id: str, job: dict) -> None:
        s = self.api.result(job_id)
        self.studies["sweep"] = {
            "job_id": job_id,
            "summary": s,
            "figures": job.get("result", {}).get("figures", []),
        }
        for h in self.sweep_panels:
            h.remove()
        self.sweep_panels = []
        gui = self.client.gui
        with self.sweep_folder:
            if plotly_available():
                self.sweep_panels.append(gui.add_plotly(sweep_success_figure(s["bins"]), aspect=1.3))
                self.sweep_panels.append(gui.add_plotly(sweep_force_box_figure(s["bins"]), aspect=1.3))
            else:
                self.sweep_panels += [
                    self._png_panel(job_id, "success_rate"),
                    self._png_panel(job_id, "contact_force"),
                ]
            self.sweep_panels.append(
                gui.add_html(
                    f"<small>overall success {s['success_rate'] * 100:.0f} % of {s['samples']}; plateau "
                    f"{(s.get('plateau_success_rate') or 0) * 100:.0f} %; 90 % of plateau at "
                    f"{s.get('force_at_90pct_plateau_N') or float('nan'):.3f} N</small>"
                )
            )
        self.say(f"sweep {job_id[:8]}: {s['samples']} insertions", "ok")

    @_guarded
    def _on_spans(self, _event) -> None:
        thresholds = parse_list("Force bounds", self.spans_thresholds.value, 0.001, 1.0, "N")
        params = {
            **self._engine(checked("time_limit", "Time limit per insertion", self.study_time.value)),
            "samples": checked("samples", "Samples", self.spans_samples.value),
            "thresholds": thresholds,
        }
        if self.opt is not None:
            params["optimized"] = [{"start": list(self.opt.start), "end": list(self.opt.end)}]
        self._start_job(
            "spans", params, self.spans_progress, self.spans_status, self.spans_btn, done=self._show_spans
        )

    def _show_spans(self, job_id: str, job: dict) -> None:
        import trimesh

        s = self.api.result(job_id)
        self.studies["spans"] = {
            "job_id": job_id,
            "summary": s,
            "figures": job.get("result", {}).get("figures", []),
        }
        self._remove("/spans")
        scene = self.client.scene
        drawn = []
        for span in s.get("spans", []):
            if not span.get("file"):
                continue
            m = trimesh.load(io.BytesIO(self.api.file(job_id, span["file"])), file_type="stl", force="mesh")
            colour = tuple(int(span.get("color", "#888888").lstrip("#")[i : i + 2], 16) for i in (0, 2, 4))
            name = f"/spans/{span['name']}"
            self._node(
                name,
                scene.add_mesh_simple(
                    name,
                    geo.to_scene(m.vertices),
                    np.asarray(m.faces, np.uint32),
                    color=colour,
                    opacity=0.3,
                    side="double",
                    cast_shadow=False,
                    receive_shadow=False,
                    visible=self.show_spans.value,
                ),
            )
            drawn.append(f"{span['name']} ({span['lines']} lines)")
        text = ", ".join(drawn) if drawn else "no successful insertions below the bounds: no hull"
        self.spans_status.content = f"<small>hulls: {html.escape(text)}</small>"
        self.say(f"spans {job_id[:8]}: {text}", "ok")

    # ---------------------------------------------------------------------------------- export
    def _download(self, name: str, data: bytes) -> None:
        self.last_export[name] = len(data)
        self.client.send_file_download(name, data, save_immediately=True)

    @_guarded
    def _on_export_trajectory(self, _event) -> None:
        sim = self.sim
        if sim is None:
            raise InputError("Trajectory: run a simulation first (the profile is the simulated one)")
        data = trajectory_json(self.anatomy, self.meta, sim.summary, sim.trace, sim.path, sim.job_id)
        self._download("swabsim_trajectory.json", data)
        self.exp_status.content = f"<small>swabsim_trajectory.json ({len(data):,} bytes)</small>"

    @_guarded
    def _on_export_figures(self, _event) -> None:
        files: list[tuple[str, bytes]] = []
        if self.sim is not None:
            tr = self.sim.trace
            files.append(
                (
                    "simulation_history.png",
                    time_history_png(
                        tr["t"],
                        tr["energy"],
                        tr["contact_force"],
                        f"{self.anatomy}, {self.sim.summary['force_N']:g} N",
                    ),
                )
            )
        if self.opt is not None:
            files.append(
                ("optimize_history.png", objective_history_png(self.opt.objective, "objective history"))
            )
        for kind, st in self.studies.items():
            for name in st.get("figures", []):
                files.append((f"{kind}_{name}.png", self.api.figure(st["job_id"], name)))
        if not files:
            raise InputError("Figures: nothing to export yet (run a simulation, an optimisation or a study)")
        for name, data in files:
            self._download(name, data)
        self.exp_status.content = "<small>" + ", ".join(html.escape(n) for n, _ in files) + "</small>"

    @_guarded
    def _on_export_recording(self, _event) -> None:
        sim = self.sim
        if sim is None:
            raise InputError("Recording: run a simulation first")
        self.exp_status.content = "<small>recording the playback...</small>"
        speed = float(self.speed.value.rstrip("x"))
        data = playback_recording(self.meta, sim.trace, self.mesh, speed=speed)
        self._download("swabsim_playback.viser", data)
        self.exp_status.content = (
            f"<small>swabsim_playback.viser ({len(data):,} bytes; play it with "
            "viser's static viewer, see docs/viewer.md)</small>"
        )

    # --------------------------------------------------------------------------------- helpers
    def _clear_results(self) -> None:
        self._remove("/swab", "/optimum", "/spans")
        if hasattr(self, "playback"):
            self.playback.visible = False
            self.plots.visible = False
            self.sim_summary.content = ""
            self.opt_summary.content = ""
            self.use_opt.visible = False
            self.opt_plot.visible = False
            for h in self.pert_panels + self.sweep_panels:
                h.remove()
            self.pert_panels, self.sweep_panels = [], []

    def close(self) -> None:
        """The tab went away: stop its threads and cancel its running jobs."""
        self.closed = True
        self._playing.clear()
        self._clearance_worker.stop()
        self._drag_worker.stop()
        for r in self.jobs.values():
            if r.running:
                r.cancel()
        self.api.close()
