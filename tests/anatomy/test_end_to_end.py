"""The phantom in the engine, end to end: ``swabsim simulate --anatomy phantom`` with the grid and the
exact field gives the same insertion (objectives within 5 %)."""

from __future__ import annotations

import json

import pytest
from swabsim.cli import main

MM = 1e-3


def _simulate(capsys, start, end, field):
    rc = main(
        [
            "simulate",
            "--anatomy",
            "phantom",
            "--start",
            ",".join(map(repr, start)),
            "--end",
            ",".join(map(repr, end)),
            "--force",
            "0.08",
            "--field",
            field,
            "--json",
        ]
    )
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


@pytest.mark.slow
def test_simulate_on_the_phantom_with_both_fields(capsys, phantom):
    # nostril centre -> target centre: the swab touches the valve and the inferior turbinate
    end = tuple(phantom.target_ellipse.center)
    grid = _simulate(capsys, (0.0, 0.0, 0.0), end, "grid")
    exact = _simulate(capsys, (0.0, 0.0, 0.0), end, "exact")
    for res in (grid, exact):
        assert res["reached"] and res["max_contact_force_N"] > 0
    g, e = grid["objective"], exact["objective"]
    assert abs(g - e) <= 0.05 * e, f"grid {g:.4g} J vs exact {e:.4g} J"


def test_floor_line_reaches_without_contact(capsys):
    res = _simulate(capsys, (0.0, -2 * MM, -3 * MM), (0.0949, -2 * MM, -3 * MM), "grid")
    assert res["reached"] and res["max_contact_force_N"] == 0.0
