"""Unwarping (Jeng and Tsai 2008, sec. 5): perspective view planes placed in the world, and an omni-image resampled onto them.

Works for any calibration, central or not: each plane point (not a
direction) is projected, as the paper's unwarping needs for a non-central
camera. Planes are built in the hyperbolic models' frame (the mirror frame
with z reversed: the scene below the mirror at ``+z``), metres. Used by the
``[suite.unwarp]`` step (:mod:`omnibench.bench.unwarp_step`).
"""

from __future__ import annotations

import numpy as np

from omnibench.conventions import normalize


def view_plane(centre, normal, up, width_m: float, height_m: float, shape: tuple[int, int]) -> np.ndarray:
    """World points ``(rows, cols, 3)`` of a rectangular view plane, one per output pixel.

    ``centre (3,)`` the plane's centre, ``normal (3,)`` its normal (the side
    facing the camera does not matter), ``up (3,)`` a direction for the
    output's rows (minus image ``v``); metres, in the calibration's frame.
    """
    n = normalize(np.asarray(normal, dtype=float))
    y = normalize(np.asarray(up, dtype=float) - np.dot(up, n) * n)
    x = np.cross(y, n)
    rows, cols = shape
    s = (np.arange(cols) + 0.5) / cols - 0.5
    t = (np.arange(rows) + 0.5) / rows - 0.5
    S, T = np.meshgrid(s * width_m, -t * height_m)
    return np.asarray(centre, dtype=float) + S[..., None] * x + T[..., None] * y


def top_view(distance_m: float = 2.0, size_m: float = 4.0, shape=(240, 320)) -> np.ndarray:
    """Sec. 5.1's top view ``R_T``: a square parallel to the mirror base, ``distance_m`` below it; ``(rows, cols, 3)``."""
    return view_plane([0.0, 0.0, distance_m], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], size_m * shape[1] / shape[0],
                      size_m, shape)


def side_view(azimuth_rad: float, distance_m: float = np.sqrt(2.0), width_m: float = 2.0 * np.sqrt(2.0),
              height_m: float = 2.0, shape=(240, 320)) -> np.ndarray:
    """Sec. 5.1's side views: a vertical plane (parallel to the mirror axis) at ``distance_m`` from it; ``(rows, cols, 3)``."""
    d = np.array([np.cos(azimuth_rad), np.sin(azimuth_rad), 0.0])
    return view_plane(distance_m * d, d, [0.0, 0.0, -1.0], width_m, height_m, shape)


def unwarp(calibration, image: np.ndarray, plane_points: np.ndarray):
    """Resample ``image (H, W[, C])`` onto view-plane points ``(rows, cols, 3)``: ``(view, valid (rows, cols))``.

    Each plane point is projected through ``calibration`` (anything with
    ``project``) and the image is sampled bilinearly there; pixels whose
    point projects outside the image or the model's domain are 0 and invalid.
    """
    import cv2

    q, valid = calibration.project(plane_points)
    H, W = image.shape[:2]
    valid &= (q[..., 0] >= -0.5) & (q[..., 0] <= W - 0.5) & (q[..., 1] >= -0.5) & (q[..., 1] <= H - 0.5)
    maps = np.where(valid[..., None], q, -1.0).astype(np.float32)
    view = cv2.remap(image, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return view, valid


__all__ = ["side_view", "top_view", "unwarp", "view_plane"]
