"""Study figures as PNG bytes (matplotlib's Agg canvas; no pyplot, no global backend change).

Each function takes a study result and returns the PNG; the job kinds put them in
``JobOutput.figures`` and ``--out DIR`` writes them to ``DIR/figures/<name>.png``.
"""

from __future__ import annotations

import io

import numpy as np

from .paths import clinical_frame

__all__ = [
    "AXIS_LABELS",
    "controller_comparison",
    "force_depth_curves",
    "optimize_force_table",
    "optimize_history",
    "perturb_contour",
    "png",
    "span_view",
    "sweep_contact",
    "sweep_success",
]

DPI = 120
#: the perturbation modes' axes (a contour's x and y labels)
AXIS_LABELS = {
    "rotate_start": ("yaw change about s* (deg, + towards septum)", "pitch change about s* (deg, + up)"),
    "rotate_end": ("yaw change about e* (deg, + towards septum)", "pitch change about e* (deg, + up)"),
    "translate": ("transverse offset (mm, + towards septum)", "transverse offset (mm, + superior)"),
}


def _figure(w=6.4, h=4.2):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), layout="constrained")


def png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def optimize_history(res) -> bytes:
    """Objective of every evaluation against its number, per run (log scale); failures at the top."""
    fig = _figure()
    ax = fig.add_subplot()
    runs = sorted({e.run for e in res.history})
    for r in runs:
        evs = [e for e in res.history if e.run == r]
        idx = np.array([e.index for e in evs])
        obj = np.array([e.objective for e in evs])
        best = np.array([e.best_objective for e in evs])
        (line,) = ax.plot(
            idx, best, lw=1.4, label=f"run {r} (f_a={evs[0].force_N:g} N)" if len(runs) <= 10 else None
        )
        ax.scatter(idx, obj, s=6, color=line.get_color(), alpha=0.5)
    ax.set_yscale("log")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("objective (J; 1000 = not reached)")
    ax.set_title("COBYLA history (dots: evaluations, lines: best so far)")
    if len(runs) <= 10:
        ax.legend(fontsize=7)
    return png(fig)


def optimize_force_table(res) -> bytes:
    """Optimum strain energy and clinical angles against the force."""
    fig = _figure(6.4, 5.2)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    f = np.array([o.force_N for o in res.optima])
    e = np.array([o.best.objective if o.best.reached else np.nan for o in res.optima])
    ax1.semilogy(f, e, "o-", color="C3")
    ax1.set_ylabel("optimum mean strain energy (J)")
    ax1.set_title("Optimum per force (missing: no reaching line found)")
    ax2.plot(f, [o.clinical["pitch_deg"] for o in res.optima], "s-", label="pitch (deg, - = down)")
    ax2.plot(f, [o.clinical["yaw_deg"] for o in res.optima], "^-", label="yaw (deg, + = to septum)")
    ax2.axhline(0.0, color="0.6", lw=0.8)
    ax2.set_xlabel("insertion force f_a (N)")
    ax2.set_ylabel("angle (deg)")
    ax2.legend(fontsize=8)
    return png(fig)


def sweep_success(res) -> bytes:
    """Fig. 3: success probability per force bin with Wilson 95 % intervals, plateau and its 90 % force."""
    fig = _figure()
    ax = fig.add_subplot()
    lo = np.array([b.force_min_N for b in res.bins])
    hi = np.array([b.force_max_N for b in res.bins])
    rate = np.array([np.nan if b.success_rate is None else b.success_rate for b in res.bins])
    cl = np.array([b.ci_low for b in res.bins])
    ch = np.array([b.ci_high for b in res.bins])
    mid = 0.5 * (lo + hi)
    ax.bar(mid, np.nan_to_num(rate), width=0.9 * (hi - lo), color="C0", alpha=0.8, label="success rate")
    ax.errorbar(
        mid,
        np.nan_to_num(rate),
        yerr=[np.nan_to_num(rate) - cl, ch - np.nan_to_num(rate)],
        fmt="none",
        ecolor="k",
        capsize=3,
        lw=1,
        label="Wilson 95 % interval",
    )
    pl = res.plateau
    ax.axhline(pl["plateau_success_rate"], color="C1", ls="--", lw=1, label="plateau")
    f90 = pl.get("force_at_90pct_plateau_N")
    if f90 is not None:
        ax.axvline(f90, color="C3", ls=":", lw=1.2, label=f"90 % of plateau at {f90:.3g} N")
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("insertion force f_a (N)")
    ax.set_ylabel("P(reach nasopharynx)")
    ax.set_title(f"Success against force (n = {len(res.lines['forces'])})")
    ax.legend(fontsize=8, loc="lower right")
    return png(fig)


def sweep_contact(res) -> bytes:
    """Fig. 4: box plots of the time-averaged contact force per force bin (whiskers: full range)."""
    fig = _figure()
    ax = fig.add_subplot()
    stats, pos, widths = [], [], []
    for b in res.bins:
        if b.contact_force_quartiles_N is None:
            continue
        q1, med, q3 = b.contact_force_quartiles_N
        lo, hi = b.contact_force_whiskers_N
        stats.append({"whislo": lo, "q1": q1, "med": med, "q3": q3, "whishi": hi, "fliers": []})
        pos.append(0.5 * (b.force_min_N + b.force_max_N))
        widths.append(0.7 * (b.force_max_N - b.force_min_N))
    if stats:
        ax.bxp(stats, positions=pos, widths=widths, showfliers=False, manage_ticks=False)
    ax.set_xlim(res.bins[0].force_min_N, res.bins[-1].force_max_N)
    ax.set_xlabel("insertion force f_a (N)")
    ax.set_ylabel("mean response (contact) force (N)")
    ax.set_title("Response force against applied force (whiskers: min to max)")
    return png(fig)


def perturb_contour(grid) -> bytes:
    """Fig. 8: log10 objective over one perturbation grid; non-reaching points masked (hatched)."""
    fig = _figure(5.6, 4.8)
    ax = fig.add_subplot()
    X, Y = np.meshgrid(grid.x, grid.y)
    val = np.ma.masked_where(~grid.reached, np.log10(np.maximum(grid.objective, 1e-30)))
    ax.set_facecolor("0.85")
    if grid.reached.sum() >= 3 and np.ptp(val.compressed()) > 0:
        cs = ax.contourf(X, Y, val, levels=20, cmap="viridis")
        fig.colorbar(cs, ax=ax, label="log10 objective (J)")
    elif grid.reached.any():
        ax.scatter(X[grid.reached], Y[grid.reached], c=val.compressed(), s=8)
    ax.contourf(X, Y, (~grid.reached).astype(float), levels=[0.5, 1.5], colors="none", hatches=["//"])
    ax.plot([0], [0], "o", color="red", ms=6, label="optimum (s*, e*)")
    xl, yl = AXIS_LABELS[grid.mode]
    ax.set_xlabel(xl)
    ax.set_ylabel(yl)
    ax.set_title(
        f"{grid.mode}: {int(grid.reached.sum())}/{grid.reached.size} reach (hatched: not reached)", fontsize=9
    )
    ax.legend(fontsize=8, loc="upper right")
    return png(fig)


def _ellipse_outline(e, n=120):
    t = np.linspace(0, 2 * np.pi, n)
    return e.point(np.stack([np.cos(t), np.sin(t)], axis=1))


def span_view(res, anatomy, view: str) -> bytes:
    """Fig. 6: the span hulls projected on the clinical top (posterior-medial) or side (posterior-up)
    plane, with the nostril and target ellipses (and the anatomy's mesh vertices when it has one)."""
    from scipy.spatial import ConvexHull, QhullError  # scipy.spatial: on use (see the package docstring)

    frame = clinical_frame(anatomy)
    origin = np.asarray(anatomy.nostril.center)
    ax2 = frame.medial if view == "top" else frame.up
    label2 = "medial (mm, + towards septum)" if view == "top" else "superior (mm)"

    def proj(pts):
        rel = np.asarray(pts, float).reshape(-1, 3) - origin
        return np.stack([rel @ frame.posterior, rel @ ax2], axis=1) * 1e3

    fig = _figure(6.4, 4.4)
    ax = fig.add_subplot()
    mesh_path = getattr(anatomy, "mesh_path", None)
    if mesh_path:
        try:
            import trimesh

            v = trimesh.load(mesh_path, force="mesh").vertices
            if len(v) > 30000:
                v = v[np.random.default_rng(0).choice(len(v), 30000, replace=False)]
            pv = proj(v)
            ax.scatter(pv[:, 0], pv[:, 1], s=0.2, color="0.75", rasterized=True)
        except Exception:
            pass
    for e, name in ((anatomy.nostril, "nostril S"), (anatomy.target_ellipse, "target E")):
        pe = proj(_ellipse_outline(e))
        ax.plot(pe[:, 0], pe[:, 1], color="k", lw=0.8)
    # widest first, the optimised hull on top
    order = sorted(res.spans, key=lambda s: (s.force_max_N is None, -(s.force_max_N or 0.0)))
    for s in order:
        if s.mesh is None:
            continue
        pv = proj(s.mesh.vertices)
        try:
            h = ConvexHull(pv)
            poly = pv[h.vertices]
        except QhullError:
            poly = pv
        label = (
            f"f_a <= {s.force_max_N:g} N ({s.lines} lines)"
            if s.force_max_N is not None
            else f"optimised ({s.lines})"
        )
        ax.fill(poly[:, 0], poly[:, 1], color=s.color, alpha=0.35, label=label)
        ax.plot(np.r_[poly[:, 0], poly[0, 0]], np.r_[poly[:, 1], poly[0, 1]], color=s.color, lw=1)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("posterior (mm)")
    ax.set_ylabel(label2)
    ax.set_title(f"Spans of reaching lines, {view} view")
    ax.legend(fontsize=7, loc="best")
    return png(fig)


def controller_comparison(rows: list[dict], arrays: dict) -> bytes:
    """compare-controllers: success rate (Wilson 95 %), and per line the peak contact force, the peak
    grasp force and the time to reach, one box per controller."""
    fig = _figure(9.0, 6.4)
    axs = fig.subplots(2, 2)
    names = [r["controller"] for r in rows]
    x = np.arange(len(names))
    rate = np.array([r["success_rate"] or 0.0 for r in rows])
    ci = np.array([r["success_ci"] for r in rows])
    ax = axs[0, 0]
    ax.bar(x, rate, color="#7aa6c2")
    ax.errorbar(x, rate, yerr=[rate - ci[:, 0], ci[:, 1] - rate], fmt="none", color="k", capsize=4)
    ax.set_xticks(x, names)
    ax.set_ylim(0, 1)
    ax.set_ylabel("success rate (Wilson 95 %)")
    for ax, key, label in (
        (axs[0, 1], "max_contact_force_N", "peak contact force (N)"),
        (axs[1, 0], "max_grasp_force_N", "peak grasp force (N)"),
        (axs[1, 1], "time_to_reach_s", "time to reach (s, reached lines)"),
    ):
        data = []
        for n in names:
            v = np.asarray(arrays[f"{n}_{key}"], float)
            data.append(v[np.isfinite(v)] if len(v[np.isfinite(v)]) else np.array([np.nan]))
        ax.boxplot(data, tick_labels=names, whis=(0, 100))
        ax.set_ylabel(label)
    return png(fig)


def force_depth_curves(curves: dict) -> bytes:
    """The grasp force against the grasp's depth, one curve per controller (the optimum's run); the
    geometric arrival (circle) and the detector's (cross) marked."""
    fig = _figure()
    ax = fig.add_subplot()
    for name, c in curves.items():
        fd = np.asarray(c["force_depth"], float)
        t = np.asarray(c["t"], float)
        (line,) = ax.plot(fd[:, 0] * 1e3, fd[:, 1], lw=1.2, label=name)
        for key, marker in (("time_to_reach_s", "o"), ("arrival_detected_s", "x")):
            tk = c["result"][key]
            if tk is not None and len(t):
                k = min(int(np.searchsorted(t, tk)), len(t) - 1)
                ax.plot(fd[k, 0] * 1e3, fd[k, 1], marker, color=line.get_color(), ms=7, mfc="none")
    ax.set_xlabel("grasp depth (mm)")
    ax.set_ylabel("axial force at the grasp (N, compression > 0)")
    ax.set_title("force-depth: o geometric arrival, x detected arrival", fontsize=9)
    ax.legend(fontsize=8, loc="upper left")
    return png(fig)
