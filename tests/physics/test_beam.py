"""The beam model (physics/beam.py): its strain energy and its parameters' checks."""

import numpy as np
import pytest
from swabsim.physics import SwabParams
from swabsim.physics.beam import BeamModel


def test_strain_energy_matches_quadratic_form():
    m = BeamModel(SwabParams(nodes=11))
    rng = np.random.default_rng(0)
    q = rng.normal(size=(3, m.nq)) * 1e-4
    U = m.strain_energy(q)
    for i in range(3):
        k = q[i, 1:]
        assert U[i] == pytest.approx(0.5 * k @ m.K_kappa @ k, rel=1e-12)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(nodes=4), "nodes"),
        (dict(length=-1.0), "length"),
        (dict(radius=float("nan")), "radius"),
    ],
)
def test_bad_swab_parameters_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        SwabParams(**kwargs)
