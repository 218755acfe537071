"""Write constant_force_golden.npz: the default engine's arrays on a few fixed runs (10 phantom lines,
4 on the mucosa law, a bent-tube trace), with the propagator's hash and the commit.

tests/physics/test_controllers.py compares the default path with them bitwise. The file was first
written from main at 586a4d5, before the controllers landed (so the test showed they change no bit of
the constant push), and again at 9b30e5e: the sub-stepping of fast pushes (2c71ae6, d226547) had
changed, on purpose, the three phantom lines above 0.2 N and three of the four mucosa lines (the test
is skipped where LAPACK gives other propagator bits, so it went unnoticed there), and at 2137cb8:
the engine's constant maps summed in a fixed order instead of by BLAS (the last bits of the
statistics; every outcome and arrival time the same). When the physics
changes on purpose, write it again from the new engine:

    PYTHONPATH=backend python tests/physics/data/make_golden.py tests/physics/data/constant_force_golden.npz
"""

import hashlib
import subprocess
import sys

import numpy as np
from swabsim.anatomy import get_anatomy
from swabsim.physics import ContactParams, simulate, simulate_batch
from swabsim.physics.beam import SwabParams
from swabsim.physics.integrator import propagator

KEYS = (
    "reached", "time_to_reach_s", "mean_strain_energy_J", "objective", "max_contact_force_N",
    "mean_contact_force_N", "max_strain_energy_J", "contact_count", "contact_steps", "steps", "diverged",
    "final_tip", "max_compression_mm", "escaped", "escape_code", "stopped_at_rest_s",
)  # fmt: skip


def main(path: str) -> None:
    out = {}
    a = get_anatomy("phantom")
    field, target = a.field(), a.target()
    rng = np.random.default_rng(11)
    s, e = a.nostril.sample(rng, 10), a.target_ellipse.sample(rng, 10)
    f = rng.uniform(0.01, 0.3, 10)
    r = simulate_batch(s, e, f, field=field, target=target, time_limit=4.0)
    out.update({"phantom_" + k: np.asarray(getattr(r, k)) for k in KEYS})
    out.update(phantom_s=s, phantom_e=e, phantom_f=f)
    mucosa = ContactParams.preset("mucosa")
    r = simulate_batch(s[:4], e[:4], f[:4] * 2, field=field, target=target, time_limit=2.0, contact=mucosa)
    out.update({"mucosa_" + k: np.asarray(getattr(r, k)) for k in KEYS})
    t = get_anatomy("bent_tube")
    rng = np.random.default_rng(12)
    ts, te = t.nostril.sample(rng, 4), t.target_ellipse.sample(rng, 4)
    one = simulate(ts[0], te[0], 0.05, field=t.field(), target=t.target(), time_limit=1.5, trace_every=0.01)
    out.update(tube_s=ts, tube_e=te)
    for k in ("t", "nodes", "energy", "contact_force"):
        out["tube_trace_" + k] = getattr(one.trace, k)
    p = propagator(SwabParams(), 1e-3)
    out["propagator_sha256"] = np.array(hashlib.sha256(p.Phi.tobytes() + p.beta.tobytes()).hexdigest())
    rev = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    out["commit"] = np.array(rev)
    np.savez_compressed(path, **out)


if __name__ == "__main__":
    main(sys.argv[1])
