"""Fixtures of the physics tests."""

import numpy as np
import pytest
from swabsim.anatomy import get_anatomy


@pytest.fixture(scope="module")
def tube():
    """The analytic bent tube: (anatomy, its field, its target)."""
    a = get_anatomy("bent_tube")
    return a, a.field(), a.target()


def lines(a, n, seed):
    """``n`` seeded insertion lines of anatomy ``a``: (starts on the nostril, ends on the target) (n, 3)."""
    rng = np.random.default_rng(seed)
    return a.nostril.sample(rng, n), a.target_ellipse.sample(rng, n)
