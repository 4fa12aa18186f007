"""Conventions of omnibench, written once. Every module follows them.

Frames
------
- Camera frame (every camera model, every ``Calibration``): x right, y down,
  z forward (OpenCV's).
- Rig frame: defined per rig kind, in that rig's module docstring. For the
  fisheye rigs it is the camera frame; for the catadioptric rigs it is the
  mirror frame (z along the mirror axis, pointing from the camera towards the
  mirror; origin at the mirror's inner focus, or the sphere's centre, or the
  cone's apex). Each rig class names its kind in ``Rig.frame``.
- Target frame: origin at the first inner corner of the chessboard, x along
  the corner columns, y along the corner rows, z = 0 on the board, +z the
  side the printed pattern faces.

Transforms
----------
``T_a_b`` is a 4x4 homogeneous matrix that maps b-coordinates to
a-coordinates: ``p_a = T_a_b @ p_b`` (``p_a = R p_b + t``). So
``T_rig_target`` places the target in the rig frame and
``T_a_c = T_a_b @ T_b_c``. Rotation vectors (axis times angle, radians) are
Rodrigues' vectors, as in OpenCV (:mod:`omnibench.so3` converts
them and gives their Jacobians).

Pixels
------
OpenCV's convention: integer pixel coordinates are pixel *centres*; pixel
(0, 0) covers [-0.5, 0.5) x [-0.5, 0.5); ``q = (u, v)``, u along columns
(right), v along rows (down). An image of width W spans u in [-0.5, W - 0.5).
Mitsuba's film puts continuous coordinate x at the pixel *corner*, so
``u = x_film - 0.5`` (see ``renderers/sensor.py``).

Units
-----
Metres, radians and pixels inside the code and in every file written;
degrees appear only in reports and in spec fields whose name ends in
``_deg``. RMSE values are in pixels (``*_px``).

Names
-----
``q`` pixels ``(..., 2)``, ``p`` 3D points ``(..., 3)``, ``v`` unit bearings
``(..., 3)``; ``valid`` boolean masks ``(...)`` returned beside results
instead of raising for points outside a model's domain.
"""

from __future__ import annotations

import numpy as np

# Rodrigues once, in omnibench.so3 (the least-squares room's Jacobians use the same formulas)
from .so3 import matrix_to_rotvec, rotvec_to_matrix  # noqa: F401  (part of this module's interface)


def make_T(R, t) -> np.ndarray:
    """4x4 ``T`` from a rotation ``(3, 3)`` and a translation ``(3,)``."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert_T(T) -> np.ndarray:
    """``T_b_a`` from ``T_a_b``."""
    T = np.asarray(T, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def transform_points(T, p) -> np.ndarray:
    """``p_a = T_a_b p_b`` for points ``(..., 3)``."""
    T = np.asarray(T, dtype=float)
    p = np.asarray(p, dtype=float)
    return p @ T[:3, :3].T + T[:3, 3]


def normalize(v, axis: int = -1) -> np.ndarray:
    """Unit vectors along ``axis``; zero vectors stay zero."""
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.where(n > 0, n, 1.0)
