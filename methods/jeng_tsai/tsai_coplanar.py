"""Tsai's (1987) single-view coplanar calibration, as Jeng and Tsai use it on the rim ring (their sec. 3.2).

The ring's marks lie on a plane (the mirror's base, ``z = 0`` in its own
frame); one image of them gives that plane's pose ``p_cam = R p_base + T``
(their eq. 4) and Tsai's radial distortion ``kappa`` (their eq. 9), with the
principal point known and ``f`` known or estimated. See :func:`tsai_coplanar`.
"""

from __future__ import annotations

import numpy as np

from omnibench.conventions import matrix_to_rotvec, rotvec_to_matrix
from omnibench.errors import CalibrationFailed

from ..lsq import FunctionProblem, run

_MIN_POINTS = 6
# the named solver (methods/lsq/solvers.py) of step (4), pinned: MINPACK on its own
# finite differences (eq. 9 has no analytic Jacobian here; a handful of unknowns)
TSAI_SOLVER = "minpack-lm-fd"


def _eq9_residuals_px(x, P, q, cx, cy, focal_px, aspect, distortion):
    """Eq. 9 in pixels ``(2K,)``: ``f (m_d (1 + kappa |m_d|^2) - m)``, ``m_d = (q - c) / f``, ``m`` the point's ideal image.

    ``x = (rotation vector, T, [kappa if distortion], [f if focal_px is None])``.
    """
    R = rotvec_to_matrix(x[:3])
    pc = P @ R.T + x[3:6]
    kappa = x[6] if distortion else 0.0
    fx, fy = (x[-1], x[-1] / aspect) if focal_px is None else focal_px
    md = np.stack([(q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy], -1)
    m = pc[:, :2] / pc[:, 2:3]
    r = md * (1.0 + kappa * np.sum(md * md, axis=-1))[:, None] - m
    return (r * np.array([fx, fy])).ravel()


def _radial_alignment(x, y, X, Y):
    """Step (1): ``(r11, r12, T_x, r21, r22, T_y)`` from ``X (r21 x + r22 y + T_y) = Y (r11 x + r12 y + T_x)``.

    ``x, y (K,)`` the plane's points (metres), ``X, Y (K,)`` their pixels
    relative to the principal point (``Y`` in ``f_x`` units). Solved by SVD (so
    that no ``T_y`` near 0, which a ring centred on the axis has, is divided
    by); the scale from the 2x2 block's largest singular value (a rotation's
    upper-left 2x2 block has singular values 1 and ``|r33|``), the sign from
    the farthest point's being in front.
    """
    A = np.stack([-Y * x, -Y * y, -Y, X * x, X * y, X], axis=1)
    v = np.linalg.svd(A / np.linalg.norm(A, axis=1, keepdims=True), full_matrices=False)[2][-1]
    block = np.array([[v[0], v[1]], [v[3], v[4]]])
    v = v / np.linalg.svd(block, compute_uv=False)[0]
    far = np.argmax(X**2 + Y**2)
    if (v[0] * x[far] + v[1] * y[far] + v[2]) * X[far] + (v[3] * x[far] + v[4] * y[far] + v[5]) * Y[far] < 0:
        v = -v
    return v


def _rotation_candidates(r11, r12, r21, r22) -> list[np.ndarray]:
    """Step (2): the two rotations ``(3, 3)`` with this upper-left block, one per sign of the tilt.

    The third column from orthonormality (rows 1 and 2 orthogonal); (1)-(2)
    cannot tell the tilt's sign, so both are kept and step (4) chooses.
    """
    r13 = np.sqrt(max(0.0, 1.0 - r11**2 - r12**2))
    r23 = np.sqrt(max(0.0, 1.0 - r21**2 - r22**2))
    if r11 * r21 + r12 * r22 > 0:
        r23 = -r23
    rotations = []
    for sign in (1.0, -1.0):
        row1 = np.array([r11, r12, sign * r13])
        row2 = np.array([r21, r22, sign * r23])
        row2 -= row1 * (row1 @ row2) / (row1 @ row1)  # orthogonalise (noise), keep row 1
        U, _, Vt = np.linalg.svd(np.stack([row1, row2, np.cross(row1, row2)]))
        rotations.append(U @ Vt)
    return rotations


def _focal_and_depth(R, Tx, Ty, x, y, X, Y, focal_px):
    """Step (3), ``kappa = 0``: ``(f, T_z, cond_f_tz)`` from ``X (w + T_z) = f x_c``, ``Y (w + T_z) = f y_c``.

    Linear least squares for ``f`` and ``T_z`` (``focal_px`` None; ``cond_f_tz``
    the condition of that system: large where only ``f / T_z`` is observed, a
    ring seen along its axis) or for ``T_z`` alone (``cond_f_tz`` NaN).
    """
    xc = R[0, 0] * x + R[0, 1] * y + Tx
    yc = R[1, 0] * x + R[1, 1] * y + Ty
    w = R[2, 0] * x + R[2, 1] * y
    if focal_px is None:
        M = np.concatenate([np.stack([xc, -X], 1), np.stack([yc, -Y], 1)])
        f, Tz = np.linalg.lstsq(M, np.concatenate([X * w, Y * w]), rcond=None)[0]
        return f, Tz, float(np.linalg.cond(M / np.linalg.norm(M, axis=0)))
    f = float(focal_px[0])
    Tz = float(np.sum(X * (f * xc - X * w) + Y * (f * yc - Y * w)) / np.sum(X * X + Y * Y))
    return f, Tz, np.nan


def _refine_on_eq9(candidates, P, q, cx, cy, focal, aspect, distortion):
    """Step (4): Levenberg-Marquardt on eq. 9 from each linear candidate; ``(candidate, result)`` of lower cost."""
    best = None
    for cand in candidates:
        x0 = np.concatenate([matrix_to_rotvec(cand["R"]), cand["T"], [0.0] if distortion else [],
                             [cand["f"]] if focal is None else []])
        problem = FunctionProblem(x0, lambda x: _eq9_residuals_px(x, P, q, cx, cy, focal, aspect, distortion))
        res = run(problem, TSAI_SOLVER, max_nfev=1000, tol=1e-15)
        if best is None or res.cost < best[1].cost:
            best = (cand, res)
    return best


def _linear_candidates(P, X, Y, focal_px) -> list[dict]:
    """Steps (1)-(3): the linear poses ``{"R", "T", "f", "cond_f_tz"}`` with ``f, T_z > 0``."""
    x, y = P[:, 0], P[:, 1]
    r11, r12, Tx, r21, r22, Ty = _radial_alignment(x, y, X, Y)
    candidates = []
    for R in _rotation_candidates(r11, r12, r21, r22):
        f, Tz, cond = _focal_and_depth(R, Tx, Ty, x, y, X, Y, focal_px)
        if f > 0 and Tz > 0:
            candidates.append({"R": R, "T": np.array([Tx, Ty, Tz]), "f": float(f), "cond_f_tz": cond})
    return candidates


def tsai_coplanar(P_base, q, principal_point, focal_px=None, aspect: float = 1.0, distortion: bool = True) -> dict:
    """Tsai's (1987) single-view coplanar calibration: the pose of a plane (``z = 0``) and ``kappa``.

    P_base ``(K, 3)`` planar points (metres, ``z = 0``), q ``(K, 2)`` pixels,
    principal_point ``(cx, cy)`` (known: Jeng and Tsai take the image centre),
    focal_px ``(fx, fy)`` known (their eq. 9 assumes f from the camera's
    specifications) or None to estimate ``f`` too (``fy = f / aspect``: the
    pixels' aspect ratio is known). Returns ``R``, ``T`` with
    ``p_cam = R p_base + T`` (their eq. 4), ``kappa`` (eq. 9 on normalised
    coordinates: ``m = m_d (1 + kappa |m_d|^2)``), ``fx``, ``fy``, ``rms_px`` and
    the diagnostics of the steps.

    Steps: (1) the radial alignment constraint ``X_d y_c = Y_d x_c``, linear
    and homogeneous in ``(r11, r12, T_x, r21, r22, T_y)``, independent of
    ``f``, ``T_z`` and ``kappa`` (:func:`_radial_alignment`); (2) the
    rotation's third column from orthonormality, up to the tilt's sign; (3)
    for each sign, ``f`` and ``T_z`` (or ``T_z`` alone) by linear least squares,
    ``kappa = 0``, kept where ``f, T_z > 0``; (4) Levenberg-Marquardt on eq. 9
    over the pose, ``kappa`` (if ``distortion``) and ``f`` (if free) from each
    kept candidate; the lower cost wins. Near fronto-parallel
    ``r13, r23 = sqrt(1 - ...)`` are roots of small numbers: (1)-(2) give the
    tilt poorly (and its sign not at all) and (4) recovers it from the
    perspective. Where (3) cannot tell ``f`` from ``T_z`` (a ring seen along its
    axis: only ``f / T_z`` is observed) ``cond_f_tz`` is large; ``kappa`` on points
    of one circle, imaged at nearly one radius, trades against ``T_z`` too.
    """
    P = np.asarray(P_base, dtype=float).reshape(-1, 3)
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    if len(P) < _MIN_POINTS:
        raise CalibrationFailed(f"tsai: {len(P)} ring points, need {_MIN_POINTS}", stage="data")
    if np.abs(P[:, 2]).max() > 1e-12:
        raise CalibrationFailed("tsai: the coplanar method needs points on z = 0", stage="data")
    cx, cy = principal_point
    X = q[:, 0] - cx
    Y = (q[:, 1] - cy) * (aspect if focal_px is None else focal_px[0] / focal_px[1])  # in fx units
    candidates = _linear_candidates(P, X, Y, focal_px)
    if not candidates:
        raise CalibrationFailed("tsai: no solution with the plane in front of the camera", stage="initialisation")
    focal = None if focal_px is None else (float(focal_px[0]), float(focal_px[1]))
    cand, res = _refine_on_eq9(candidates, P, q, cx, cy, focal, aspect, distortion)
    fx, fy = (res.x[-1], res.x[-1] / aspect) if focal is None else focal
    try:
        cov = np.linalg.inv(res.jac.T @ res.jac)
    except np.linalg.LinAlgError:
        cov = np.full((len(res.x), len(res.x)), np.nan)
    kappa = float(res.x[6]) if distortion else 0.0
    return {"R": rotvec_to_matrix(res.x[:3]), "T": res.x[3:6].copy(), "kappa": kappa,
            "fx": float(fx), "fy": float(fy), "rms_px": float(np.sqrt(np.mean(res.fun**2))), "nfev": int(res.nfev),
            "points": len(P), "candidates": len(candidates), "cond_f_tz": cand["cond_f_tz"],
            "linear": {"R": cand["R"], "T": cand["T"], "f": cand["f"]},
            # standard errors of x per 1 px of noise (linearised)
            "sigma_unit": np.sqrt(np.maximum(np.diag(cov), 0.0)).tolist()}


__all__ = ["tsai_coplanar"]
