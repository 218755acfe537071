"""Figures of the viewer: uPlot series for time histories, plotly figures for the studies, and PNG
renderings (matplotlib's Agg canvas: no pyplot, no global backend) of what the server has no figure for.
"""

from __future__ import annotations

import io

import numpy as np
import plotly.graph_objects as go
from matplotlib.figure import Figure

__all__ = [
    "contour_figure",
    "force_depth_figure",
    "force_depth_png",
    "objective_history_png",
    "sweep_force_box_figure",
    "sweep_success_figure",
    "time_history_png",
    "uplot_series",
]


def uplot_series(x_label: str, *series: tuple[str, str]) -> tuple[dict, ...]:
    """uPlot series configs: the x axis, then ``(label, colour)`` for each y series."""
    return ({"label": x_label},) + tuple({"label": lab, "stroke": col, "width": 2} for lab, col in series)


_LAYOUT = {"margin": {"l": 50, "r": 10, "t": 36, "b": 40}, "height": 300, "template": "plotly_white"}


def contour_figure(mode: str, x, y, objective, reached, unit: str, center=(0.0, 0.0)):
    """A plotly contour of log10(objective) over a perturbation grid; unreached cells are blank.

    ``x`` (G,), ``y`` (G,) offsets in ``unit``; ``objective``, ``reached`` (G, G), cell [iy, ix] at
    (x[ix], y[iy]) as the perturb job writes them. Rotations: x = delta yaw, y = delta pitch (deg);
    translate: x towards the septum, y superior (mm)."""
    obj = np.asarray(objective, float)
    ok = np.asarray(reached, bool) & np.isfinite(obj) & (obj > 0)
    z = np.where(ok, np.log10(np.where(ok, obj, 1.0)), np.nan)
    fig = go.Figure(
        go.Contour(
            x=np.asarray(x, float).tolist(),
            y=np.asarray(y, float).tolist(),
            z=z.tolist(),
            colorscale="Viridis",
            colorbar={"title": "log10 obj", "thickness": 12},
            contours={"coloring": "heatmap", "showlabels": True},
            connectgaps=False,
        )
    )
    fig.add_trace(
        go.Scatter(
            x=[center[0]],
            y=[center[1]],
            mode="markers",
            marker={"color": "red", "size": 9, "symbol": "x"},
            name="path",
            showlegend=False,
        )
    )
    titles = {
        "rotate_start": "rotate about the start",
        "rotate_end": "rotate about the end",
        "translate": "translate the line",
    }
    fig.update_layout(title={"text": f"{titles.get(mode, mode)} ({unit})", "font": {"size": 13}}, **_LAYOUT)
    rot = mode.startswith("rotate")
    fig.update_xaxes(title_text=f"{'delta yaw' if rot else 'towards septum'} ({unit})")
    fig.update_yaxes(title_text=f"{'delta pitch' if rot else 'superior'} ({unit})")
    return fig


def sweep_success_figure(bins: list[dict]):
    """A plotly bar chart of the success rate per force bin with its confidence interval."""
    bins = [b for b in bins if b.get("n") and b.get("success_rate") is not None]  # empty bins: no bar
    centres = [0.5 * (b["force_min_N"] + b["force_max_N"]) for b in bins]
    widths = [b["force_max_N"] - b["force_min_N"] for b in bins]
    rate = [b["success_rate"] for b in bins]
    lo = [
        max(0.0, b["success_rate"] - (b.get("ci_low") if b.get("ci_low") is not None else b["success_rate"]))
        for b in bins
    ]
    hi = [
        max(
            0.0, (b.get("ci_high") if b.get("ci_high") is not None else b["success_rate"]) - b["success_rate"]
        )
        for b in bins
    ]
    fig = go.Figure(
        go.Bar(
            x=centres,
            y=rate,
            width=[0.9 * w for w in widths],
            marker_color="#2a7fbf",
            error_y={"type": "data", "symmetric": False, "array": hi, "arrayminus": lo, "color": "#333"},
            text=[f"n={b['n']}" for b in bins],
            textposition="outside",
        )
    )
    fig.update_layout(title={"text": "success rate by force (95% interval)", "font": {"size": 13}}, **_LAYOUT)
    fig.update_xaxes(title_text="insertion force (N)")
    fig.update_yaxes(title_text="reached", range=[0, 1.15])
    return fig


def sweep_force_box_figure(bins: list[dict]):
    """A plotly box plot of the maximum contact force per force bin (quartiles and whiskers)."""
    fig = go.Figure()
    for b in bins:
        q, w = b.get("contact_force_quartiles_N"), b.get("contact_force_whiskers_N")
        if not q or not w:
            continue
        name = f"{b['force_min_N']:.3f}-{b['force_max_N']:.3f}"
        fig.add_trace(
            go.Box(
                name=name,
                x=[name],
                q1=[q[0]],
                median=[q[1]],
                q3=[q[2]],
                lowerfence=[w[0]],
                upperfence=[w[1]],
                marker_color="#d0702a",
                showlegend=False,
            )
        )
    fig.update_layout(title={"text": "max contact force by force bin", "font": {"size": 13}}, **_LAYOUT)
    fig.update_xaxes(title_text="insertion force bin (N)")
    fig.update_yaxes(title_text="max contact force (N)")
    return fig


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    return buf.getvalue()


def _marks(t, depth, force, events: dict) -> list[tuple[str, float, float]]:
    """(label, depth, force) at the trace frame of each event time given (arrival, detection, abort)."""
    out = []
    t = np.asarray(t, float)
    for label, key in (
        ("arrival", "time_to_reach_s"),
        ("detected", "arrival_detected_s"),
        ("abort", "abort_time_s"),
    ):
        tk = events.get(key)
        if tk is None or len(t) == 0:
            continue
        k = min(int(np.searchsorted(t, tk)), len(t) - 1)
        out.append((label, float(depth[k]), float(force[k])))
    return out


def force_depth_figure(t, force_depth, events: dict | None = None):
    """A plotly line of the axial force at the grasp (N, compression > 0) against the grasp's depth
    (mm), the way the robot's force sensor sees the insertion; ``events``: the simulation summary
    (its arrival, detected arrival and abort are marked)."""
    fd = np.asarray(force_depth, float).reshape(-1, 2)
    depth_mm, force = fd[:, 0] * 1e3, fd[:, 1]
    fig = go.Figure(
        go.Scatter(
            x=depth_mm.tolist(), y=force.tolist(), mode="lines", line={"color": "#6a3d9a"}, name="grasp force"
        )
    )
    for label, d, f in _marks(t, depth_mm, force, events or {}):
        fig.add_trace(
            go.Scatter(x=[d], y=[f], mode="markers+text", text=[label], textposition="top left",
                       marker={"size": 9, "symbol": "x" if label != "arrival" else "circle-open"}, showlegend=False)
        )  # fmt: skip
    fig.update_layout(
        title={"text": "grasp force vs depth", "font": {"size": 13}}, showlegend=False, **_LAYOUT
    )
    fig.update_xaxes(title_text="grasp depth (mm)")
    fig.update_yaxes(title_text="axial force at the grasp (N)")
    return fig


def force_depth_png(t, force_depth, events: dict | None = None, title: str = "") -> bytes:
    """PNG of :func:`force_depth_figure`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fd = np.asarray(force_depth, float).reshape(-1, 2)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(fd[:, 0] * 1e3, fd[:, 1], color="#6a3d9a")
    for label, d, f in _marks(t, fd[:, 0] * 1e3, fd[:, 1], events or {}):
        ax.plot(d, f, "o" if label == "arrival" else "x", color="k", mfc="none")
        ax.annotate(label, (d, f), textcoords="offset points", xytext=(-30, 6), fontsize=8)
    ax.set_xlabel("grasp depth (mm)")
    ax.set_ylabel("axial force at the grasp (N)")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _png(fig)


def time_history_png(t, energy, contact_force, title: str = "") -> bytes:
    """PNG of strain energy and contact force against time (a simulation's trace)."""
    fig = Figure(figsize=(6, 5))
    a1, a2 = fig.subplots(2, 1, sharex=True)
    a1.plot(t, np.asarray(energy) * 1e6, color="#2a7fbf")
    a1.set_ylabel("strain energy (uJ)")
    a2.plot(t, contact_force, color="#d62828")
    a2.set_ylabel("contact force (N)")
    a2.set_xlabel("time (s)")
    if title:
        a1.set_title(title)
    fig.tight_layout()
    return _png(fig)


def objective_history_png(objective, title: str = "") -> bytes:
    """PNG of an optimisation's objective per evaluation and its running best (log scale)."""
    obj = np.asarray(objective, float)
    fig = Figure(figsize=(6, 3.5))
    ax = fig.subplots()
    k = np.arange(1, len(obj) + 1)
    ax.semilogy(k, obj, "o", ms=3, color="#999", label="evaluation")
    ax.semilogy(k, np.minimum.accumulate(obj), color="#d0702a", label="best")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("objective")
    ax.legend()
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _png(fig)
