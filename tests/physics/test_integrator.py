"""The exact integrator (physics/integrator.py): propagators cached in memory and on disk."""

import numpy as np
from swabsim.physics import SwabParams
from swabsim.physics.integrator import propagator


def test_propagators_cached_on_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("SWABSIM_CACHE_DIR", str(tmp_path))
    p = SwabParams(nodes=7, length=0.1)
    P1 = propagator(p, 7e-4)
    files = list((tmp_path / "propagators").glob("*.npz"))
    assert len(files) == 1
    from swabsim.physics import integrator

    integrator._propagator.cache_clear()
    P2 = propagator(p, 7e-4)  # from disk
    assert np.array_equal(P1.Phi, P2.Phi) and np.array_equal(P1.beta, P2.beta)
    files[0].write_bytes(b"garbage")  # a corrupt entry is recomputed, not trusted
    integrator._propagator.cache_clear()
    P3 = propagator(p, 7e-4)
    assert np.allclose(P3.Phi, P1.Phi, rtol=0, atol=1e-15)
