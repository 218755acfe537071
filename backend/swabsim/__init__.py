"""swabsim: simulate and optimise nasopharyngeal swab insertion through the nasal cavity.

Public API (everything else is private to its subpackage)::

    swabsim.simulate(start, end, f_a, field=, target=)       # one insertion (Algorithm 1)
    swabsim.simulate_batch(starts, ends, forces, field=, target=) # many insertions in lockstep
    swabsim.optimize(anatomy="phantom", force=0.08)           # COBYLA over the insertion line
    swabsim.get_anatomy(name), swabsim.list_anatomies()
    swabsim.SwabParams, swabsim.ContactParams                 # model parameters (SI units)
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = [
    "ContactParams",
    "SwabParams",
    "__version__",
    "get_anatomy",
    "list_anatomies",
    "optimize",
    "simulate",
    "simulate_batch",
]


def __getattr__(name):  # lazy: keep `import swabsim` light
    if name in ("simulate", "simulate_batch", "SwabParams", "ContactParams"):
        from . import physics

        return getattr(physics, name)
    if name == "optimize":
        from .studies.optimize import optimize

        return optimize
    if name in ("get_anatomy", "list_anatomies"):
        from . import anatomy

        return getattr(anatomy, name)
    raise AttributeError(name)
