"""``puig-2011-dlt``: calibration from a 3D target with the lifted 6x10 projection matrix.

Puig, Bastanlar, Sturm, Guerrero and Barreto, "Calibration of central
catadioptric cameras using a DLT-like approach", IJCV 93(1), 2011 (Caron's
survey [39]). The sphere model of :mod:`~omnibench.methods.gasparini_2009`
with a 3D target: a camera-frame point ``X = R P + t`` and its antipode give
the images ``q+- ~ K (X +- xi |X| e3)``, the degenerate dual conic
``Omega = q+ q-^T + q- q+^T ~ K (X X^T - xi^2 |X|^2 e3 e3^T) K^T``, and in
lifted coordinates (:mod:`~omnibench.methods.lifted`; ``P_hat`` the 10-vector
lifting of ``(X, Y, Z, 1)``)::

    v_sym(Omega) ~ P_cata P_hat,   P_cata = K_hat X_xi lift([R t])   (6 x 10)

1. ``P_cata`` per view by DLT: an image point generates its ``Omega``, so
   ``lift([q]x) P_cata P_hat = 0`` (6 equations of rank 3 per point, 59
   unknowns: at least 20 points, not on one quadric; two planes are one
   quadric, the three faces of a corner cube are not). Image and target
   points are Hartley-normalised, which the lifting carries through.
2. The image of the absolute conic ``omega ~ K^-T K^-1``: the first six
   columns of ``P_cata`` (those of the quadratic monomials of ``X, Y, Z``)
   are ``B ~ K_hat X_xi R_hat``. For a traceless symmetric ``U`` (the span
   of ``d d^T`` for isotropic ``d``, ``d . d = 0``) ``X_xi`` acts as the
   identity on ``v_sym(R U R^T)``, so ``B v_sym(U) = v_sym(K R U R^T K^T)``
   and ``tr(omega K R U R^T K^T) = tr(U) = 0``: five linear equations on
   ``v_sym(omega)`` per view (one view suffices, ``xi`` unknown). ``K`` by
   Cholesky (its skew is dropped, recorded in ``info["linear"]``).
3. ``K_hat^-1 P_cata ~ X_xi lift([R t])``: its first five rows are the
   quadratic forms ``(g_i . P)(g_k . P)`` of the rows ``g_i`` of ``[R t]``,
   which give ``[R t]`` up to scale and sign (rank-one factors, one linear
   solve: Gasparini's decomposition with 4-vectors), the last row then
   ``xi^2`` linearly; ``xi`` is the median over the views.
4. The chirality. The lifting cannot tell ``[R t]`` from ``-[R t]`` (``Q``
   from its antipode), nor ``K`` from ``K diag(-1, 1, 1)`` (``omega`` is the
   same). Of the four readings two have a proper rotation: ``(K, [R t])`` and
   ``(K diag(-1, 1, 1), diag(1, -1, -1) [R t])``; the one whose projections
   are closer to the measured points is kept (the paper's closer-point choice,
   here also deciding the sign of ``fx``). A mirror rig's image is
   mirror-reversed, so with a 3D target its unified model has ``fx < 0``
   (a planar target cannot tell; its equivalent model in the dataset has
   ``fx > 0`` and an improper camera frame). ``info["mirror_reversed"]``
   says which was kept; ``|fx|`` compares with the equivalent model.
5. The refinement: the poses with ``K`` and ``xi`` fixed, then everything,
   by Levenberg-Marquardt on the reprojection error (analytic sparse
   Jacobian, poses eliminated: the ``schur-lm`` solver of
   :mod:`~omnibench.methods.lsq`),
   in the unified model ``ucm``; the paper's extra distortion terms are not
   estimated (omnibench's central rigs have none).

The closed form is exact on exact points and fragile with noise where the
target is small in the image. On the default corner cube (5 x 5 corners a
face, about 150 px across through the central rigs) the DLT of one view has,
besides its null vector, three singular values 1e-5..2e-4 of the largest
(presumably conics that keep ``q`` as a generator with the other point
elsewhere, fitted to the view's narrow cone of rays), so that noise mixes
them into ``P_cata``: measured on the central paracatadioptric rig (12
views), 0.001 px of noise gives ``f`` 2 % off, 0.01 px an indefinite IAC;
at 0.5 px (8 views) ``xi`` comes out near 0 and ``f`` 45 % off, near the
pinhole that fits the views. The refinement
therefore also starts from a second, cheap start, and keeps the one whose
step 1 ends at the lower cost (``info["start"]``): the focal scan of
:mod:`~omnibench.methods.ba_init` (``xi = 1``, the principal point at the
image centre), over both signs of ``fx``, every view posed linearly from its
bearings; a wrong sign cannot pose a 3D target, so the scan also finds the
chirality.
"""

from __future__ import annotations

import time

import numpy as np

from omnibench.conventions import make_T, transform_points
from omnibench.errors import CalibrationFailed
from omnibench.observations import Observations

from . import METHODS
from .ba_init import F_GRID, view_score
from .base import Calibration, Method
from .common import split_views
from .gasparini_2009 import closer_of_ray_pose, image_normaliser, sphere_intrinsics
from .lifted import (factor_sphere_rows, hartley_normaliser, homogeneous, lift_matrix, lift_points,
                     lifted_dlt, pair_weights, un_v_sym)
from .models import MODELS
from .lsq import refine

_MIN_POINTS_PER_VIEW = 20  # 59 unknowns, 3 equations per point
# the named solver (methods/lsq/solvers.py) of the refinement, pinned
REFINE_SOLVER = "schur-lm"
# a view's points must not lie on one quadric (one or two planes): smallest over largest
# singular value of their normalised liftings
_QUADRIC_RTOL = 1e-6

# v_sym of a basis of the traceless symmetric 3x3 matrices (the span of d d^T, d . d = 0)
_TRACELESS = np.array([[1.0, 0.0, -1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0, 0.0, -1.0],
                       [0.0, 1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
                       [0.0, 0.0, 0.0, 0.0, 1.0, 0.0]])


def quadric_ratio(points3d) -> float:
    """Smallest over largest singular value of the normalised liftings ``(N, 10)``: 0 on one quadric."""
    X = homogeneous(points3d) @ hartley_normaliser(points3d).T
    s = np.linalg.svd(lift_points(X), compute_uv=False)
    return float(s[-1] / s[0]) if len(s) == 10 else 0.0


def cata_projection_matrix(points3d, q):
    """``P_cata (6, 10)`` from target points ``(N, 3)`` (metres) and image points ``q (N, 2)``.

    The lifted DLT (:func:`~omnibench.methods.lifted.lifted_dlt`): maps
    ``P_hat`` of the metric target coordinates to ``v_sym(Omega)`` in the
    coordinates of ``q``; unit Frobenius norm, sign arbitrary. Returns
    ``(P_cata, ratio)``: the smallest singular value of the DLT over the
    second smallest (0 on exact data; near 1 where the solution is not unique).
    """
    return lifted_dlt(points3d, q)


def iac_from_isotropic_directions(Ps):
    """``omega (3, 3)`` from ``tr(omega S) = 0``, ``v_sym(S) = B v_sym(U)``, ``U`` traceless (step 2)."""
    D = pair_weights(3)
    rows = [D * (P[:, :6] @ u) for P in Ps for u in _TRACELESS]
    return un_v_sym(np.linalg.svd(np.array(rows))[2][-1], 3)


def decompose(P, K):
    """``(G (3, 4), xi2)`` from ``K_hat^-1 P_cata ~ X_xi lift(G)`` (``G = [R t]`` up to scale and sign)."""
    return factor_sphere_rows(lift_matrix(np.linalg.inv(K)) @ P, 4)


def pose_from_G(G):
    """``T_cam_target`` (4x4, proper rotation) from ``G ~ +-[R t]``: scale and sign removed."""
    M = G[:, :3]
    sgn = 1.0 if np.linalg.det(M) > 0 else -1.0
    U, s, Vt = np.linalg.svd(sgn * M)
    scale = s.mean()
    return make_T(U @ Vt, sgn * G[:, 3] / scale)


def _sq_errors(params, view, T):
    q, ok = MODELS.get("ucm").project(params, transform_points(T, view.object_points))
    return np.where(ok, np.sum((q - view.image_points) ** 2, axis=1), np.inf)


def _rmse(params, view, T) -> float:
    return float(np.sqrt(np.mean(_sq_errors(params, view, T))))


def linear_calibration(views, image_size):
    """Steps 1-4: ``(ucm params (5,), poses [4x4], info)``. Raises CalibrationFailed."""
    Nrm = image_normaliser(image_size)
    Ps, conds = [], []
    for v in views:
        P, cond = cata_projection_matrix(v.object_points, v.image_points @ Nrm[:2, :2].T + Nrm[:2, 2])
        Ps.append(P)
        conds.append(cond)
    params, K, decomposed, xi2 = sphere_intrinsics(iac_from_isotropic_directions(Ps), Nrm, Ps, 4, "puig")
    # step 4: the two proper readings, (K, T) and (K F, -F T), F = diag(-1, 1, 1); one sign of fx for all views
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    direct = [pose_from_G(G) for G, _ in decomposed]
    reversed_ = [flip @ T for T in direct]
    params_rev = params * np.array([-1.0, 1.0, 1.0, 1.0, 1.0])
    sq = [np.concatenate([_sq_errors(p, v, T) for v, T in zip(views, Ts)])
          for p, Ts in ((params, direct), (params_rev, reversed_))]
    mirror = bool(np.median(sq[1]) < np.median(sq[0]))
    params, poses = (params_rev, reversed_) if mirror else (params, direct)
    out, errors = [], []
    for v, T in zip(views, poses):
        T, e = closer_of_ray_pose(params, v, T, _rmse(params, v, T))
        out.append(T)
        errors.append(e)
    info = {"skew": float(K[0, 1]), "xi2_per_view": xi2.tolist(), "dlt_singular_ratio": conds,
            "mirror_reversed": mirror, "rmse_px_per_view": errors}
    return params, out, info


def focal_scan(views, image_size):
    """The fallback start: ``(ucm params (5,), poses [4x4])`` of the best scanned ``fx = +-f``, ``xi = 1``.

    Scored by the mean over views of the median reprojection error of the
    view's linear pose; a candidate must pose every view. Raises
    CalibrationFailed when none does.
    """
    ucm = MODELS.get("ucm")
    W, H = image_size
    diag = float(np.hypot(W, H))
    best = None
    for f in F_GRID * diag:
        for sign in (1.0, -1.0):
            params = np.array([sign * f, f, (W - 1) / 2.0, (H - 1) / 2.0, 1.0])
            scored = []
            for v in views:  # a wrong sign of fx cannot pose a 3D target: stop at the first such view
                scored.append(view_score(ucm, params, v))
                if scored[-1][1] is None:
                    break
            if scored[-1][1] is None:
                continue
            score = float(np.mean([min(e, diag) for e, _ in scored]))
            if best is None or score < best[0]:
                best = (score, params, [T for _, T in scored])
    if best is None:
        raise CalibrationFailed("puig: no focal length of the scan posed every view", stage="initialisation")
    return best[1], best[2]


@METHODS.register("puig-2011-dlt")
class Puig2011DLT(Method):
    """Puig et al. 2011: lifted 6x10 P_cata by DLT on a 3D target, decomposition, then refinement."""

    name = "puig-2011-dlt"
    model = "ucm"
    description = ("Puig-Bastanlar-Sturm-Guerrero-Barreto 2011: lifted 6x10 P_cata by DLT on a 3D target, "
                   "IAC + decomposition, LM refinement (UCM; a focal-scan start where it does better)")
    solver = "lifted 3D DLT + IAC start (or a focal scan), Levenberg-Marquardt on the reprojection error"
    criterion = "reprojection error (px)"
    needs: tuple[str, ...] = ("3d_target",)  # a board's points lie on one quadric: P_cata is not unique
    min_views = 1

    def __init__(self, refine: bool = True, max_nfev: int = 200):
        # refine=False: the closed form (steps 1-4) only, no fallback start
        self.refine = bool(refine)
        self.max_nfev = int(max_nfev)

    def calibrate(self, observations: Observations) -> Calibration:
        t_start = time.perf_counter()
        views, skipped = split_views(observations, _MIN_POINTS_PER_VIEW)
        keep = []
        for v in views:
            if quadric_ratio(v.object_points) < _QUADRIC_RTOL:
                skipped.append((v.view, "points on one quadric (one or two planes): P_cata is not unique"))
            else:
                keep.append(v)
        if len(keep) < self.min_views:
            raise CalibrationFailed(f"{self.name}: no view with {_MIN_POINTS_PER_VIEW}+ points off one quadric "
                                    f"(a 3D target: at least three planes); dropped {skipped}", stage="data")
        views = keep
        info = {"views_dropped": skipped}
        starts = {}
        t0 = time.perf_counter()
        try:
            params, poses, lin = linear_calibration(views, observations.image_size)
            lin["params"] = MODELS.get("ucm").params_to_dict(params)
            starts["closed form"] = (params, poses)
        except CalibrationFailed as e:
            if not self.refine:
                raise
            lin = {"failed": str(e)}
        lin["seconds"] = time.perf_counter() - t0
        info["linear"] = lin
        if not self.refine:
            info["start"], info["mirror_reversed"] = "closed form", lin["mirror_reversed"]
        else:
            ucm = MODELS.get("ucm")
            try:
                starts["focal scan"] = focal_scan(views, observations.image_size)
            except CalibrationFailed as e:
                info["focal_scan"] = str(e)
            best, costs = None, {}
            for name, (p0, T0) in starts.items():
                stage = {}
                try:
                    p1, T1 = refine(ucm, views, p0, np.zeros(5, bool), T0, f"1: poses (K, xi fixed), from the {name}",
                                    stage, self.name, REFINE_SOLVER, max_nfev=self.max_nfev)
                except CalibrationFailed as e:
                    costs[name] = str(e)
                    continue
                costs[name] = stage["stages"][-1]["cost"]
                info.setdefault("stages", []).extend(stage["stages"])
                if best is None or costs[name] < best[0]:
                    best = (costs[name], name, p1, T1)
            info["start_costs"] = costs
            if best is None:
                raise CalibrationFailed(f"{self.name}: no start could be refined: {costs}")
            _, info["start"], params, poses = best
            params, poses = refine(ucm, views, params, np.ones(5, bool), poses, "2: K + xi + poses",
                                   info, self.name, REFINE_SOLVER, max_nfev=self.max_nfev)
            info["mirror_reversed"] = bool(params[0] < 0)
        info["seconds"] = time.perf_counter() - t_start
        return self.result(observations, params, {v.view: T for v, T in zip(views, poses)}, info,
                           views_used=[v.view for v in views])


__all__ = ["Puig2011DLT", "cata_projection_matrix", "decompose", "hartley_normaliser",
           "iac_from_isotropic_directions", "linear_calibration", "pose_from_G", "quadric_ratio"]
