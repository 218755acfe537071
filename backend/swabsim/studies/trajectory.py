"""The trajectory export for a robot program (docs/controllers.md, "Robot export"): one simulated
insertion as a JSON document in SI units and the anatomy's frame, made from a simulate job's summary
and trace. The simulate job stores it as its file ``trajectory.json``; ``swabsim simulate --robot
FILE`` writes it; the viewer's Export tab downloads it.

What a robot needs to replay the run: the line (``start``, ``direction``, ``insertion_length_m``), where
the grasp starts (``grasp_start``: the tip starts at ``start``, the grasp a swab length behind it), the
controller and its settings, and over time (``grasp``): the commanded motion (velocity and depth; null
for the constant force, which commands a force), the simulated motion, the force the controller applies
and the axial force the grasp's sensor is predicted to read. The grasp's position at depth d is
``grasp_start + d * direction``. ``events`` has the geometric arrival, the detector's, and the abort.

The document is a function of the job's results only (no clock: a job run again stores the same
bytes); the viewer adds ``created_utc`` when it exports it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["TRAJECTORY_SCHEMA", "robot_trajectory"]

#: the document's schema (version 1 + the controller keys, all additive: a version-1 reader still works)
TRAJECTORY_SCHEMA = "swabsim.trajectory/1"


def _floats(v) -> list:
    """Rounded to 1e-9 of the unit (nm, nN); nan -> null."""
    a = np.asarray(v, float).round(9)
    return np.where(np.isfinite(a), a, None).tolist()


def _col(trace: dict, key: str, k: int | None = None) -> list | None:
    """A trace column (``k``: of a 2-D one) as floats; None when absent or all null (nan)."""
    v = trace.get(key)
    if v is None:
        return None
    a = np.array(v, dtype=float)  # null -> nan
    if k is not None:
        a = a[:, k] if a.ndim == 2 else np.full(0, np.nan)
    return _floats(a) if np.isfinite(a).any() else None


def robot_trajectory(
    summary: dict,
    trace: dict,
    *,
    anatomy: str,
    frame: str = "anatomy frame",
    swab_length: float | None = None,
    job_id: str | None = None,
) -> dict[str, Any]:
    """The document (see the module docstring) of a simulate job's ``summary`` and its playback
    ``trace`` (``Trace.to_json()``). ``swab_length`` (m; default the summary's swab record)."""
    start = np.asarray(summary["start"], float)
    end = np.asarray(summary["end"], float)
    axis = end - start
    length = float(np.linalg.norm(axis))
    direction = axis / length
    L = swab_length if swab_length is not None else float((summary.get("swab") or {}).get("length", 0.15))
    ctl = summary.get("controller") or {"kind": "constant-force"}
    depth = _col(trace, "force_depth", 0)
    doc: dict[str, Any] = {
        "schema": TRAJECTORY_SCHEMA,
        "anatomy": anatomy,
        "frame": frame,
        "units": {"length": "m", "force": "N", "time": "s", "energy": "J", "angle": "deg", "velocity": "m/s"},
        "start": _floats(start),
        "end": _floats(end),
        "direction": _floats(direction),
        "insertion_length_m": round(length, 9),
        "force_N": float(summary["force_N"]),
        "swab_length_m": L,
        "grasp_start": _floats(start - L * direction),
        "controller": ctl,
        "predicted": {
            "reached": bool(summary.get("reached")),
            "time_to_reach_s": summary.get("time_to_reach_s"),
            "max_contact_force_N": summary.get("max_contact_force_N"),
            "mean_strain_energy_J": summary.get("mean_strain_energy_J"),
            "max_grasp_force_N": summary.get("max_grasp_force_N"),
            "t_s": _floats(trace["t"]),
            "contact_force_N": _floats(trace["contact_force"]),
            "strain_energy_J": _floats(trace["energy"]),
        },
        "grasp": {
            "t_s": _floats(trace["t"]),
            "commanded": {
                "velocity_m_s": _col(trace, "commanded_velocity"),
                "depth_m": _col(trace, "commanded_depth"),
            },
            "simulated": {"depth_m": depth, "velocity_m_s": _col(trace, "grasp_velocity")},
            "force_command_N": _col(trace, "grasp_force_command"),
            "predicted_force_N": _col(trace, "force_depth", 1),
        },
        "events": {
            "arrival_s": summary.get("time_to_reach_s"),
            "arrival_detected_s": summary.get("arrival_detected_s"),
            "aborted": bool(summary.get("aborted", False)),
            "abort_time_s": summary.get("abort_time_s"),
            "abort_reason": summary.get("abort_reason"),
        },
        "source": {
            "job_id": job_id,
            "engine": {k: summary.get(k) for k in ("field", "nodes", "dt", "time_limit")},
        },
    }
    clinical = {k: summary.get(k) for k in ("pitch_deg", "yaw_deg", "offset_mm", "offset_fraction_to_ala")}
    if any(v is not None and not (isinstance(v, float) and math.isnan(v)) for v in clinical.values()):
        doc["clinical"] = clinical
    return doc
