"""The playback of a simulation (in the Simulate tab): a frame slider, Play / Pause, the speed, the
colouring (bending strain or curvature), and the swab drawn at the chosen frame with its contact
points in red.
"""

from __future__ import annotations

import html
import threading
import time

import numpy as np

from . import _geometry as geo
from ._panel import Panel, guarded
from ._validate import InputError

__all__ = ["SPEEDS", "PlaybackPanel"]

SPEEDS = ("0.1x", "0.25x", "0.5x", "1x", "2x")
CONTACT_RGB = (235, 20, 20)
ESCAPED_RGB = (220, 0, 0)


class PlaybackPanel(Panel):
    """The *Playback* folder and the swab in the scene."""

    def build(self) -> None:
        gui = self.gui
        self.folder = gui.add_folder("Playback", visible=False)
        with self.folder:
            self.timeline = gui.add_slider("Frame", 0, 1, 1, 0)
            self.play_btn = gui.add_button("Play")
            self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="0.25x")
            self.colour_by = gui.add_dropdown("Colour by", ("bending strain", "curvature"))
            self.frame_info = gui.add_html("")
            self.legend = gui.add_html("")
        self._playing = threading.Event()
        self._player: threading.Thread | None = None
        self.timeline.on_update(self._on_timeline)
        self.play_btn.on_click(self._on_play)
        self.colour_by.on_update(lambda _: self.draw_frame(self.state.frame))

    @property
    def speed_factor(self) -> float:
        return float(self.speed.value.rstrip("x"))

    def show(self, frames: int, legend: str) -> None:
        """A new simulation (``state.sim``) of ``frames`` frames: show its first frame."""
        self.timeline.max = max(frames - 1, 1)
        self.timeline.value = 0
        self.folder.visible = True
        self.legend.content = f"<small>{html.escape(legend)}</small>"
        self.draw_frame(0)

    def draw_frame(self, frame: int) -> None:
        sim = self.state.sim
        if sim is None:
            return
        f = int(min(max(frame, 0), len(sim.nodes_mm) - 1))
        self.state.frame = f
        pts = sim.nodes_mm[f]
        if self.colour_by.value == "curvature":
            values, vmax = sim.curvature[f], float(np.percentile(sim.curvature, 99)) or 1.0
        else:
            values, vmax = sim.strain[f], float(np.percentile(sim.strain, 99)) or 1e-6
        escaped = bool(sim.summary.get("escaped"))
        if escaped:  # a run that left the airway is drawn as such: the whole swab red, labelled
            seg_cols = np.tile(np.array(ESCAPED_RGB, np.uint8), (len(pts) - 1, 2, 1))
        else:
            seg_cols = np.repeat(geo.colormap(0.5 * (values[1:] + values[:-1]), vmax)[:, None, :], 2, axis=1)
        node_cols = np.where(
            sim.contact[f][:, None], np.array([230, 20, 20], np.uint8), np.array([60, 60, 60], np.uint8)
        )
        scene, put = self.client.scene, self.scene.put
        with self.client.atomic():
            shaft, dots = self.scene.get("/swab/shaft"), self.scene.get("/swab/nodes")
            if shaft is None:
                put(
                    "/swab/shaft",
                    scene.add_line_segments(
                        "/swab/shaft",
                        geo.polyline_segments(pts),
                        seg_cols,
                        thickness=5.0,
                        thickness_units="screen",
                    ),
                )
                put(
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
            if escaped:
                self._draw_escape_label(sim, pts)
            if sim.samples_mm is not None:
                hit = sim.sample_contact[f]
                cpts = sim.samples_mm[f][hit] if hit.any() else sim.samples_mm[f][:1]
                contacts = self.scene.get("/swab/contacts")
                if contacts is None:
                    contacts = put(
                        "/swab/contacts",
                        scene.add_point_cloud(
                            "/swab/contacts",
                            cpts,
                            CONTACT_RGB,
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

    def _draw_escape_label(self, sim, pts: np.ndarray) -> None:
        """The label of an escaped run, at the swab's tip."""
        reason = sim.summary.get("escape_reason") or "a point of the swab left the airway"
        label = self.scene.get("/swab/escaped")
        if label is None:
            self.scene.put(
                "/swab/escaped",
                self.client.scene.add_label(
                    "/swab/escaped",
                    f"ESCAPED: {reason}",
                    position=tuple(pts[-1]),
                    font_screen_scale=0.8,
                    anchor="bottom-center",
                ),
            )
        else:
            label.position = tuple(pts[-1])

    @guarded
    def _on_timeline(self, event) -> None:
        self.draw_frame(int(event.target.value))

    @guarded
    def _on_play(self, _event) -> None:
        if self._playing.is_set():
            self.pause()
        else:
            self.play()

    def play(self) -> None:
        sim = self.state.sim
        if sim is None:
            raise InputError("Play: run a simulation first")
        if self.state.frame >= len(sim.nodes_mm) - 1:
            self.timeline.value = 0
        self._playing.set()
        self.play_btn.label = "Pause"
        if self._player is None or not self._player.is_alive():
            self._player = threading.Thread(target=self._play_loop, name="swabsim-viewer-player", daemon=True)
            self._player.start()

    def pause(self) -> None:
        self._playing.clear()
        self.play_btn.label = "Play"

    def stop(self) -> None:
        self._playing.clear()

    def _play_loop(self) -> None:
        tick = 1.0 / 20.0
        clock = None
        while self._playing.is_set() and not self.session.closed:
            sim = self.state.sim
            if sim is None:
                break
            t = np.asarray(sim.trace["t"], float)
            if clock is None:
                clock = float(t[self.state.frame])
            clock += tick * self.speed_factor
            f = int(np.searchsorted(t, clock, side="right") - 1)
            if f >= len(t) - 1:
                self.timeline.value = len(t) - 1
                break
            if f != self.state.frame:
                self.timeline.value = f
            time.sleep(tick)
        self.pause()
