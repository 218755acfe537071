"""``POST /api/v1/anatomies``: malformed uploads are refused with a 4xx that says what is wrong, nothing
is stored, and the server stays healthy; a valid mesh becomes an ``import`` job."""

from __future__ import annotations

import io
import struct
import zipfile

import numpy as np
import pytest

from .utils.factories import wait_job

URL = "/api/v1/anatomies"


def _binary_stl(tris: np.ndarray, count: int | None = None) -> bytes:
    tris = np.asarray(tris, np.float32).reshape(-1, 3, 3)
    out = bytearray(b"swabsim test".ljust(80, b" "))
    out += struct.pack("<I", len(tris) if count is None else count)
    for t in tris:
        out += struct.pack("<3f", 0, 0, 0) + t.astype("<f4").tobytes() + b"\x00\x00"
    return bytes(out)


def _cube(size=0.02) -> np.ndarray:
    import trimesh

    m = trimesh.creation.box(extents=(size, size, size))
    return m.vertices[m.faces]


def _corpus() -> list[tuple[str, bytes, str, int, str]]:
    """(case, bytes, format, expected status, expected words in the message)."""
    cube = _cube()
    good = _binary_stl(cube)
    nan = cube.copy()
    nan[0, 0, 0] = np.nan
    inf = cube.copy()
    inf[3, 1, 2] = np.inf
    zbuf = io.BytesIO()
    with zipfile.ZipFile(zbuf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("a.stl", b"\0" * 1_000_000)
    rng = np.random.default_rng(0)
    return [
        ("empty", b"", "stl", 422, "empty"),
        ("random bytes", rng.bytes(5000), "stl", 422, "STL"),
        ("short", b"solid", "stl", 422, "shorter"),
        ("truncated", good[:-30], "stl", 422, "truncated"),
        ("padded", good + b"\0" * 50, "stl", 422, "truncated"),
        ("zero triangles", _binary_stl(cube[:0]), "stl", 422, "no triangles"),
        ("NaN vertex", _binary_stl(nan), "stl", 422, "NaN"),
        ("infinite vertex", _binary_stl(inf), "stl", 422, "NaN or infinite"),
        ("10 million faces", _binary_stl(cube[:1], count=10_000_000), "stl", 422, "over the limit"),
        ("zip bomb as stl", zbuf.getvalue(), "stl", 422, "ZIP"),
        ("gzip as stl", b"\x1f\x8b\x08\x00" + rng.bytes(200), "stl", 422, "gzip"),
        ("obj garbage", b"hello world\n" * 50, "obj", 422, "OBJ"),
        ("obj binary", b"\0\1\2v 1 2 3", "obj", 422, "OBJ"),
        ("ply garbage", b"not a ply\n" * 20, "ply", 422, "PLY"),
        ("stl bytes labelled ply", good, "ply", 422, "PLY"),
        ("zip as obj", zbuf.getvalue(), "obj", 422, "ZIP"),
    ]


def test_a_binary_stl_whose_header_starts_with_solid_is_checked_from_its_first_triangle(tmp_path):
    """Some exporters write "solid ..." into a binary STL's 80-byte header: it is not ASCII (no "facet"),
    and its vertices are read from byte 84 (the look for "facet" read past them)."""
    from swabsim.service.importer import UploadRefused, check_stl_vertices

    tris = _cube()
    tris[0, 0, 0] = np.nan
    data = bytearray(_binary_stl(tris))
    data[:80] = b"solid exported by a CAD tool".ljust(80, b" ")
    path = tmp_path / "solid_header.stl"
    path.write_bytes(bytes(data))
    with pytest.raises(UploadRefused, match="1 triangles have NaN"):
        check_stl_vertices(path)
    path.write_bytes(bytes(data[:80]) + _binary_stl(_cube())[80:])
    check_stl_vertices(path)  # the same file with finite vertices passes


def test_malformed_uploads_are_refused(api_sqlite):
    before = api_sqlite.get("/api/v1/anatomies").json()
    data_dir = api_sqlite.app.state.swabsim.config.data_dir
    for case, data, fmt, code, words in _corpus():
        r = api_sqlite.post(
            URL,
            params={"name": "upload_test", "format": fmt},
            content=data,
            headers={"Content-Type": "application/octet-stream"},
        )
        assert r.status_code == code, (case, r.status_code, r.text)
        body = r.json()
        text = body.get("message") or body.get("detail")
        assert words.lower() in text.lower(), (case, text)
        assert api_sqlite.get("/health").status_code == 200
    assert api_sqlite.get("/api/v1/anatomies").json() == before
    assert api_sqlite.get("/api/v1/jobs").json()["total"] == 0
    uploads = data_dir / "uploads"
    assert not uploads.exists() or not [p for p in uploads.rglob("*") if p.is_file()]


def test_bad_upload_parameters(api_sqlite):
    good = _binary_stl(_cube())
    for params, field in (
        ({"name": "../x"}, "name"),
        ({"name": "bent_tube"}, "name"),
        ({"name": "ok", "units": "inch"}, "units"),
        ({"name": "ok", "scale": 0}, "scale"),
        ({"name": "ok", "landmarks": "{nope"}, "landmarks"),
        ({"name": "ok", "format": "exe"}, "format"),
        ({}, "name"),
    ):
        r = api_sqlite.post(URL, params=params, content=good)
        assert r.status_code == 422 and r.json()["message"].startswith(field), (params, r.text)


def test_upload_over_the_size_limit(cluster, tmp_path):
    from .conftest import app_client, make_config

    with app_client(make_config(tmp_path, max_upload_bytes=10_000), cluster.scheduler_address) as api:
        r = api.post(URL, params={"name": "big"}, content=_binary_stl(np.repeat(_cube(), 30, axis=0)))
        assert r.status_code == 413
        assert api.get("/health").status_code == 200


def test_refused_by_the_import_pipeline_reader(api_sqlite):
    """A file that passes the quick checks but is no mesh the reader accepts is refused at upload."""
    r = api_sqlite.post(
        URL, params={"name": "ascii_garbage"}, content=b"solid x\nfacet normal nonsense\nendsolid\n"
    )
    assert r.status_code == 422, r.text
    assert r.json()["message"].startswith("file:")
    assert api_sqlite.get("/api/v1/jobs").json()["total"] == 0


@pytest.mark.slow
def test_upload_and_import_the_phantom_mesh(api_sqlite):
    """The shipped phantom's airway, uploaded as a user's file, goes through the real import pipeline
    on a worker and becomes a listed anatomy with metadata and a mesh."""
    from pathlib import Path

    import swabsim

    stl = Path(swabsim.__file__).resolve().parents[2] / "meshes" / "phantom.stl"
    name = "uploaded_phantom"
    r = api_sqlite.post(URL, params={"name": name, "units": "m"}, content=stl.read_bytes())
    assert r.status_code == 202, r.text
    assert r.json()["kind"] == "import" and r.json()["params"]["upload"].endswith("/source.stl")
    job = wait_job(lambda j: api_sqlite.get(f"/api/v1/jobs/{j}").json(), r.json()["id"], timeout=200)
    assert job["state"] == "succeeded", job
    summary = api_sqlite.get(f"/api/v1/jobs/{job['id']}/result").json()
    assert summary["name"] == name and summary["metadata"]["units"] == "m"
    assert name in [a["name"] for a in api_sqlite.get("/api/v1/anatomies").json()]
    meta = api_sqlite.get(f"/api/v1/anatomies/{name}").json()
    assert set(meta["nostril"]) >= {"center", "normal", "axes", "semi_axes"}
    mesh = api_sqlite.get(f"/api/v1/anatomies/{name}/mesh")
    assert mesh.status_code == 200 and len(mesh.content) > 84
    again = api_sqlite.post(URL, params={"name": name, "units": "m"}, content=stl.read_bytes())
    assert again.status_code == 422 and again.json()["message"].startswith("name:")
