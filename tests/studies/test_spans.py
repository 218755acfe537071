"""Spans: convex hull meshes of reaching lines, their export, and their figures."""

from __future__ import annotations

import io

import numpy as np
import pytest
import trimesh
from swabsim.studies.runner import run_job
from swabsim.studies.spans import DEGENERATE_PAD_M, hull_mesh, spans

from .conftest import CENTER, FAST


def test_hull_of_a_cube():
    pts = np.array([[x, y, z] for x in (0, 1) for y in (0, 2) for z in (0, 3)], float)
    pts = np.concatenate([pts, [[0.5, 1.0, 1.5]]])  # an interior point is not a hull vertex
    mesh, dilated = hull_mesh(pts)
    assert not dilated
    assert mesh.is_watertight and mesh.volume == pytest.approx(6.0, rel=1e-12)
    assert len(mesh.vertices) == 8


def test_hull_of_one_line_is_a_thin_solid():
    mesh, dilated = hull_mesh(np.array([[0.0, 0.0, 0.0], [0.08, 0.0, 0.01]]))
    assert dilated and mesh.is_watertight
    length = np.hypot(0.08, 0.01)
    # a capsule-like solid of radius ~pad around the segment (the icosphere is inscribed: a bit less)
    assert (
        0.5 * np.pi * DEGENERATE_PAD_M**2 * length < mesh.volume < np.pi * DEGENERATE_PAD_M**2 * length * 1.1
    )
    assert hull_mesh(np.zeros((0, 3))) == (None, False)


@pytest.fixture(scope="module")
def small_spans():
    return spans(
        samples=48, thresholds=[0.05, 0.2], force_min=0.001, force_max=0.2, seed=2, optimized=[CENTER], **FAST
    )


def test_spans_contain_exactly_the_reaching_lines(small_spans):
    res = small_spans
    f, ok = res.lines["forces"], res.lines["reached"]
    by_name = {s.name: s for s in res.spans}
    assert set(by_name) == {"span_le_0.05N", "span_le_0.2N", "span_optimized"}
    for t in (0.05, 0.2):
        s = by_name[f"span_le_{t:g}N"]
        m = ok & (f <= t)
        assert s.lines == int(m.sum())
        if s.mesh is not None:
            pts = np.concatenate([res.lines["starts"][m], res.lines["ends"][m]])
            # every endpoint lies inside or on the hull (plane equations of the faces)
            normals, origins = s.mesh.face_normals, s.mesh.triangles[:, 0]
            signed = np.einsum("fk,pfk->pf", normals, pts[:, None, :] - origins[None])
            assert signed.max() <= 1e-9
    wide, narrow = by_name["span_le_0.2N"], by_name["span_le_0.05N"]
    if narrow.mesh is not None:
        assert wide.mesh.volume >= narrow.mesh.volume - 1e-15
    assert by_name["span_optimized"].dilated and by_name["span_optimized"].lines == 1


def test_meshes_export_and_reload(small_spans):
    files = small_spans.files()
    for s in small_spans.spans:
        if s.mesh is None:
            continue
        back = trimesh.load(io.BytesIO(files[f"{s.name}.stl"]), file_type="stl")
        assert back.volume == pytest.approx(s.mesh.volume, rel=1e-5)  # STL stores float32
    scene = trimesh.load(io.BytesIO(files["spans.glb"]), file_type="glb")
    assert {s.name for s in small_spans.spans if s.mesh is not None} <= set(scene.geometry)


def test_spans_job_output(small_spans):
    out = run_job("spans", {"samples": 24, "thresholds": [0.2], "optimized": [CENTER], "seed": 2, **FAST})
    assert set(out.figures) == {"span_top", "span_side"}
    assert all(png[:8] == b"\x89PNG\r\n\x1a\n" for png in out.figures.values())
    assert "spans.glb" in out.files and "span_optimized.stl" in out.files
    assert out.summary["spans"][-1]["name"] == "span_optimized"


def test_spans_refuse_a_path_off_the_nostril():
    from swabsim.studies.paths import PathError

    with pytest.raises(PathError, match="start"):
        spans(
            samples=4, thresholds=[0.1], optimized=[{"start": (0.0, 0.01, 0.0), "end": CENTER["end"]}], **FAST
        )
