"""The engine's kernel arguments as a few named bundles (numba accepts named tuples of arrays).

- :class:`Model`: what an :class:`~swabsim.physics.simulate.Engine` assembles once per (swab, contact,
  dt): propagator, kinematic maps, step responses, contact constants. Read-only.
- :class:`Law`: the tissue law's constants for one run (paper or mucosa; see tissue.py).
- :class:`Field`: a compiled collision field (kind, parameters, node table; see fields.py).
- :class:`Run`: one run's inputs per row (frames, grasp positions, push, the controller's parameters)
  and its target, with the controller's per-row state (controllers.py).
- :class:`State`: the per-row state the step loop advances (beam state, query caches, contacts,
  the tissue's internal variables).
- :class:`Stats`: what the run reports per row (accumulated by the kernels).

Shapes: B rows, P sample points, S = 2P contact slots (slot p: the nearest wall of point p; slot P + p:
the wall across, from the probe), n = 2 nq state entries.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

__all__ = [
    "RUN_SHARED",
    "Field",
    "Law",
    "Model",
    "Run",
    "State",
    "Stats",
    "new_state",
    "new_stats",
    "take_rows",
]

Model = namedtuple(
    "Model",
    [
        "product",  # the propagator Phi in its decoupled planes (_product.planes)
        "G",  # CSR (indptr, indices, data) of the sample-point displacement map (3P, nq)
        "Sv",  # CSR slope maps v', w' at the foreshortening quadrature points
        "Sw",
        "Wq",  # CSR foreshortening increments between consecutive sample points
        "Kk",  # CSR stiffness on kappa (strain energy)
        "X0",  # (P, 3) undeformed sample points, local frame
        "W",  # (3P, 3P) displacement response per unit point force held over dt
        "Wb",  # (P, P) bound of W's 3 x 3 blocks (_contact_solve.couplings_bound)
        "V",  # (3P, 3P) velocity response
        "betaGT",  # (3P, n) state response per unit point force
        "patch",  # (P,) projected contact area 2 r ds of each sample point, m^2 (mucosa law)
        "radius",  # swab radius r, m
        "dt",  # s
        "move_gain",  # bound of a sample point's displacement per unit of the largest |dq|
        "implicit",  # bool: implicit (default) or the paper's explicit contact scheme
        "mu",  # Coulomb friction
        "product_chunk",  # rows per column product of the free step (a tuning; changes no bit)
        "slopes_shared",  # bool: Sv and Sw have the same row pointers and values (one pass computes both)
    ],
)

Law = namedtuple(
    "Law",
    [
        "code",  # LAW_PAPER or LAW_MUCOSA
        "lam",  # paper law: N/m
        "h_default",  # mucosa thickness where the field has no map, m
        "E_default",  # mucosa modulus where the field has no map, Pa
        "h_override",  # > 0: the run's thickness everywhere, m
        "E_override",  # > 0: the run's modulus everywhere, Pa
        "phi",  # relaxed fraction E_inf / E_0
        "tau",  # relaxation time, s
        "eps",  # exp(-dt / tau)
        "g",  # tau (1 - eps) / dt
        "eps_free",  # exp(-phi dt / tau): free recovery of an open contact over a step
        "ks_scale",  # support stiffness per unit patch area, E_s / l_s (N/m^3)
        "stop_depth",  # the stop: no point's depth past this but by force / stop stiffness (tissue.py), m
        "stop_past_layer",  # mucosa law, map thickness: the stop at max(stop_depth, h + this), m (-1: off)
        "stop_recovery",  # m per step: the paper law's stop lets a point found past it out this fast
        "kb_scale",  # the stop's stiffness per unit patch area, E_b / l_b (N/m^3)
        "memory",  # bool: a point keeps the wall face it left as a constraint (_kernels.step_post)
        "memory_depth",  # m: only a face pressed deeper than this is remembered
        "escape_depth",  # a depth beyond this (twice the swab's radius: its whole section in the wall) is an escape, m
        "rest_steps",  # early stop: consecutive steps at rest (0: off)
        "rest_move",  # early stop: largest sample-point displacement per step at rest, m
        "stall_steps",  # stall stop: steps without the grasp advancing stall_advance (0: off)
        "stall_advance",  # stall stop: the grasp's advance past its furthest that counts as progress, m
        "creep_gain",  # stall stop, mucosa: 1 / phi - 1, a slot's creep left per unit of |u - e| (0: paper)
        "buffer",  # query buffer, m (contact.QUERY_BUFFER)
        "diverge_energy",  # J
    ],
)

Field = namedtuple("Field", ["kind", "par", "table"])

Run = namedtuple(
    "Run",
    [
        "R",  # (B, 3, 3) frames, rows i, j, k
        "b0",  # (B, 3) grasp start points, world
        "faB",  # (B, n) the constant-force controller's input per step, F u
        "max_steps",
        "t_mode",
        "t_par",
        "ctl",  # (B, N_CTL) the controller's parameters per row (controllers.C_*)
        "u0",  # (n,) the state response to a unit base force held over a step, u = beta[:, 0]
        "cs",  # (B, N_CS) the controller's state and outputs per row (controllers.S_*)
        "fhist",  # (B, W) the arrival detector's window of sensor readings
        "snap",  # (B, N_SNAP) the statistics at arrival while a row dwells after it
    ],
)
#: Run fields that are not per row (kept whole by take_rows)
RUN_SHARED = ("t_par", "u0")

State = namedtuple(
    "State",
    [
        "Z",  # (B, n) state
        "Zfree",  # (B, n) free step, then the step's end
        "alive",  # (B,) bool
        "qpos",  # (B, P, 3) where each point was last queried
        "qdist",  # (B, P) its distance then
        "qnrm",  # (B, P, 3) its normal then
        "move",  # (B,) bound of the last step's displacement
        "world",  # (B, P, 3) sample points, world frame
        "need",  # (B,) any point to query
        "needp",  # (B, P) points to query
        "dist",  # (B, P) queried distance
        "nrm",  # (B, P, 3) queried normal (world)
        "probep",  # (B, P) points whose far side was queried
        "dist2",  # (B, P)
        "nrm2",  # (B, P, 3)
        "probe_pts",  # (B P, 3) scratch
        "mem",  # (B, P) bool: the point remembers the wall face it left (slot 2P + p; see step_post)
        "mem_pos",  # (B, P, 3) where that face was queried
        "mem_dist",  # (B, P) its distance then
        "mem_nrm",  # (B, P, 3) its normal then (the face's tangent plane)
        "thk",  # (B, S) mucosa thickness at each slot's query, m
        "mod",  # (B, S) mucosa modulus at each slot's query, Pa
        "tu",  # (B, S) tissue compression of each slot (mucosa), m
        "te",  # (B, S) dashpot displacement of each slot (mucosa), m
        "U_out",  # (B,) strain energy now
        "force_local",  # (B, P, 3) contact force per point, local frame
        "in_contact",  # (B, P) bool
        "icprev",  # (B, P) bool
        "ftot",  # (B,) sum of contact force magnitudes
        "tip_in",  # (B,) the tip has been inside the field's domain
        "rest",  # (B,) consecutive steps at rest
        "xref",  # (B,) the grasp's furthest position when it last advanced stall_advance, m
        "stall",  # (B,) steps since then
        "st_energy",  # (B,) the statistics at that step (the stall's window starts there)
        "st_fsum",  # (B,)
        "st_csteps",  # (B,)
    ],
)

Stats = namedtuple(
    "Stats",
    [
        "energy",  # (B,) integral of U dt, J s
        "steps",  # (B,) steps counted
        "reached",  # (B,) bool
        "diverged",  # (B,) bool
        "t_reach",  # (B,) s (nan: not reached)
        "tip",  # (B, 3) tip, world
        "U_max",  # (B,) J
        "fsum",  # (B,) integral of the contact force, N s
        "fmax",  # (B,) N
        "csteps",  # (B,) steps in contact
        "onsets",  # (B,) contact onsets
        "max_depth",  # (B,) deepest slot into tissue, m
        "escape",  # (B,) 0: no; 1 through the support/wall; 2 across a wall's mid-plane; 3 left the domain
        "stopped",  # (B,) step at which the row was stopped at rest (-1: not)
        "stalled",  # (B,) step at which the row was stopped stalled (-1: not)
        "stall_max",  # (B,) the longest stall of the run (up to arrival), steps
        "escape_step",  # (B,) step of the escape (-1: none)
        "escape_at",  # (B, 3) where (the sample point, world frame)
    ],
)


def new_state(B: int, P: int, n: int, field_present: bool) -> State:
    S2 = 3 * P  # contact slots: nearest wall, wall across (probe), remembered face
    return State(
        Z=np.zeros((B, n)),
        Zfree=np.zeros((B, n)),
        alive=np.ones(B, bool),
        qpos=np.zeros((B, P, 3)),
        qdist=np.full((B, P), -np.inf if field_present else np.inf),
        qnrm=np.zeros((B, P, 3)),
        move=np.zeros(B),
        world=np.zeros((B, P, 3)),
        need=np.zeros(B, bool),
        needp=np.zeros((B, P), bool),
        dist=np.zeros((B, P)),
        nrm=np.zeros((B, P, 3)),
        probep=np.zeros((B, P), bool),
        dist2=np.zeros((B, P)),
        nrm2=np.zeros((B, P, 3)),
        probe_pts=np.zeros((B * P, 3)),
        mem=np.zeros((B, P), bool),
        mem_pos=np.zeros((B, P, 3)),
        mem_dist=np.zeros((B, P)),
        mem_nrm=np.zeros((B, P, 3)),
        thk=np.zeros((B, S2)),
        mod=np.zeros((B, S2)),
        tu=np.zeros((B, S2)),
        te=np.zeros((B, S2)),
        U_out=np.zeros(B),
        force_local=np.zeros((B, P, 3)),
        in_contact=np.zeros((B, P), bool),
        icprev=np.zeros((B, P), bool),
        ftot=np.zeros(B),
        tip_in=np.zeros(B, bool),
        rest=np.zeros(B, np.int64),
        xref=np.full(B, -np.inf),
        stall=np.zeros(B, np.int64),
        st_energy=np.zeros(B),
        st_fsum=np.zeros(B),
        st_csteps=np.zeros(B, np.int64),
    )


def new_stats(B: int) -> Stats:
    return Stats(
        energy=np.zeros(B),
        steps=np.zeros(B, np.int64),
        reached=np.zeros(B, bool),
        diverged=np.zeros(B, bool),
        t_reach=np.full(B, np.nan),
        tip=np.zeros((B, 3)),
        U_max=np.zeros(B),
        fsum=np.zeros(B),
        fmax=np.zeros(B),
        csteps=np.zeros(B, np.int64),
        onsets=np.zeros(B, np.int64),
        max_depth=np.zeros(B),
        escape=np.zeros(B, np.int64),
        stopped=np.full(B, -1, np.int64),
        stalled=np.full(B, -1, np.int64),
        stall_max=np.zeros(B, np.int64),
        escape_step=np.full(B, -1, np.int64),
        escape_at=np.full((B, 3), np.nan),
    )


def take_rows(bundle, rows: np.ndarray, P: int, skip=("t_par",)):
    """The bundle restricted to ``rows`` (copies; the batch compaction). Fields in ``skip`` are not
    per row."""
    out = {}
    for name, v in zip(bundle._fields, bundle):
        if isinstance(v, np.ndarray) and v.ndim >= 1 and name not in skip:
            if name == "probe_pts":
                out[name] = np.zeros((len(rows) * P, 3))
            else:
                out[name] = np.ascontiguousarray(v[rows])
        else:
            out[name] = v
    return type(bundle)(**out)
