"""Swab physics: beam FEM, exact integrator, contact, and the simulation engine (Algorithm 1).
Knows nothing of files (beyond the propagator cache), HTTP or jobs."""

from .beam import BeamModel, SwabParams
from .contact import ContactParams
from .fields import CollisionField, EllipseTarget, PlaneTarget, Target
from .simulate import BatchResult, Engine, SimResult, Trace, engine, simulate, simulate_batch

__all__ = [
    "BatchResult",
    "BeamModel",
    "CollisionField",
    "ContactParams",
    "EllipseTarget",
    "Engine",
    "PlaneTarget",
    "SimResult",
    "SwabParams",
    "Target",
    "Trace",
    "engine",
    "simulate",
    "simulate_batch",
]
