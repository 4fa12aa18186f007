"""OpenCV's ``cv2.calibrateCamera`` with ``CALIB_RATIONAL_MODEL``: the baseline every user already has.

Facts that shape this adapter:

- The model is a pinhole (``x / z``) with 8 distortion coefficients
  ``k1 k2 p1 p2 k3 k4 k5 k6``: our ``pinhole-rational``, same order. It cannot
  represent rays 90 degrees or more off axis; on such data OpenCV either
  raises (a cv2.error, reported as the reason) or returns a poor fit, which
  is a result.
- Its initialisation (a homography per view, Zhang's closed form) needs a
  planar target; it assumes the principal point at the image centre.
- ``criteria`` is tightened from OpenCV's default (30 iterations) to
  ``(COUNT | EPS, 200, 1e-12)``; ``info`` records it.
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

_MIN_POINTS_PER_VIEW = 6


@METHODS.register("opencv-pinhole")
class OpenCVPinhole(Method):
    """cv2.calibrateCamera with the rational model (8 coefficients)."""

    name = "opencv-pinhole"
    model = "pinhole-rational"
    description = "OpenCV cv2.calibrateCamera, CALIB_RATIONAL_MODEL: pinhole + k1 k2 p1 p2 k3 k4 k5 k6"
    solver = "OpenCV Levenberg-Marquardt (calibrateCamera)"
    max_angle_deg = 90.0  # x / z: nothing at or past 90 degrees off axis
    flags = cv2.CALIB_RATIONAL_MODEL
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)

    def calibrate(self, observations: Observations) -> Calibration:
        views, skipped = self.usable_views(observations, _MIN_POINTS_PER_VIEW)
        object_points = [v.object_points.astype(np.float32) for v in views]
        image_points = [v.image_points.astype(np.float32) for v in views]
        size = tuple(int(x) for x in observations.image_size)
        t0 = time.perf_counter()
        try:
            rms, K, D, rvecs, tvecs = cv2.calibrateCamera(object_points, image_points, size, None, None,
                                                          flags=self.flags, criteria=self.criteria)
        except cv2.error as e:
            raise CalibrationFailed(f"{self.name}: cv2.error: {cv_error_line(e)}") from None
        seconds = time.perf_counter() - t0
        K, D = np.asarray(K, dtype=float), np.ravel(np.asarray(D, dtype=float))
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D)) and np.isfinite(rms)):
            raise CalibrationFailed(f"{self.name}: non-finite result (K={K.tolist()}, D={D.tolist()})")
        names = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
        params = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], **dict(zip(names, D[:8]))}
        poses = {v.view: make_T(rotvec_to_matrix(np.ravel(r)), np.ravel(t)) for v, r, t in zip(views, rvecs, tvecs)}
        info = {"opencv_rms_px": float(rms), "flags": ["CALIB_RATIONAL_MODEL"], "criteria": list(self.criteria),
                "views_dropped": skipped, "seconds": seconds, "iterations": None}  # OpenCV does not report them
        return self.result(observations, {k: float(x) for k, x in params.items()}, poses, info)


__all__ = ["OpenCVPinhole"]
