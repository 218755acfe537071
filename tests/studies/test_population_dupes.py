"""Duplicate noses: two cases with the same airway surface (NasalSeg's P002 and P003 are, from two
different files) are marked by the import and counted once by the robust study."""

from swabsim.studies.population import distinct_anatomies, mark_duplicates


def test_rows_with_an_earlier_rows_surface_are_marked_in_order():
    rows = [
        {"name": "a", "mesh_sha256": "1"},
        {"name": "b", "mesh_sha256": "2"},
        {"name": "c", "mesh_sha256": "1"},
        {"name": "d", "mesh_sha256": None},
        {"name": "e", "mesh_sha256": "2"},
    ]
    assert mark_duplicates(rows) == [{"name": "c", "duplicate_of": "a"}, {"name": "e", "duplicate_of": "b"}]
    assert rows[2]["duplicate_of"] == "a" and "duplicate_of" not in rows[0] and "duplicate_of" not in rows[3]


def test_distinct_anatomies_keeps_different_noses():
    names, dropped = distinct_anatomies(["phantom", "phantom_narrow"])
    assert names == ["phantom", "phantom_narrow"] and dropped == []
    names, dropped = distinct_anatomies(["phantom", "phantom"])
    assert names == ["phantom"] and dropped == [{"name": "phantom", "duplicate_of": "phantom"}]
