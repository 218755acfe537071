"""Rigid-line clearance: against a dense exact reference, clear and blocked lines, speed, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from swabsim.anatomy import clearance

MM = 1e-3


def _reference(field, s, e, radius=1 * MM, stop_short=2 * MM, step=0.05 * MM):
    s, e = np.asarray(s, float), np.asarray(e, float)
    u = (e - s) / np.linalg.norm(e - s)
    length = np.linalg.norm(e - s) - stop_short
    ts = np.arange(0.0, length + 1e-12, step)
    d, _ = field.query(s + ts[:, None] * u)
    return float(d.min() - radius)


@pytest.mark.parametrize(
    "start, end",
    [
        ((0.0, -2 * MM, -3 * MM), (0.0949, -2 * MM, -3 * MM)),  # the floor line: clear
        ((0.0, 0.0, 0.0), (0.0949, 0.0, 0.0)),  # the centre line: grazes the valve
        ((0.0, -2 * MM, -3 * MM), (0.075, -2 * MM, 0.040)),  # steep: into the turbinates
        ((0.0, 3 * MM, 2 * MM), (0.0949, -4 * MM, -3 * MM)),  # oblique
    ],
)
def test_clearance_matches_a_dense_exact_reference(phantom, pure_exact, start, end):
    out = clearance(phantom, start, end)
    ref = _reference(pure_exact, start, end)
    assert out["clearance_m"] == pytest.approx(ref, abs=0.02 * MM + 0.005 * abs(ref))
    assert out["feasible"] == (ref >= 0)
    assert out["radius_m"] == 1 * MM and out["stop_short_m"] == 2 * MM
    assert np.allclose(out["start"], start)


def test_clear_line_uses_the_fcl_capsule(phantom, pure_exact):
    # a line through the middle of the nasopharynx, clear by several millimetres
    start, end = (0.080, -8 * MM, 5 * MM), (0.092, -8 * MM, 5 * MM)
    out = clearance(phantom, start, end, stop_short=0.0)
    assert out["method"] == "fcl capsule"
    assert out["clearance_m"] > 2 * MM
    assert out["clearance_m"] == pytest.approx(
        _reference(pure_exact, start, end, stop_short=0.0), abs=0.01 * MM
    )
    assert out["contact_intervals_m"] == []


def test_blocked_line_reports_where(phantom):
    out = clearance(phantom, (0.0, -2 * MM, -3 * MM), (0.075, -2 * MM, 0.040))
    assert not out["feasible"] and out["clearance_m"] < -2 * MM
    assert out["contact_intervals_m"] and all(a <= b for a, b in out["contact_intervals_m"])
    assert out["checked_length_m"] == pytest.approx(np.linalg.norm([0.075, 0.0, 0.043]) - 2 * MM)


def test_clearance_of_random_lines_is_consistent(phantom):
    """Speed is the bench row clearance_query_ms, not a timed assert. A line's clearance does not
    depend on which lines were queried before it."""
    rng = np.random.default_rng(11)
    starts = phantom.nostril.sample(rng, 12)
    ends = phantom.target_ellipse.sample(rng, 12)
    first = [clearance(phantom, s, e)["clearance_m"] for s, e in zip(starts, ends)]
    again = [clearance(phantom, s, e)["clearance_m"] for s, e in zip(starts[::-1], ends[::-1])][::-1]
    assert np.allclose(first, again, rtol=0, atol=1e-12)
    assert all(np.isfinite(first))


def test_package_entry_point_and_analytic_anatomies():
    out = clearance("narrow_tube", (0.0, 0.0, 0.0), (0.09, 0.0, 0.0))
    # the 1.6 mm throat of the narrowing tube leaves 0.6 mm around a 1 mm swab
    assert out["clearance_m"] == pytest.approx(0.6 * MM, abs=0.01 * MM)
    assert out["method"].startswith("sampled")


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"end": (0.0, 0.0, 0.0)}, "end"),
        ({"radius": 0.0}, "radius"),
        ({"stop_short": -1.0}, "stop_short"),
        ({"start": (float("nan"), 0.0, 0.0)}, "start"),
    ],
)
def test_bad_input(phantom, kwargs, field):
    args = {"start": (0.0, 0.0, 0.0), "end": (0.09, 0.0, 0.0), **kwargs}
    with pytest.raises(ValueError, match=field):
        clearance(phantom, args.pop("start"), args.pop("end"), **args)


def test_package_level_clearance_stays_a_function_after_every_submodule_is_imported():
    """``swabsim.anatomy.clearance`` is the API function whatever was imported before it: no submodule
    of that name exists to rebind it ("'module' object is not callable" in whichever test ran later,
    when the implementation was a submodule called clearance)."""
    import importlib
    import pkgutil

    import swabsim.anatomy as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        importlib.import_module(f"swabsim.anatomy.{info.name}")
    from swabsim.anatomy import clearance as fn

    assert callable(fn) and pkg.clearance is fn
    r = fn("bent_tube", [0.0, 0.0, 0.0], [0.03, 0.0, 0.0])
    assert r["clearance_m"] > 0
