"""The Optimise tab: an ``optimize`` job at the force set in *Simulate*, from the current path; the
objective history growing from the job's progress messages, the optimum drawn in magenta with its
clinical angles, and **Use this path**.
"""

from __future__ import annotations

import re

import numpy as np

from . import _geometry as geo
from ._panel import JobControls, Panel, guarded
from ._plots import uplot_series
from ._state import Optimum
from ._validate import InputError

__all__ = ["OPT_RGB", "OptimisePanel"]

OPT_RGB = (200, 0, 200)
_EVAL_RE = re.compile(r"evaluation (\d+), best objective ([-+0-9.eE]+)")
_EMPTY = (np.array([0.0, 1.0]), np.array([np.nan, np.nan]))


class OptimisePanel(Panel):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown("COBYLA over the start and end points at the force set in *Simulate*.")
        d = self.limits.default
        self.max_evals = gui.add_number(
            "Max evaluations", d("optimize.max_evaluations"), step=1, hint=self.hint("max_evaluations")
        )
        self.starts = gui.add_number("Starts", d("optimize.starts"), step=1, hint=self.hint("starts"))
        self.opt_time = gui.add_number(
            "Time limit per run (s)", d("optimize.time_limit"), step=0.5, hint=self.hint("time_limit")
        )
        self.job = JobControls(self, "optimize", "Optimise", color="violet", cancel=True)
        self.plot = gui.add_uplot(
            _EMPTY,
            uplot_series("evaluation", ("log10 best objective", "#c800c8")),
            title="objective history (log10 of the best so far)",
            scales={"x": {"time": False, "auto": True}},
            aspect=1.6,
            visible=False,
        )
        self.summary = gui.add_html("")
        self.use_opt = gui.add_button("Use this path", visible=False)
        self._live: list[tuple[int, float]] = []
        self.watch(self.max_evals, "max_evaluations", "Max evaluations")
        self.watch(self.starts, "starts", "Starts")
        self.watch(self.opt_time, "time_limit", "Time limit per run")
        self.job.button.on_click(self._on_optimise)
        self.use_opt.on_click(self._on_use_optimum)

    def clear(self) -> None:
        self.summary.content = ""
        self.use_opt.visible = False
        self.plot.visible = False

    @guarded
    def _on_optimise(self, _event) -> None:
        st = self.state
        force = self.session.simulate.good_force()
        params = {
            **self.session.job_params(
                "optimize", self.check("time_limit", "Time limit per run", self.opt_time.value)
            ),
            "force": force,
            "max_evaluations": self.check("max_evaluations", "Max evaluations", self.max_evals.value),
            "starts": self.check("starts", "Starts", self.starts.value),
            "initial": {"start": list(st.start), "end": list(st.end)},
        }
        self._live = []
        self.plot.visible = True
        self.plot.data = _EMPTY
        self.job.run(params, done=self._show, on_message=self._progress_message)
        self.say(f"optimising at {force:g} N", "busy")

    def _progress_message(self, message: str) -> None:
        m = _EVAL_RE.search(message or "")
        if not m:
            return
        k, best = int(m.group(1)), float(m.group(2))
        if self._live and self._live[-1][0] >= k:
            return
        self._live.append((k, best))
        if len(self._live) >= 2:
            k_arr, b_arr = (np.array(v, float) for v in zip(*self._live))
            self.plot.data = (k_arr, np.log10(np.maximum(b_arr, 1e-300)))

    def _show(self, job_id: str, _job: dict) -> None:
        s = self.api.result(job_id)
        arrays = self.api.arrays(job_id)
        obj = np.asarray(arrays.get("history_objective", []), float)
        opt = Optimum(job_id, s, np.asarray(s["start"], float), np.asarray(s["end"], float), obj)
        with self.state.lock:
            self.state.opt = opt
        if len(obj) >= 2:
            k = np.arange(1, len(obj) + 1, dtype=float)
            best = np.minimum.accumulate(np.where(np.isfinite(obj) & (obj > 0), obj, np.inf))
            self.plot.data = (k, np.log10(np.where(np.isfinite(best), best, np.nan)))
        self._draw(opt)
        self.summary.content = (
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

    def _draw(self, opt: Optimum) -> None:
        """The optimum's line, end points and label (magenta)."""
        scene, put, s = self.client.scene, self.scene.put, opt.summary
        s_mm, e_mm = geo.to_scene(opt.start), geo.to_scene(opt.end)
        put(
            "/optimum/line",
            scene.add_line_segments(
                "/optimum/line", np.array([[s_mm, e_mm]]), OPT_RGB, thickness=3.0, thickness_units="screen"
            ),
        )
        put("/optimum/S", scene.add_icosphere("/optimum/S", radius=0.6, color=OPT_RGB, position=tuple(s_mm)))
        put("/optimum/E", scene.add_icosphere("/optimum/E", radius=0.6, color=OPT_RGB, position=tuple(e_mm)))
        label = (
            f"optimum: pitch {s['pitch_deg']:.1f} deg, yaw {s['yaw_deg']:.1f} deg, "
            f"offset {s['offset_mm']:.1f} mm"
        )
        put(
            "/optimum/label",
            scene.add_label(
                "/optimum/label",
                label,
                position=tuple(0.5 * (s_mm + e_mm) + np.array([0, 0, 4.0], np.float32)),
                font_screen_scale=0.75,
            ),
        )

    @guarded
    def _on_use_optimum(self, _event) -> None:
        opt = self.state.opt
        if opt is None:
            raise InputError("Use this path: optimise first")
        self.session.path.set_path(opt.start, opt.end)
        self.say("the optimum is now the path", "ok")
