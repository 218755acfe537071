"""Algorithm 1: push the swab along a line with a constant force until the tip reaches the target.

One engine (:class:`Engine`) advances B insertions in lockstep: the state matrix Z (B, 2 n_q) is
propagated as one product Z Phi^T, the contact queries and forces are vectorised over the batch.
:func:`simulate` is the same engine with B = 1, so single and batched results are the same physics.

Kinematics. For an insertion from ``start`` towards ``end`` the axis is i = (end - start)/|end - start|;
j = normalize(z_hat x i) (z_hat the frame's +z, or +y when i is vertical) and k = i x j form a fixed
right-handed frame. A point at undeformed arc length x is at
    b0 + (x0 + x + u(x)) i + v(x) j + w(x) k,   b0 = start - L i,   u = s - h
so that the tip starts at ``start`` and the grasp L behind it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from .beam import BeamModel, SwabParams
from ._kernels import probe_mask, run_steps, step_post, step_pre
from ._product import CHUNK_ROWS, planes
from .contact import QUERY_BUFFER, ContactParams
from .fields import CollisionField, EllipseTarget, PlaneTarget, Target
from .integrator import propagator

__all__ = ["Engine", "simulate", "simulate_batch", "SimResult", "BatchResult", "Trace", "insertion_frame"]

PENALTY = 1000.0  #: objective of an insertion that does not reach the target (paper, Algorithm 1)
DIVERGED_ENERGY = 1e3  #: J; a swab storing more than this has blown up (it stores ~1e-4 J normally)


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
    energy (F,) J; contact_force (F,) N (sum of point force magnitudes); sample_x (P,) m."""

    t: np.ndarray
    nodes: np.ndarray
    contact: np.ndarray
    forces: np.ndarray
    energy: np.ndarray
    contact_force: np.ndarray
    sample_x: np.ndarray
    node_sample_index: np.ndarray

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
        }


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
    traces: list[Trace] | None = None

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
        }


class Engine:
    """Assembled swab + propagators + contact law for one (swab, contact, dt). Reusable, immutable.

    All per-step work is written for a batch; B = 1 is the single insertion."""

    def __init__(
        self, swab: SwabParams | None = None, contact: ContactParams | None = None, dt: float = 1e-3
    ):
        self.swab = swab or SwabParams()
        self.contact = contact or ContactParams()
        if self.contact.law != "paper":  # being built this session (issue 18)
            raise NotImplementedError("tissue: the mucosa law is not in the engine yet")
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
        self.betaGT = np.ascontiguousarray((prop.beta @ Gf.T).T)  # (3P, 2nq)
        W = Gf @ prop.beta[:nq] @ Gf.T
        V = Gf @ prop.beta[nq:] @ Gf.T
        self.W = np.ascontiguousarray(W)
        self.V = np.ascontiguousarray(V)
        # bound of a sample point's displacement per unit of the largest |dq| (for query skipping)
        self._move_gain = float(np.abs(Gf).sum(axis=1).max()) + 1.0
        # the free step's product: Phi split into its decoupled planes, row-independent by construction
        self.product = planes(prop.Phi)
        self.product_chunk = CHUNK_ROWS
        self.lam = self.contact.spring(self.swab.area)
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
        time_limit: float = 7.0,
        record_trace: bool = False,
        trace_every: float = 0.01,
        progress: Callable[[float], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        penalty: float = PENALTY,
    ) -> BatchResult:
        # the products are small (8k x 302 x 302): threaded BLAS only adds synchronisation, and on a busy
        # machine its spinning threads made a step 40x slower (measured 57 ms vs 1.4 ms)
        with threadpool_limits(limits=1, user_api="blas"):
            return self._run(
                starts,
                ends,
                forces,
                field,
                target,
                time_limit,
                record_trace,
                trace_every,
                progress,
                should_stop,
                penalty,
            )

    def _run(
        self,
        starts,
        ends,
        forces,
        field,
        target,
        time_limit,
        record_trace,
        trace_every,
        progress,
        should_stop,
        penalty,
    ) -> BatchResult:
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
        nq, P, dt = self.nq, self.P, self.dt
        implicit = self.contact.scheme == "implicit"
        max_steps = int(math.ceil(time_limit / dt - 1e-9))
        stride = max(1, int(round(trace_every / dt)))
        t_mode, t_par, generic_target = self._target_spec(target)

        Z = np.zeros((B, 2 * nq))
        Zfree = np.zeros((B, 2 * nq))
        faB = np.ascontiguousarray(forces[:, None] * self.beta0[None, :])
        alive = np.ones(B, bool)
        reached = np.zeros(B, bool)
        diverged = np.zeros(B, bool)
        t_reach = np.full(B, np.nan)
        final_tip = np.zeros((B, 3))
        energy, steps = np.zeros(B), np.zeros(B, np.int64)
        fsum, fmax = np.zeros(B), np.zeros(B)
        csteps, onsets = np.zeros(B, np.int64), np.zeros(B, np.int64)
        icprev = np.zeros((B, P), bool)
        qpos = np.zeros((B, P, 3))
        qdist = np.full((B, P), -np.inf if field is not None else np.inf)
        move = np.zeros(B)
        world = np.zeros((B, P, 3))
        need = np.zeros(B, bool)
        needp = np.zeros((B, P), bool)
        dist = np.zeros((B, P))
        nrm = np.zeros((B, P, 3))
        probep = np.zeros((B, P), bool)
        dist2 = np.zeros((B, P))
        nrm2 = np.zeros((B, P, 3))
        probe_pts = np.zeros((B * P, 3))
        force_local = np.zeros((B, P, 3))
        in_contact = np.zeros((B, P), bool)
        ftot = np.zeros(B)
        U_now = np.zeros(B)
        U_max = np.zeros(B)
        frames: list[tuple] = []
        nodes_idx = self.model.node_sample_index
        k = self._csr

        def record(step):
            rows = np.nonzero(alive)[0]
            frames.append(
                (
                    step * dt,
                    rows,
                    world[rows][:, nodes_idx],
                    in_contact[rows].copy(),
                    np.einsum("bpc,bcd->bpd", force_local[rows], R[rows]),
                    U_now[rows].copy(),
                    ftot[rows].copy(),
                )
            )

        def checkpoint(step):  # every 250 steps: progress and stop requests
            if progress is not None:
                progress(step / max_steps)
            if should_stop is not None and should_stop():
                raise InterruptedError("simulation stopped by request")

        spec = None if generic_target or field is None else _kernel_spec(field)
        if spec is not None:
            # the same steps without the interpreter between them (compiled field and target), in
            # segments that end where a trace frame or a checkpoint is due
            fkind, fpar, ftable = spec
            step = 0
            while True:
                if record_trace:
                    seg_end = -(-step // stride) * stride + 1
                else:
                    seg_end = step + 250
                seg_end = min(seg_end, max_steps + 1)
                nxt, done = run_steps(
                    step,
                    seg_end,
                    fkind,
                    fpar,
                    ftable,
                    Z,
                    self.product,
                    faB,
                    k["G"],
                    k["Sv"],
                    k["Sw"],
                    k["Wq"],
                    k["Kk"],
                    self.X0,
                    R,
                    b0,
                    alive,
                    max_steps,
                    dt,
                    t_mode,
                    t_par,
                    DIVERGED_ENERGY,
                    qpos,
                    qdist,
                    move,
                    self.radius,
                    QUERY_BUFFER,
                    energy,
                    steps,
                    reached,
                    diverged,
                    t_reach,
                    final_tip,
                    world,
                    Zfree,
                    need,
                    needp,
                    dist,
                    nrm,
                    probep,
                    dist2,
                    nrm2,
                    probe_pts,
                    U_now,
                    U_max,
                    self.product_chunk,
                    implicit,
                    self.lam,
                    self.contact.friction,
                    self.W,
                    self.V,
                    self.betaGT,
                    self._move_gain,
                    fsum,
                    fmax,
                    csteps,
                    onsets,
                    icprev,
                    force_local,
                    in_contact,
                    ftot,
                )
                if done:
                    break
                if record_trace and (nxt - 1) % stride == 0:
                    record(nxt - 1)
                first = -(-step // 250) * 250
                if first < nxt:
                    checkpoint(first)
                step = nxt
        else:
            for step in range(max_steps + 1):
                nneed = step_pre(
                    Z,
                    self.product,
                    faB,
                    k["G"],
                    k["Sv"],
                    k["Sw"],
                    k["Wq"],
                    k["Kk"],
                    self.X0,
                    R,
                    b0,
                    alive,
                    step,
                    max_steps,
                    dt,
                    t_mode,
                    t_par,
                    DIVERGED_ENERGY,
                    qpos,
                    qdist,
                    move,
                    self.radius,
                    QUERY_BUFFER,
                    energy,
                    steps,
                    reached,
                    diverged,
                    t_reach,
                    final_tip,
                    world,
                    Zfree,
                    need,
                    needp,
                    U_now,
                    U_max,
                    self.product_chunk,
                )
                if generic_target and step > 0:
                    hit = alive & np.asarray(target.reached(final_tip), bool)
                    if hit.any():  # step_pre already counted this step's energy: take it back
                        energy[hit] -= dt * U_now[hit]
                        steps[hit] -= 1
                        reached[hit] = True
                        t_reach[hit] = step * dt
                        alive[hit] = False
                        need &= alive
                        needp &= alive[:, None]
                        nneed = int(needp.sum())
                if step == max_steps or not alive.any():
                    break
                if nneed:
                    d, n = field.query(world[needp])
                    dist[needp] = np.asarray(d, dtype=float).reshape(nneed)
                    nrm[needp] = np.asarray(n, dtype=float).reshape(nneed, 3)
                npr = probe_mask(
                    world, dist, nrm, needp, need, alive, move, self.radius, QUERY_BUFFER, probep, probe_pts
                )
                if npr:
                    d, n = field.query(probe_pts[:npr])
                    dist2[probep] = np.asarray(d, dtype=float).reshape(npr)
                    nrm2[probep] = np.asarray(n, dtype=float).reshape(npr, 3)
                step_post(
                    implicit,
                    self.lam,
                    self.contact.friction,
                    self.radius,
                    QUERY_BUFFER,
                    Z,
                    Zfree,
                    k["G"],
                    R,
                    self.W,
                    self.V,
                    self.betaGT,
                    alive,
                    need,
                    needp,
                    world,
                    dist,
                    nrm,
                    probep,
                    dist2,
                    nrm2,
                    qpos,
                    qdist,
                    move,
                    self._move_gain,
                    fsum,
                    fmax,
                    csteps,
                    onsets,
                    icprev,
                    dt,
                    force_local,
                    in_contact,
                    ftot,
                )
                if record_trace and step % stride == 0:
                    record(step)
                if step % 250 == 0:
                    checkpoint(step)
        n_contact_steps, n_onsets = csteps, onsets

        T = np.where(reached, t_reach, np.maximum(steps, 1) * dt)
        mean_energy = energy / T
        objective = np.where(reached, mean_energy, penalty)
        traces = self._traces(frames, B) if record_trace else None
        if progress is not None:
            progress(1.0)
        return BatchResult(
            reached=reached,
            time_to_reach_s=t_reach,
            mean_strain_energy_J=mean_energy,
            objective=objective,
            max_contact_force_N=fmax,
            mean_contact_force_N=fsum / T,
            contact_count=n_onsets,
            max_strain_energy_J=U_max,
            contact_steps=n_contact_steps,
            steps=steps,
            diverged=diverged,
            final_tip=final_tip,
            wall_time_s=time.perf_counter() - t_wall,
            traces=traces,
        )

    def _traces(self, frames, B) -> list[Trace]:
        out = []
        N = self.model.n_nodes
        for b in range(B):
            ts, nodes, cont, fr, en, cf = [], [], [], [], [], []
            for t, act, w, c, pw, U, ft in frames:
                hit = np.nonzero(act == b)[0]
                if len(hit) == 0:
                    continue
                r = hit[0]
                (
                    ts.append(t),
                    nodes.append(w[r]),
                    cont.append(c[r]),
                    fr.append(pw[r]),
                    en.append(U[r]),
                    cf.append(ft[r]),
                )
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
                )
            )
        return out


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


def engine(swab: SwabParams | None = None, contact: ContactParams | None = None, dt: float = 1e-3) -> Engine:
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
    dt: float = 1e-3,
    time_limit: float = 7.0,
    record_trace: bool = False,
    trace_every: float = 0.01,
    progress: Callable[[float], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    penalty: float = PENALTY,
) -> BatchResult:
    """B insertions in lockstep: starts, ends (B, 3) m; forces (B,) N."""
    return engine(swab, contact, dt).run(
        starts,
        ends,
        forces,
        field,
        target,
        time_limit=time_limit,
        record_trace=record_trace,
        trace_every=trace_every,
        progress=progress,
        should_stop=should_stop,
        penalty=penalty,
    )


def simulate(
    start,
    end,
    f_a: float,
    *,
    field: CollisionField | None,
    target: Target | None,
    swab: SwabParams | None = None,
    contact: ContactParams | None = None,
    dt: float = 1e-3,
    time_limit: float = 7.0,
    record_trace: bool = True,
    trace_every: float = 0.01,
    progress: Callable[[float], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    penalty: float = PENALTY,
) -> SimResult:
    """One insertion (Algorithm 1): tip starts at ``start`` (m), axis towards ``end``, force f_a (N)."""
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
        trace=res.traces[0] if res.traces else None,
    )
