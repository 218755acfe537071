"""The arrival detector's statistics over many runs (precision, recall, delay): the one definition the
sweep and compare-controllers report (the detector itself is physics/controllers.py)."""

from __future__ import annotations

import numpy as np

__all__ = ["DETECT_EARLY_S", "detector_stats"]

#: a detection this long before the geometric arrival still counts as the arrival (the tip may touch
#: the back wall beside the patch a little before it comes within the tolerance of the patch), s
DETECT_EARLY_S = 0.05


def detector_stats(reached, t_reach, t_detect, early: float = DETECT_EARLY_S) -> dict:
    """The arrival detector against the geometric arrival over many runs (arrays (n,); nan: none).

    A detection is true when its run reached the target and it came no earlier than ``early`` s
    before the arrival; every other detection is false (a jam or a contact mistaken for the
    nasopharynx). precision = true / detections, recall = true / reached, delay = t_detect - t_reach
    over the true detections (s)."""
    reached = np.asarray(reached, bool)
    t_reach = np.asarray(t_reach, float)
    t_det = np.asarray(t_detect, float)
    det = np.isfinite(t_det)
    true = det & reached & (t_det >= t_reach - early)
    delay = (t_det - t_reach)[true]
    n_det, n_true, n_reached = int(det.sum()), int(true.sum()), int(reached.sum())
    return {
        "detections": n_det,
        "true": n_true,
        "false": n_det - n_true,
        "false_unreached": int((det & ~reached).sum()),
        "missed": n_reached - n_true,
        "precision": n_true / n_det if n_det else None,
        "recall": n_true / n_reached if n_reached else None,
        "delay_median_s": float(np.median(delay)) if n_true else None,
        "delay_p90_s": float(np.percentile(delay, 90)) if n_true else None,
        "early_tolerance_s": early,
    }
