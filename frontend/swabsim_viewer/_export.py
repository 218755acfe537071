"""What the viewer exports: the trajectory for a robot controller (JSON, the simulate job's own file),
and a ``.viser`` recording of a simulation's playback (viewable offline with viser's static player).

Both are pure functions of the data the API returned (the job's trajectory, anatomy metadata, the
trace), so they are tested without a browser.
"""

from __future__ import annotations

import json
import time

import numpy as np
import viser

from ._geometry import (
    SHAFT_RADIUS_M,
    bending_strain,
    colormap,
    ellipse_outline,
    polyline_segments,
    to_scene,
)

__all__ = ["TRAJECTORY_SCHEMA", "playback_recording", "trajectory_json"]

TRAJECTORY_SCHEMA = "swabsim.trajectory/1"


def trajectory_json(document: bytes | dict, path: dict | None = None, job_id: str | None = None) -> bytes:
    """The trajectory for a robot program: the simulate job's own ``trajectory.json`` (made by the
    service, :mod:`swabsim.studies.trajectory`; schema ``swabsim.trajectory/1``, SI units, the
    anatomy's frame: the line, the controller, the commanded and simulated grasp motion and the
    predicted grasp force over time; docs/controllers.md), with the job's id and the clinical
    description the viewer resolved for the line (``POST /paths/resolve``: pitch, yaw, offset), when
    known."""
    doc = json.loads(document) if isinstance(document, (bytes, str)) else dict(document)
    if doc.get("schema") != TRAJECTORY_SCHEMA:
        raise ValueError(f"trajectory: expected schema {TRAJECTORY_SCHEMA}, got {doc.get('schema')!r}")
    doc["created_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    if job_id is not None:
        doc.setdefault("source", {})["job_id"] = job_id
    if path:
        doc["clinical"] = {
            k: path.get(k) for k in ("pitch_deg", "yaw_deg", "offset_mm", "offset_fraction_to_ala")
        }
    return json.dumps(doc, indent=2).encode()


def playback_recording(
    metadata: dict,
    trace: dict,
    mesh: tuple[np.ndarray, np.ndarray] | None = None,
    max_frames: int = 300,
    speed: float = 1.0,
) -> bytes:
    """A ``.viser`` recording of a simulation's playback: the anatomy (mesh ``(vertices (V, 3) m,
    faces (F, 3))`` if any), the ellipses, and the swab at every trace frame (coloured by bending
    strain, contact nodes red), timed at ``speed`` x real time.

    Recorded by a private, headless viser server on an ephemeral loopback port (viser records a
    server's scene, not one tab's), stopped before returning."""
    t = np.asarray(trace["t"], float)
    nodes = np.asarray(trace["nodes"], float)
    contact = np.asarray(trace.get("contact_nodes", np.zeros(nodes.shape[:2], bool)), bool)
    frames = np.unique(np.linspace(0, len(t) - 1, min(len(t), max_frames)).round().astype(int))
    strain = bending_strain(nodes)
    vmax = float(np.percentile(strain, 99)) or 1e-6

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = server.scene
        scene.set_up_direction("+z")
        if mesh is not None:
            scene.add_mesh_simple(
                "/anatomy/mesh",
                to_scene(mesh[0]),
                np.asarray(mesh[1], np.uint32),
                color=(230, 170, 160),
                opacity=0.3,
                side="double",
            )
        for name, colour in (("nostril", (40, 120, 255)), ("target", (255, 140, 0))):
            key = "target" if name == "target" else "nostril"
            rim = to_scene(ellipse_outline(metadata[key]))
            segs = polyline_segments(np.vstack([rim, rim[:1]]))
            scene.add_line_segments(f"/anatomy/{name}", segs, colour, thickness=2.0, thickness_units="screen")
        rec = server.get_scene_serializer()
        swab = None
        previous = None
        for f in frames:
            pts = to_scene(nodes[f])
            seg_val = 0.5 * (strain[f][1:] + strain[f][:-1])
            cols = colormap(seg_val, vmax)
            seg_cols = np.repeat(cols[:, None, :], 2, axis=1)
            node_cols = np.where(
                contact[f][:, None], np.array([230, 20, 20], np.uint8), np.array([40, 40, 40], np.uint8)
            )
            if swab is None:
                swab = scene.add_line_segments(
                    "/swab/shaft", polyline_segments(pts), seg_cols, thickness=3.0, thickness_units="screen"
                )
                dots = scene.add_point_cloud(
                    "/swab/nodes", pts, node_cols, point_size=1.2, point_shape="circle"
                )
            else:
                rec.insert_sleep(max(0.0, float(t[f] - t[previous])) / max(speed, 1e-6))
                swab.points = polyline_segments(pts)
                swab.colors = seg_cols
                dots.points = pts
                dots.colors = node_cols
            previous = f
        rec.insert_sleep(0.5)
        data = rec.serialize()
    finally:
        server.stop()
    return data


def strain_legend(trace: dict) -> tuple[float, str]:
    """(vmax, label) of the strain colour scale of a trace: its 99th percentile of bending strain."""
    s = bending_strain(np.asarray(trace["nodes"], float))
    vmax = float(np.percentile(s, 99)) or 1e-6
    return vmax, f"bending strain (kappa r, r = {SHAFT_RADIUS_M * 1e3:g} mm): 0 to {vmax * 100:.2f} %"
