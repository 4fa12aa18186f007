"""OpenCV's ``cv2.fisheye.calibrate`` (Kannala-Brandt) behind the method interface.

Facts about cv2.fisheye (OpenCV 5.1) that shape this adapter:

- Its projection goes through ``x / z``: it cannot represent rays 90 degrees
  or more off axis. Corners with ``z <= 0`` break its initialisation (a
  cv2.error, "validImagePoints.rows ... minimumHomographyPoints") or its fit;
  that is a result and is reported as CalibrationFailed with the reason.
- Without ``CALIB_RECOMPUTE_EXTRINSIC`` it diverges (hundreds of px RMS).
- Its default start (``f = max(W, H) / 2``, ``c`` at the image centre) can
  also fail on wide views (corners near 80 degrees), and even the pure
  equidistant fit falls into a wrong minimum (f ~ 13 px) from that start
  when the true f is much smaller. What helps is a two-stage fit: first the
  pure equidistant model (``k1..k4`` fixed at 0) from a start ``f0``, then
  everything free with ``CALIB_USE_INTRINSIC_GUESS`` from stage one. The
  adapter runs the stock call first and, while no result has an RMSE at or
  below ``FALLBACK_PX``, the two stages from ``f0`` = 1, 0.7, 0.5, 0.35 times
  the default; the lowest RMSE is kept and ``info["strategy"]`` and
  ``info["attempts"]`` say what was tried.
- The result is scored through our own Kannala-Brandt model (which follows
  rays past 90 degrees); whether it is usable at all is the runner's sanity
  gate's call (``bench/evaluate.py``), the same for every method, with the
  corners past 90 degrees named in ``info["gate_note"]``.
- Views of different corner counts (partly hidden boards, issue 16): it
  takes one ``(1, N_k, 3)`` / ``(1, N_k, 2)`` array pair per view, any
  ``N_k``; each view's extrinsic start is a homography of its own points, so
  the adapter drops views with fewer than 4 corners first (listed in
  ``info["views_dropped"]``). No grid structure is assumed.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from omnibench.conventions import make_T, rotvec_to_matrix, transform_points
from omnibench.errors import CalibrationFailed
from omnibench.observations import Observations

from . import METHODS
from .base import Calibration, Method
from .common import cv_error_line

_F = cv2.fisheye
_FIX_K = _F.CALIB_FIX_K1 | _F.CALIB_FIX_K2 | _F.CALIB_FIX_K3 | _F.CALIB_FIX_K4
_MIN_POINTS_PER_VIEW = 4  # a homography per view starts the extrinsics
# cv2.fisheye's messages when a view's corners cannot be undistorted to x/z for the initial pose
_INIT_POSE_ERRORS = ("can be undistorted to estimate the initial pose", "Cannot compute the initial pose")


def _flag_names(flags: int) -> list[str]:
    return sorted(n for n in dir(_F) if n.startswith("CALIB_") and getattr(_F, n) & flags == getattr(_F, n)
                  and getattr(_F, n))


@METHODS.register("opencv-fisheye")
class OpenCVFisheye(Method):
    """cv2.fisheye.calibrate: Kannala-Brandt k1..k4, skew fixed, extrinsics recomputed."""

    name = "opencv-fisheye"
    model = "kannala-brandt"
    description = "OpenCV cv2.fisheye.calibrate: Kannala-Brandt k1..k4 (skew fixed; cannot see past 90 deg)"
    solver = "OpenCV Gauss-Newton (cv2.fisheye), retried from several starts"
    max_angle_deg = 90.0  # its start and its projection go through x / z
    flags = _F.CALIB_RECOMPUTE_EXTRINSIC | _F.CALIB_FIX_SKEW  # CALIB_CHECK_COND off
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 300, 1e-14)
    FALLBACK_PX = 1.0
    # stage-one starts, as fractions of OpenCV's default f = max(W, H) / 2
    STAGE1_F0_RATIOS = (1.0, 0.7, 0.5, 0.35)

    def _run(self, views, image_size, flags, K=None, D=None):
        object_points = [v.object_points.reshape(1, -1, 3).astype(np.float64) for v in views]
        image_points = [v.image_points.reshape(1, -1, 2).astype(np.float64) for v in views]
        rms, K, D, rvecs, tvecs = _F.calibrate(object_points, image_points, image_size, K, D,
                                               flags=flags, criteria=self.criteria)
        return float(rms), np.asarray(K, dtype=float), np.ravel(np.asarray(D, dtype=float)), rvecs, tvecs

    def _calibration(self, observations, views, result, info) -> Calibration:
        rms, K, D, rvecs, tvecs = result
        if not (np.isfinite(rms) and np.all(np.isfinite(K)) and np.all(np.isfinite(D))):
            raise CalibrationFailed(f"non-finite result (K={K.tolist()}, D={D.tolist()})")
        params = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
                  "k1": D[0], "k2": D[1], "k3": D[2], "k4": D[3]}
        params = {k: float(x) for k, x in params.items()}
        poses = {}
        for v, r, t in zip(views, rvecs, tvecs):
            r, t = np.ravel(r).astype(float), np.ravel(t).astype(float)
            if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
                raise CalibrationFailed(f"non-finite pose for view {v.view}")
            poses[v.view] = make_T(rotvec_to_matrix(r), t)
        cal = self.result(observations, params, poses, {**info, "opencv_rms_px": rms})
        behind = sum(int(np.sum(transform_points(poses[v.view], v.object_points)[:, 2] <= 0)) for v in views)
        cal.info["corners_behind_image_plane"] = behind
        return cal

    def calibrate(self, observations: Observations) -> Calibration:
        views, skipped = self.usable_views(observations, _MIN_POINTS_PER_VIEW)
        size = tuple(int(x) for x in observations.image_size)
        base_info = {"criteria": list(self.criteria), "views_dropped": skipped}
        tried: list[tuple[str, Calibration | None, str]] = []
        t0 = time.perf_counter()

        def score(cal):  # a result with corners outside its own domain ranks last
            rmse = cal.info["rmse_train_px"]
            return rmse if cal.info["corners_outside_domain"] == 0 and np.isfinite(rmse) else np.inf

        def attempt(strategy, fn):
            try:
                cal = fn()
                cal.info["strategy"] = strategy
                msg = f"training RMSE {cal.info['rmse_train_px']:.3g} px"
                if cal.info["corners_outside_domain"]:
                    msg += f", {cal.info['corners_outside_domain']} corners outside the model's domain"
                tried.append((strategy, cal, msg))
            except cv2.error as e:
                tried.append((strategy, None, f"cv2.error: {cv_error_line(e)}"))
            except CalibrationFailed as e:
                tried.append((strategy, None, e.reason))

        def stock():
            res = self._run(views, size, self.flags)
            return self._calibration(observations, views, res, {**base_info, "flags": _flag_names(self.flags)})

        def two_stage(f0):
            K0 = np.array([[f0, 0.0, (size[0] - 1) / 2.0], [0.0, f0, (size[1] - 1) / 2.0], [0.0, 0.0, 1.0]])
            guess = _F.CALIB_USE_INTRINSIC_GUESS
            s1 = self._run(views, size, self.flags | _FIX_K | guess, K0, np.zeros((4, 1)))
            res = self._run(views, size, self.flags | guess, s1[1], s1[2].reshape(4, 1))
            return self._calibration(observations, views, res, {
                **base_info, "flags": _flag_names(self.flags | guess),
                "stage1_flags": _flag_names(self.flags | _FIX_K | guess),
                "stage1_f0_px": f0, "stage1_rms_px": s1[0]})

        attempt("stock", stock)
        for ratio in self.STAGE1_F0_RATIOS:
            if min([score(c) for _, c, _ in tried if c is not None], default=np.inf) <= self.FALLBACK_PX:
                break
            f0 = ratio * max(size) / 2.0
            attempt(f"two-stage f0={f0:.0f}", lambda: two_stage(f0))
        ok = [c for _, c, _ in tried if c is not None]
        summary = "; ".join(f"{s}: {msg}" for s, _, msg in tried)
        if not ok:
            why = ""
            if any(m in summary for m in _INIT_POSE_ERRORS):
                why = (" (the initial pose needs the corners undistorted to x/z under the start intrinsics; "
                       "cv2.fisheye cannot represent rays 90 degrees or more off axis, and corners it cannot "
                       "undistort leave too few for a view's homography)")
            raise CalibrationFailed(f"{self.name}: every attempt failed{why}: {summary}",
                                    stage="initialisation" if why else "optimisation")
        best = min(ok, key=score)
        best.info["attempts"] = summary
        best.info["seconds"] = time.perf_counter() - t0
        behind = best.info["corners_behind_image_plane"]
        if behind:  # said with the runner's sanity gate, which judges every method's result alike
            best.info["gate_note"] = (f"{behind} corners at z <= 0 under the estimated poses (cv2.fisheye projects "
                                      f"x/z and cannot represent rays past 90 degrees); attempts: {summary}")
        return best


__all__ = ["OpenCVFisheye"]
