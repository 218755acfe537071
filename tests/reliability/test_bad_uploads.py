"""Bad uploads, extending ``tests/service/test_uploads.py`` (empty, random bytes, short, truncated,
padded, zero triangles, NaN and infinite vertices, 10 million faces, a zip bomb as STL, gzip, OBJ /
PLY garbage, STL bytes labelled PLY, zip as OBJ, ASCII STL with garbage: 17 cases) with 21 more
malformed meshes generated here: degenerate and open triangles, valid meshes of the wrong scale,
coincident vertices, ASCII STL with NaN / inf / truncated / non-numeric vertices, a binary STL whose
header reads like ASCII, OBJ with missing or NaN vertices, OBJ text labelled STL, OBJ without faces,
truncated PLY, archives as PLY and OBJ, UTF-16 text, one megabyte of one word.

Each is refused with a 4xx whose message says what is wrong (checked per case), the server stays
healthy, no job is stored and the stored anatomies and the uploads folder are unchanged."""

from __future__ import annotations

import gzip
import io
import zipfile

import numpy as np

from .conftest import AUTH, binary_stl, box_triangles


def _ascii_stl(tris) -> bytes:
    lines = ["solid test"]
    for t in tris:
        lines += ["facet normal 0 0 0", "outer loop"]
        lines += [f"vertex {float(a)!r} {float(b)!r} {float(c)!r}" for a, b, c in t]
        lines += ["endloop", "endfacet"]
    return ("\n".join(lines + ["endsolid test"]) + "\n").encode()


def corpus() -> list[tuple[str, bytes, dict, int, str]]:
    """(case, bytes, query parameters, expected status, words the message must contain)."""
    box, huge = box_triangles(), box_triangles((5000, 5000, 5000))
    nan, inf = box.copy(), box.copy()
    nan[2, 1, 0] = np.nan
    inf[5, 0, 2] = -np.inf
    import trimesh

    obj_text = trimesh.exchange.obj.export_obj(trimesh.creation.box(extents=(0.02, 0.03, 0.05))).encode()
    zbuf = io.BytesIO()
    with zipfile.ZipFile(zbuf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("airway.ply", b"\0" * 2_000_000)
    ply_head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 10000000\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return [
        ("one degenerate triangle", binary_stl([[[0.01, 0, 0]] * 3]), {}, 422, "enclose no volume"),
        ("collinear triangle", binary_stl([[[0, 0, 0], [1e-3, 0, 0], [2e-3, 0, 0]]]), {}, 422, "no volume"),
        ("one open triangle", binary_stl([[[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]]]), {}, 422, "no volume"),
        ("wrong scale: metres declared mm", binary_stl(box), {"units": "mm"}, 422, "absurd size"),
        ("wrong scale: 5000 units across", binary_stl(huge), {}, 422, "no nasal airway"),
        ("wrong scale: scale 1000", binary_stl(box), {"units": "m", "scale": 1000}, 422, "absurd size"),
        ("all vertices coincide", binary_stl(np.zeros((12, 3, 3))), {}, 422, "coincide"),
        ("ASCII STL with NaN", _ascii_stl(nan), {}, 422, "NaN or infinite"),
        ("ASCII STL with -inf", _ascii_stl(inf), {}, 422, "NaN or infinite"),
        ("ASCII STL truncated", _ascii_stl(box)[:300], {}, 422, "no triangles"),
        (
            "ASCII STL non-numeric",
            b"solid x\nfacet normal 0 0 0\nouter loop\nvertex a b c\nvertex 1 2\nendloop\nendfacet\nendsolid\n",
            {},
            422,
            "not a readable STL",
        ),
        (
            "binary STL, ASCII-like header, cut",
            binary_stl(box, header=b"solid facet")[:-40],
            {},
            422,
            "no triangles",
        ),
        (
            "OBJ face index out of range",
            b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n",
            {"format": "obj"},
            422,
            "OBJ",
        ),
        (
            "OBJ with a NaN vertex",
            b"v 0 0 nan\nv 0.01 0 0\nv 0 0.01 0\nv 0 0 0.01\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n",
            {"format": "obj"},
            422,
            "NaN or infinite",
        ),
        (
            "OBJ without faces",
            b"v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\n",
            {"format": "obj"},
            422,
            "triangle",
        ),
        ("OBJ text labelled STL", obj_text, {}, 422, "binary STL"),
        ("PLY truncated (10 M vertices claimed)", ply_head + b"\0" * 100, {"format": "ply"}, 422, "PLY"),
        ("zip bomb as PLY", zbuf.getvalue(), {"format": "ply"}, 422, "ZIP"),
        ("gzip bomb as OBJ", gzip.compress(b"v 0 0 0\n" * 2_000_000), {"format": "obj"}, 422, "gzip"),
        ("UTF-16 ASCII STL", _ascii_stl(box).decode().encode("utf-16"), {}, 422, "STL"),
        ("one megabyte of one word", b"solid " + b"facet" * 200_000, {}, 422, "no triangles"),
    ]


def test_corpus_is_large_and_distinct():
    cases = corpus()
    assert len(cases) >= 20 and len({c[0] for c in cases}) == len(cases)
    assert len({c[1] for c in cases}) >= len(cases) - 2  # the wrong-scale cases share their bytes


def test_every_malformed_upload_is_refused_with_a_message(offline_app):
    c = offline_app
    before = c.get("/api/v1/anatomies").json()
    data_dir = c.app.state.swabsim.config.data_dir
    stored_before = (
        sorted(p.name for p in (data_dir / "anatomies").iterdir())
        if (data_dir / "anatomies").exists()
        else []
    )
    problems = []
    for i, (case, data, params, code, words) in enumerate(corpus()):
        r = c.post(
            "/api/v1/anatomies",
            params={"name": f"bad_{i}", **params},
            content=data,
            headers={**AUTH, "Content-Type": "application/octet-stream"},
        )
        body = r.json()
        text = body.get("message") or body.get("detail") or ""
        if r.status_code != code or words.lower() not in text.lower():
            problems.append(f"{case}: {r.status_code} {text!r} (expected {code} with {words!r})")
        assert 400 <= r.status_code < 500, (case, r.status_code, r.text)
        assert c.get("/health").status_code == 200
    assert not problems, "\n".join(problems)
    assert c.get("/api/v1/anatomies").json() == before
    assert c.get("/api/v1/jobs").json()["total"] == 0
    stored = (
        sorted(p.name for p in (data_dir / "anatomies").iterdir())
        if (data_dir / "anatomies").exists()
        else []
    )
    assert stored == stored_before
    uploads = data_dir / "uploads"
    assert not uploads.exists() or not [p for p in uploads.rglob("*") if p.is_file()]


def test_upload_without_the_token_is_refused_and_stores_nothing(offline_app):
    c = offline_app
    r = c.post("/api/v1/anatomies", params={"name": "sneaky"}, content=binary_stl(box_triangles()))
    assert r.status_code == 401
    assert c.get("/api/v1/jobs").json()["total"] == 0
