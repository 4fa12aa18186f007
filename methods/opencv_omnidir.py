"""OpenCV's ``cv2.omnidir.calibrate`` (Mei's model) behind the method interface.

Facts about cv2.omnidir (opencv-contrib 5.1) that shape this adapter:

- Its initialisation (Li et al. IROS 2013, with ``xi = 1``) silently drops the
  views whose initial reprojection error is over an internal threshold and
  returns ``idx``, the indices of the views it kept; ``rvecs``/``tvecs`` are
  for those only. We map ``idx`` back to dataset view ids (``views_used``) and
  list the dropped ones in ``info``.
- It ignores ``CALIB_USE_GUESS`` (always initialises itself), so no guess is
  passed.
- Its optimiser is Gauss-Newton on all parameters, stopping when
  ``|step| / |parameters|`` drops to ``criteria.epsilon``; the parameter
  vector mixes pixels, radians and board units, so the board unit changes
  where it stops. We work in metres (the omnibench unit); ``unit_m`` can
  change that.
- Fixed parameters (``CALIB_FIX_*``) are zeroed in the step after solving
  for all of them, not removed from the normal equations.
- Views of different corner counts (partly hidden boards, issue 16): it
  takes one ``(1, N_k, 3)`` / ``(1, N_k, 2)`` array pair per view, any
  ``N_k``, and no grid structure (its initialisation fits each view's points
  alone, with the centre at the image centre and ``xi = 1``). The adapter
  drops views with fewer than 6 corners first (``info["views_dropped"]``);
  the initialisation's own filter (a view's mean reprojection error under the
  median focal length must stay below 100 px) then removes the partial views
  it cannot start, most often boards cut by the rim, and their ids are listed
  as above. Fewer than ``min_views`` kept is a CalibrationFailed
  ("initialisation").
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from omnibench.conventions import make_T, rotvec_to_matrix
from omnibench.errors import CalibrationFailed
from omnibench.observations import Observations

from . import METHODS
from .base import Calibration, Method
from .common import cv_error_line

_FIX_DISTORTION = (
    cv2.omnidir.CALIB_FIX_K1 | cv2.omnidir.CALIB_FIX_K2 | cv2.omnidir.CALIB_FIX_P1 | cv2.omnidir.CALIB_FIX_P2
)
# The initialisation solves a 6-unknown homogeneous system per view.
_MIN_POINTS_PER_VIEW = 6


def _flag_names(flags: int) -> list[str]:
    names = [n for n in dir(cv2.omnidir) if n.startswith("CALIB_FIX_") or n == "CALIB_USE_GUESS"]
    return sorted(n for n in names if flags & getattr(cv2.omnidir, n))


@METHODS.register("opencv-omnidir")
class OpenCVOmnidir(Method):
    """cv2.omnidir.calibrate: Mei's model, k1 k2 p1 p2 free, skew fixed at 0."""

    name = "opencv-omnidir"
    model = "mei"
    description = "OpenCV cv2.omnidir.calibrate: Mei unified model + k1 k2 p1 p2 (skew fixed)"
    solver = "OpenCV Gauss-Newton (cv2.omnidir), Li et al. 2013 initialisation"
    flags = cv2.omnidir.CALIB_FIX_SKEW
    fixed_at_zero = ("s",)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 1000, 1e-14)

    def __init__(self, unit_m: float = 1.0, criteria: tuple | None = None):
        # unit_m: the board unit handed to OpenCV, in metres (1e-3: millimetres)
        self.unit_m = float(unit_m)
        if criteria is not None:
            self.criteria = tuple(criteria)

    def calibrate(self, observations: Observations) -> Calibration:
        views, skipped = self.usable_views(observations, _MIN_POINTS_PER_VIEW)
        scale = 1.0 / self.unit_m
        object_points = [(v.object_points * scale).reshape(1, -1, 3).astype(np.float64) for v in views]
        image_points = [v.image_points.reshape(1, -1, 2).astype(np.float64) for v in views]

        t0 = time.perf_counter()
        try:
            rms, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(
                object_points, image_points, tuple(int(x) for x in observations.image_size),
                None, None, None, self.flags, self.criteria,
            )
        except cv2.error as e:
            raise CalibrationFailed(f"{self.name}: cv2.error: {cv_error_line(e)}") from None
        seconds = time.perf_counter() - t0

        idx = [] if idx is None else [int(i) for i in np.ravel(idx)]
        used = [views[i].view for i in idx]
        dropped = [views[i].view for i in range(len(views)) if i not in set(idx)]
        if len(used) < self.min_views:
            raise CalibrationFailed(
                f"{self.name}: cv2.omnidir kept {len(used)} of {len(views)} views after its "
                f"initialisation, need {self.min_views} (dropped views {dropped})", stage="initialisation"
            )
        K = np.asarray(K, dtype=float)
        xi = float(np.ravel(xi)[0])
        D = np.ravel(np.asarray(D, dtype=float))
        if not (np.all(np.isfinite(K)) and np.isfinite(xi) and np.all(np.isfinite(D)) and np.isfinite(rms)):
            raise CalibrationFailed(f"{self.name}: non-finite result (K={K.tolist()}, xi={xi}, D={D.tolist()})")

        params = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "xi": xi,
                  "k1": D[0], "k2": D[1], "p1": D[2], "p2": D[3], "s": K[0, 1]}
        params = {k: float(x) for k, x in params.items()}
        poses = {}
        for view_id, r, t in zip(used, rvecs, tvecs):
            r, t = np.ravel(r).astype(float), np.ravel(t).astype(float) * self.unit_m
            if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
                raise CalibrationFailed(f"{self.name}: non-finite pose for view {view_id}")
            poses[view_id] = make_T(rotvec_to_matrix(r), t)

        info = {
            "opencv_rms_px": float(rms),
            "flags": _flag_names(self.flags),
            "criteria": list(self.criteria),
            "unit_m": self.unit_m,
            "views_dropped": [(v, "dropped by cv2.omnidir's initialisation (initial error over its threshold)")
                              for v in dropped] + skipped,
            "seconds": seconds,
            "iterations": None,  # cv2.omnidir does not report them
        }
        # corners our Mei model calls invalid (past the xi > 1 limit or the
        # radial fold) are counted, not failed: OpenCV projects them anyway
        return self.result(observations, params, poses, info, views_used=used)


@METHODS.register("opencv-omnidir-ucm")
class OpenCVOmnidirUCM(OpenCVOmnidir):
    """cv2.omnidir.calibrate with k1 k2 p1 p2 and skew fixed at 0: the pure unified model."""

    name = "opencv-omnidir-ucm"
    description = "OpenCV cv2.omnidir.calibrate with distortion fixed at 0: pure unified model (fx fy cx cy xi)"
    flags = cv2.omnidir.CALIB_FIX_SKEW | _FIX_DISTORTION
    fixed_at_zero = ("k1", "k2", "p1", "p2", "s")


__all__ = ["OpenCVOmnidir", "OpenCVOmnidirUCM"]
