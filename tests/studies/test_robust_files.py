"""The robust kind's files: cases.csv, one row per case and scored path (training or all cases, the
held-out cases, the reference paths' held-out rows)."""

import csv
import io

from swabsim.studies.robust import CASE_COLUMNS, cases_csv


def _row(name, reached):
    return {"anatomy": name, "reached": reached, "escaped": False, "success": reached, "objective": 1.0,
            "final_distance_mm": 0.0 if reached else 12.5, "mean_strain_energy_J": 1e-5,
            "max_contact_force_N": 0.4, "max_compression_mm": 0.3, "escape_reason": None}  # fmt: skip


def test_cases_csv_has_every_case_of_every_scored_path():
    summary = {
        "train_cases": [],
        "per_anatomy": [_row("a", True), _row("b", False)],
        "held_out": {
            "per_anatomy": [_row("c", True)],
            "references": {"clinical_advice": {"per_anatomy": [_row("c", False)]}, "paper_optimum": None},
        },
    }
    rows = list(csv.DictReader(io.StringIO(cases_csv(summary))))
    assert tuple(rows[0].keys()) == CASE_COLUMNS
    got = [(r["anatomy"], r["set"], r["path"], r["reached"]) for r in rows]
    assert got == [
        ("a", "train", "optimum", "True"),
        ("b", "train", "optimum", "False"),
        ("c", "held out", "optimum", "True"),
        ("c", "held out", "clinical_advice", "False"),
    ]
    # a scored path without a split: its cases are "all"
    only = list(csv.DictReader(io.StringIO(cases_csv({"per_anatomy": [_row("a", True)]}))))
    assert [(r["set"], r["path"]) for r in only] == [("all", "path")]
