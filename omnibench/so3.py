"""Rotations, written once: cross-product matrices, rotation vectors and their Jacobians.

A rotation vector ``r (3,)`` is an axis times an angle (radians, Rodrigues'
vector as in OpenCV); ``R = Exp(r) = I + a [r]_x + b [r]_x^2`` with
``a = sin(theta) / theta``, ``b = (1 - cos(theta)) / theta^2``,
``theta = |r|``. The right Jacobian ``J_r`` gives
``Exp(r + dr) = Exp(r) Exp(J_r(r) dr)`` to first order, hence
``d (R p) / d r = -R [p]_x J_r``.

These live in the core (``omnibench/``), not in ``methods/lsq/``, because the
core's :mod:`omnibench.conventions` delegates its Rodrigues to them and the
core must not import ``methods/`` (``methods/`` imports the core: a cycle).
"""

from __future__ import annotations

import numpy as np

# Below this angle (radians) the coefficients use their Taylor series: the
# closed forms divide by theta^2 and theta^3 and lose every digit near 0.
_SMALL_ANGLE = 1e-6


def skew(v) -> np.ndarray:
    """Cross-product matrices ``[v]_x (..., 3, 3)`` of ``v (..., 3)``: ``[v]_x w = v x w``."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def rotations(r) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrices ``R (V, 3, 3)`` and right Jacobians ``J_r (V, 3, 3)`` of rotation vectors ``r (V, 3)``."""
    r = np.asarray(r, dtype=float).reshape(-1, 3)
    theta = np.linalg.norm(r, axis=-1)
    small = theta < _SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(th) / th)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    c = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (th - np.sin(th)) / th**3)
    K = skew(r)
    K2 = K @ K
    eye = np.eye(3)
    R = eye + a[:, None, None] * K + b[:, None, None] * K2
    J_r = eye - b[:, None, None] * K + c[:, None, None] * K2
    return R, J_r


def rotvec_to_matrix(rvec) -> np.ndarray:
    """Rodrigues: rotation vector ``(3,)`` (radians) to a 3x3 rotation matrix.

    The same rotation as :func:`rotations`, written with the unit axis
    ``k = r / theta`` (``R = I + sin(theta) [k]_x + (1 - cos(theta)) [k]_x^2``):
    the two differ in the last bits, and results that depend on those bits
    (a bundle adjustment ending in a flat valley) were recorded with this one.
    """
    r = np.asarray(rvec, dtype=float).reshape(3)
    theta = float(np.linalg.norm(r))
    if theta < 1e-15:
        return np.eye(3)
    K = skew(r / theta)
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def matrix_to_rotvec(R) -> np.ndarray:
    """Rotation vector ``(3,)`` of a proper rotation ``R (3, 3)``, angle in ``[0, pi]``."""
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-12:
        return w / 2.0
    if np.pi - theta < 1e-6:
        # near 180 degrees sin(theta) -> 0 loses the axis: take it from the symmetric part
        S = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(S)))
        return S[i] / np.sqrt(S[i, i]) * theta
    return w * theta / (2.0 * np.sin(theta))


__all__ = ["skew", "rotations", "rotvec_to_matrix", "matrix_to_rotvec"]
