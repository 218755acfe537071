"""Insertion starts clear of tissue (``clear_starts`` of a sweep).

The paper samples starts over the whole nostril ellipse, so a tip sampled near its rim may begin
partly inside the wall (``start_overlap_mm`` of a result). With ``clear_starts`` such starts are drawn
again; this module holds that redraw and the pre-run check that it can end. It depends on numpy only,
so the job table (``kinds``) and the sweep both use it without importing each other.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CLEAR_MIN_FRACTION", "CLEAR_PROBE", "CLEAR_ROUNDS", "clear_fraction", "clear_starts"]

#: rounds of redrawing before clear_starts gives up; with at least CLEAR_MIN_FRACTION of the ellipse
#: clear (the pre-run check), a start is left in the wall with probability < 0.98^1000 = 2e-9
CLEAR_ROUNDS = 1000
CLEAR_MIN_FRACTION = 0.02
CLEAR_PROBE = 4000  #: points of the pre-run check's seeded sample of the ellipse


def clear_fraction(anatomy, field, radius: float) -> float:
    """The fraction of the nostril ellipse (a fixed seeded sample of CLEAR_PROBE points) where a tip
    sphere of ``radius`` m starts clear of tissue."""
    pts = anatomy.nostril.sample(np.random.default_rng(0), CLEAR_PROBE)
    d, _n = field.query(pts)
    return float(np.mean(np.asarray(d) >= radius))


def clear_starts(anatomy, field, radius: float, starts, seed: int) -> np.ndarray:
    """The starts with every one whose tip sphere (radius m) would begin inside tissue drawn again on
    the nostril ellipse, from the seed's second stream (so the ends, forces and the starts that were
    clear keep the values of the plain sample). Raises ValueError naming ``clear_starts`` when the
    ellipse has too few clear points (the pre-run check refuses such a job first)."""
    starts = np.array(starts, dtype=float)
    rng = np.random.default_rng([seed, 2])
    bad = np.arange(len(starts))
    for _ in range(CLEAR_ROUNDS):
        d, _n = field.query(starts[bad])
        bad = bad[np.asarray(d) < radius]
        if not bad.size:
            return starts
        starts[bad] = anatomy.nostril.sample(rng, bad.size)
    raise ValueError(
        f"clear_starts: after {CLEAR_ROUNDS} rounds {bad.size} of {len(starts)} starts still leave a "
        f"tip of radius {radius:g} m inside tissue: the nostril ellipse of {anatomy.name!r} has (almost) "
        "no point where the swab fits"
    )
