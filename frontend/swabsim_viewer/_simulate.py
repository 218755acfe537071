"""The Simulate tab: the insertion force and time limit, **Run** (a ``simulate`` job) and **Cancel**,
the result summary, the energy and contact-force charts, and the playback (:mod:`._playback`).
"""

from __future__ import annotations

import html

import numpy as np

from . import _geometry as geo
from ._export import strain_legend
from ._panel import JobControls, Panel, guarded
from ._playback import PlaybackPanel
from ._plots import force_depth_figure, uplot_series
from ._state import Simulation

__all__ = ["SimulatePanel"]


class SimulatePanel(Panel):
    """The simulate inputs and results; the force set here is used by every job of the tab."""

    def build(self) -> None:
        gui = self.gui
        lim, d = self.limits, self.limits.default
        low, high = lim["force"].shown
        self.force = gui.add_slider(
            "Force (N)", low, high, 0.001, d("simulate.force"), hint=self.hint("force", "insertion force")
        )
        self.time_limit = gui.add_number(
            "Time limit (s)", d("simulate.time_limit"), step=0.5, hint=self.hint("time_limit")
        )
        self.job = JobControls(self, "simulate", "Run", color="green", cancel=True)
        self.summary = gui.add_html("")
        self.playback = PlaybackPanel(self.session)
        self.playback.build()
        self.plots = gui.add_folder("Plots", visible=False)
        self.energy_plot = None
        self.grasp_plot = None
        self.force_plot = None
        self.job.button.on_click(self._on_run)
        self.watch(self.force, "force", "Force")
        self.watch(self.time_limit, "time_limit", "Time limit")

    def good_force(self) -> float:
        """The force (N) of the slider, checked."""
        return self.check("force", "Force", self.force.value)

    def clear(self) -> None:
        self.playback.folder.visible = False
        self.plots.visible = False
        self.summary.content = ""

    @guarded
    def _on_run(self, _event) -> None:
        st = self.state
        force = self.good_force()
        tl = self.check("time_limit", "Time limit", self.time_limit.value)
        params = {
            **self.session.job_params("simulate", tl),
            "start": list(st.start),
            "end": list(st.end),
            "force": force,
        }
        path = dict(st.path)
        self.playback.pause()
        self.job.run(params, done=lambda job_id, job: self.show(job_id, path))
        self.say(f"simulating at {force:g} N", "busy")

    def show(self, job_id: str, path: dict | None = None) -> None:
        """Fetch a finished simulation's summary and trace and show them."""
        summary = self.api.result(job_id)
        trace = self.api.trace(job_id)
        sim = _simulation(job_id, summary, trace, path)
        with self.state.lock:
            self.state.sim = sim
        self.summary.content = _summary_html(summary)
        t = np.asarray(trace["t"], float)
        energy_uj = np.asarray(trace["energy"], float) * 1e6
        cforce = np.asarray(trace["contact_force"], float)
        gui = self.gui
        if self.energy_plot is None:
            with self.plots:
                self.energy_plot = gui.add_uplot(
                    (t, energy_uj),
                    uplot_series("t (s)", ("strain energy (uJ)", "#2a7fbf")),
                    title="strain energy vs time",
                    scales={"x": {"time": False, "auto": True}},
                    aspect=1.8,
                )
                # beside it: the grasp force against depth, as the robot's force sensor sees it
                self.grasp_plot = gui.add_plotly(
                    force_depth_figure(t, _force_depth(trace), summary), aspect=1.6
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
            self.grasp_plot.figure = force_depth_figure(t, _force_depth(trace), summary)
            self.force_plot.data = (t, cforce)
        self.plots.visible = True
        self.scene.remove("/swab/escaped")
        _, label = strain_legend(trace)
        self.playback.show(len(t), f"{label}; contact nodes red")
        reached = summary.get("reached")
        if summary.get("escaped"):
            reason = summary.get("escape_reason") or "a point of the swab left the airway"
            self.say(f"simulation {job_id[:8]} ESCAPED: {reason}", "error")
        else:
            self.say(f"simulation {job_id[:8]}: {'reached' if reached else 'did not reach'} the target", "ok")


def _force_depth(trace: dict) -> np.ndarray:
    """(F, 2) depth m, grasp force N of the trace (nan when the server sends none)."""
    fd = trace.get("force_depth")
    if fd is None:
        return np.full((len(trace["t"]), 2), np.nan)
    return np.array(fd, dtype=float).reshape(-1, 2)


def _simulation(job_id: str, summary: dict, trace: dict, path: dict | None) -> Simulation:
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
    return sim


def _summary_html(s: dict) -> str:
    """The result table of a simulation. ``max_compression_mm``, ``escaped`` and ``escape_reason``
    are shown when the API returns them (an older server does not): an escaped run gets a red row
    with its one-line reason first."""
    reached = s.get("reached")
    nan = float("nan")
    rows = []
    if s.get("escaped"):
        reason = html.escape(str(s.get("escape_reason") or "a point of the swab left the airway"))
        rows.append(
            "<tr class='swabsim-escaped' style='color:#c01818'><td><b>&#9888; escaped</b></td>"
            f"<td><b>{reason}</b></td></tr>"
        )
    rows.append(
        f"<tr><td>reached</td><td><b style='color:{'#17803a' if reached else '#c01818'}'>"
        f"{'yes' if reached else 'no'}</b>"
        + (f" at {s['time_to_reach_s']:.2f} s" if s.get("time_to_reach_s") is not None else "")
        + "</td></tr>"
    )
    rows += [
        f"<tr><td>mean strain energy</td><td>{s.get('mean_strain_energy_J', nan) * 1e6:.3f} uJ</td></tr>",
        f"<tr><td>objective</td><td>{s.get('objective', nan):.4g}</td></tr>",
        f"<tr><td>max contact force</td><td>{s.get('max_contact_force_N', nan):.4f} N</td></tr>",
    ]
    if s.get("max_compression_mm") is not None:
        rows.append(f"<tr><td>max compression</td><td>{s['max_compression_mm']:.3f} mm</td></tr>")
    if "escaped" in s:
        rows.append(f"<tr><td>escaped</td><td>{'yes' if s['escaped'] else 'no'}</td></tr>")
    if isinstance(s.get("controller"), dict):
        rows.append(f"<tr><td>controller</td><td>{html.escape(str(s['controller'].get('kind')))}</td></tr>")
    if s.get("max_grasp_force_N") is not None:
        rows.append(f"<tr><td>max grasp force</td><td>{s['max_grasp_force_N']:.4f} N</td></tr>")
    if s.get("aborted"):
        when = f" at {s['abort_time_s']:.3f} s" if s.get("abort_time_s") is not None else ""
        reason = html.escape(str(s.get("abort_reason") or "abort force exceeded"))
        rows.append(
            f"<tr class='swabsim-aborted' style='color:#c01818'><td>aborted</td><td>{reason}{when}</td></tr>"
        )
    if "arrival_detected_s" in s:
        det = s["arrival_detected_s"]
        rows.append(f"<tr><td>arrival detected</td><td>{'no' if det is None else f'{det:.3f} s'}</td></tr>")
    if s.get("tissue"):
        rows.append(f"<tr><td>tissue</td><td>{html.escape(_tissue_text(s['tissue']))}</td></tr>")
    if isinstance(s.get("swab"), dict):
        sw = s["swab"]
        rows.append(
            f"<tr><td>swab</td><td>r {sw.get('radius', nan) * 1e3:g} mm, "
            f"E {sw.get('youngs_modulus', nan) * 1e-9:g} GPa</td></tr>"
        )
    rows.append(f"<tr><td>force</td><td>{s.get('force_N', nan):g} N, {s.get('steps', 0)} steps</td></tr>")
    escaped = " data-escaped='true'" if s.get("escaped") else ""
    return f"<table class='swabsim-summary'{escaped} style='font-size:0.85em'>" + "".join(rows) + "</table>"


def _tissue_text(t) -> str:
    """The tissue a job recorded (the law and the values it ran with), in one short line."""
    if not isinstance(t, dict):
        return str(t)
    law = str(t.get("law", "?"))
    parts = [law]
    if t.get("friction") is not None:
        parts.append(f"friction {t['friction']:g}")
    if law == "mucosa":
        e, h = t.get("mucosa_modulus"), t.get("mucosa_thickness")
        parts.append(f"E_m {e * 1e-3:g} kPa" if e is not None else "E_m from the anatomy's map")
        parts.append(f"h {h * 1e3:g} mm" if h is not None else "h from the anatomy's map")
        if t.get("relaxation_time") is not None:
            parts.append(f"relaxation {t['relaxation_time']:g} s")
    return ", ".join(parts)
