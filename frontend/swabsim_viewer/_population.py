"""The Population tab: a case picker over the imported anatomies, and the import of a new case from a
mesh (stl, obj, ply) or a label volume (NIfTI ``.nii`` / ``.nii.gz``, NRRD ``.nrrd``) with the label
set of the airway (``1``, ``3,4,5`` or ``all``), through ``POST /api/v1/anatomies`` and its ``import``
job; and the robust view (:mod:`._robust`): one clinical path scored or optimised over several
cases, the outcome per case, and each case's line of it. Results from NasalSeg cases carry its
credit line.
"""

from __future__ import annotations

import html
import re

from ._panel import JobControls, Panel, from_user, guarded
from ._robust import RobustPanel
from ._validate import InputError

__all__ = ["MESH_FORMATS", "VOLUME_FORMATS", "PopulationPanel", "upload_format"]

MESH_FORMATS = ("stl", "obj", "ply")
VOLUME_FORMATS = ("nii.gz", "nii", "nrrd")
NONE = "(no imported case)"
PICK = "(pick a case)"
NASALSEG_CREDIT = "NasalSeg, Zhang Y. et al. 2024, CC BY 4.0"
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$")
_LABEL = re.compile(r"^(all|\d+(\s*,\s*\d+)*)$")


def upload_format(filename: str) -> str:
    """The API's ``format`` of an uploaded file, from its name; refused when not importable."""
    low = filename.lower()
    for fmt in VOLUME_FORMATS + MESH_FORMATS:
        if low.endswith("." + fmt):
            return fmt
    raise InputError(
        f"Import: {filename!r} is not a mesh ({', '.join(MESH_FORMATS)}) or a label volume "
        f"({', '.join(VOLUME_FORMATS)})"
    )


_NASALSEG_FILE = re.compile(r"^P\d{3}_seg\.nrrd$", re.IGNORECASE)  # the dataset's file names


def _credit(meta: dict, filename: str | None = None) -> str:
    """The NasalSeg credit for a case from that dataset (its metadata says so, or it was uploaded
    from one of the dataset's files)."""
    text = f"{meta.get('provenance', '')} {meta.get('source', '')}".lower()
    from_file = filename is not None and _NASALSEG_FILE.match(filename)
    return f"; {NASALSEG_CREDIT}" if "nasalseg" in text or from_file else ""


class PopulationPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "**Cases**: the imported anatomies. Pick one to load it in this tab (imported cases "
            "start with the *mucosa* tissue law)."
        )
        self.case = gui.add_dropdown("Case", (NONE,), hint="imported anatomies (GET /anatomies)")
        self.case_info = gui.add_html("")
        self._cases: tuple[str, ...] = ()
        self._uploaded: dict[str, str] = {}  #: case name -> the file it was imported from (this tab)
        self.refresh_btn = gui.add_button("Refresh the list")
        with gui.add_folder("Import a case"):
            self.new_name = gui.add_text("New name", "", hint="letters, digits, _ . -; starts with a letter")
            self.label = gui.add_text(
                "Label", "1", hint="label volumes: the airway's label, a comma list such as 3,4,5, or all"
            )
            self.units = gui.add_dropdown("Mesh units", ("guess", "mm", "cm", "m"), hint="meshes only")
            self.upload = gui.add_upload_button(
                "Upload and import", hint="a mesh (stl, obj, ply) or a label volume (nii, nii.gz, nrrd)"
            )
            self.job = JobControls(self, "import", "Import", cancel=False)
            self.job.button.visible = False  # the upload button starts the job
        with gui.add_folder("Robust path over cases"):
            self.robust = RobustPanel(self.session)
            self.robust.build()
        self.case.on_update(self._on_case)
        self.refresh_btn.on_click(lambda _: self.refresh())
        self.upload.on_upload(self._on_upload)

    def refresh(self, select: str | None = None) -> list[dict]:
        """Re-read the anatomy list: the top dropdown and the case picker (imported ones)."""
        anatomies = self.session.app.anatomies()
        names = tuple(a["name"] for a in anatomies)
        if names:
            self.session.anatomy_dd.options = names
        self._cases = tuple(a["name"] for a in anatomies if a.get("kind") == "imported")
        self._sync(select)
        return anatomies

    def _sync(self, select: str | None = None) -> None:
        """The picker shows the tab's case, or asks for one (so that any case can be picked)."""
        cases = self._cases
        self.case.options = (PICK, *cases) if cases else (NONE,)
        current = select or self.state.anatomy
        self.case.value = current if current in cases else self.case.options[0]

    def clear(self) -> None:
        meta = self.state.meta
        self._sync()
        if meta.get("kind") == "imported":
            self.case_info.content = (
                f"<small class='swabsim-case'>{html.escape(self.state.anatomy)}: "
                f"{html.escape(str(meta.get('provenance', '')))}"
                f"{html.escape(_credit(meta, self._uploaded.get(self.state.anatomy)))}</small>"
            )
        else:
            self.case_info.content = ""

    @guarded
    def _on_case(self, event) -> None:
        name = self.case.value
        if from_user(event) and name not in (NONE, PICK) and name != self.state.anatomy:
            self.session.anatomy_dd.value = name
            self.session.load_anatomy(name)

    @guarded
    def _on_upload(self, _event) -> None:
        file = self.upload.value
        fmt = upload_format(file.name)
        name = str(self.new_name.value).strip()
        if not _NAME.match(name):
            raise InputError(
                f"New name: {name!r} must start with a letter (letters, digits, _ . -; up to 64)"
            )
        label = str(self.label.value).strip().replace(" ", "")
        if fmt in VOLUME_FORMATS and not _LABEL.match(label):
            raise InputError(f"Label: {label!r} must be a label number, a comma list such as 3,4,5, or all")
        units = None if self.units.value == "guess" else self.units.value
        data = file.content

        def submit(client) -> str:
            return client.upload_anatomy(
                data,
                name,
                format=fmt,
                units=units if fmt in MESH_FORMATS else None,
                label=label if fmt in VOLUME_FORMATS else None,
            )

        self._uploaded[name] = file.name
        self.job.run({}, done=lambda job_id, job: self._imported(name), submit=submit)
        self.say(f"importing {file.name} ({len(data):,} bytes) as {name}", "busy")

    def _imported(self, name: str) -> None:
        self.refresh(select=name)
        self.session.anatomy_dd.value = name
        self.session.load_anatomy(name)
        self.say(f"case {name} imported and loaded", "ok")
