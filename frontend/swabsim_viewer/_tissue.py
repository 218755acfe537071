"""The Tissue tab: the tissue law and the swab every job of the tab runs with.

``tissue`` is ``paper`` (the paper's spring field, the default for the shipped anatomies, so their
published figures are reproduced) or ``mucosa`` (a soft layer over a stiff support; offered first on
imported anatomies). The overrides are optional: a blank input sends ``null``, which means the
preset's value or the anatomy's own mucosa map. Everything is sent in SI with the API's JSON names
(``mucosa_modulus`` Pa, ``mucosa_thickness`` m, ``relaxation_time`` s, ``friction``, ``swab_radius`` m,
``swab_modulus`` Pa); the GUI shows kPa, mm and GPa.
"""

from __future__ import annotations

import functools
import html

from ._panel import Panel, from_user, guarded
from ._validate import InputError, check_limit

__all__ = ["OVERRIDES", "TISSUES", "TissuePanel", "tissue_choices"]

TISSUES = ("paper", "mucosa")
#: JSON name -> GUI label (its unit is the limit's)
OVERRIDES = {
    "mucosa_modulus": "Mucosa modulus",
    "mucosa_thickness": "Mucosa thickness",
    "relaxation_time": "Relaxation time",
    "friction": "Friction",
    "swab_radius": "Swab radius",
    "swab_modulus": "Swab modulus",
}
_BLANK = {
    "mucosa_modulus": "blank: the anatomy's mucosa map",
    "mucosa_thickness": "blank: the anatomy's mucosa map",
    "relaxation_time": "blank: the preset's",
    "friction": "blank: the preset's (0.213)",
    "swab_radius": "blank: 1 mm",
    "swab_modulus": "blank: 3 GPa",
}
SHIPPED_KINDS = ("phantom", "analytic")


def tissue_choices(meta: dict) -> tuple[str, ...]:
    """The tissue options in the order offered: ``mucosa`` first on an imported anatomy (anything
    that is not shipped with swabsim: a phantom or an analytic tube), ``paper`` first otherwise."""
    shipped = str(meta.get("kind", "")) in SHIPPED_KINDS
    return TISSUES if shipped else TISSUES[::-1]


class TissuePanel(Panel):
    def build(self) -> None:
        gui, limits = self.gui, self.session.limits
        gui.add_markdown(
            "The tissue law and the swab of **every job of this tab**. *paper*: the paper's spring "
            "field (reproduces its figures); *mucosa*: a soft layer over a stiff support, which no "
            "point of the swab passes. Leave an override blank for the preset's or the anatomy's value."
        )
        self.tissue = gui.add_dropdown("Tissue", TISSUES, initial_value=limits.default("tissue") or "paper")
        self.inputs = {}
        for name, label in OVERRIDES.items():
            lim = limits[name]
            unit = f" ({lim.unit})" if lim.unit else ""
            default = limits.default(name)
            text = "" if default is None else f"{default * lim.scale:g}"
            self.inputs[name] = gui.add_text(f"{label}{unit}", text, hint=_BLANK[name])
        self.note = gui.add_html("")
        self.tissue.on_update(self._on_tissue)
        for name, handle in self.inputs.items():
            self.keep_valid(handle, functools.partial(self.value, name))

    def on_anatomy(self, meta: dict) -> None:
        """Offer the tissues in this anatomy's order (mucosa first on imported ones) and select the
        first."""
        choices = tissue_choices(meta)
        self.tissue.options = choices
        self.tissue.value = choices[0]
        self._show_note()

    @guarded
    def _on_tissue(self, event) -> None:
        if from_user(event):
            self._show_note()
            self.say(f"tissue: {self.tissue.value} for every job of this tab", "ok")

    def _show_note(self) -> None:
        kind = html.escape(str(self.state.meta.get("kind", "")))
        self.note.content = (
            f"<small class='swabsim-tissue' data-tissue='{html.escape(self.tissue.value)}'>"
            f"tissue <b>{html.escape(self.tissue.value)}</b> on this {kind} anatomy</small>"
        )

    def value(self, name: str) -> float | None:
        """The override ``name`` in SI, or None when blank; refused with the field and its limit."""
        text = str(self.inputs[name].value).strip()
        if not text:
            return None
        lim = self.session.limits[name]
        label = OVERRIDES[name]
        return check_limit(label, text, lim) / lim.scale

    def params(self) -> dict:
        """The JSON fields of the tissue and swab: ``tissue`` and every override (None = default)."""
        if self.tissue.value not in TISSUES:
            raise InputError(f"Tissue: {self.tissue.value!r} is not one of {', '.join(TISSUES)}")
        return {"tissue": self.tissue.value, **{name: self.value(name) for name in OVERRIDES}}
