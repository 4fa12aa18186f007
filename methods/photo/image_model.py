"""What a calibration predicts at a pixel, and its Jacobians: the image formation of the photometric room.

For pixel ``q`` of a view with pose ``T_cam_target = (R, t)``:

1. the ray of ``q`` (the model's ``unproject_rays``: origin ``o``, direction ``d``) meets the board
   plane at ``X = o + lambda d`` (camera frame), the board point ``(a, b) = (R^T (X - t))_xy``;
2. the local map from pixels to the board, ``A = (J_p R_{:, :2})^-1`` with ``J_p = d q / d X`` the
   model's analytic projection Jacobian at ``X``;
3. the shade ``tau``: the target's cells (:mod:`omnibench.appearance`) under a Gaussian blur of
   variance ``beta + 1/12 + sigma_extra^2`` pixels^2 mapped onto the board by ``A`` (``beta`` the
   view's blur, ``1/12`` the pixel's box, ``sigma_extra`` the coarse level's blur;
   :mod:`.texture`);
4. linear radiance ``L = V (G tau + o_v)``: the board's radiance, the view's gain ``G = g0 + ga u +
   gb v`` (``u, v`` the board point relative to the board's centre, over its size: uneven light on
   the board) and offset ``o_v`` (the printed black's radiance), dimmed by the cos^4-law vignetting
   ``V = (1 + k rho^2)^-2`` (``rho`` the distance from the image centre over the half-diagonal;
   shared by all views), as the lens dims all of it;
5. the stored value ``min(L^(1 / gamma), 1)`` (``gamma`` shared by all views; the sensor saturates).

Derivatives: the board point under a fixed pixel moves with the parameters as the implicit function
of ``project(R (a, b, 0) + t) = q``: ``d(a, b) = -A (J_p dX + J_theta d theta)``, so every model's
analytic ``project_jac`` (the one the bundle adjustment uses) gives them, central or not; the pose
is perturbed in the camera frame, ``X -> exp(omega) X + tau``. The blur's footprint is not
differentiated: a fit passes it frozen.

Parameter blocks: per view ``pose (6) = (omega, tau)`` and ``nuisances (5) = (beta, g0, ga, gb,
o_v)``; shared ``globals (2) = (k, gamma)`` and the model's intrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from omnibench.appearance import cell_size

from .texture import blurred, window_cells

N_NUISANCES = 5
NUISANCE_NAMES = ("blur_var_px2", "gain", "gain_u", "gain_v", "offset")
GLOBAL_NAMES = ("vignetting_k", "gamma")
PIXEL_BOX_VAR = 1.0 / 12.0
#: the board point under a pixel must project back onto it within this (the model's round trip)
ROUND_TRIP_PX = 1e-3
_L_MIN = 1e-6


@dataclass
class Board:
    """What the image model needs of the target: its cells and where its gain gradient is centred."""

    cells: np.ndarray
    extent: tuple[float, float, float, float]

    @property
    def centre(self) -> tuple[float, float]:
        x0, x1, y0, y1 = self.extent
        return 0.5 * (x0 + x1), 0.5 * (y0 + y1)

    @property
    def cell_size(self) -> tuple[float, float]:
        """``(du, dv)``: a cell's side along target x and y (metres)."""
        return cell_size(self.cells, self.extent)

    @property
    def size(self) -> float:
        x0, x1, y0, y1 = self.extent
        return max(x1 - x0, y1 - y0)


def board_points(model, params, T, q):
    """``(ab (N, 2), X (N, 3), valid (N,))``: where the rays of pixels ``q (N, 2)`` meet the board plane
    of pose ``T`` (target frame, metres) and the camera-frame point."""
    o, d, valid = model.unproject_rays(params, q)
    R, t = T[:3, :3], T[:3, 3]
    n = R[:, 2]
    with np.errstate(all="ignore"):
        lam = ((t - o) @ n) / (d @ n)
        valid = valid & np.isfinite(lam) & (lam > 0)
        X = o + np.where(valid, lam, 0.0)[:, None] * d
        ab = ((X - t) @ R)[:, :2]
    return ab, X, valid & np.all(np.isfinite(ab), axis=1)


def skew_rows(X):
    """``[X]_x`` for rows ``X (N, 3)``: ``(N, 3, 3)``."""
    z = np.zeros(len(X))
    x, y, w = X[:, 0], X[:, 1], X[:, 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


@dataclass
class Prediction:
    """The model's values at the pixels and, with Jacobians, their derivatives per block."""

    value: np.ndarray           # (N,) stored value in [0, 1]
    valid: np.ndarray           # (N,)
    ab: np.ndarray              # (N, 2) board points
    edge: np.ndarray            # (N,) |d tau / d q|: how much the pixel sees of an edge (per pixel)
    tau: np.ndarray             # (N,) blurred shade
    footprint: np.ndarray       # (N, 2) board metres per pixel along board x and y (what the blur used)
    J_int: np.ndarray | None = None    # (N, n_params)
    J_pose: np.ndarray | None = None   # (N, 6)
    J_nuis: np.ndarray | None = None   # (N, 5)
    J_glob: np.ndarray | None = None   # (N, 2)


def blur_variance(beta: float, extra_var: float) -> float:
    """The blur's variance in pixels^2: the view's ``beta`` with the pixel's box (at least 0.01 together) and
    the level's ``extra_var``."""
    return max(beta + PIXEL_BOX_VAR, 0.01) + extra_var


def vignetting(q, image_size, k):
    """``(V, rho^2)`` of the cos^4 law ``(1 + k rho^2)^-2`` at pixels ``q``."""
    W, H = image_size
    cu, cv = (W - 1) / 2.0, (H - 1) / 2.0
    rho2 = ((q[:, 0] - cu) ** 2 + (q[:, 1] - cv) ** 2) / (cu * cu + cv * cv)
    return (1.0 + k * rho2) ** -2, rho2


def predict(model, params, T, nuis, glob, q, board: Board, image_size, extra_var: float, K: int | None = None,
            jac: bool = True, footprint: np.ndarray | None = None, edge: bool = False) -> Prediction:
    """The stored values the calibration predicts at pixels ``q (N, 2)`` of one view (module docstring).

    ``footprint (N, 2)``: the board metres per pixel along the board's x and y (``sqrt`` of the diagonal
    of ``A A^T``) to blur with, frozen by the caller (the fit freezes them at each level's start, so that
    its Jacobian is exact for the model it minimises); None: from this call's ``A``. ``K``: the texture
    window in cells (None: :func:`~.texture.window_cells` of these pixels' blur). ``edge``: fill
    ``Prediction.edge`` without Jacobians (else 0).
    """
    params = np.asarray(params, dtype=float)
    ab, X, valid = board_points(model, params, T, q)
    Xs = np.where(valid[:, None], X, np.array([0.0, 0.0, 1.0]))
    q2, J_p, J_th, valid_p = model.project_jac(params, Xs)
    with np.errstate(invalid="ignore"):
        valid &= valid_p & (np.linalg.norm(q2 - q, axis=1) < ROUND_TRIP_PX)
    R = T[:3, :3]
    M = J_p @ R[:, :2]  # (N, 2, 2): d q / d (a, b)
    det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    valid &= np.isfinite(det) & (np.abs(det) > 1e-18)
    det = np.where(valid, det, 1.0)
    A = np.stack([np.stack([M[:, 1, 1], -M[:, 0, 1]], -1), np.stack([-M[:, 1, 0], M[:, 0, 0]], -1)], -2) / det[:, None, None]
    A = np.where(valid[:, None, None], A, 0.0)
    beta, g0, gu, gv, off = nuis
    k_vig, gamma = glob
    s_tot = blur_variance(beta, extra_var)
    if footprint is None:
        c00 = A[:, 0, 0] ** 2 + A[:, 0, 1] ** 2
        c11 = A[:, 1, 0] ** 2 + A[:, 1, 1] ** 2
    else:
        c00, c11 = footprint[:, 0] ** 2, footprint[:, 1] ** 2
    sx = np.sqrt(np.maximum(s_tot * c00, 1e-16))
    sy = np.sqrt(np.maximum(s_tot * c11, 1e-16))
    abv = np.where(valid[:, None], ab, np.array(board.centre))
    if K is None:
        du, dv = board.cell_size
        K = window_cells(np.maximum(sx / du, sy / dv)[valid] if valid.any() else np.ones(1))
    tau, d_tau, covered = blurred(board.cells, board.extent, abv[:, 0], abv[:, 1], sx, sy, K,
                                  derivatives=jac or edge)
    valid &= covered
    (ac, bc), size = board.centre, board.size
    un, vn = (abv[:, 0] - ac) / size, (abv[:, 1] - bc) / size
    G = g0 + gu * un + gv * vn
    V, rho2 = vignetting(q, image_size, k_vig)
    L = V * (G * tau + off)
    Lc = np.maximum(L, _L_MIN)
    encoded = Lc ** (1.0 / gamma)
    value = np.minimum(encoded, 1.0)  # the sensor saturates
    foot = np.stack([np.sqrt(c00), np.sqrt(c11)], -1)
    if d_tau is None:
        return Prediction(value, valid, ab, np.zeros(len(q)), tau, foot)
    grad_ab = d_tau[:, :2]
    pred = Prediction(value, valid, ab, np.linalg.norm(np.einsum("nk,nkj->nj", grad_ab, A), axis=1), tau, foot)
    if not jac:
        return pred
    live = (L > _L_MIN) & (encoded < 1.0)
    e1 = np.where(live, value / Lc / gamma, 0.0)  # d value / d L (0 where clipped)
    d_v_d_ab = (e1 * V)[:, None] * (G[:, None] * grad_ab + tau[:, None] * np.array([gu, gv]) / size)
    # d(a, b) / d theta = -A J_theta ; d(a, b) / d pose = -A J_p [-[X]x, I]
    AJp = A @ J_p  # (N, 2, 3)
    d_ab_d_pose = -np.concatenate([-(AJp @ skew_rows(Xs)), AJp], axis=-1)  # (N, 2, 6)
    d_ab_d_int = -(A @ J_th)
    J_int = np.einsum("nk,nkp->np", d_v_d_ab, d_ab_d_int)
    J_pose = np.einsum("nk,nkp->np", d_v_d_ab, d_ab_d_pose)
    d_tau_d_beta = (d_tau[:, 2] * c00 / (2.0 * sx) + d_tau[:, 3] * c11 / (2.0 * sy))
    J_nuis = np.stack([e1 * G * V * d_tau_d_beta, e1 * V * tau, e1 * V * tau * un, e1 * V * tau * vn, e1 * V], -1)
    dV_dk = -2.0 * rho2 * (1.0 + k_vig * rho2) ** -3
    J_glob = np.stack([e1 * (G * tau + off) * dV_dk, np.where(live, -np.log(Lc) * value / (gamma * gamma), 0.0)], -1)
    z = ~valid
    for Jb in (J_int, J_pose, J_nuis, J_glob):
        Jb[z] = 0.0
    pred.J_int, pred.J_pose, pred.J_nuis, pred.J_glob = J_int, J_pose, J_nuis, J_glob
    return pred
