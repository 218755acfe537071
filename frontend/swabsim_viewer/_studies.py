"""The Studies tab: perturbation contours (``perturb``), the force sweep (``sweep``) and the spans
(``spans``, whose convex hulls are drawn in the scene). Plotly panels where plotly is installed, the
job's own PNG figures otherwise.
"""

from __future__ import annotations

import html
import io
from typing import Any

import numpy as np
import trimesh

from . import _geometry as geo
from ._panel import JobControls, Panel, guarded
from ._plots import contour_figure, sweep_force_box_figure, sweep_success_figure
from ._validate import parse_list

__all__ = ["StudiesPanel"]


class StudiesPanel(Panel):
    def build(self) -> None:
        gui, d = self.gui, self.limits.default
        self.pert_folder = gui.add_folder("Perturbation contours")
        with self.pert_folder:
            self.pert_grid = gui.add_number(
                "Grid (per axis)", d("perturb.grid"), step=1, hint=self.hint("grid")
            )
            self.pert_deg = gui.add_number(
                "Rotation span (deg)", d("perturb.span_deg"), step=0.5, hint=self.hint("span_deg")
            )
            self.pert_mm = gui.add_number(
                "Translation span (mm)", d("perturb.span_mm"), step=0.5, hint=self.hint("span_mm")
            )
            self.pert_job = JobControls(self, "perturb", "Run perturbation around the path")
            self.pert_panels: list[Any] = []
        self.sweep_folder = gui.add_folder("Force sweep")
        with self.sweep_folder:
            self.sweep_samples = gui.add_number(
                "Samples", d("sweep.samples"), step=1, hint=self.hint("samples")
            )
            self.sweep_bins = gui.add_number("Bins", d("sweep.bins"), step=1, hint=self.hint("bins"))
            self.force_min = gui.add_number(
                "Lowest force (N)", d("sweep.force_min"), step=0.001, hint=self.hint("force_min")
            )
            self.force_max = gui.add_number(
                "Highest force (N)", d("sweep.force_max"), step=0.01, hint=self.hint("force_max")
            )
            self.sweep_job = JobControls(self, "sweep", "Run sweep")
            self.sweep_panels: list[Any] = []
        with gui.add_folder("Spans"):
            self.spans_samples = gui.add_number(
                "Samples", d("spans.samples"), step=1, hint=self.hint("samples")
            )
            self.spans_thresholds = gui.add_text(
                "Force bounds (N)",
                ", ".join(f"{f:g}" for f in d("spans.thresholds")),
                hint=self.hint("force"),
            )
            self.spans_job = JobControls(self, "spans", "Run spans")
            self.show_spans = gui.add_checkbox("Show hulls", True)
        self.study_time = gui.add_number(
            "Time limit per insertion (s)", d("study.time_limit"), step=0.5, hint=self.hint("time_limit")
        )
        for handle, name, label in (
            (self.pert_grid, "grid", "Grid"),
            (self.pert_deg, "span_deg", "Rotation span"),
            (self.pert_mm, "span_mm", "Translation span"),
            (self.sweep_samples, "samples", "Samples"),
            (self.sweep_bins, "bins", "Bins"),
            (self.force_min, "force_min", "Lowest force"),
            (self.force_max, "force_max", "Highest force"),
            (self.spans_samples, "samples", "Samples"),
            (self.study_time, "time_limit", "Time limit per insertion"),
        ):
            self.watch(handle, name, label)
        self.pert_job.button.on_click(self._on_perturb)
        self.sweep_job.button.on_click(self._on_sweep)
        self.spans_job.button.on_click(self._on_spans)
        self.show_spans.on_update(lambda e: self.session.display.on_toggles(e))

    def clear(self) -> None:
        for h in self.pert_panels + self.sweep_panels:
            h.remove()
        self.pert_panels, self.sweep_panels = [], []

    def _engine(self, kind: str) -> dict:
        return self.session.job_params(
            kind, self.check("time_limit", "Time limit per insertion", self.study_time.value)
        )

    def _record(self, kind: str, job_id: str, job: dict) -> dict:
        s = self.api.result(job_id)
        self.state.studies[kind] = {
            "job_id": job_id,
            "summary": s,
            "figures": job.get("result", {}).get("figures", []),
        }
        return s

    # ------------------------------------------------------------------------- perturbation
    @guarded
    def _on_perturb(self, _event) -> None:
        st = self.state
        params = {
            **self._engine("perturb"),
            "force": self.session.simulate.good_force(),
            "grid": self.check("grid", "Grid", self.pert_grid.value),
            "span_deg": self.check("span_deg", "Rotation span", self.pert_deg.value),
            "span_mm": self.check("span_mm", "Translation span", self.pert_mm.value),
            "center": {"start": list(st.start), "end": list(st.end)},
        }
        self.pert_job.run(params, done=self._show_perturb)

    def _show_perturb(self, job_id: str, job: dict) -> None:
        s = self._record("perturb", job_id, job)
        arrays = self.api.arrays(job_id)
        for h in self.pert_panels:
            h.remove()
        self.pert_panels = []
        with self.pert_folder:
            for mode, info in s["modes"].items():
                fig = contour_figure(
                    mode,
                    arrays[f"{mode}_x"],
                    arrays[f"{mode}_y"],
                    arrays[f"{mode}_objective"],
                    arrays[f"{mode}_reached"],
                    info.get("unit", ""),
                )
                self.pert_panels.append(self.gui.add_plotly(fig, aspect=1.3))
        self.say(f"perturbation {job_id[:8]}: three contour panels", "ok")

    # -------------------------------------------------------------------------------- sweep
    @guarded
    def _on_sweep(self, _event) -> None:
        params = {
            **self._engine("sweep"),
            "samples": self.check("samples", "Samples", self.sweep_samples.value),
            "bins": self.check("bins", "Bins", self.sweep_bins.value),
            "force_min": self.check("force_min", "Lowest force", self.force_min.value),
            "force_max": self.check("force_max", "Highest force", self.force_max.value),
        }
        self.sweep_job.run(params, done=self._show_sweep)

    def _show_sweep(self, job_id: str, job: dict) -> None:
        s = self._record("sweep", job_id, job)
        for h in self.sweep_panels:
            h.remove()
        self.sweep_panels = []
        gui = self.gui
        with self.sweep_folder:
            self.sweep_panels.append(gui.add_plotly(sweep_success_figure(s["bins"]), aspect=1.3))
            self.sweep_panels.append(gui.add_plotly(sweep_force_box_figure(s["bins"]), aspect=1.3))
            self.sweep_panels.append(
                gui.add_html(
                    f"<small>overall success {s['success_rate'] * 100:.0f} % of {s['samples']}; plateau "
                    f"{(s.get('plateau_success_rate') or 0) * 100:.0f} %; 90 % of plateau at "
                    f"{s.get('force_at_90pct_plateau_N') or float('nan'):.3f} N</small>"
                )
            )
        self.say(f"sweep {job_id[:8]}: {s['samples']} insertions", "ok")

    # -------------------------------------------------------------------------------- spans
    @guarded
    def _on_spans(self, _event) -> None:
        low, high = self.limits["force"].shown
        thresholds = parse_list("Force bounds", self.spans_thresholds.value, low, high, "N")
        params = {
            **self._engine("spans"),
            "samples": self.check("samples", "Samples", self.spans_samples.value),
            "thresholds": thresholds,
        }
        opt = self.state.opt
        if opt is not None:
            params["optimized"] = [{"start": list(opt.start), "end": list(opt.end)}]
        self.spans_job.run(params, done=self._show_spans)

    def _show_spans(self, job_id: str, job: dict) -> None:
        s = self._record("spans", job_id, job)
        self.scene.remove("/spans")
        drawn = []
        for span in s.get("spans", []):
            if not span.get("file"):
                continue
            m = trimesh.load(io.BytesIO(self.api.file(job_id, span["file"])), file_type="stl", force="mesh")
            colour = tuple(int(span.get("color", "#888888").lstrip("#")[i : i + 2], 16) for i in (0, 2, 4))
            name = f"/spans/{span['name']}"
            self.scene.put(
                name,
                self.client.scene.add_mesh_simple(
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
        self.spans_job.status.content = f"<small>hulls: {html.escape(text)}</small>"
        self.say(f"spans {job_id[:8]}: {text}", "ok")
