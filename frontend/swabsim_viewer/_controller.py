"""The Controller tab: what drives the grasp in every job of the tab (docs/controllers.md).

``controller`` is ``constant-force`` (the paper's push, the default), ``velocity`` (a speed servo
limited in force) or ``admittance`` (virtual mass, damping and stiffness on the measured force). The
inputs are sent with the API's JSON names in SI (``speed`` m/s, ``force_limit`` N, ``admittance``
[M kg, B N s/m, K N/m], ``abort_force`` N, ``dwell`` s); the GUI shows mm/s. A blank force limit is
``null`` (the run's force), a blank abort force ``null`` (no abort).
"""

from __future__ import annotations

import functools
import html

from ._panel import Panel, from_user, guarded
from ._validate import InputError, check_limit, parse_list

__all__ = ["CONTROLLERS", "ControllerPanel"]

CONTROLLERS = ("constant-force", "velocity", "admittance")
#: JSON name -> (GUI label, blank means)
INPUTS = {
    "speed": ("Speed", None),
    "force_limit": ("Force limit", "blank: the run's force"),
    "abort_force": ("Abort force", "blank: no abort"),
    "dwell": ("Dwell after arrival", None),
}


class ControllerPanel(Panel):
    def build(self) -> None:
        gui, limits = self.gui, self.session.limits
        gui.add_markdown(
            "What drives the grasp in **every job of this tab**: *constant-force* (the paper's push at "
            "the Simulate tab's force), *velocity* (a speed servo limited to the force limit, or to the "
            "force), *admittance* (virtual M, B, K on the measured grasp force). Every controller stops "
            "at the abort force. A dwell lets the run go on after the arrival, so that the grasp force "
            "shows the tip meeting the back wall."
        )
        self.kind = gui.add_dropdown(
            "Controller", CONTROLLERS, initial_value=limits.default("controller") or "constant-force"
        )
        self.inputs = {}
        for name, (label, blank) in INPUTS.items():
            lim = limits[name]
            unit = f" ({lim.unit})" if lim.unit else ""
            default = limits.default(name)
            text = "" if default is None else f"{default * lim.scale:g}"
            self.inputs[name] = gui.add_text(f"{label}{unit}", text, hint=blank)
        gains = limits.default("admittance")
        self.admittance = gui.add_text(
            "Admittance M, B, K (kg, N s/m, N/m)", ", ".join(f"{g:g}" for g in gains), hint="three values > 0"
        )
        self.note = gui.add_html("")
        self.kind.on_update(self._on_kind)
        for name, handle in [*self.inputs.items(), ("admittance", self.admittance)]:
            self.keep_valid(handle, functools.partial(self.value, name))
        self._show_note()

    @guarded
    def _on_kind(self, event) -> None:
        self._show_note()
        if from_user(event):
            self.say(f"controller: {self.kind.value} for every job of this tab", "ok")

    def _show_note(self) -> None:
        k = html.escape(self.kind.value)
        self.note.content = (
            f"<small class='swabsim-controller' data-controller='{k}'>controller <b>{k}</b></small>"
        )

    def value(self, name: str):
        """The input ``name`` in SI (``admittance``: [M, B, K]); None when a blank means null."""
        if name == "admittance":
            lim = self.session.limits["admittance_gain"]
            vals = parse_list("Admittance", self.admittance.value, lim.low, lim.high, max_items=3)
            if len(vals) != 3 or min(vals) <= 0:
                raise InputError(f"Admittance: give M, B, K, each above 0 (got {self.admittance.value!r})")
            return vals
        label, blank = INPUTS[name]
        text = str(self.inputs[name].value).strip()
        if not text:
            if blank is None:
                raise InputError(f"{label}: give a value")
            return None
        lim = self.session.limits[name]
        return check_limit(label, text, lim) / lim.scale

    def params(self) -> dict:
        """The JSON fields of the controller (``controller`` and its settings)."""
        if self.kind.value not in CONTROLLERS:
            raise InputError(f"Controller: {self.kind.value!r} is not one of {', '.join(CONTROLLERS)}")
        out = {"controller": self.kind.value, **{n: self.value(n) for n in INPUTS}}
        out["admittance"] = self.value("admittance")
        return out
