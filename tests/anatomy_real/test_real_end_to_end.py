"""The real CBCT airway in the engine and the studies (issue 9): what is robust today.

No straight line from the nostril ellipse clears a 1 mm swab on this case (test_real_insertion.py):
the passage at the valve is narrower than the swab, and every insertion jams there, 14-16 mm in
(docs/real_anatomy.md, "End to end"). So these tests assert what holds whatever the outcome: the swab
advances into the nose and stays there (before the engine's second contact constraint and material
damping, commit 1cc9380, it gained far more strain energy than the push supplied and was thrown back
out), the runs are complete, the studies run on the case with physical lines, and the optimiser
never reports worse than its start. The arrival along the floor line is an expected failure: this
segmented cavity does not let a 2 mm swab through stationary tissue.
"""

from __future__ import annotations

import numpy as np
import pytest

MM = 1e-3


@pytest.fixture(scope="module")
def floor_run(real_anatomy):
    from swabsim.anatomy.landmarks import floor_line
    from swabsim.physics.simulate import simulate

    start, end = floor_line(real_anatomy.metadata)
    res = simulate(start, end, 0.08, field=real_anatomy.field("grid"), target=real_anatomy.target())
    return start, end, res


def test_floor_line_simulation_enters_the_nose(floor_run):
    start, end, res = floor_run
    nodes = res.trace.nodes
    assert not res.diverged
    assert res.steps == 7000 or res.reached  # the full 7 s unless it arrives
    # the tip leaves the nostril ellipse and advances at least 10 mm along the line into the nose
    # (measured: to 14-15 mm, the valve, where the 2 mm swab meets the 1.5-2 mm passage)
    u = (np.asarray(end) - np.asarray(start)) / np.linalg.norm(np.asarray(end) - np.asarray(start))
    advance = (nodes[:, -1] - np.asarray(start)) @ u
    assert advance.max() >= 10 * MM, advance.max()
    assert res.max_contact_force_N > 0.0  # the passage is narrower than the swab
    # jammed, it stays in the nose: once 10 mm in, the tip never comes back out of the nostril
    inside = np.flatnonzero(advance >= 10 * MM)[0]
    assert advance[inside:].min() > 0.0, advance[inside:].min()
    # and its strain energy never exceeds the work the push has done (f_a times the base travel)
    travel = np.maximum.accumulate((nodes[:, 0] - nodes[0, 0]) @ u)
    assert (res.trace.energy <= 0.08 * np.maximum(travel, 0.0) + 1e-9).all(), res.trace.energy.max()


def test_floor_line_jams_at_the_valve_and_does_not_reach(floor_run):
    """The measured outcome (docs/real_anatomy.md): the 2 mm swab jams at the valve, where the
    passage is 1.5-2 mm wide; no straight line clears this cavity and the stationary tissue does not
    let it through at 0.08 N. If a model change lets it through, this test says so."""
    res = floor_run[2]
    assert not res.reached and res.objective == 1000.0
    tip = np.asarray(res.final_tip)
    assert 12e-3 <= tip[0] <= 17e-3, tip  # measured 14.7 mm in (the valve)
    assert res.max_contact_force_N < 1.0  # wedged, not thrown about (measured 0.31 N)


def _on_disk(e, pts, tol=1e-9):
    c, (a0, a1), (s0, s1) = np.asarray(e["center"]), np.asarray(e["axes"]), e["semi_axes"]
    q = np.asarray(pts) - c
    n = np.cross(a0, a1)
    return (np.abs(q @ n) <= 1e-9) & (((q @ a0) / s0) ** 2 + ((q @ a1) / s1) ** 2 <= 1 + tol)


def test_optimize_runs_on_the_real_case_and_never_reports_worse_than_its_start(real_anatomy):
    from swabsim.studies.optimize import optimize

    meta = real_anatomy.metadata
    res = optimize(anatomy=real_anatomy.name, force=0.08, starts=1, seed=0, max_evaluations=12)
    first = res.history[0]
    assert 1 <= res.evaluations <= 12
    assert res.best.best.objective <= first.objective
    assert all(e.force_N == 0.08 for e in res.history)
    assert _on_disk(meta["nostril"], [e.start for e in res.history]).all()  # every simulated line is physical
    assert _on_disk(meta["target"], [e.end for e in res.history]).all()
    if not any(e.reached for e in res.history):  # today's outcome: a flat landscape at the penalty
        assert res.best.best.objective == 1000.0


def test_a_small_sweep_runs_on_the_real_case(real_anatomy):
    from swabsim.studies.sweep import sweep

    meta = real_anatomy.metadata
    res = sweep(anatomy=real_anatomy.name, samples=8, seed=0)
    summary = res.to_json()
    assert summary["samples"] == 8 and 0.0 <= summary["success_rate"] <= 1.0
    assert summary["diverged"] == 0
    assert _on_disk(meta["nostril"], res.lines["starts"]).all()
    assert _on_disk(meta["target"], res.lines["ends"]).all()
    f = np.asarray(res.lines["forces"])
    assert ((f >= 0.001) & (f <= 0.2)).all()


@pytest.mark.parametrize("law", ["paper", "mucosa"])
def test_early_stop_changes_nothing_on_the_real_case(real_anatomy, law):
    """Issue 13: 24 seeded lines over 0.001-1 N on the CBCT case, with and without the early stop at
    rest: the same objectives, arrivals and arrival times, bit for bit (the bench row
    early_stop_identity runs 400 lines per preset)."""
    from swabsim.physics import ContactParams, simulate_batch
    from swabsim.studies.sweep import sample_lines

    s, e, f = sample_lines(real_anatomy, 24, 0.001, 1.0, 3)
    kw = dict(field=real_anatomy.field("grid"), target=real_anatomy.target(), contact=ContactParams.preset(law),
              time_limit=3.0)  # fmt: skip
    on, off = simulate_batch(s, e, f, early_stop=True, **kw), simulate_batch(s, e, f, early_stop=False, **kw)
    np.testing.assert_array_equal(on.objective, off.objective)
    np.testing.assert_array_equal(on.reached, off.reached)
    np.testing.assert_array_equal(on.time_to_reach_s, off.time_to_reach_s)
    np.testing.assert_array_equal(on.escaped, off.escaped)
    if law == "paper":  # most rows wedge at the valve and come to rest (measured: 70 % of row-steps saved)
        assert np.isfinite(on.stopped_at_rest_s).sum() >= 6


def test_no_point_of_the_swab_goes_past_the_stop_along_the_floor_line(real_anatomy):
    """Issue 18: the floor line at 0.1-0.6 N with the mucosa preset: the layer is pressed up to the stop
    (behind the map's layer: max(0.9 r, h + l_s)) and no further but by the bone's give, nothing
    escapes, the swab stays in the nose (it jams at the nasal valve's pocket 16-18 mm in, measured;
    docs/real_anatomy.md)."""
    from swabsim.anatomy.landmarks import floor_line
    from swabsim.physics import ContactParams, simulate_batch

    start, end = floor_line(real_anatomy.metadata)
    f = np.array([0.1, 0.2, 0.4, 0.6])
    r = simulate_batch(np.tile(start, (4, 1)), np.tile(end, (4, 1)), f, field=real_anatomy.field("grid"),
                       target=real_anatomy.target(), contact=ContactParams.preset("mucosa"), time_limit=3.0)  # fmt: skip
    assert not r.escaped.any()
    # the deepest stop anywhere on this case: the thickest layer of its map (the valve's, capped) + l_s
    h_max = float(np.max(real_anatomy.field("grid").kernel_spec()[2][:, 4]))
    stop_mm = max(0.9, (h_max + ContactParams().base_length) * 1e3)
    assert (r.max_compression_mm <= stop_mm + 0.02).all(), (r.max_compression_mm, stop_mm)
    # the layer gives (measured 0.34, 0.78, 1.22, 1.64 mm): the 0.9 r stop of session 4 no longer binds
    assert np.all(np.diff(r.max_compression_mm) > 0) and r.max_compression_mm[-1] > 1.0
    # with the stop at 0.9 r everywhere (layer_stop off) the same pushes hold at 0.9 mm
    r0 = simulate_batch(np.tile(start, (4, 1)), np.tile(end, (4, 1)), f, field=real_anatomy.field("grid"),
                        target=real_anatomy.target(), contact=ContactParams.preset("mucosa", layer_stop=False),
                        time_limit=3.0)  # fmt: skip
    assert not r0.escaped.any() and (r0.max_compression_mm <= 0.9 + 0.02).all(), r0.max_compression_mm
    assert (r.final_tip[:, 0] > 10 * MM).all() and (r.final_tip[:, 0] < 20 * MM).all(), r.final_tip
