"""Pose of a target from bearings or pixels, for any central camera model.

Everything here works on unit bearings ``v`` (never on ``x / z``), so corners
more than 90 degrees off axis are handled like any other.

- :func:`pose_from_bearings`: linear pose from target points and bearings
  (homography DLT for a planar target, 3x4 DLT otherwise), with the
  constraint ``v_i x (T p_i) = 0``, valid for any bearing direction.
- :func:`solve_pose`: the linear pose refined on the pixel reprojection
  error through a :class:`~omnibench.methods.base.Calibration`: the least-squares
  room's reprojection problem with the intrinsics fixed (analytic Jacobians
  from the model's ``project_jac``), solver ``minpack-lm``.
"""

from __future__ import annotations

import numpy as np

from omnibench.conventions import make_T, transform_points
from omnibench.errors import CalibrationFailed
from omnibench.so3 import skew

from .lsq import ReprojectionProblem, pose_matrix, run
from .models import MODELS

MIN_POINTS_PLANAR = 4
MIN_POINTS_GENERAL = 6
# A target is planar when its thinnest extent is below this fraction of its size.
_PLANAR_RTOL = 1e-9
# the pose refinement's solver (methods/lsq/solvers.py), pinned: MINPACK's QR
# steps on 6 unknowns, converged to the last digits
POSE_SOLVER = "minpack-lm"
_POSE_TOL = 1e-15


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _translation_given_rotation(R, p, v) -> np.ndarray:
    """Least-squares ``t`` with ``v_i x (R p_i + t) = 0`` for all i."""
    S = skew(v)  # (N, 3, 3)
    A = S.reshape(-1, 3)
    b = -np.einsum("nij,nj->ni", S, p @ R.T).reshape(-1)
    return np.linalg.lstsq(A, b, rcond=None)[0]


def _null_vector(A: np.ndarray) -> np.ndarray:
    return np.linalg.svd(A, full_matrices=False)[2][-1]


def _target_frame(p: np.ndarray):
    """Centroid, principal axes ``E`` (columns, right-handed) and singular values."""
    c = p.mean(axis=0)
    _, sv, Vt = np.linalg.svd(p - c, full_matrices=False)
    E = Vt.T
    if np.linalg.det(E) < 0:
        E[:, 2] = -E[:, 2]
    return c, E, sv


def pose_from_bearings(object_points, bearings) -> np.ndarray:
    """Linear pose ``T_cam_target`` (4x4) from target points and bearings.

    object_points: ``(N, 3)`` target-frame points (metres); bearings: ``(N, 3)``
    camera-frame directions towards them (any length, any direction, also
    behind the image plane). Needs ``N >= 4`` for a planar target (any plane,
    not only ``z = 0``) and ``N >= 6`` otherwise.

    Planar: in the target's plane coordinates ``(a, b)`` the homography
    ``H ~ [r_a r_b t']`` solves ``v_i x (H (a_i, b_i, 1)) = 0`` (DLT, SVD); its
    sign makes ``v_i . (H (a_i, b_i, 1)) > 0`` (points in front along their
    bearings), ``R`` is the nearest rotation to ``[r_a r_b r_a x r_b]``.
    General: the same with a 3x4 matrix ``[M | t']`` on the points. In both
    cases ``t`` is then re-solved linearly with ``R`` fixed.

    Raises CalibrationFailed for too few points or a degenerate configuration.
    """
    p = np.asarray(object_points, dtype=float).reshape(-1, 3)
    v = np.asarray(bearings, dtype=float).reshape(-1, 3)
    if p.shape != v.shape:
        raise ValueError("object_points and bearings differ in shape")
    ok = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(v), axis=1)
    ok &= np.linalg.norm(v, axis=1) > 0
    p, v = p[ok], v[ok] / np.linalg.norm(v[ok], axis=1, keepdims=True)
    if len(p) < MIN_POINTS_PLANAR:
        raise CalibrationFailed(f"pose: {len(p)} valid points, need at least {MIN_POINTS_PLANAR}",
                                stage="initialisation")

    c, E, sv = _target_frame(p)
    scale = sv[0] / np.sqrt(len(p))
    if scale == 0 or sv[1] <= 1e-9 * sv[0]:
        raise CalibrationFailed("pose: target points are collinear", stage="initialisation")
    planar = sv[2] <= _PLANAR_RTOL * sv[0]
    S = skew(v)  # rows of v x (.) : 3 equations per point, rank 2

    if planar:
        ab = (p - c) @ E[:, :2] / scale
        X = np.concatenate([ab, np.ones((len(p), 1))], axis=1)  # (N, 3)
        # v x (H X) = S H X; row-major vec(H): (S H X)_i = sum_jk S_ij X_k H_jk
        A = np.einsum("nij,nk->nijk", S, X).reshape(-1, 9)
        H = _null_vector(A).reshape(3, 3)
        if np.sum(np.einsum("ni,ni->n", v, X @ H.T)) < 0:
            H = -H
        H = H / np.sqrt(np.linalg.norm(H[:, 0]) * np.linalg.norm(H[:, 1]))
        r_a, r_b = H[:, 0], H[:, 1]
        R_plane = _nearest_rotation(np.stack([r_a, r_b, np.cross(r_a, r_b)], axis=1))
        # R_plane = R E, E orthonormal
        R = R_plane @ E.T
    else:
        if len(p) < MIN_POINTS_GENERAL:
            raise CalibrationFailed(
                f"pose: {len(p)} valid points on a non-planar target, need at least {MIN_POINTS_GENERAL}"
            )
        X = np.concatenate([(p - c) / scale, np.ones((len(p), 1))], axis=1)  # (N, 4)
        A = np.einsum("nij,nk->nijk", S, X).reshape(-1, 12)
        P = _null_vector(A).reshape(3, 4)
        if np.sum(np.einsum("ni,ni->n", v, X @ P.T)) < 0:
            P = -P
        if np.linalg.det(P[:, :3]) <= 0:
            raise CalibrationFailed("pose: linear pose is a reflection (degenerate points)", stage="initialisation")
        R = _nearest_rotation(P[:, :3])

    t = _translation_given_rotation(R, p, v)
    front = np.einsum("ni,ni->n", v, p @ R.T + t)
    if np.median(front) <= 0:
        raise CalibrationFailed("pose: linear pose puts the target behind its bearings", stage="initialisation")
    T = make_T(R, t)
    if not np.all(np.isfinite(T)):
        raise CalibrationFailed("pose: non-finite linear pose", stage="initialisation")
    return T


def solve_pose(calibration, object_points, image_points, T_init=None) -> np.ndarray:
    """Pose ``T_cam_target`` (4x4) of a view with the intrinsics held fixed.

    calibration: a :class:`~omnibench.methods.base.Calibration` (its model
    and parameter vector); object_points ``(N, 3)`` metres; image_points
    ``(N, 2)`` pixels. Pixels are lifted to bearings with
    ``calibration.unproject``, :func:`pose_from_bearings` gives the start
    (unless ``T_init`` is given), and the 6-DoF pose is refined by
    Levenberg-Marquardt (:data:`POSE_SOLVER`) on the pixel reprojection error:
    the reprojection problem of the least-squares room with no intrinsic free.

    Raises CalibrationFailed with a reason for too few valid points (4 planar,
    6 otherwise) or when the refinement fails.
    """
    p = np.asarray(object_points, dtype=float).reshape(-1, 3)
    q = np.asarray(image_points, dtype=float).reshape(-1, 2)
    if len(p) != len(q):
        raise ValueError("object_points and image_points differ in length")
    v, valid = calibration.unproject(q)
    valid &= np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(q), axis=1)
    if not valid.any():
        raise CalibrationFailed("pose: no pixel could be unprojected by the model", stage="initialisation")
    p, q, v = p[valid], q[valid], v[valid]
    T0 = pose_from_bearings(p, v) if T_init is None else np.asarray(T_init, dtype=float)
    model = MODELS.get(calibration.model)
    params = calibration.param_vector
    problem = ReprojectionProblem(model, p, q, np.zeros(len(p), int), params, np.zeros(len(params), bool), [T0])
    try:
        sol = run(problem, POSE_SOLVER, max_nfev=None, tol=_POSE_TOL)
    except (ValueError, np.linalg.LinAlgError) as e:
        raise CalibrationFailed(f"pose: refinement failed ({e})") from None
    if not np.all(np.isfinite(sol.x)) or sol.status <= 0:
        raise CalibrationFailed(f"pose: refinement failed ({sol.message})")
    T = pose_matrix(sol.x)
    _, ok = calibration.project(transform_points(T, p))
    if not ok.all():
        raise CalibrationFailed(f"pose: {int((~ok).sum())} points leave the model's domain at the solution")
    return T


__all__ = ["pose_from_bearings", "solve_pose"]
