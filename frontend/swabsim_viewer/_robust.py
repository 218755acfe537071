"""The robust view of the Population tab: one insertion in clinical terms scored (or optimised) over
several cases through the API's ``robust`` job, the outcome per case, and a case picker that loads a
case with its own line of that path drawn (and set as the tab's path, so *Simulate* replays it).

Clinical terms (as the API's ``robust`` kind): pitch to the palate (deg, negative = down), yaw to the
septum (deg, positive = toward it), entry on the nostril's chord at the floor line's height from the
columella (0) to the ala (1). A case succeeds if the tip reaches the target without escaping.
Results from NasalSeg cases carry its credit line (the job's summary says so).
"""

from __future__ import annotations

import html

import numpy as np

from . import _geometry as geo
from ._panel import JobControls, Panel, from_user, guarded
from ._validate import InputError, check_int, check_number

__all__ = ["OUTCOME_RGB", "RobustPanel", "outcome", "robust_body", "summary_html"]

NO_RESULT = "(run the robust path first)"
PICK = "(pick a case)"
OUTCOME_RGB = {"reached": (23, 128, 58), "escaped": (192, 24, 24), "stopped": (230, 140, 0)}


def outcome(row: dict) -> str:
    """``reached`` (without escaping), ``escaped`` (went through a wall) or ``stopped`` (short)."""
    if row.get("escaped"):
        return "escaped"
    return "reached" if row.get("success", row.get("reached")) else "stopped"


def robust_body(
    cases: str, force: float, pitch, yaw, offset, optimise: bool, evals, holdout, seed, method: str = "cobyla"
) -> dict:
    """The ``robust`` job's body from the panel's inputs (checked; the API checks again). ``method``:
    ``cobyla`` (one path at a time) or ``rounds`` (batches of paths per case, faster on many cases)."""
    cases = str(cases).replace(" ", "")
    if not cases or not all(c.isalnum() or c in "_.*,-" for c in cases):
        raise InputError(f"Cases: {cases!r} must be a comma list of anatomy names (PREFIX_* for a prefix)")
    body = {
        "anatomies": cases,
        "force": force,
        "pitch_deg": check_number("Pitch", pitch, -20.0, 20.0, "deg"),
        "yaw_deg": check_number("Yaw", yaw, -20.0, 20.0, "deg"),
        "offset_fraction": check_number("Entry offset", offset, 0.0, 1.0),
        "evaluate_only": not optimise,
    }
    if optimise:
        body["max_evaluations"] = check_int("Max evaluations", evals, 3, 1000)
        body["holdout"] = check_number("Hold out", holdout, 0.0, 0.9)
        body["seed"] = check_int("Seed", seed, 0, 2**32 - 1)
        if method not in ("cobyla", "rounds"):
            raise InputError(f"Method: {method!r} must be cobyla or rounds")
        body["method"] = method
    return body


def _fmt_j(x) -> str:
    return "-" if x is None else f"{x:.3g} J"


def _rate(d: dict) -> str:
    lo, hi = d.get("wilson_95") or (float("nan"), float("nan"))
    return f"{d.get('successes', 0)}/{d.get('n', 0)} ({d['success_rate'] * 100:.0f} %, Wilson 95 % {lo:.2f}-{hi:.2f})"


def summary_html(s: dict) -> str:
    """The job's summary as HTML: the path, the success on the cases, the held-out check with the
    reference paths, and one row per case."""
    esc = html.escape
    head = (
        f"pitch <b>{s['pitch_deg']:.2f} deg</b>, yaw <b>{s['yaw_deg']:.2f} deg</b>, entry "
        f"<b>{s['offset_fraction']:.2f}</b> of the way to the ala, at {s.get('force_N', 0):g} N"
    )
    rows = [
        f"<tr><td>{'optimised on' if s.get('evaluations', 1) > 1 else 'scored on'}</td>"
        f"<td>{_rate(s)}</td></tr>",
        f"<tr><td>mean strain energy</td><td>{_fmt_j(s.get('mean_strain_energy_J'))} "
        f"(CVaR 80 %: {_fmt_j(s.get('cvar_strain_energy_J'))})</td></tr>",
        f"<tr><td>evaluations</td><td>{s.get('evaluations')}</td></tr>",
    ]
    held = s.get("held_out")
    if held:
        rows.append(f"<tr><td>held out</td><td><b>{_rate(held)}</b></td></tr>")
        for name, ref in (held.get("references") or {}).items():
            rows.append(
                f"<tr><td>{esc(name.replace('_', ' '))} (pitch {ref['pitch_deg']:g}, yaw {ref['yaw_deg']:g}, "
                f"entry {ref['offset_fraction']:g})</td><td>{_rate(ref)}</td></tr>"
            )
    cases = [("train", r) for r in s.get("per_anatomy", [])]
    if held:
        cases += [("held out", r) for r in held.get("per_anatomy", [])]
    lines = []
    for group, r in cases:
        o = outcome(r)
        rgb = "rgb({},{},{})".format(*OUTCOME_RGB[o])
        lines.append(
            f"<tr class='swabsim-robust-case'><td>{esc(str(r['anatomy']))}</td><td>{group}</td>"
            f"<td style='color:{rgb}'>{o}</td><td>{r.get('final_distance_mm', 0):.1f} mm</td>"
            f"<td>{_fmt_j(r.get('mean_strain_energy_J') if o == 'reached' else None)}</td>"
            f"<td>{(r.get('max_contact_force_N') or 0):.2f} N</td></tr>"
        )
    credit = f"<br><small>Data: {esc(s['credit'])}</small>" if s.get("credit") else ""
    return (
        f"<div class='swabsim-robust' style='font-size:0.85em'>{head}"
        f"<table>{''.join(rows)}</table>"
        "<table><tr><th>case</th><th>set</th><th>outcome</th><th>tip to target</th>"
        f"<th>strain energy</th><th>peak contact</th></tr>{''.join(lines)}</table>{credit}</div>"
    )


class RobustPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "One path in clinical terms on several cases (pitch to the palate, yaw to the septum, "
            "entry from the columella 0 to the ala 1), at the tissue of the *Tissue* tab."
        )
        self.cases = gui.add_text(
            "Cases", "ns_*", hint="comma list of anatomy names; PREFIX_* picks a prefix"
        )
        self.force = gui.add_number("Robust force (N)", 0.3, step=0.05, hint=self.hint("force"))
        self.pitch = gui.add_number("Pitch (deg)", 0.0, step=0.5, hint="to the palate, -20 to 20 deg")
        self.yaw = gui.add_number("Yaw (deg)", 0.0, step=0.5, hint="to the septum (+ toward it), -20 to 20")
        self.offset = gui.add_number("Entry offset", 0.5, step=0.05, hint="columella 0 to ala 1")
        self.optimise = gui.add_checkbox("Optimise", False, hint="else: score the path as given")
        self.method = gui.add_dropdown(
            "Method", ("rounds", "cobyla"), hint="rounds: batches of paths per case; cobyla: one at a time"
        )
        self.max_evals = gui.add_number("Robust evaluations", 48, step=1, hint="paths tried on the cases")
        self.holdout = gui.add_number(
            "Hold out", 0.0, step=0.1, hint="share of the cases kept to test, 0-0.9"
        )
        self.seed = gui.add_number("Split seed", 0, step=1, hint="seed of the train/test split")
        self.time_limit = gui.add_number("Time per case (s)", 7.0, step=0.5, hint=self.hint("time_limit"))
        self.job = JobControls(self, "robust", "Run the path on the cases", color="teal", cancel=True)
        self.summary = gui.add_html("")
        self.show = gui.add_dropdown(
            "Show a case", (NO_RESULT,), hint="load a case with its line of the path"
        )
        self._rows: dict[str, dict] = {}
        self.job.button.on_click(self._on_run)
        self.show.on_update(self._on_show)

    def clear(self) -> None:
        """Another anatomy was loaded: the results stay (they span cases), the drawn line goes."""
        self.scene.remove("/robust")

    @guarded
    def _on_run(self, _event) -> None:
        tl = self.check("time_limit", "Time per case", self.time_limit.value)
        params = self.session.job_params("robust", tl)
        params.pop("anatomy", None)
        force = self.check("force", "Robust force", self.force.value)
        params.update(
            robust_body(
                self.cases.value,
                force,
                self.pitch.value,
                self.yaw.value,
                self.offset.value,
                bool(self.optimise.value),
                self.max_evals.value,
                self.holdout.value,
                self.seed.value,
                str(self.method.value),
            )
        )
        self.summary.content = ""
        self.job.run(params, done=self._show_result)
        what = "optimising" if self.optimise.value else "scoring"
        self.say(f"{what} the path on {params['anatomies']} at {force:g} N", "busy")

    def _show_result(self, job_id: str, _job: dict) -> None:
        s = self.api.result(job_id)
        self.summary.content = summary_html(s)
        rows = list(s.get("per_anatomy", [])) + list((s.get("held_out") or {}).get("per_anatomy", []))
        self._rows = {f"{r['anatomy']}: {outcome(r)}": r for r in rows}
        self.show.options = (PICK, *self._rows) if rows else (NO_RESULT,)
        self.show.value = self.show.options[0]
        held = s.get("held_out")
        tail = f"; held out {held['successes']}/{held['n']}" if held else ""
        self.say(f"robust path: {s['successes']}/{s['n']} cases reached without escaping{tail}", "ok")

    @guarded
    def _on_show(self, event) -> None:
        r = self._rows.get(self.show.value)
        if not from_user(event) or r is None:
            return
        name = str(r["anatomy"])
        if name != self.state.anatomy:
            self.session.anatomy_dd.value = name
            self.session.load_anatomy(name)
        if r.get("start") is None or r.get("end") is None:
            raise InputError(f"Show a case: {name}'s line never meets its target plane")
        start, end = np.asarray(r["start"], float), np.asarray(r["end"], float)
        self.session.path.set_path(start, end)
        self.draw(r)
        self.say(f"{name}: the robust path's line ({outcome(r)}); Simulate replays it", "ok")

    def draw(self, r: dict) -> None:
        """The case's line of the robust path, coloured by its outcome, with a label."""
        scene, put = self.client.scene, self.scene.put
        rgb = OUTCOME_RGB[outcome(r)]
        s_mm, e_mm = geo.to_scene(np.asarray(r["start"], float)), geo.to_scene(np.asarray(r["end"], float))
        put(
            "/robust/line",
            scene.add_line_segments(
                "/robust/line", np.array([[s_mm, e_mm]]), rgb, thickness=3.0, thickness_units="screen"
            ),
        )
        put(
            "/robust/label",
            scene.add_label(
                "/robust/label",
                f"robust path: {outcome(r)}",
                position=tuple(0.5 * (s_mm + e_mm) + np.array([0, 0, 4.0], np.float32)),
                font_screen_scale=0.75,
            ),
        )
