"""Algorithm 1: push the swab along a line until the tip reaches the target, with a constant force
(the paper's) or another controller on the grasp (controllers.py).

One engine (:class:`Engine`) advances B insertions in lockstep: the state matrix Z (B, 2 n_q) is
propagated as one product Z Phi^T, the contact queries and forces are vectorised over the batch.
:func:`simulate` is the same engine with B = 1, so single and batched results are the same physics.

Kinematics. For an insertion from ``start`` towards ``end`` the axis is i = (end - start)/|end - start|;
j = normalize(z_hat x i) (z_hat the frame's +z, or +y when i is vertical) and k = i x j form a fixed
right-handed frame. A point at undeformed arc length x is at
    b0 + (x0 + x + u(x)) i + v(x) j + w(x) k,   b0 = start - L i,   u = s - h
so that the tip starts at ``start`` and the grasp L behind it.

Step size. ``dt`` is the largest step; a row whose grasp can move faster than ``max_step_travel``
swab radii per step runs at dt / k instead (k the smallest integer that brings it there), computed
from what bounds its speed: the push's terminal speed f / alpha_x (constant force; the servo's force
limit for the velocity and admittance controllers), or the commanded speed (velocity). The contact
solve linearises each wall at the start of a step: a point that travels a sizeable part of its radius
in one step can clear a corner's rim or a slit's edge between two queries (measured on the CBCT case:
at 1 N a point moves 1.25 mm a step at dt = 1 ms, and the floor line "got through" the valve at
dt = 1 ms only, stopping at 17.3 mm at 0.5 and 0.25 ms). Rows are grouped by k and each group runs on
the engine of its own step; a row's k depends on its own force and controller only, so single and
batched runs stay bitwise equal. The paper's forces (<= 0.2 N with the paper's swab) run at dt itself.

One file of about 900 lines: the engine (its assembly from the swab and the law, the run loop with
its compaction, traces and progress), the results it returns and the public entry points
(``simulate``, ``simulate_batch`` with the sub-steps) are one API over one Engine object; the
compiled step is _kernels.py, the state bundles _state.py.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from .. import engine_defaults as D
from ._contact_solve import couplings_bound, new_work
from ._kernels import (
    ESCAPE_DOMAIN,
    ESCAPE_MIDPLANE,
    ESCAPE_SUPPORT,
    probe_mask,
    run_steps,
    step_post,
    step_pre,
)
from ._product import CHUNK_ROWS, matmul_sequential, planes
from ._state import RUN_SHARED, Field, Law, Model, Run, Stats, new_state, new_stats, take_rows
from .beam import BeamModel, SwabParams
from .contact import (
    ESCAPE_DEPTH_FRACTION,
    MEMORY_DEPTH_FRACTION,
    MUCOSA_MODULUS,
    MUCOSA_THICKNESS,
    QUERY_BUFFER,
    STOP_FRACTION,
    STOP_LENGTH,
    STOP_MODULUS,
    STOP_RECOVERY,
    ContactParams,
)
from .controllers import (
    ABORT_FORCE,
    ABORT_REASONS,
    C_WIN,
    N_SNAP,
    S_ABORT,
    S_ARRIVE,
    S_DEPTH,
    S_DETECT,
    S_FA,
    S_FG,
    S_FMAX,
    S_VC_NOW,
    S_VEL,
    S_XC_NOW,
    Controller,
    controller_table,
    new_controller_state,
)
from .fields import CollisionField, EllipseTarget, PlaneTarget, Target
from .integrator import propagator
from .tissue import LAW_MUCOSA, LAW_PAPER, sls_coefficients

__all__ = ["BatchResult", "Engine", "SimResult", "Trace", "insertion_frame", "simulate", "simulate_batch"]

DEFAULT_DT = D.DT  #: s; the engine's step (the paper's), the largest step of a run (max_step_travel)
DEFAULT_TIME_LIMIT = D.TIME_LIMIT  #: s; the paper's time limit of one insertion
PENALTY = 1000.0  #: objective of an insertion that does not reach the target (paper, Algorithm 1)
DIVERGED_ENERGY = 1e3  #: J; a swab storing more than this has blown up (it stores ~1e-4 J normally)
#: early stop: a row whose sample points all move less than REST_MOVE per step (displacement and
#: velocity x dt bounds) for REST_STEPS steps in a row, with its contact set unchanged and the tissue
#: relaxed, is at rest (see _kernels.step_post). A swab wedged for good moves ~4e-15 m per step
#: (rounding); one still sliding or chattering moves > 1e-6 m. Measured to change no objective (docs).
REST_STEPS = 100
REST_MOVE = 1e-10  #: m per step
#: stall stop (see _kernels.step_post; ``stall_time`` of a run, s, 0: off): a row whose grasp has not
#: advanced STALL_ADVANCE past its furthest for stall_time s under a constant push, with the tissue
#: settled (mucosa: no slot's creep left under its present load above STALL_ADVANCE), is taken not to
#: arrive. Unlike the rest stop it ends rows that still vibrate where
#: they are wedged (the paper law's friction at dt = 1 ms keeps many from ever resting), so it carries
#: their statistics on at their means over the stall: outcomes and objectives unchanged where measured
#: (docs/studies.md "The stall stop"), the response-force means of the rows it ends within a fraction.
STALL_TIME = D.STALL_TIME
STALL_ADVANCE = (
    1e-5  #: m; 1 % of the swab's radius, 3 x a wedged vibrating line's grasp range (3 um over 4 s)
)
#: the default largest travel of a swab point per step, in swab radii, per tissue preset (see the
#: module docstring). paper: 0.25, so that with the paper's swab (r = 1 mm, alpha_x = 0.8 N s/m) its
#: forces up to 0.2 N run at dt = 1 ms, bit for bit; mucosa (real anatomy): 0.125, where the success
#: rate converges (measured on real1 with a 1 mm shaft: 41 % of 400 lines at 0.25, 19 % at 0.125, and
#: the same 8 of 40 lines at 0.125 and 0.0625)
MAX_STEP_TRAVEL = D.MAX_STEP_TRAVEL
MAX_SUBSTEPS = 64  #: a step is never split into more than this
COMPACT_MIN_ROWS = 16  #: batches of at least this many rows drop their finished rows when half are done
ESCAPE_REASONS = {
    ESCAPE_SUPPORT: "a point of the swab went into a wall deeper than its diameter, past the stop (through it)",
    ESCAPE_MIDPLANE: "a point of the swab crossed the mid-plane of a wall (it went through the tissue)",
    ESCAPE_DOMAIN: "the swab tip left the anatomy's collision domain (outside the head)",
}


def insertion_frame(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(B, 3) starts and ends -> (B, 3, 3) frames whose rows are (i, j, k)."""
    start = np.atleast_2d(np.asarray(start, dtype=float))
    end = np.atleast_2d(np.asarray(end, dtype=float))
    axis = end - start
    norm = np.linalg.norm(axis, axis=1)
    if np.any(~np.isfinite(norm)) or np.any(norm < 1e-9):
        raise ValueError("end: must differ from start (the insertion axis is end - start)")
    i = axis / norm[:, None]
    up = np.where((np.abs(i[:, 2]) > 0.99)[:, None], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    j = np.cross(up, i)
    j /= np.linalg.norm(j, axis=1, keepdims=True)
    k = np.cross(i, j)
    return np.stack([i, j, k], axis=1)


@dataclass
class Trace:
    """Playback of one insertion, sampled every ``trace_every`` s (F frames), world frame.

    t (F,) s; nodes (F, N, 3) m; contact (F, P) bool per sample point; forces (F, P, 3) N;
    energy (F,) J; contact_force (F,) N (sum of point force magnitudes); sample_x (P,) m.

    The grasp (controllers.py), at the same times: force_depth (F, 2), the grasp's depth (m, from
    where it started) and the axial force its sensor reads (N, compression > 0); grasp_force_command
    (F,) N, the force the controller applies over the step; grasp_velocity (F,) m/s; commanded_velocity
    and commanded_depth (F,) m/s and m, the motion the controller commands (nan: constant force)."""

    t: np.ndarray
    nodes: np.ndarray
    contact: np.ndarray
    forces: np.ndarray
    energy: np.ndarray
    contact_force: np.ndarray
    sample_x: np.ndarray
    node_sample_index: np.ndarray
    force_depth: np.ndarray | None = None
    grasp_force_command: np.ndarray | None = None
    grasp_velocity: np.ndarray | None = None
    commanded_velocity: np.ndarray | None = None
    commanded_depth: np.ndarray | None = None

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {f"trace_{k}": v for k, v in asdict(self).items()}

    def to_json(self) -> dict:
        return {
            "t": self.t.tolist(),
            "nodes": self.nodes.tolist(),
            "contact_nodes": self.contact[:, self.node_sample_index].tolist(),
            "contact": self.contact.tolist(),
            "forces": self.forces.tolist(),
            "energy": self.energy.tolist(),
            "contact_force": self.contact_force.tolist(),
            "sample_x": self.sample_x.tolist(),
            "node_sample_index": self.node_sample_index.tolist(),
            **{k: _nan_none(getattr(self, k)) for k in GRASP_TRACE_KEYS},
        }


#: the grasp's trace arrays (Trace; JSON: nan as null)
GRASP_TRACE_KEYS = (
    "force_depth",
    "grasp_force_command",
    "grasp_velocity",
    "commanded_velocity",
    "commanded_depth",
)


def _nan_none(a):
    if a is None:
        return None
    a = np.asarray(a, float)
    return np.where(np.isfinite(a), a, None).tolist()


@dataclass
class SimResult:
    """Outcome of one insertion (SI units). ``to_json`` gives the CLI/API keys."""

    reached: bool
    time_to_reach_s: float | None
    mean_strain_energy_J: float
    objective: float
    max_contact_force_N: float
    mean_contact_force_N: float
    max_strain_energy_J: float
    contact_count: int
    contact_steps: int
    steps: int
    wall_time_s: float
    diverged: bool
    start: list
    end: list
    force_N: float
    final_tip: list
    max_compression_mm: float = 0.0  #: deepest point of the swab into tissue over the run, mm
    escaped: bool = False  #: a point went through a wall or the tip left the anatomy
    escape_reason: str | None = None  #: one line, when escaped
    stopped_at_rest_s: float | None = None  #: when the engine ended the run early at rest (see REST_*)
    stopped_stalled_s: float | None = None  #: when the stall stop ended it (``stall_time``; STALL_*)
    escape_time_s: float | None = None  #: when it escaped
    escape_point: list | None = None  #: where (world frame, m)
    max_grasp_force_N: float = 0.0  #: largest axial force the grasp's sensor read (compression > 0)
    aborted: bool = False  #: the grasp force exceeded the abort force and the run stopped there
    abort_time_s: float | None = None
    abort_reason: str | None = None
    arrival_detected_s: float | None = None  #: when the detector on the grasp force fired (None: never)
    dt_s: float | None = None  #: the step it ran at, s (dt, or dt / k for a fast push: max_step_travel)
    #: how far the tip's sphere reached into tissue where the run started, mm (swab radius minus the
    #: start's distance to the wall, 0 when it starts clear): a start on a nostril ellipse's rim
    start_overlap_mm: float = 0.0
    trace: Trace | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        d = asdict(self)
        d.pop("trace")
        return d


@dataclass
class BatchResult:
    """Outcome of B insertions: arrays of shape (B,)."""

    reached: np.ndarray
    time_to_reach_s: np.ndarray  # nan where not reached
    mean_strain_energy_J: np.ndarray
    objective: np.ndarray
    max_contact_force_N: np.ndarray
    mean_contact_force_N: np.ndarray
    max_strain_energy_J: np.ndarray
    contact_count: np.ndarray
    contact_steps: np.ndarray
    steps: np.ndarray
    diverged: np.ndarray
    final_tip: np.ndarray  # (B, 3)
    wall_time_s: float
    max_compression_mm: np.ndarray | None = None  # deepest point into tissue, mm
    escaped: np.ndarray | None = None  # bool
    escape_code: np.ndarray | None = None  # 0 none, else a key of ESCAPE_REASONS
    stopped_at_rest_s: np.ndarray | None = None  # nan where the run was not stopped at rest
    escape_time_s: np.ndarray | None = None  # nan where not escaped
    escape_point: np.ndarray | None = None  # (B, 3) world point of the escape, nan where none
    max_grasp_force_N: np.ndarray | None = None  # largest grasp sensor reading, N
    aborted: np.ndarray | None = None  # bool
    abort_code: np.ndarray | None = None  # 0 none, else a key of controllers.ABORT_REASONS
    abort_time_s: np.ndarray | None = None  # nan where not aborted
    arrival_detected_s: np.ndarray | None = None  # nan where the detector did not fire
    traces: list[Trace] | None = None
    dt_s: np.ndarray | None = None  # the step each row ran at, s (dt / its sub-steps; module docstring)
    start_overlap_mm: np.ndarray | None = None  # the tip sphere's overlap with tissue at the start, mm
    stopped_stalled_s: np.ndarray | None = None  # nan where the run was not stopped stalled
    longest_stall_s: np.ndarray | None = None  # the longest time the grasp did not advance (to arrival)

    def __len__(self) -> int:
        return len(self.reached)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in asdict(self).items() if k not in ("traces", "wall_time_s")}

    def row(self, b: int) -> dict:
        t = float(self.time_to_reach_s[b])
        return {
            "reached": bool(self.reached[b]),
            "time_to_reach_s": None if math.isnan(t) else t,
            "mean_strain_energy_J": float(self.mean_strain_energy_J[b]),
            "objective": float(self.objective[b]),
            "max_contact_force_N": float(self.max_contact_force_N[b]),
            "mean_contact_force_N": float(self.mean_contact_force_N[b]),
            "max_strain_energy_J": float(self.max_strain_energy_J[b]),
            "contact_count": int(self.contact_count[b]),
            "contact_steps": int(self.contact_steps[b]),
            "steps": int(self.steps[b]),
            "diverged": bool(self.diverged[b]),
            "final_tip": self.final_tip[b].tolist(),
            "max_compression_mm": float(self.max_compression_mm[b]),
            "escaped": bool(self.escaped[b]),
            "escape_reason": ESCAPE_REASONS.get(int(self.escape_code[b])),
            "escape_time_s": None if math.isnan(self.escape_time_s[b]) else float(self.escape_time_s[b]),
            "escape_point": None if np.isnan(self.escape_point[b]).any() else self.escape_point[b].tolist(),
            "stopped_at_rest_s": None
            if math.isnan(self.stopped_at_rest_s[b])
            else float(self.stopped_at_rest_s[b]),
            "stopped_stalled_s": _opt(self.stopped_stalled_s[b]),
            "max_grasp_force_N": float(self.max_grasp_force_N[b]),
            "aborted": bool(self.aborted[b]),
            "abort_time_s": _opt(self.abort_time_s[b]),
            "abort_reason": ABORT_REASONS.get(int(self.abort_code[b])),
            "arrival_detected_s": _opt(self.arrival_detected_s[b]),
            "dt_s": float(self.dt_s[b]),
            "start_overlap_mm": float(self.start_overlap_mm[b]) if self.start_overlap_mm is not None else 0.0,
        }


def _opt(v) -> float | None:
    v = float(v)
    return None if math.isnan(v) else v


class Engine:
    """Assembled swab + propagators + contact law for one (swab, contact, dt). Reusable, immutable.

    All per-step work is written for a batch; B = 1 is the single insertion."""

    def __init__(
        self, swab: SwabParams | None = None, contact: ContactParams | None = None, dt: float = DEFAULT_DT
    ):
        self.swab = swab or SwabParams()
        self.contact = contact or ContactParams()
        self.dt = float(dt)
        self.model = BeamModel(self.swab, subdiv=self.contact.subdiv)
        prop = propagator(self.swab, self.dt)
        m = self.model
        nq = m.nq
        self.nq = nq
        self.PhiT = np.ascontiguousarray(prop.Phi.T)
        self.beta = prop.beta
        Gf = m.G.reshape(-1, nq)  # (3P, nq)
        self.Gf = Gf
        self.GfT = np.ascontiguousarray(Gf.T)
        self.P = m.G.shape[0]
        self.beta0 = prop.beta[:, 0].copy()  # state response to a unit base force
        # the kernels' constant maps, summed in a fixed order (not BLAS: its bits depend on its
        # thread count, so Dask workers and one process gave other results; matmul_sequential)
        self.betaGT = np.ascontiguousarray(matmul_sequential(prop.beta, Gf.T).T)  # (3P, 2nq)
        W = matmul_sequential(matmul_sequential(Gf, prop.beta[:nq]), Gf.T)
        V = matmul_sequential(matmul_sequential(Gf, prop.beta[nq:]), Gf.T)
        self.W = np.ascontiguousarray(W)
        self.V = np.ascontiguousarray(V)
        # bound of a sample point's displacement per unit of the largest |dq| (for query skipping)
        self._move_gain = float(np.abs(Gf).sum(axis=1).max()) + 1.0
        # the free step's product: Phi split into its decoupled planes, row-independent by construction
        self.product = planes(prop.Phi)
        self.product_chunk = CHUNK_ROWS
        self.lam = self.contact.spring(self.swab.area)
        #: the grasp's force sensor: F_g = -(E A / l) s_2 (controllers.py)
        self.ea_over_l = float(self.swab.youngs_modulus * self.swab.area / self.swab.element_length)
        self._n_cs = new_controller_state(1).shape[1]
        self.radius = self.swab.radius
        self.X0 = np.zeros((self.P, 3))
        self.X0[:, 0] = m.sample_x
        Sv, Sw, Wq = m.slope_maps
        self._SvT, self._SwT, self._WqT = (np.ascontiguousarray(a.T) for a in (Sv, Sw, Wq))
        self._KkT = np.ascontiguousarray(m.K_kappa)
        # the foreshortening weights as increments between consecutive sample points (sorted along
        # the swab): 270 terms instead of 2790 at N = 31; the kernel sums them up
        assert np.all(np.diff(m.sample_x) > 0)
        Wq_inc = np.diff(Wq, axis=0, prepend=np.zeros((1, Wq.shape[1])))
        self._csr = {
            name: _csr(mat)
            for name, mat in (("G", Gf), ("Sv", Sv), ("Sw", Sw), ("Wq", Wq_inc), ("Kk", m.K_kappa))
        }
        # the mucosa law's contact patch per sample point: the swab's width 2 r over the length of shaft
        # the point stands for (half-way to its neighbours)
        x = m.sample_x
        ds = np.empty_like(x)
        ds[1:-1] = 0.5 * (x[2:] - x[:-2])
        ds[0], ds[-1] = 0.5 * (x[1] - x[0]), 0.5 * (x[-1] - x[-2])
        self.patch = 2.0 * self.radius * ds
        k = self._csr
        self.kmodel = Model(
            product=self.product, G=k["G"], Sv=k["Sv"], Sw=k["Sw"], Wq=k["Wq"], Kk=k["Kk"], X0=self.X0, W=self.W,
            Wb=couplings_bound(self.W),
            V=self.V, betaGT=self.betaGT, patch=self.patch, radius=float(self.radius), dt=self.dt,
            move_gain=self._move_gain, implicit=self.contact.scheme == "implicit",
            mu=float(self.contact.friction), product_chunk=self.product_chunk,
            slopes_shared=bool(np.array_equal(k["Sv"][0], k["Sw"][0]) and np.array_equal(k["Sv"][2], k["Sw"][2])),
        )  # fmt: skip

    @staticmethod
    def _target_spec(target) -> tuple[int, np.ndarray, bool]:
        """Compiled form of the target: (mode, parameters, needs the Python-side check)."""
        if target is None:
            return 0, np.zeros(1), False
        if isinstance(target, EllipseTarget):
            basis = target._basis
            par = np.concatenate(
                [
                    np.asarray(target.center, float),
                    basis.ravel(),
                    np.asarray(target.semi_axes, float),
                    [float(target.tolerance)],
                ]
            )
            return 1, par, False
        if isinstance(target, PlaneTarget):
            n = np.asarray(target.normal, float)
            return 2, np.concatenate([np.asarray(target.point, float), n / np.linalg.norm(n)]), False
        return 0, np.zeros(1), True

    # -- kinematics --------------------------------------------------------------------------------
    def local_positions(self, q: np.ndarray) -> np.ndarray:
        """q (B, nq) -> sample-point positions (B, P, 3) in the local frame, relative to b0."""
        disp = (q @ self.GfT).reshape(len(q), self.P, 3)
        sv = q @ self._SvT
        sw = q @ self._SwT
        disp[:, :, 0] -= (sv * sv + sw * sw) @ self._WqT
        return disp + self.X0

    def strain_energy(self, q: np.ndarray) -> np.ndarray:
        k = q[:, 1:]
        return 0.5 * np.einsum("bi,bi->b", k @ self._KkT, k)

    # -- Algorithm 1, batched ----------------------------------------------------------------------
    def run(
        self,
        starts: np.ndarray,
        ends: np.ndarray,
        forces: np.ndarray,
        field: CollisionField | None,
        target: Target | None,
        time_limit: float = DEFAULT_TIME_LIMIT,
        record_trace: bool = False,
        trace_every: float = 0.01,
        progress: Callable[[float], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        penalty: float = PENALTY,
        early_stop: bool = True,
        controller: Controller | None = None,
        stall_time: float = STALL_TIME,
    ) -> BatchResult:
        """B insertions: starts, ends (B, 3) m, forces (B,) N. ``early_stop``: end a row that has come to
        rest short of the target (it can no longer arrive; its objective is the penalty either way, and
        its statistics are carried on at the rest state to the time limit); with ``stall_time`` > 0 (s)
        also one that has stalled that long (STALL_TIME). ``controller``: what drives the grasp
        (default: the constant force; controllers.py)."""
        if not (math.isfinite(stall_time) and stall_time >= 0):
            raise ValueError(f"stall_time: must be finite and >= 0, got {stall_time}")
        # the products are small: threaded BLAS only adds synchronisation, and on a busy machine its
        # spinning threads made a step 40x slower (measured 57 ms vs 1.4 ms)
        with threadpool_limits(limits=1, user_api="blas"):
            return self._run(
                starts, ends, forces, field, target, time_limit, record_trace, trace_every, progress,
                should_stop, penalty, early_stop, controller or Controller(), stall_time,
            )  # fmt: skip

    def _law(self, field, early_stop: bool, stall_time: float = 0.0) -> Law:
        """The tissue law's constants for a run on ``field`` (its map's defaults, the run's overrides)."""
        c = self.contact
        eps, g, _ = sls_coefficients(self.dt, c.relaxation_time, c.relaxed_fraction)
        mucosa = c.law == "mucosa"
        spec = _kernel_spec(field) if field is not None else None
        mapped = spec is not None and spec[2].ndim == 2 and spec[2].shape[1] >= 6  # a thickness map
        return Law(
            code=LAW_MUCOSA if mucosa else LAW_PAPER,
            lam=float(self.lam),
            h_default=float(getattr(field, "mucosa_thickness", None) or MUCOSA_THICKNESS),
            E_default=float(getattr(field, "mucosa_modulus", None) or MUCOSA_MODULUS),
            h_override=float(c.mucosa_thickness or 0.0),
            E_override=float(c.mucosa_modulus or 0.0),
            phi=float(c.relaxed_fraction),
            tau=float(c.relaxation_time),
            eps=float(eps),
            g=float(g),
            eps_free=math.exp(-c.relaxed_fraction * self.dt / c.relaxation_time),
            ks_scale=float(c.support_modulus / c.base_length),
            stop_depth=float(STOP_FRACTION * self.radius) if c.wall_stop else math.inf,
            stop_past_layer=(
                float(c.base_length) if (c.layer_stop and mapped and c.mucosa_thickness is None) else -1.0
            ),
            stop_recovery=float(STOP_RECOVERY * self.dt),
            kb_scale=float(STOP_MODULUS / STOP_LENGTH),
            memory=bool(c.face_memory),
            memory_depth=float(MEMORY_DEPTH_FRACTION * self.radius),
            escape_depth=float(ESCAPE_DEPTH_FRACTION * self.radius),
            rest_steps=REST_STEPS if early_stop else 0,
            rest_move=REST_MOVE,
            stall_steps=max(1, round(stall_time / self.dt)) if early_stop and stall_time > 0 else 0,
            stall_advance=STALL_ADVANCE,
            creep_gain=(1.0 / c.relaxed_fraction - 1.0) if mucosa else 0.0,
            buffer=QUERY_BUFFER,
            diverge_energy=DIVERGED_ENERGY,
        )

    def _run(
        self, starts, ends, forces, field, target, time_limit, record_trace, trace_every, progress, should_stop,
        penalty, early_stop, controller, stall_time=0.0,
    ) -> BatchResult:  # fmt: skip
        t_wall = time.perf_counter()
        starts = np.atleast_2d(np.asarray(starts, dtype=float))
        ends = np.atleast_2d(np.asarray(ends, dtype=float))
        forces = np.atleast_1d(np.asarray(forces, dtype=float))
        B = len(starts)
        if ends.shape != (B, 3) or starts.shape != (B, 3) or forces.shape != (B,):
            raise ValueError("start/end/force: shapes must be (B, 3), (B, 3), (B,)")
        if not (np.isfinite(starts).all() and np.isfinite(ends).all() and np.isfinite(forces).all()):
            raise ValueError("start/end/force: must be finite")
        if not (np.isfinite(time_limit) and time_limit > 0):
            raise ValueError(f"time_limit: must be finite and > 0, got {time_limit}")
        R = np.ascontiguousarray(insertion_frame(starts, ends))  # (B, 3, 3) rows i, j, k
        b0 = np.ascontiguousarray(starts - self.swab.length * R[:, 0])
        P, dt = self.P, self.dt
        max_steps = math.ceil(time_limit / dt - 1e-9)
        stride = max(1, round(trace_every / dt))
        t_mode, t_par, generic_target = self._target_spec(target)
        M, L = (
            self.kmodel,
            self._law(field, early_stop and target is not None, stall_time),
        )  # (no target: nothing to miss)
        mucosa = L.code != LAW_PAPER
        faB = np.ascontiguousarray(forces[:, None] * self.beta0[None, :])
        ctl = controller_table(
            controller, forces, np.linalg.norm(ends - starts, axis=1), self.ea_over_l, dt
        )  # fmt: skip
        if controller.dwell > 0 and generic_target:
            raise ValueError("dwell: needs a patch or plane target (the engine's own arrival check)")
        run = Run(
            R=R, b0=b0, faB=faB, max_steps=max_steps, t_mode=t_mode, t_par=t_par, ctl=ctl, u0=self.beta0,
            cs=new_controller_state(B), fhist=np.zeros((B, 2 * int(ctl[0, C_WIN]) if B else 2)),
            snap=np.zeros((B, N_SNAP)),
        )  # fmt: skip
        cs_full = run.cs.copy()  # the whole batch's controller outputs (rows leave run when compacted)
        S = new_state(B, P, 2 * self.nq, field is not None)
        T = new_stats(B)
        full = new_stats(B)  # the whole batch's statistics (rows leave S and T when compacted)
        rows = np.arange(B)  # original index of each row of S and T
        frames: list[tuple] = []
        nodes_idx = self.model.node_sample_index

        def record(step):
            live = np.nonzero(S.alive)[0]
            frames.append((
                step * dt, rows[live], S.world[live][:, nodes_idx], S.in_contact[live].copy(),
                np.einsum("bpc,bcd->bpd", S.force_local[live], run.R[live]), S.U_out[live].copy(),
                S.ftot[live].copy(), run.cs[live].copy(),
            ))  # fmt: skip

        def checkpoint(step):  # every 250 steps: progress and stop requests
            if progress is not None:
                progress(step / max_steps)
            if should_stop is not None and should_stop():
                raise InterruptedError("simulation stopped by request")

        spec = None if generic_target or field is None else _kernel_spec(field)
        F = (
            Field(kind=0, par=np.zeros(1), table=np.zeros((1, 4), np.float32))
            if spec is None
            else Field(*spec)
        )
        if spec is not None:
            # the steps without the interpreter between them (compiled field and target), in segments
            # that end where a trace frame or a checkpoint is due; between segments the rows that have
            # finished leave the batch (compaction)
            step = 0
            while True:
                seg_end = -(-step // stride) * stride + 1 if record_trace else step + 250
                seg_end = min(seg_end, max_steps + 1)
                nxt, done = run_steps(M, L, F, run, S, T, step, seg_end)
                if done:
                    break
                if record_trace and (nxt - 1) % stride == 0:
                    record(nxt - 1)
                first = -(-step // 250) * 250
                if first < nxt:
                    checkpoint(first)
                step = nxt
                n_alive = int(S.alive.sum())
                if len(rows) >= COMPACT_MIN_ROWS and n_alive <= len(rows) // 2:
                    _end_dwells(run, S, T)
                    _store_rows(full, T, rows)
                    cs_full[rows] = run.cs
                    keep = np.nonzero(S.alive)[0]
                    rows = rows[keep]
                    S, T = take_rows(S, keep, P), take_rows(T, keep, P)
                    run = take_rows(run, keep, P, skip=RUN_SHARED)
        else:
            cw = new_work(3 * P)  # the contact solve's scratch
            for step in range(max_steps + 1):
                nneed = step_pre(M, L, F, run, S, T, step)
                if generic_target and step > 0:
                    hit = S.alive & np.asarray(target.reached(T.tip), bool)
                    if hit.any():  # step_pre already counted this step's energy: take it back
                        T.energy[hit] -= dt * S.U_out[hit]
                        T.steps[hit] -= 1
                        T.reached[hit] = True
                        T.t_reach[hit] = step * dt
                        S.alive[hit] = False
                        S.need[:] &= S.alive
                        S.needp[:] &= S.alive[:, None]
                        nneed = int(S.needp.sum())
                if step == max_steps or not S.alive.any():
                    break
                if nneed:
                    pts = S.world[S.needp]
                    d, n = field.query(pts)
                    S.dist[S.needp] = np.asarray(d, dtype=float).reshape(nneed)
                    S.nrm[S.needp] = np.asarray(n, dtype=float).reshape(nneed, 3)
                    if mucosa:  # the layer where it is pressed: the nearest surface point
                        sp = pts - S.dist[S.needp][:, None] * S.nrm[S.needp]
                        S.thk[:, :P][S.needp], S.mod[:, :P][S.needp] = _tissue_at(field, L, sp)
                npr = probe_mask(
                    S.world, S.dist, S.nrm, S.needp, S.need, S.alive, S.move, M.radius, L.buffer, S.probep,
                    S.probe_pts,
                )  # fmt: skip
                if npr:
                    d, n = field.query(S.probe_pts[:npr])
                    S.dist2[S.probep] = np.asarray(d, dtype=float).reshape(npr)
                    S.nrm2[S.probep] = np.asarray(n, dtype=float).reshape(npr, 3)
                    if mucosa:
                        pp = S.probe_pts[:npr] - S.dist2[S.probep][:, None] * S.nrm2[S.probep]
                        S.thk[:, P : 2 * P][S.probep], S.mod[:, P : 2 * P][S.probep] = _tissue_at(
                            field, L, pp
                        )
                step_post(M, L, run, S, T, step, cw)
                if record_trace and step % stride == 0:
                    record(step)
                if step % 250 == 0:
                    checkpoint(step)
        _end_dwells(run, S, T)
        _store_rows(full, T, rows)
        cs_full[rows] = run.cs
        T = full
        cs = cs_full
        abort_step = cs[:, S_ABORT]
        detect_step = cs[:, S_DETECT]
        reached = T.reached
        T_end = np.where(reached, T.t_reach, np.maximum(T.steps, 1) * dt)
        mean_energy = T.energy / T_end
        objective = np.where(reached, mean_energy, penalty)
        traces = self._traces(frames, B) if record_trace else None
        if progress is not None:
            progress(1.0)
        return BatchResult(
            reached=reached, time_to_reach_s=T.t_reach, mean_strain_energy_J=mean_energy, objective=objective,
            max_contact_force_N=T.fmax, mean_contact_force_N=T.fsum / T_end, contact_count=T.onsets,
            max_strain_energy_J=T.U_max, contact_steps=T.csteps, steps=T.steps, diverged=T.diverged,
            final_tip=T.tip, max_compression_mm=T.max_depth * 1e3, escaped=T.escape > 0,
            escape_code=T.escape, stopped_at_rest_s=np.where(T.stopped >= 0, T.stopped * dt, np.nan),
            escape_time_s=np.where(T.escape_step >= 0, T.escape_step * dt, np.nan), escape_point=T.escape_at,
            max_grasp_force_N=cs[:, S_FMAX].copy(), aborted=abort_step >= 0,
            abort_code=np.where(abort_step >= 0, ABORT_FORCE, 0), abort_time_s=np.where(abort_step >= 0, abort_step * dt, np.nan),
            arrival_detected_s=np.where(detect_step >= 0, detect_step * dt, np.nan),
            wall_time_s=time.perf_counter() - t_wall, traces=traces, dt_s=np.full(B, dt),
            start_overlap_mm=self._start_overlap(field, starts),
            stopped_stalled_s=np.where(T.stalled >= 0, T.stalled * dt, np.nan), longest_stall_s=T.stall_max * dt,
        )  # fmt: skip

    def _start_overlap(self, field, starts) -> np.ndarray:
        """mm by which each start's tip sphere reaches into tissue (0 where it starts clear). The tip
        starts at the line's start; a start near a nostril ellipse's rim leaves the sphere partly in
        the wall, and the first steps push it out (the energy of that overlap is the push's only rival
        in an early energy balance)."""
        if field is None or not len(starts):
            return np.zeros(len(starts))
        d, _ = field.query(np.ascontiguousarray(starts))
        return np.maximum(self.swab.radius - np.asarray(d, float), 0.0) * 1e3

    def _traces(self, frames, B) -> list[Trace]:
        out = []
        N = self.model.n_nodes
        for b in range(B):
            ts, nodes, cont, fr, en, cf, gr = [], [], [], [], [], [], []
            for t, act, w, c, pw, U, ft, g in frames:
                hit = np.nonzero(act == b)[0]
                if len(hit) == 0:
                    continue
                r = hit[0]
                ts.append(t), nodes.append(w[r]), cont.append(c[r]), fr.append(pw[r]), en.append(U[r])
                cf.append(ft[r]), gr.append(g[r])
            g = np.asarray(gr).reshape(-1, self._n_cs)
            out.append(
                Trace(
                    t=np.asarray(ts),
                    nodes=np.asarray(nodes).reshape(-1, N, 3),
                    contact=np.asarray(cont).reshape(-1, self.P),
                    forces=np.asarray(fr).reshape(-1, self.P, 3),
                    energy=np.asarray(en),
                    contact_force=np.asarray(cf),
                    sample_x=self.model.sample_x.copy(),
                    node_sample_index=self.model.node_sample_index.copy(),
                    force_depth=np.stack([g[:, S_DEPTH], g[:, S_FG]], axis=1),
                    grasp_force_command=g[:, S_FA].copy(),
                    grasp_velocity=g[:, S_VEL].copy(),
                    commanded_velocity=g[:, S_VC_NOW].copy(),
                    commanded_depth=g[:, S_XC_NOW].copy(),
                )
            )
        return out


def _end_dwells(run: Run, S, T: Stats) -> None:
    """Rows that ended during their dwell after the arrival by another route than step_pre's (an
    escape ends a row in step_post) get their statistics at arrival back, as _kernels._end_dwell."""
    done = np.nonzero((run.cs[:, S_ARRIVE] >= 0) & ~S.alive)[0]
    for b in done:
        sn = run.snap[b]
        T.csteps[b], T.fsum[b], T.fmax[b], T.onsets[b] = int(sn[0]), sn[1], sn[2], int(sn[3])
        T.max_depth[b], T.escape[b], T.escape_step[b] = sn[4], int(sn[5]), int(sn[6])
        T.tip[b], T.escape_at[b] = sn[7:10], sn[10:13]
        run.cs[b, S_ARRIVE] = -1.0


def _store_rows(full: Stats, T: Stats, rows: np.ndarray) -> None:
    """Write the statistics of the batch's rows back to their places in the whole batch."""
    for a, b in zip(full, T):
        a[rows] = b


def _tissue_at(field, L: Law, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mucosa thickness and modulus at points of a field queried from Python."""
    fn = getattr(field, "query_tissue", None)
    if fn is None:
        return np.full(len(points), L.h_default), np.full(len(points), L.E_default)
    h, E = fn(points)
    return np.asarray(h, float).reshape(len(points)), np.asarray(E, float).reshape(len(points))


def _kernel_spec(field) -> tuple[int, np.ndarray, np.ndarray] | None:
    """(kind, parameters, node table) of a field the compiled loop can query itself, or None
    (then the engine calls ``field.query`` from Python every step; same results, slower)."""
    fn = getattr(field, "kernel_spec", None)
    if fn is None:
        return None
    spec = fn()
    if spec is None:
        return None
    kind, par, table = spec
    return (
        int(kind),
        np.ascontiguousarray(par, dtype=np.float64),
        np.ascontiguousarray(table if table is not None else np.zeros((1, 4)), dtype=np.float32),
    )


def _csr(mat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import scipy.sparse

    c = scipy.sparse.csr_matrix(np.where(np.abs(mat) > 0, mat, 0.0))
    return (c.indptr.astype(np.int64), c.indices.astype(np.int64), c.data.astype(float))


_ENGINES: dict = {}


def engine(
    swab: SwabParams | None = None, contact: ContactParams | None = None, dt: float = DEFAULT_DT
) -> Engine:
    """Cached :class:`Engine` per (swab, contact, dt)."""
    key = (swab or SwabParams(), contact or ContactParams(), float(dt))
    if key not in _ENGINES:
        if len(_ENGINES) > 16:
            _ENGINES.clear()
        _ENGINES[key] = Engine(*key)
    return _ENGINES[key]


def simulate_batch(
    starts,
    ends,
    forces,
    *,
    field: CollisionField | None,
    target: Target | None,
    swab: SwabParams | None = None,
    contact: ContactParams | None = None,
    dt: float = DEFAULT_DT,
    time_limit: float = DEFAULT_TIME_LIMIT,
    record_trace: bool = False,
    trace_every: float = 0.01,
    progress: Callable[[float], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    penalty: float = PENALTY,
    early_stop: bool = True,
    controller: Controller | None = None,
    max_step_travel: float | None = None,
    stall_time: float = STALL_TIME,
) -> BatchResult:
    """B insertions in lockstep: starts, ends (B, 3) m; forces (B,) N; ``controller``: what drives the
    grasp (default the constant force; controllers.py). ``dt`` is the largest step: a row that can move
    faster than ``max_step_travel`` swab radii per step runs at dt / k (module docstring; 0: every row
    at dt; None: the tissue preset's, MAX_STEP_TRAVEL)."""
    swab = swab or SwabParams()
    if max_step_travel is None:
        max_step_travel = MAX_STEP_TRAVEL[(contact or ContactParams()).law]
    controller = controller or Controller()
    k = substeps(forces, swab, controller, dt, max_step_travel)
    run = dict(
        time_limit=time_limit, record_trace=record_trace, trace_every=trace_every, should_stop=should_stop,
        penalty=penalty, early_stop=early_stop, controller=controller, stall_time=stall_time,
    )  # fmt: skip
    levels = np.unique(k)
    if len(levels) == 1:
        return engine(swab, contact, dt / levels[0]).run(
            starts, ends, forces, field, target, progress=progress, **run
        )
    starts = np.asarray(starts, dtype=float).reshape(-1, 3)
    ends = np.asarray(ends, dtype=float).reshape(-1, 3)
    forces = np.asarray(forces, dtype=float).reshape(-1)
    cost = np.array([np.sum(k == kk) * kk for kk in levels], float)
    done = np.concatenate([[0.0], np.cumsum(cost)]) / cost.sum()
    parts = []
    for i, kk in enumerate(levels):
        rows = np.nonzero(k == kk)[0]
        part = (
            None if progress is None else (lambda f, a=done[i], w=done[i + 1] - done[i]: progress(a + w * f))
        )
        res = engine(swab, contact, dt / kk).run(
            starts[rows], ends[rows], forces[rows], field, target, progress=part, **run
        )  # fmt: skip
        parts.append((rows, res))
    return _merge(parts, len(forces))


def substeps(
    forces, swab: SwabParams, controller: Controller, dt: float, max_step_travel: float
) -> np.ndarray:
    """Sub-steps k (B,) per row: the smallest integer with v dt / k <= max_step_travel r, v the row's
    speed bound (module docstring); 1 everywhere for max_step_travel 0."""
    f = np.atleast_1d(np.asarray(forces, dtype=float)).reshape(-1)
    if not (math.isfinite(max_step_travel) and max_step_travel >= 0):
        raise ValueError(f"max_step_travel: must be finite and >= 0, got {max_step_travel}")
    if max_step_travel == 0:
        return np.ones(len(f), np.int64)
    # the constant push is the row's force; the servos' force limit, where set, bounds theirs
    servo = controller.kind != "constant-force" and controller.force_limit is not None
    limit = np.full(len(f), controller.force_limit) if servo else f
    v = np.where(np.isfinite(limit), np.abs(limit), 0.0) / swab.base_friction
    if controller.kind == "velocity":
        v = np.minimum(v, controller.speed)
    # the 1e-9 keeps a travel of exactly the limit (0.2 N with the paper's swab) at k = 1
    k = np.ceil(v * dt / (max_step_travel * swab.radius) - 1e-9)
    return np.clip(k, 1, MAX_SUBSTEPS).astype(np.int64)


def _merge(parts: list[tuple[np.ndarray, BatchResult]], B: int) -> BatchResult:
    """One BatchResult of B rows from the results of row groups (rows, result)."""
    out = {}
    first = parts[0][1]
    for name in first.__dataclass_fields__:
        if name in ("wall_time_s", "traces"):
            continue
        ref = getattr(first, name)
        if ref is None:
            out[name] = None
            continue
        ref = np.asarray(ref)
        a = np.empty((B, *ref.shape[1:]), ref.dtype)
        for rows, res in parts:
            a[rows] = getattr(res, name)
        out[name] = a
    traces = None
    if first.traces is not None:
        traces = [None] * B
        for rows, res in parts:
            for r, tr in zip(rows, res.traces):
                traces[r] = tr
    wall = sum(res.wall_time_s for _, res in parts)
    return BatchResult(wall_time_s=wall, traces=traces, **out)


def simulate(
    start,
    end,
    f_a: float,
    *,
    field: CollisionField | None,
    target: Target | None,
    swab: SwabParams | None = None,
    contact: ContactParams | None = None,
    dt: float = DEFAULT_DT,
    time_limit: float = DEFAULT_TIME_LIMIT,
    record_trace: bool = True,
    trace_every: float = 0.01,
    progress: Callable[[float], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    penalty: float = PENALTY,
    early_stop: bool = True,
    controller: Controller | None = None,
    max_step_travel: float | None = None,
    stall_time: float = STALL_TIME,
) -> SimResult:
    """One insertion (Algorithm 1): tip starts at ``start`` (m), axis towards ``end``, force f_a (N)
    (the constant push; for the velocity and admittance controllers the servo's force limit unless
    the controller sets one)."""
    start = np.asarray(start, dtype=float).reshape(3)
    end = np.asarray(end, dtype=float).reshape(3)
    if not (np.isfinite(f_a) and f_a > 0):
        raise ValueError(f"force: must be finite and > 0, got {f_a}")
    res = simulate_batch(
        start[None],
        end[None],
        np.array([f_a]),
        field=field,
        target=target,
        swab=swab,
        contact=contact,
        dt=dt,
        time_limit=time_limit,
        record_trace=record_trace,
        trace_every=trace_every,
        progress=progress,
        should_stop=should_stop,
        penalty=penalty,
        early_stop=early_stop,
        stall_time=stall_time,
        controller=controller,
        max_step_travel=max_step_travel,
    )
    row = res.row(0)
    return SimResult(
        reached=row["reached"],
        time_to_reach_s=row["time_to_reach_s"],
        mean_strain_energy_J=row["mean_strain_energy_J"],
        objective=row["objective"],
        max_contact_force_N=row["max_contact_force_N"],
        mean_contact_force_N=row["mean_contact_force_N"],
        max_strain_energy_J=row["max_strain_energy_J"],
        contact_count=row["contact_count"],
        contact_steps=row["contact_steps"],
        steps=row["steps"],
        wall_time_s=res.wall_time_s,
        diverged=row["diverged"],
        start=start.tolist(),
        end=end.tolist(),
        force_N=float(f_a),
        final_tip=row["final_tip"],
        max_compression_mm=row["max_compression_mm"],
        escaped=row["escaped"],
        escape_reason=row["escape_reason"],
        stopped_at_rest_s=row["stopped_at_rest_s"],
        stopped_stalled_s=row["stopped_stalled_s"],
        escape_time_s=row["escape_time_s"],
        escape_point=row["escape_point"],
        max_grasp_force_N=row["max_grasp_force_N"],
        aborted=row["aborted"],
        abort_time_s=row["abort_time_s"],
        abort_reason=row["abort_reason"],
        arrival_detected_s=row["arrival_detected_s"],
        dt_s=row["dt_s"],
        start_overlap_mm=row["start_overlap_mm"],
        trace=res.traces[0] if res.traces else None,
    )
