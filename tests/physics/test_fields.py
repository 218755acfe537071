"""The analytic collision fields (physics/fields.py): Lipschitz in air, and a wall in front of the head."""

import numpy as np
import pytest
from swabsim.physics import simulate


@pytest.mark.parametrize("field_cls, bound", [("BentTubeField", 1.0), ("NarrowTubeField", 1.07)])
def test_analytic_fields_are_lipschitz_in_air_and_in_front_of_the_head(field_cls, bound):
    """The engine skips queries by the bound distance(now) >= distance(then) - L |moved| (L = 2):
    the analytic fields must not jump, in particular across x = 0 where the head begins."""
    from swabsim.physics import fields

    f = getattr(fields, field_cls)()
    rng = np.random.default_rng(0)
    a = rng.uniform([-0.01, -0.005, -0.005], [0.02, 0.005, 0.005], size=(20000, 3))
    b = a + rng.normal(scale=1e-3, size=a.shape)
    da, na = f.query(a)
    db, _ = f.query(b)
    air = (da > 0) & (db > 0)
    assert air.sum() > 5000 and (a[air, 0] < 0).sum() > 1000
    ratio = np.abs(da[air] - db[air]) / np.linalg.norm(a[air] - b[air], axis=1)
    assert ratio.max() <= bound * (1 + 1e-9), ratio.max()
    np.testing.assert_allclose(np.linalg.norm(na, axis=1), 1.0, rtol=1e-12)


def test_swab_entering_the_head_from_in_front_of_it_meets_the_wall(tube):
    """A line that starts 20 mm in front of the bent tube and runs into its wall: the tip must be
    stopped by the wall (a constant 'far' distance in front of the head used to hide the wall from
    the query skipping)."""
    from swabsim.physics.fields import BentTubeField

    field = BentTubeField()
    start = np.array([-0.02, 0.0, 0.0])
    end = np.array([0.03, 0.0, 0.012])  # hits the tube wall (radius 4 mm) at x ~ 0.0
    r = simulate(start, end, 0.08, field=field, target=None, time_limit=1.0, trace_every=0.01)
    assert r.contact_steps > 100
    d, _ = field.query(np.asarray(r.trace.nodes[-1]))
    assert d.min() > 1e-3 - 0.5e-3  # no node more than 0.5 mm into tissue (swab radius 1 mm)
