"""The Export tab: the last simulation's trajectory (JSON, for a robot controller), every figure of the
tab (PNG), and the playback recording (``.viser``). The files themselves are made by :mod:`._export`
and :mod:`._plots`."""

from __future__ import annotations

import html

from ._export import playback_recording, trajectory_json
from ._panel import Panel, guarded
from ._plots import force_depth_png, objective_history_png, time_history_png
from ._validate import InputError

__all__ = ["ExportPanel"]


class ExportPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "**Trajectory** (JSON, SI): the line, the controller, the commanded and simulated grasp "
            "motion and the predicted grasp and contact forces of the last simulation, for a robot "
            "program. **Figures**: every plot as "
            "PNG. **Recording**: the last playback as a `.viser` file."
        )
        self.exp_traj = gui.add_button("Trajectory (JSON)")
        self.exp_figs = gui.add_button("Figures (PNG)")
        self.exp_rec = gui.add_button("Playback recording (.viser)")
        self.status = gui.add_html("")
        self.exp_traj.on_click(self._on_trajectory)
        self.exp_figs.on_click(self._on_figures)
        self.exp_rec.on_click(self._on_recording)

    def _download(self, name: str, data: bytes) -> None:
        self.state.last_export[name] = len(data)
        self.client.send_file_download(name, data, save_immediately=True)

    @guarded
    def _on_trajectory(self, _event) -> None:
        st = self.state
        sim = st.sim
        if sim is None:
            raise InputError("Trajectory: run a simulation first (the profile is the simulated one)")
        data = trajectory_json(self.api.file(sim.job_id, "trajectory.json"), sim.path, sim.job_id)
        self._download("swabsim_trajectory.json", data)
        self.status.content = f"<small>swabsim_trajectory.json ({len(data):,} bytes)</small>"

    @guarded
    def _on_figures(self, _event) -> None:
        st = self.state
        files: list[tuple[str, bytes]] = []
        if st.sim is not None:
            tr = st.sim.trace
            title = f"{st.anatomy}, {st.sim.summary['force_N']:g} N"
            files.append(
                (
                    "simulation_history.png",
                    time_history_png(tr["t"], tr["energy"], tr["contact_force"], title),
                )
            )
            if tr.get("force_depth") is not None:
                files.append(
                    (
                        "grasp_force_depth.png",
                        force_depth_png(tr["t"], tr["force_depth"], st.sim.summary, title),
                    )
                )
        if st.opt is not None:
            files.append(
                ("optimize_history.png", objective_history_png(st.opt.objective, "objective history"))
            )
        for kind, study in st.studies.items():
            for name in study.get("figures", []):
                files.append((f"{kind}_{name}.png", self.api.figure(study["job_id"], name)))
        if not files:
            raise InputError("Figures: nothing to export yet (run a simulation, an optimisation or a study)")
        for name, data in files:
            self._download(name, data)
        self.status.content = "<small>" + ", ".join(html.escape(n) for n, _ in files) + "</small>"

    @guarded
    def _on_recording(self, _event) -> None:
        st = self.state
        sim = st.sim
        if sim is None:
            raise InputError("Recording: run a simulation first")
        self.status.content = "<small>recording the playback...</small>"
        speed = self.session.simulate.playback.speed_factor
        data = playback_recording(st.meta, sim.trace, st.mesh, speed=speed)
        self._download("swabsim_playback.viser", data)
        self.status.content = (
            f"<small>swabsim_playback.viser ({len(data):,} bytes; play it with "
            "viser's static viewer, see docs/viewer.md)</small>"
        )
