"""The anatomy in the scene and the *Display* folder (in the Path tab): the tissue mesh (opacity,
clip / section), the nostril and target ellipses, the palate and septum planes, the mm grid, axes and
scale bar, and the path markers and gizmos (whose callbacks belong to the path panel).
"""

from __future__ import annotations

import functools
import logging

import numpy as np
import trimesh

from . import _geometry as geo
from ._panel import Panel, from_user, guarded

__all__ = ["CLIP_MODES", "CUT_RGB", "END_RGB", "MESH_RGB", "START_RGB", "DisplayPanel"]

log = logging.getLogger(__name__)

MESH_RGB = (232, 176, 164)
START_RGB = (30, 110, 255)
END_RGB = (255, 130, 0)
CUT_RGB = (180, 20, 20)
CLIP_MODES = ("none", "sagittal (y)", "axial (z)", "coronal (x)")


class DisplayPanel(Panel):
    """The anatomy's scene objects and their display toggles."""

    def build(self) -> None:
        gui = self.gui
        with gui.add_folder("Display", expand_by_default=False):
            self.show_mesh = gui.add_checkbox("Mesh", True)
            self.opacity = gui.add_slider("Mesh opacity", 0.05, 1.0, 0.05, 0.3)
            self.clip_mode = gui.add_dropdown("Clip / section", CLIP_MODES, initial_value="none")
            self.clip_pos = gui.add_number("Clip at (mm)", 0.0, step=0.5)
            self.show_palate = gui.add_checkbox("Palate plane", True)
            self.show_septum = gui.add_checkbox("Septum plane", True)
            self.show_gizmos = gui.add_checkbox("Gizmos", True)
            self.show_grid = gui.add_checkbox("mm grid and axes", True)
        for h in (self.show_mesh, self.opacity, self.clip_mode, self.clip_pos):
            h.on_update(self._on_mesh_display)
        for h in (self.show_palate, self.show_septum, self.show_gizmos, self.show_grid):
            h.on_update(self.on_toggles)

    # ------------------------------------------------------------------------------- drawing
    def set_camera(self) -> None:
        position, look, up = geo.camera_pose(self.state.meta)
        cam = self.client.camera
        cam.up_direction = tuple(up)
        cam.position = tuple(position)
        cam.look_at = tuple(look)

    def draw_anatomy(self, on_gizmo) -> None:
        """Draw the anatomy of the state afresh; ``on_gizmo(which, event)`` handles the S/E gizmos."""
        self.scene.remove("/anatomy", "/path", "/swab", "/optimum", "/spans")
        meta = self.state.meta
        s_c = np.asarray(meta["nostril"]["center"], float)
        e_c = np.asarray(meta["target"]["center"], float)
        centre = 0.5 * (s_c + e_c)
        size = max(float(np.linalg.norm(e_c - s_c)), 0.02)
        if self.state.mesh is not None:
            lo, hi = self.state.mesh[0].min(axis=0), self.state.mesh[0].max(axis=0)
            centre, size = 0.5 * (lo + hi), float(np.max(hi - lo))
        self.draw_mesh()
        self._draw_ellipses(meta)
        self._draw_planes(meta, centre, 0.55 * size)
        self._draw_grid(meta, centre, size, s_c)
        self._draw_markers(on_gizmo)

    def _draw_ellipses(self, meta: dict) -> None:
        scene, put = self.client.scene, self.scene.put
        for key, label, rgb in (("nostril", "S nostril", START_RGB), ("target", "E target", END_RGB)):
            ell = meta[key]
            rim = geo.to_scene(geo.ellipse_outline(ell))
            name = f"/anatomy/{key}"
            put(
                f"{name}/rim",
                scene.add_line_segments(
                    f"{name}/rim",
                    geo.polyline_segments(np.vstack([rim, rim[:1]])),
                    rgb,
                    thickness=3.0,
                    thickness_units="screen",
                ),
            )
            self._translucent(f"{name}/disk", *geo.ellipse_disk(ell), rgb, opacity=0.35)
            up = np.asarray(meta.get("palate_plane", {}).get("normal", (0.0, 0.0, 1.0)), float)
            top = np.asarray(ell["center"], float) + up * (max(ell["semi_axes"]) + 4e-3)
            put(
                f"{name}/label",
                scene.add_label(
                    f"{name}/label",
                    label,
                    position=tuple(geo.to_scene(top)),
                    font_screen_scale=0.8,
                    anchor="bottom-center",
                ),
            )

    def _draw_planes(self, meta: dict, centre: np.ndarray, half: float) -> None:
        for key, rgb in (("palate_plane", (90, 180, 90)), ("septum_plane", (150, 110, 210))):
            plane = meta.get(key)
            if not plane:
                continue
            v, f = geo.plane_quad(plane["point"], plane["normal"], centre, half)
            shown = (self.show_palate if key == "palate_plane" else self.show_septum).value
            self._translucent(f"/anatomy/{key}", v, f, rgb, opacity=0.18, visible=shown)

    def _translucent(self, name: str, v, f, rgb, opacity: float, visible: bool = True) -> None:
        """A see-through surface seen from both sides, casting no shadow: vertices (V, 3) m, faces (F, 3)."""
        self.scene.put(
            name,
            self.client.scene.add_mesh_simple(
                name,
                geo.to_scene(v),
                f.astype(np.uint32),
                color=rgb,
                opacity=opacity,
                side="double",
                cast_shadow=False,
                receive_shadow=False,
                visible=visible,
            ),
        )

    def _draw_grid(self, meta: dict, centre: np.ndarray, size: float, origin: np.ndarray) -> None:
        """A mm grid (5 mm cells, 10 mm sections) on the palate plane, 10 mm axes, a scale bar."""
        scene, put, shown = self.client.scene, self.scene.put, self.show_grid.value
        floor = np.asarray(meta.get("palate_plane", {}).get("point", centre), float)
        extent_mm = float(np.ceil(size * geo.MM / 10.0) * 10.0 + 20.0)
        grid_at = geo.to_scene([centre[0], centre[1], floor[2]])
        put(
            "/anatomy/grid",
            scene.add_grid(
                "/anatomy/grid",
                extent_mm,
                extent_mm,
                plane="xy",
                cell_size=5.0,
                section_size=10.0,
                position=tuple(grid_at),
                visible=shown,
                shadow_opacity=0.0,
            ),
        )
        put(
            "/anatomy/axes",
            scene.add_frame(
                "/anatomy/axes",
                axes_length=10.0,
                axes_radius=0.25,
                origin_radius=0.6,
                position=tuple(geo.to_scene(origin)),
                visible=shown,
            ),
        )
        bar0 = grid_at + np.array([-extent_mm / 2 + 5, -extent_mm / 2 + 5, 0.0], np.float32)
        bar = np.array([[bar0, bar0 + np.array([10.0, 0, 0], np.float32)]])
        put(
            "/anatomy/scalebar",
            scene.add_line_segments(
                "/anatomy/scalebar", bar, (20, 20, 20), thickness=4.0, thickness_units="screen", visible=shown
            ),
        )
        put(
            "/anatomy/scalebar_label",
            scene.add_label(
                "/anatomy/scalebar_label",
                "10 mm",
                position=tuple(bar0 + np.array([0, -3.0, 0], np.float32)),
                font_screen_scale=0.7,
                visible=shown,
            ),
        )

    def _draw_markers(self, on_gizmo) -> None:
        scene, put = self.client.scene, self.scene.put
        put("/path/S", scene.add_icosphere("/path/S", radius=0.7, color=START_RGB, cast_shadow=False))
        put("/path/E", scene.add_icosphere("/path/E", radius=0.7, color=END_RGB, cast_shadow=False))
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
            g.on_update(functools.partial(on_gizmo, which))
            put(f"/path/gizmo_{which}", g)

    def draw_mesh(self) -> None:
        """The tissue mesh, clipped (with its red section outline) when a clip plane is chosen."""
        self.scene.remove("/anatomy/mesh", "/anatomy/section")
        if self.state.mesh is None:
            return
        scene = self.client.scene
        v, f = self.state.mesh
        mode = self.clip_mode.value
        keep = np.ones(len(f), bool)
        if mode != "none":
            axis = {"sagittal (y)": 1, "axial (z)": 2, "coronal (x)": 0}[mode]
            at = self.check("clip", "Clip at", self.clip_pos.value) / geo.MM
            keep = v[f].mean(axis=1)[:, axis] <= at
            try:
                normal = np.eye(3)[axis]
                origin = np.zeros(3)
                origin[axis] = at
                segs = trimesh.intersections.mesh_plane(trimesh.Trimesh(v, f, process=False), normal, origin)
                if len(segs):
                    self.scene.put(
                        "/anatomy/section",
                        scene.add_line_segments(
                            "/anatomy/section",
                            geo.to_scene(segs),
                            CUT_RGB,
                            thickness=2.5,
                            thickness_units="screen",
                        ),
                    )
            except Exception as exc:
                log.info("section: %s", exc)
        if keep.any():
            self.scene.put(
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

    # ------------------------------------------------------------------------------ callbacks
    @guarded
    def _on_mesh_display(self, event) -> None:
        if not from_user(event):
            return
        if event.target is self.opacity:
            op = self.check("opacity", "Mesh opacity", self.opacity.value)
            if "/anatomy/mesh" in self.scene:
                self.scene["/anatomy/mesh"].opacity = op
            return
        if event.target is self.show_mesh:
            self.scene.set_visible("/anatomy/mesh", self.show_mesh.value)
            return
        self.draw_mesh()

    @guarded
    def on_toggles(self, _event=None) -> None:
        """Apply the visibility toggles (planes, gizmos, grid; the studies' hulls)."""
        for name, v in {
            "/anatomy/palate_plane": self.show_palate.value,
            "/anatomy/septum_plane": self.show_septum.value,
            "/path/gizmo_S": self.show_gizmos.value,
            "/path/gizmo_E": self.show_gizmos.value,
            "/anatomy/grid": self.show_grid.value,
            "/anatomy/axes": self.show_grid.value,
            "/anatomy/scalebar": self.show_grid.value,
            "/anatomy/scalebar_label": self.show_grid.value,
        }.items():
            self.scene.set_visible(name, v)
        show_spans = self.session.studies.show_spans.value
        for h in self.scene.under("/spans/"):
            h.visible = show_spans
