"""What one tab holds: its typed state (:class:`TabState`), its scene objects as handles
(:class:`SceneHandles`), and the results it shows (:class:`Simulation`, :class:`Optimum`).

Every panel of a tab reads and writes the same :class:`TabState`; scene objects are registered by
their scene path in the tab's :class:`SceneHandles`, so a panel can find, hide or replace what
another drew (e.g. the path panel moves the gizmos the display panel added).
"""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Optimum", "SceneHandles", "Simulation", "TabState"]


@dataclass
class Simulation:
    """A finished simulate job as the tab shows it."""

    job_id: str
    summary: dict  #: GET /jobs/{id}/result
    trace: dict  #: GET /jobs/{id}/result/trace
    nodes_mm: np.ndarray  #: (F, N, 3) scene mm
    contact: np.ndarray  #: (F, N) bool
    strain: np.ndarray  #: (F, N) bending strain
    curvature: np.ndarray  #: (F, N) 1/m
    path: dict | None = None  #: POST /paths/resolve of its line
    samples_mm: np.ndarray | None = None  #: (F, P, 3) contact sample points, scene mm
    sample_contact: np.ndarray | None = None  #: (F, P) bool


@dataclass
class Optimum:
    """A finished optimize job: its summary and its path (m, anatomy frame)."""

    job_id: str
    summary: dict
    start: np.ndarray  #: (3,) m
    end: np.ndarray  #: (3,) m
    objective: np.ndarray = field(default_factory=lambda: np.zeros(0))  #: (K,) per evaluation


@dataclass
class TabState:
    """The state every panel of one tab shares. SI units, the anatomy's frame."""

    anatomy: str = ""  #: the anatomy shown
    meta: dict = field(default_factory=dict)  #: GET /anatomies/{name}
    mesh: tuple[np.ndarray, np.ndarray] | None = None  #: display mesh: vertices (V, 3) m, faces (F, 3)
    start: np.ndarray = field(default_factory=lambda: np.zeros(3))  #: (3,) m, on the nostril ellipse
    end: np.ndarray = field(default_factory=lambda: np.zeros(3))  #: (3,) m, on the target ellipse
    path: dict = field(default_factory=dict)  #: POST /paths/resolve of (start, end)
    clearance: dict | None = None  #: POST /anatomies/{name}/clearance of the current line
    sim: Simulation | None = None  #: the last simulation
    opt: Optimum | None = None  #: the last optimum
    studies: dict[str, dict] = field(default_factory=dict)  #: kind -> job_id, summary, figures
    frame: int = 0  #: the playback frame shown
    messages: list[tuple[str, str]] = field(default_factory=list)  #: (level, text), the last 50
    last_export: dict[str, int] = field(default_factory=dict)  #: file name -> bytes sent
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False)


class SceneHandles:
    """The tab's scene objects by scene path (``/anatomy/mesh``, ``/path/line``, ``/swab/shaft``...).

    :meth:`put` replaces (and removes from the scene) an older object of the same name; :meth:`remove`
    drops every object under the given prefixes."""

    def __init__(self) -> None:
        self.nodes: dict[str, Any] = {}

    def put(self, name: str, handle):
        old = self.nodes.pop(name, None)
        if old is not None and old is not handle:
            with contextlib.suppress(Exception):  # already gone (a closed tab)
                old.remove()
        self.nodes[name] = handle
        return handle

    def get(self, name: str):
        return self.nodes.get(name)

    def __contains__(self, name: str) -> bool:
        return name in self.nodes

    def __getitem__(self, name: str):
        return self.nodes[name]

    def under(self, prefix: str) -> list:
        """The handles whose names start with ``prefix``."""
        return [h for n, h in self.nodes.items() if n.startswith(prefix)]

    def set_visible(self, name: str, visible: bool) -> None:
        if name in self.nodes:
            self.nodes[name].visible = visible

    def remove(self, *prefixes: str) -> None:
        for name in [n for n in self.nodes if n.startswith(prefixes)]:
            with contextlib.suppress(Exception):  # already gone (a closed tab)
                self.nodes.pop(name).remove()
