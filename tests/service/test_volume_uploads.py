"""``POST /api/v1/anatomies`` with label volumes (NIfTI, NRRD) and a ``label`` (population issue 17):
bad volumes and absent labels are refused at upload (422 naming the field), nothing is queued; a
NasalSeg-like NRRD with labels 3,4,5 becomes an ``import`` job that stores the anatomy. The
``population_import`` job kind refuses an empty folder with 422."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from .utils.factories import wait_job

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "anatomy"))
import nasalseg_like as ns

URL = "/api/v1/anatomies"


@pytest.fixture(scope="module")
def nrrd_bytes(tmp_path_factory):
    return ns.write_nrrd(tmp_path_factory.mktemp("vol") / "case.nrrd").read_bytes()


def test_volume_uploads_are_checked_before_queueing(api_sqlite, nrrd_bytes):
    cases = [
        ({"name": "v1", "format": "nrrd", "label": "3,4,9"}, nrrd_bytes, "label", "no voxel of label 9"),
        ({"name": "v2", "format": "nrrd"}, b"hello, not a volume" * 10, "file", "not an NRRD"),
        ({"name": "v3", "format": "nii"}, b"\0" * 400, "file", "not a NIfTI"),
        ({"name": "v4", "format": "nii.gz"}, b"plain text" * 50, "file", "gzip"),
        ({"name": "v5", "format": "nrrd", "label": "3;4"}, nrrd_bytes, "label", ""),
        (
            {"name": "v6", "format": "stl", "label": "3"},
            b"solid x\nfacet normal 0 0 0\n",
            "label",
            "label volumes",
        ),
    ]
    for params, body, field, words in cases:
        r = api_sqlite.post(URL, params=params, content=body)
        assert r.status_code == 422, (params, r.text)
        assert field in r.text and words in r.text, (params, r.text)
    assert api_sqlite.get("/api/v1/jobs").json()["total"] == 0


def test_population_import_job_refuses_an_empty_folder(api_sqlite, tmp_path):
    r = api_sqlite.post("/api/v1/jobs/population_import", json={"folder": str(tmp_path)})
    assert r.status_code == 422 and "holds no label volume" in r.text
    r = api_sqlite.post("/api/v1/jobs/robust", json={"anatomies": "phantom,nosuch_case"})
    assert r.status_code == 422 and "unknown anatomy 'nosuch_case'" in r.text
    assert api_sqlite.get("/api/v1/jobs").json()["total"] == 0


def test_population_import_refuses_an_unreadable_folder_name(api_sqlite):
    """A folder name too long for the file system (the live fuzz's 500) is a 422 naming the field."""
    r = api_sqlite.post("/api/v1/jobs/population_import", json={"folder": "0" * 900})
    assert r.status_code == 422 and "folder" in r.text and "cannot be read" in r.text, r.text
    assert api_sqlite.get("/api/v1/jobs").json()["total"] == 0


@pytest.mark.slow
def test_upload_and_import_a_label_volume(api_sqlite, nrrd_bytes):
    r = api_sqlite.post(
        URL, params={"name": "vol_case", "format": "nrrd", "label": "3,4,5"}, content=nrrd_bytes
    )
    assert r.status_code == 202, r.text
    assert r.json()["params"]["label"] == "3,4,5" and r.json()["params"]["upload"].endswith("/source.nrrd")
    job = wait_job(lambda j: api_sqlite.get(f"/api/v1/jobs/{j}").json(), r.json()["id"], timeout=400)
    assert job["state"] == "succeeded", job
    meta = api_sqlite.get("/api/v1/anatomies/vol_case").json()
    assert meta["source"]["volume"]["label"] == "3,4,5"
    assert meta["source"]["volume"]["septal_leaks"]["passages_from_labels"] == {
        "right": 3,
        "left": 4,
        "pharynx": 5,
    }
