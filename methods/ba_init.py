"""The start shared by every ``ba-<model>`` method: a unified model (UCM) from the observations.

1. ``xi = 1`` (a parabolic mirror, equivalently a stereographic lens), the
   principal point at the image centre, and the focal length scanned over a
   geometric grid: for each candidate every view is posed linearly from its
   bearings (:func:`~omnibench.methods.pose.pose_from_bearings`) and scored
   by the median reprojection error; the best candidate wins. The UCM with
   ``xi = 1`` lifts every pixel, so the scan needs no knowledge of the field
   of view: it fits narrow lenses (small angles, where every model is a
   pinhole) and mirrors past 180 degrees alike.
2. The UCM ``fx fy cx cy xi`` and all poses are then refined jointly
   (:mod:`~omnibench.methods.ba`, robust loss), and views that the linear
   step could not pose are posed with the refined model.

The UCM result seeds every other model through ``CameraModel.from_ucm``.
"""

from __future__ import annotations

import numpy as np

from omnibench.errors import CalibrationFailed

from .models import MODELS
from .pose import pose_from_bearings

# focal lengths of the scan, as fractions of the image diagonal
F_GRID = np.geomspace(0.05, 4.0, 28)
_XI0 = 1.0


def view_score(ucm, params, view):
    """Median reprojection error (px) of one view posed linearly, and the pose (or None)."""
    v, ok = ucm.unproject(params, view.image_points)
    try:
        T = pose_from_bearings(view.object_points[ok], v[ok])
    except CalibrationFailed:
        return np.inf, None
    q, ok = ucm.project(params, view.object_points @ T[:3, :3].T + T[:3, 3])
    if ok.mean() < 0.5:
        return np.inf, None
    e = np.where(ok, np.linalg.norm(q - view.image_points, axis=1), np.inf)
    return float(np.median(e)), T


def scan_focal(views, image_size):
    """``(params, poses, info)``: the best UCM with ``xi = 1`` of the grid and linear poses.

    params ``fx fy cx cy xi``; poses ``{view index in views: T_cam_target}``
    for the views that could be posed. Raises CalibrationFailed when no
    candidate poses at least half of the views.
    """
    W, H = image_size
    ucm = MODELS.get("ucm")
    diag = float(np.hypot(W, H))
    best = None
    for frac in F_GRID:
        f = frac * diag
        params = np.array([f, f, (W - 1) / 2.0, (H - 1) / 2.0, _XI0])
        scores, poses = [], {}
        for i, view in enumerate(views):
            s, T = view_score(ucm, params, view)
            scores.append(min(s, diag))
            if T is not None and np.isfinite(s):
                poses[i] = T
        score = float(np.mean(scores))
        if len(poses) >= max(1, len(views) // 2) and (best is None or score < best[0]):
            best = (score, params, poses)
    if best is None:
        raise CalibrationFailed("ba init: no focal length of the scan posed half of the views", stage="initialisation")
    score, params, poses = best
    return params, poses, {"init_f_px": float(params[0]), "init_xi": _XI0, "init_median_px": score,
                           "init_views_posed": len(poses)}
