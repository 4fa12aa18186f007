"""One reprojection problem for every least-squares fit in omnibench.

Unknowns ``x = (free intrinsics, then 6 per view: rotation vector r, translation t)``
with ``p_cam = R(r) p_target + t`` (``T_cam_target``, :mod:`omnibench.so3`).
Residuals, in this order:

- ``q_hat - q`` per corner (u, v), pixels; a corner outside the model's domain
  gets :data:`OUT_OF_DOMAIN_PX` and a zero Jacobian row, so that a step that
  leaves the domain raises the cost and is rejected;
- the model's regularisation rows (:meth:`CameraModel.prior_residuals`, none
  for most models);
- any extra residual blocks that depend on the intrinsics only (a rim ring
  seen directly, :class:`ExtraResiduals`).

The Jacobian is analytic (the model's ``project_jac``) and sparse: each
corner's two rows touch the free intrinsics and its own view's 6 pose
columns. The same class serves every fit: the free mask picks the intrinsics
(none: a pose-only solve, e.g. a held-out view), ``optimise_poses=False``
fits the intrinsics with the poses held.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.sparse as sp

from omnibench.conventions import make_T
from omnibench.so3 import matrix_to_rotvec, rotations, rotvec_to_matrix, skew

# Residual (pixels, per coordinate) of a corner outside the model's domain: far
# above any reprojection error a fit can end with, small enough that the cost
# stays well scaled for the solvers' tolerances.
OUT_OF_DOMAIN_PX = 1e3
# intrinsics blocks up to this size are dense in every corner's row; larger
# ones (the splined model: each corner touches 16 of its knots) drop the zeros
DENSE_INTRINSICS = 16


class ExtraResiduals(Protocol):
    """A block of residual rows that depends on the intrinsics only (e.g. points seen without the board)."""

    def residuals(self, params: np.ndarray) -> np.ndarray:
        """Rows ``(K,)`` at the full parameter vector ``params (n,)``."""

    def jacobian(self, params: np.ndarray, free: np.ndarray) -> np.ndarray:
        """``d rows / d params[free]`` ``(K, free.sum())``."""


class ModelPriors:
    """The camera model's regularisation rows (:meth:`CameraModel.prior_residuals`) as an extra block."""

    def __init__(self, model):
        self.model = model

    def residuals(self, params):
        return self.model.prior_residuals(params)[0]

    def jacobian(self, params, free):
        return self.model.prior_residuals(params)[1][:, free]


def stack_views(views, keep=None):
    """``(object_points (M, 3), image_points (M, 2), view_index (M,))`` of ``views``.

    keep: optional boolean mask per view (the corners to use), else all.
    """
    P, q, idx = [], [], []
    for i, v in enumerate(views):
        m = slice(None) if keep is None else keep[i]
        P.append(v.object_points[m])
        q.append(v.image_points[m])
        idx.append(np.full(len(P[-1]), i))
    return np.concatenate(P), np.concatenate(q), np.concatenate(idx)


def pose_vector(T) -> np.ndarray:
    """``(r, t) (6,)`` of a 4x4 ``T_cam_target``."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([matrix_to_rotvec(T[:3, :3]), T[:3, 3]])


def pose_matrix(x) -> np.ndarray:
    """4x4 ``T_cam_target`` of ``(r, t) (6,)``."""
    x = np.asarray(x, dtype=float)
    return make_T(rotvec_to_matrix(x[:3]), x[3:])


class ReprojectionProblem:
    """Residuals and sparse Jacobian of one model over views; see the module docstring.

    model: the :class:`CameraModel` class; object_points ``(M, 3)`` metres,
    image_points ``(M, 2)`` pixels and view_index ``(M,)`` (0..V-1, grouped
    by view in order) of every corner used; params ``(n,)`` the full
    parameter vector (the fixed entries are kept); free ``(n,)`` boolean;
    poses: V 4x4 ``T_cam_target``; optimise_poses: False holds the poses.
    relax_folds: iterate on the model's relaxed domain (``project_jac(...,
    folds=False)``: a path to the solution may cross a fold) instead of its
    full one. extra: further :class:`ExtraResiduals` blocks.
    """

    def __init__(self, model, object_points, image_points, view_index, params, free, poses, *,
                 optimise_poses: bool = True, relax_folds: bool = False, extra=()):
        self.model = model
        self.P = np.asarray(object_points, dtype=float).reshape(-1, 3)
        self.q = np.asarray(image_points, dtype=float).reshape(-1, 2)
        self.view = np.asarray(view_index, dtype=int).reshape(-1)
        self.params = np.asarray(params, dtype=float).copy()
        self.free = np.asarray(free, dtype=bool)
        self.poses = np.array([pose_vector(T) for T in poses]).reshape(-1, 6)
        self.optimise_poses = optimise_poses
        self.relax_folds = relax_folds
        self.extra = (ModelPriors(model), *extra)
        self.n_free = int(self.free.sum())
        self.n_views = len(self.poses)
        self._sparsity()
        self._cache = None

    @classmethod
    def from_views(cls, model, views, params, free, poses, keep=None, **options):
        """The problem over :class:`ViewObservation` s (``keep``: see :func:`stack_views`)."""
        return cls(model, *stack_views(views, keep), params, free, poses, **options)

    def _sparsity(self):
        M = len(self.P)
        cols = np.broadcast_to(np.arange(self.n_free), (2 * M, self.n_free))
        if self.optimise_poses:
            pose_cols = self.n_free + 6 * np.repeat(self.view, 2)[:, None] + np.arange(6)
            cols = np.concatenate([cols, pose_cols], axis=1)
        self._indices = np.ascontiguousarray(cols).ravel()
        self._indptr = np.arange(2 * M + 1) * cols.shape[1]

    @property
    def x0(self) -> np.ndarray:
        x = self.params[self.free]
        return np.concatenate([x, self.poses.ravel()]) if self.optimise_poses else x

    def unpack(self, x):
        """``(params (n,), pose vectors (V, 6))`` at ``x``."""
        params = self.params.copy()
        params[self.free] = x[: self.n_free]
        poses = x[self.n_free:].reshape(-1, 6) if self.optimise_poses else self.poses
        return params, poses

    def solution(self, x):
        """``(params (n,), [4x4 T_cam_target] per view)`` at ``x``."""
        params, pose_vecs = self.unpack(x)
        return params, [pose_matrix(pv) for pv in pose_vecs]

    def _points(self, poses):
        R, J_r = rotations(poses[:, :3])
        Rv = R[self.view]
        return np.einsum("nij,nj->ni", Rv, self.P) + poses[self.view, 3:], Rv, J_r

    def _evaluate(self, x):
        """Projection with Jacobians at ``x``, cached for the next call at the same ``x``."""
        key = x.tobytes()
        if self._cache is None or self._cache[0] != key:
            params, poses = self.unpack(x)
            p_cam, Rv, J_r = self._points(poses)
            q_hat, d_q_d_p, d_q_d_params, valid = self.model.project_jac(params, p_cam,
                                                                         folds=not self.relax_folds)
            self._cache = (key, params, Rv, J_r, q_hat, d_q_d_p, d_q_d_params, valid)
        return self._cache[1:]

    def _projection(self, x):
        if self.relax_folds:  # the solver asks for the Jacobian at nearly every point: one call serves both
            params, _, _, q_hat, _, _, valid = self._evaluate(x)
            return params, q_hat, valid
        params, poses = self.unpack(x)
        q_hat, valid = self.model.project(params, self._points(poses)[0])
        return params, q_hat, valid

    def residuals(self, x) -> np.ndarray:
        """Corner residuals ``(2 M,)`` (pixels), then the extra blocks' rows."""
        params, q_hat, valid = self._projection(x)
        r = q_hat - self.q
        r[~valid] = OUT_OF_DOMAIN_PX
        return np.concatenate([r.ravel(), *(block.residuals(params) for block in self.extra)])

    def corner_blocks(self, x):
        """Per-corner Jacobian blocks: intrinsics ``(M, 2, n_free)``, own pose ``(M, 2, 6)``.

        Rows of corners outside the model's domain are zero.
        """
        _, Rv, J_r, _, d_q_d_p, d_q_d_params, valid = self._evaluate(x)
        J_i = d_q_d_params[..., self.free]
        d_p_d_r = -np.einsum("nij,njk,nkl->nil", Rv, skew(self.P), J_r[self.view])
        J_p = np.concatenate([d_q_d_p @ d_p_d_r, d_q_d_p], axis=-1)
        J_i[~valid] = 0.0
        J_p[~valid] = 0.0
        return J_i, J_p

    def extra_jacobian(self, x) -> np.ndarray:
        """``d (extra rows) / d (free intrinsics)`` ``(K, n_free)``."""
        params, _ = self.unpack(x)
        rows = [block.jacobian(params, self.free) for block in self.extra]
        return np.concatenate(rows) if rows else np.zeros((0, self.n_free))

    def jacobian(self, x):
        """Sparse ``(2 M + K, len(x))`` CSR Jacobian of :meth:`residuals`."""
        J_i, J_p = self.corner_blocks(x)
        data = np.concatenate([J_i, J_p] if self.optimise_poses else [J_i], axis=-1)
        J = sp.csr_matrix((data.reshape(-1), self._indices, self._indptr), shape=(2 * len(self.P), len(x)))
        if self.n_free > DENSE_INTRINSICS:
            J.eliminate_zeros()
        J_extra = self.extra_jacobian(x)
        if len(J_extra):
            rows = np.zeros((len(J_extra), len(x)))
            rows[:, : self.n_free] = J_extra
            J = sp.vstack([J, sp.csr_matrix(rows)], format="csr")  # csr_matrix drops the zeros
        return J

    def valid(self, x) -> np.ndarray:
        """Corners ``(M,)`` inside the model's full domain at ``x``."""
        params, poses = self.unpack(x)
        return self.model.project(params, self._points(poses)[0])[1]


__all__ = ["OUT_OF_DOMAIN_PX", "ExtraResiduals", "ModelPriors", "ReprojectionProblem", "pose_matrix",
           "pose_vector", "stack_views"]
