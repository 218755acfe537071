"""The Path tab: the insertion line from S (nostril ellipse) to E (target ellipse), picked by clicking
or dragging in the scene or typed as clinical angles or coordinates, and its rigid-line clearance.

Every change goes through ``POST /paths/resolve`` (which refuses a line off the ellipses), then the
inputs, the line, the markers and the gizmos follow, and the clearance is asked for in the background
(latest request wins, so dragging never queues stale work).
"""

from __future__ import annotations

import html

import numpy as np
from swabsim.client import ApiError

from . import _geometry as geo
from ._jobs import LatestWorker, api_message
from ._panel import Panel, from_user, guarded
from ._validate import InputError, parse_vec3_mm

__all__ = ["PathPanel"]


class PathPanel(Panel):
    """The path inputs and the scene's line, markers and gizmos."""

    def build(self) -> None:
        gui = self.gui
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
        self.s_text = gui.add_text("S (mm)", "0, 0, 0", hint="start on the nostril ellipse: x, y, z in mm")
        self.e_text = gui.add_text("E (mm)", "0, 0, 0", hint="end on the target ellipse: x, y, z in mm")
        self.path_info = gui.add_html("")
        self.clearance_html = gui.add_html("")
        self.reset_btn = gui.add_button("Reset to the ellipse centres")
        self.pitch.on_update(self._on_angles)
        self.yaw.on_update(self._on_angles)
        self.offset.on_update(self._on_offset)
        self.s_text.on_update(self._on_point_text)
        self.e_text.on_update(self._on_point_text)
        self.reset_btn.on_click(self._on_reset)
        self.clearance_worker = LatestWorker(self._compute_clearance, "swabsim-viewer-clearance")
        self.drag_worker = LatestWorker(self._drag, "swabsim-viewer-drag")

    def stop(self) -> None:
        self.clearance_worker.stop()
        self.drag_worker.stop()

    # ---------------------------------------------------------------------------------- path
    def set_path(self, start, end, info: dict | None = None) -> dict:
        """Make (start, end) m the tab's path: resolve it on the API (refused with a message when
        not on the ellipses), sync the clinical inputs, redraw and ask for its clearance."""
        st = self.state
        start, end = np.asarray(start, float), np.asarray(end, float)
        if info is None:
            info = self.api.resolve_path(st.anatomy, start, end=end)
        with st.lock:
            st.start, st.end, st.path = np.asarray(info["start"]), np.asarray(info["end"]), info
        self.restore_inputs()
        frac = info.get("offset_fraction_to_ala")
        self.path_info.content = (
            f"<small>length {info['length_m'] * 1e3:.1f} mm"
            + (f"; entry {frac * 100:.0f} % of the way columella to ala" if frac is not None else "")
            + "</small>"
        )
        self.draw_line(st.start, st.end, None)
        for which, p in (("S", st.start), ("E", st.end)):
            g = self.scene.get(f"/path/gizmo_{which}")
            if g is not None:
                g.position = tuple(geo.to_scene(p))
        self.clearance_html.content = "<small>clearance: computing...</small>"
        self.clearance_worker.submit((st.anatomy, tuple(st.start), tuple(st.end)))
        return info

    def restore_inputs(self) -> None:
        """Show the current (valid) path in the inputs (also after a refusal)."""
        st = self.state
        info = st.path
        if not info:
            return
        self.pitch.value = round(float(info["pitch_deg"]), 3)
        self.yaw.value = round(float(info["yaw_deg"]), 3)
        self.offset.value = round(float(info["offset_mm"]), 3)
        self.s_text.value = ", ".join(f"{x * 1e3:.2f}" for x in st.start)
        self.e_text.value = ", ".join(f"{x * 1e3:.2f}" for x in st.end)

    def draw_line(self, start, end, clearance: dict | None, n: int = 80) -> None:
        """The line S-E coloured by its clearance (grey while unknown), stretches in tissue red."""
        s_mm, e_mm = geo.to_scene(start), geo.to_scene(end)
        seg = geo.polyline_segments(np.linspace(s_mm, e_mm, n + 1))
        base = geo.clearance_colour(None if clearance is None else clearance.get("clearance_m"))
        cols = np.tile(np.array(base, np.uint8), (n, 2, 1))
        if clearance and clearance.get("contact_intervals_m"):
            length = float(np.linalg.norm(np.asarray(end) - np.asarray(start)))
            mid = (np.arange(n) + 0.5) / n * length
            for a, b in clearance["contact_intervals_m"]:
                cols[(mid >= a) & (mid <= b)] = geo.CLEAR_RED
        h = self.scene.get("/path/line")
        if h is None:
            self.scene.put(
                "/path/line",
                self.client.scene.add_line_segments(
                    "/path/line", seg, cols, thickness=4.0, thickness_units="screen"
                ),
            )
        else:
            h.points, h.colors = seg, cols
        self.scene["/path/S"].position = tuple(s_mm)
        self.scene["/path/E"].position = tuple(e_mm)

    def _compute_clearance(self, request) -> None:
        anatomy, start, end = request
        st = self.state
        try:
            out = self.api.clearance(anatomy, start, end)
        except Exception as exc:
            if not self.session.closed:
                self.clearance_html.content = (
                    f"<small>clearance unavailable: {html.escape(api_message(exc))}</small>"
                )
            return
        with st.lock:
            if anatomy == st.anatomy and np.allclose(start, st.start) and np.allclose(end, st.end):
                st.clearance = out
        if self.session.closed:
            return
        self.draw_line(start, end, out)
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

    # ------------------------------------------------------------------------- scene picking
    @guarded
    def on_scene_click(self, event) -> None:
        """A click anywhere: cast the ray on both ellipses' planes (on the server) and take the
        ellipse it lands in (the nearer one if both); the point is projected into that ellipse."""
        st = self.state
        origin = geo.from_scene(event.ray_origin)
        direction = np.asarray(event.ray_direction, float)
        hits = []
        for key in ("nostril", "target"):
            try:
                p = self.api.pick(st.anatomy, origin, direction, ellipse=key)
            except ApiError:
                continue  # parallel to that plane, or pointing away from it
            raw = geo.ellipse_radius(st.meta[key], p["hit"])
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
            info = self.set_path(point, st.end)
            self.say(
                f"S picked: pitch {info['pitch_deg']:.1f} deg, yaw {info['yaw_deg']:.1f} deg, "
                f"offset {info['offset_mm']:.1f} mm",
                "ok",
            )
        else:
            info = self.set_path(st.start, point)
            self.say(f"E picked: pitch {info['pitch_deg']:.1f} deg, yaw {info['yaw_deg']:.1f} deg", "ok")

    def _project(self, key: str, p_m: np.ndarray) -> np.ndarray:
        """Project a point onto an ellipse on the server: a ray along the plane normal."""
        ell = self.state.meta[key]
        n = np.asarray(ell["normal"], float)
        side = float((np.asarray(ell["center"], float) - p_m) @ n)
        out = self.api.pick(self.state.anatomy, p_m, n if side >= 0 else -n, ellipse=key)
        return np.asarray(out["point"], float)

    def on_gizmo(self, which: str, event) -> None:
        self.drag_worker.submit((which, np.asarray(event.target.position, float), event.phase))

    def _drag(self, request) -> None:
        which, pos_mm, phase = request
        st = self.state
        try:
            p = self._project("nostril" if which == "S" else "target", geo.from_scene(pos_mm))
            start, end = (p, st.end) if which == "S" else (st.start, p)
            if phase == "end":
                self.set_path(start, end)
                return
            self.draw_line(start, end, None)
            self.clearance_worker.submit((st.anatomy, tuple(start), tuple(end)))
        except Exception as exc:
            self.say(f"dragging {which}: {api_message(exc)}", "error")

    # --------------------------------------------------------------------------------- inputs
    @guarded
    def _on_angles(self, event) -> None:
        if not from_user(event):
            return
        try:
            pitch = self.check("pitch", "Pitch", self.pitch.value)
            yaw = self.check("yaw", "Yaw", self.yaw.value)
            info = self.api.resolve_path(self.state.anatomy, self.state.start, pitch_deg=pitch, yaw_deg=yaw)
        except (InputError, ApiError):
            self.restore_inputs()
            raise
        self.set_path(info["start"], info["end"], info)
        self.say(f"path set from pitch {pitch:g} deg, yaw {yaw:g} deg", "ok")

    @guarded
    def _on_offset(self, event) -> None:
        if not from_user(event):
            return
        st = self.state
        try:
            off = self.check("offset", "Entry offset", self.offset.value) / geo.MM
            col = np.asarray(st.meta.get("columella", st.meta["nostril"]["center"]), float)
            ala = np.asarray(st.meta.get("ala", col), float)
            d = st.start - col
            if np.linalg.norm(d) < 1e-6:
                d = ala - col
            if np.linalg.norm(d) < 1e-9:
                raise InputError("Entry offset: this anatomy has no columella-ala direction")
            info = self.api.resolve_path(
                st.anatomy,
                col + off * d / np.linalg.norm(d),
                pitch_deg=float(st.path.get("pitch_deg", 0.0)),
                yaw_deg=float(st.path.get("yaw_deg", 0.0)),
            )
        except (InputError, ApiError):
            self.restore_inputs()
            raise
        self.set_path(info["start"], info["end"], info)
        self.say(f"entry moved to {off * 1e3:g} mm from the columella (angles kept)", "ok")

    @guarded
    def _on_point_text(self, event) -> None:
        if not from_user(event):
            return
        try:
            self.set_path(parse_vec3_mm("S", self.s_text.value), parse_vec3_mm("E", self.e_text.value))
        except (InputError, ApiError):
            self.restore_inputs()
            raise
        self.say("path set from the coordinates", "ok")

    @guarded
    def _on_reset(self, _event) -> None:
        meta = self.state.meta
        self.set_path(np.asarray(meta["nostril"]["center"]), np.asarray(meta["target"]["center"]))
        self.say("path reset to the ellipse centres", "ok")
