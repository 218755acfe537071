"""COBYLA on the narrow phantom (``phantom_narrow``, docs/anatomy.md): the optimised line at 0.08 N
still reaches the target, but, unlike on the default phantom, it has to touch tissue, so its strain
energy is in the paper's range of magnitudes rather than the 1e-13 J of pushing a free swab.

One run from the ellipse centres, seed 0, in-process (about 5-10 s; the full studies are in
docs/studies.md)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def anatomies():
    from swabsim.anatomy import list_anatomies

    assert {"phantom", "phantom_narrow"} <= set(list_anatomies())  # shipped in meshes/


def test_the_optimum_at_0_08_N_reaches_and_touches(anatomies):
    from swabsim.studies.optimize import optimize

    opt = optimize(anatomy="phantom_narrow", force=0.08, starts=1, seed=0).best
    narrow = opt.best
    assert narrow.reached
    # measured 4.5e-5 J (one start from the centres). The objective has several local minima (the
    # common meatus at 1.4e-5 J, the floor channel at 1.2e-6 J; docs/studies.md), so the range spans
    # them with room for engine changes: in contact, well above a free swab's 1e-13 J, and not above
    # the paper's largest optimum (3.0e-4 J) by more than a factor of 2.
    assert 3e-7 < narrow.objective < 6e-4
    assert abs(opt.clinical["pitch_deg"]) < 3.0  # along the floor, parallel to the palate (paper: -0.25)
    assert 0.0 <= opt.clinical["offset_fraction_to_ala"] <= 1.0
    # on the default phantom a line along its contact-free corridor (the docs' floor line, +0.18 mm of
    # rigid clearance) reaches without touching anything: about 1e-13 J
    from swabsim.anatomy import get_anatomy
    from swabsim.physics import simulate

    a = get_anatomy("phantom")
    tx = a.target_ellipse.center[0]
    free = simulate((0.0, -2e-3, -3e-3), (tx, -2e-3, -3e-3), 0.08, field=a.field("grid"), target=a.target(),
                    record_trace=False)  # fmt: skip
    assert free.reached and free.contact_count == 0 and free.objective < 1e-9
    assert narrow.objective > 1e4 * free.objective
