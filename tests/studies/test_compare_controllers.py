"""compare-controllers and the arrival detector's statistics (precision, recall, delay)."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from swabsim.studies.compare_controllers import (
    CompareControllersParams,
    CompareControllersSummary,
    detector_stats,
)
from swabsim.studies.runner import run_job

from .conftest import CENTER, FAST


def test_detector_stats_counts():
    nan = np.nan
    reached = [True, True, True, False, True, False]
    t_reach = [1.0, 1.0, 1.0, nan, 2.0, nan]
    t_det = [1.04, 0.97, 0.5, 0.8, nan, nan]  # true, true (within 50 ms before), early, jam, missed, quiet
    d = detector_stats(reached, t_reach, t_det)
    assert (d["detections"], d["true"], d["false"], d["false_unreached"], d["missed"]) == (4, 2, 2, 1, 2)
    assert d["precision"] == 0.5 and d["recall"] == 0.5
    assert d["delay_median_s"] == pytest.approx(0.005) and d["delay_p90_s"] == pytest.approx(0.033)
    empty = detector_stats([False], [nan], [nan])
    assert empty["precision"] is None and empty["recall"] is None and empty["delay_median_s"] is None


SMALL = {**FAST, "samples": 4, "time_limit": 1.0, "seed": 2, "force": 0.1}


def test_compare_controllers_rows_and_determinism():
    """One row per controller over the same seeded lines (a seed gives the same numbers again), the
    optimum's force-depth curve per controller, the figures, and a summary its model describes."""
    body = {**SMALL, "optimum": CENTER}
    out = run_job("compare-controllers", body)
    s = out.summary
    CompareControllersSummary.model_validate(s)
    assert [r["controller"] for r in s["rows"]] == ["constant-force", "velocity", "admittance"]
    for r in s["rows"]:
        assert r["lines"] == 4 and 0 <= r["reached"] <= 4
        assert r["peak_grasp_force_N"]["max"] >= r["peak_grasp_force_N"]["median"] > 0
        assert r["optimum"]["reached"] in (True, False) and "detector" in r
        name = r["controller"]
        fd = out.arrays[f"optimum_{name}_force_depth"]
        assert fd.shape == (len(out.arrays[f"optimum_{name}_t"]), 2)
        assert out.arrays[f"{name}_reached"].shape == (4,)
    assert s["controller"]["kind"] is None and s["controller"]["compared"] == [
        r["controller"] for r in s["rows"]
    ]
    assert set(out.figures) == {"controllers", "force_depth"}
    again = run_job("compare-controllers", body).summary
    for a, b in zip(s["rows"], again["rows"]):
        assert a["reached"] == b["reached"] and a["peak_contact_force_N"] == b["peak_contact_force_N"]
        assert a["optimum"] == b["optimum"]
    np.testing.assert_array_equal(out.arrays["starts"], run_job("compare-controllers", body).arrays["starts"])


@pytest.mark.parametrize(
    "change, field",
    [
        ({"controllers": ["velocity", "velocity"]}, "controllers"),
        ({"controllers": []}, "controllers"),
        ({"controllers": ["pid"]}, "controllers"),
        ({"controller": "velocity"}, "controller"),
        ({"samples": 0}, "samples"),
        ({"dwell": -1.0}, "dwell"),
    ],
)
def test_bad_params_name_the_field(change, field):
    with pytest.raises(ValidationError) as exc:
        CompareControllersParams.model_validate({**SMALL, **change})
    err = exc.value.errors()[0]
    where = ".".join(str(x) for x in err["loc"]) or err["msg"]
    assert where.startswith(field) or err["msg"].split("Value error, ")[-1].startswith(field), err


def test_sweep_reports_the_detector():
    out = run_job("sweep", {**FAST, "samples": 3, "bins": 2, "seed": 5, "dwell": 0.1})
    d = out.summary["detector"]
    assert d["detections"] == d["true"] + d["false"] and "delay_median_s" in d
    assert out.summary["aborted"] == 0 and "arrival_detected_s" in out.arrays
