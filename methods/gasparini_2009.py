"""``gasparini-2009-linear`` and ``gasparini-2009``: plane-based calibration with lifted coordinates.

Gasparini, Sturm and Barreto, "Plane-based calibration of central catadioptric
cameras", ICCV 2009. The sphere model: a point ``Q`` goes to the unit sphere,
then through a perspective camera ``K`` at ``(0, 0, -xi)`` from its centre;
``Q`` and ``-Q`` give the two images ``q+-``, and the pair is the degenerate
dual conic ``Omega = q+ q-^T + q- q+^T``. In lifted coordinates
(:mod:`~omnibench.methods.lifted`) a board point ``x = (X, Y, 1)`` maps
linearly to it, ``v_sym(Omega) ~ H_cata x_hat`` with (eq. 5, ``G = [r1 r2 t]``)::

    H_cata = K_hat X_xi G_hat,   X_xi = identity but its last row (-xi^2, 0, -xi^2, 0, 0, 1 - xi^2)

The closed form (``gasparini-2009-linear``):

1. ``H_cata`` per view by DLT (sec. 3): an image point is a generator of
   ``Omega``, so ``[q]x Omega [q]x = 0``, i.e. ``([q]x)_hat H_cata x_hat = 0``
   (6 equations of rank 3 per corner; 35 unknowns, at least 12 corners).
   Image and board coordinates are normalised first (Hartley), which the
   lifting carries through: ``H = N_hat^-1 H_n M_hat``.
2. The image of the absolute conic ``omega ~ K^-T K^-1`` (sec. 4): the board's
   circular points ``(1, +-i, 0)`` lie on the sphere, so their image is one
   point, on ``omega``: ``v_sym(omega)^T D (h1 - h3 +- i h2) = 0`` (``h_k`` the
   columns of ``H_cata``, ``D`` the off-diagonal doubling), two real
   equations per view, at least 3 views (where that ``omega`` is not definite and
   the views differ in corner counts, partly hidden boards, the views with the
   fewest corners are left out of this step, ``info["linear"]["iac_views"]``).
   For ``xi = 1`` (paracatadioptric,
   sec. 5) ``H_cata`` has rank 5 and ``omega`` spans its left null space,
   ``v_sym(omega)^T D H_cata = 0``, so that one view suffices
   (``iac="para-null-space"``). ``K`` follows by Cholesky.
3. ``xi`` and the pose from ``K_hat^-1 H_cata ~ X_xi G_hat`` (sec. 4): only the
   last row depends on ``xi``. The paper solves a quadratic from ratios of
   that row's entries; here the same structure is used in least squares: the
   first five rows are the quadratic forms ``(g_i . x)(g_k . x)`` of the rows
   ``g_i`` of ``G``, which give ``G`` (rank-one factors and one linear
   solve), and the last row then gives ``xi^2`` linearly. ``xi`` is the
   median over the views; ``G`` gives ``[r1 r2 t]`` up to scale and sign. Of
   ``Q`` and ``-Q`` (the two projected points) the sign whose projection is
   closer to the measured corners is kept (the paper's footnote 1).
   ``K`` is upper triangular with a skew; the unified model (``ucm``) has
   none, so it is dropped (recorded in ``info["linear"]["skew"]``). Each
   pose is also solved linearly from the back-projected rays of its corners
   (``v x (R X + t) = 0``, sec. 3.1's image-to-plane relation in a DLT), and
   the closer of the two kept.

The closed form is exact on exact points and fragile with noise: on the
quick suite's boards (25-45 degrees across) the DLT of one view has, besides
its null vector, two singular values near 1e-5 of the largest, so that even
0.01 px of noise rotates ``H_cata`` within that near-null space; ``xi^2``
then comes out near 0 in every view and ``K`` 5-25 % off (measured at 0.5 px
on the central rigs). The paper's real boards were far larger in the image.

The refinement (``gasparini-2009``), the cascade of sec. 4.2:

1. each view's pose with ``K`` and ``xi`` fixed, minimising ``|v x w|`` (``v``
   the back-projected ray of a corner, ``w`` the direction of its board
   point from the sphere's centre); "brief": at most 30 evaluations;
2. ``xi`` and every pose together, ``K`` fixed, the same criterion, with
   ``xi >= 0`` (a negative ``xi`` is the antipodal reading of the same model,
   which step 3 could not leave);
3. everything on the reprojection error by Levenberg-Marquardt (analytic
   Jacobian; the paper's are numeric), in the model ``ucm-tilt-brown``: ``K``
   (``fx fy cx cy``), ``xi``, the tilt ``tilt_x tilt_y`` of the sphere model's
   camera, and the distortion ``k1 k2 k3 p1 p2`` (the paper's ``l1 l2``).
   The distortion is **fixed at 0 by default** (``distortion=True`` frees
   it): omnibench's rigs have none, and free terms trade off against ``xi``
   and ``f``. The tilt is free by default (``tilt=False`` fixes it).
   Two additions make it converge from the noisy closed form: the step runs
   first without the tilt and distortion (3a), then with them (3b); and
   between the two every view is posed afresh from the refined intrinsics
   (a linear pose from the back-projected rays, refined), kept where it
   projects closer: from a poor start some views stay in a wrong local
   minimum of 3a otherwise (measured: cost 470 instead of 257 px^2 on the
   central paracatadioptric rig at 0.5 px).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from omnibench.conventions import make_T, transform_points
from omnibench.errors import CalibrationFailed
from omnibench.so3 import rotations
from omnibench.observations import Observations

from . import METHODS
from .base import Calibration, Method
from .lifted import factor_sphere_rows, lift_matrix, lifted_dlt, pair_weights, un_v_sym
from .models import MODELS
from .pose import pose_from_bearings, solve_pose
from .lsq import FunctionProblem, pose_matrix, pose_vector, refine, solve, stack_views

IAC_CHOICES = ("auto", "circular-points", "para-null-space")
_MIN_POINTS_PER_VIEW = 12  # 35 unknowns, 3 equations per corner
# ray-alignment residual of a corner the model cannot lift: |v x w| of unit vectors is at
# most 1 (unitless, so not the room's OUT_OF_DOMAIN_PX, which is pixels)
_RAY_OUT_OF_DOMAIN = 1.0
# xi of the sphere model: 0 (pinhole) .. 1 (parabola), beyond for fisheye-like lenses; a
# negative xi with the camera turned over is the same model seen from the antipode
XI_BOUNDS = (0.0, 3.0)
# steps 1-2 are "brief" (sec. 4.2): a start for the reprojection error, not a result
_RAY_MAX_NFEV = 30
# the named solvers (methods/lsq/solvers.py) this reproduction was tuned with:
# steps 1-2 by finite differences (cross-product residuals, no analytic
# Jacobian), step 3 the Schur-complement Levenberg-Marquardt
RAY_SOLVER = "trf-fd-sparse"
REFINE_SOLVER = "schur-lm"


# -- step 1: the catadioptric homography ---------------------------------------------
def image_normaliser(image_size):
    """``N (3, 3)``: pixels to coordinates centred on the image, half-diagonal 1."""
    W, H = image_size
    s = 2.0 / np.hypot(W, H)
    return np.array([[s, 0.0, -s * (W - 1) / 2.0], [0.0, s, -s * (H - 1) / 2.0], [0.0, 0.0, 1.0]])


def catadioptric_homography(board_xy, q):
    """``H_cata (6, 6)`` from board points ``(N, 2)`` (metres) and image points ``q (N, 2)``.

    The lifted DLT (:func:`~omnibench.methods.lifted.lifted_dlt`): maps
    ``x_hat`` of the metric board coordinates to ``v_sym(Omega)`` in the
    coordinates of ``q``. Returns ``(H, ratio)``: the smallest singular value
    over the second smallest (a conditioning figure).
    """
    return lifted_dlt(board_xy, q)


# -- step 2: the image of the absolute conic -------------------------------------------
def iac_from_circular_points(Hs):
    """``omega (3, 3)`` from the images of the circular points of at least 3 views."""
    D = pair_weights(3)
    rows = []
    for H in Hs:
        rows += [D * (H[:, 0] - H[:, 2]), D * H[:, 1]]
    return un_v_sym(np.linalg.svd(np.array(rows))[2][-1], 3)


def iac_from_null_space(Hs):
    """``omega (3, 3)`` from ``v_sym(omega)^T D H = 0`` (paracatadioptric: rank-5 ``H``, one view suffices).

    Each view gives its own left null vector ``w_i`` (the smallest singular
    vector of ``(D H_i)^T``); with several views they are averaged as
    directions (the leading eigenvector of ``sum w_i w_i^T``). Stacking the
    views' equations in one least-squares problem instead lets noisy views
    with a weak null space pull the solution off every view's own (measured:
    indefinite ``omega`` for 6 of 7 multi-view subsets at 0.5 px on the central
    paracatadioptric rig, where each view alone gave a definite one).
    """
    D = pair_weights(3)
    W = np.array([np.linalg.svd((D[:, None] * H).T)[2][-1] for H in Hs])
    w = np.linalg.eigh(W.T @ W)[1][:, -1]
    return un_v_sym(w, 3)


def calibration_matrix(omega):
    """Upper-triangular ``K`` (``K[2, 2] = 1``) with ``omega ~ K^-T K^-1``; None if ``omega`` is not definite."""
    for w in (omega, -omega):
        try:
            L = np.linalg.cholesky(w)
        except np.linalg.LinAlgError:
            continue
        K = np.linalg.inv(L.T)
        return K / K[2, 2]
    return None


# -- step 3: xi and the pose -----------------------------------------------------------
def decompose(H, K):
    """``(G (3, 3), xi2)`` from ``K_hat^-1 H ~ X_xi G_hat`` (``G = [r1 r2 t]`` up to scale and sign)."""
    return factor_sphere_rows(lift_matrix(np.linalg.inv(K)) @ H, 3)


def sphere_intrinsics(omega, Nrm, Ms, n: int, who: str):
    """The unified model's ``(params (5,), K, [(G, xi2)] per view, xi2 (V,))`` from the IAC and the views' lifted maps.

    ``omega`` and the lifted maps ``Ms`` (``H_cata``, ``n = 3``; Puig's
    ``P_cata``, ``n = 4``) are in the image coordinates of ``Nrm``
    (:func:`image_normaliser`). ``K`` by Cholesky of ``omega``, each map
    factored (:func:`~omnibench.methods.lifted.factor_sphere_rows`), ``xi`` the
    median of the views' ``xi^2``. Raises CalibrationFailed (``who:``) where
    ``omega`` is not definite or the intrinsics are not valid.
    """
    K_n = calibration_matrix(omega)
    if K_n is None:
        raise CalibrationFailed(f"{who}: the image of the absolute conic is not definite", stage="initialisation")
    K = np.linalg.inv(Nrm) @ K_n
    K = K / K[2, 2]
    decomposed = [factor_sphere_rows(lift_matrix(np.linalg.inv(K_n)) @ M, n) for M in Ms]
    xi2 = np.array([d[1] for d in decomposed])
    xi = float(np.sqrt(max(np.median(xi2), 0.0)))
    params = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], xi])
    if not (np.all(np.isfinite(params)) and params[0] > 0 and params[1] > 0):
        raise CalibrationFailed(f"{who}: invalid linear intrinsics {params.tolist()}", stage="initialisation")
    return params, K, decomposed, xi2


def pose_from_G(G):
    """``T_cam_target`` (4x4) from ``G ~ [r1 r2 t]`` (scale removed, nearest rotation)."""
    c1, c2, c3 = G[:, 0], G[:, 1], G[:, 2]
    s = 1.0 / np.sqrt(np.linalg.norm(c1) * np.linalg.norm(c2))
    U, _, Vt = np.linalg.svd(s * np.stack([c1, c2, np.cross(c1, c2) * s], axis=1))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return make_T(R, s * c3)


def _view_error_model(cal, view, T):
    q, ok = cal.project(transform_points(T, view.object_points))
    return float(np.sqrt(np.mean(np.where(ok, np.sum((q - view.image_points) ** 2, axis=1), np.inf))))


def _view_error(ucm_params, view, T):
    q, ok = MODELS.get("ucm").project(ucm_params, transform_points(T, view.object_points))
    e = np.where(ok, np.sum((q - view.image_points) ** 2, axis=1), np.inf)
    return float(np.sqrt(np.mean(e)))


def closer_of_ray_pose(ucm_params, view, T, e):
    """``(T, e)``, or the linear pose from the view's back-projected rays (sec. 3.1) and its RMSE (px) where lower."""
    bearings, ok = MODELS.get("ucm").unproject(ucm_params, view.image_points)
    try:
        T2 = pose_from_bearings(view.object_points[ok], bearings[ok])
    except CalibrationFailed:
        return T, e
    e2 = _view_error(ucm_params, view, T2)
    return (T2, e2) if e2 < e else (T, e)


def closer_sign(ucm_params, view, T):
    """``T`` or its antipode ``(-r1, -r2, -t)``, whichever projects closer to the corners."""
    T_neg = make_T(T[:3, :3] @ np.diag([-1.0, -1.0, 1.0]), -T[:3, 3])
    e, e_neg = _view_error(ucm_params, view, T), _view_error(ucm_params, view, T_neg)
    return (T, e) if e <= e_neg else (T_neg, e_neg)


def linear_calibration(views, image_size, iac: str = "auto"):
    """Steps 1-3; ``(ucm params (5,), poses [4x4], info)``. Raises CalibrationFailed."""
    Nrm = image_normaliser(image_size)
    Hs, conds = [], []
    for v in views:
        q_n = v.image_points @ Nrm[:2, :2].T + Nrm[:2, 2]
        H, cond = catadioptric_homography(v.object_points[:, :2], q_n)
        Hs.append(H)
        conds.append(cond)
    if iac == "auto":
        iac = "circular-points" if len(views) >= 3 else "para-null-space"
    iac_views = None  # the views of the circular points' step, where not all (views of partly hidden boards)
    if iac == "circular-points":
        if len(views) < 3:
            raise CalibrationFailed(f"gasparini: the IAC from circular points needs 3 views, got {len(views)}",
                                    stage="data")
        omega = iac_from_circular_points(Hs)
        if calibration_matrix(omega) is None:
            omega, iac_views = _iac_from_fuller_views(Hs, views, omega)
    elif iac == "para-null-space":
        omega = iac_from_null_space(Hs)
    else:
        raise ValueError(f"iac must be 'auto', 'circular-points' or 'para-null-space', got {iac!r}")
    params, K, decomposed, xi2 = sphere_intrinsics(omega, Nrm, Hs, 3, "gasparini")
    poses, errors = [], []
    for v, (G, _) in zip(views, decomposed):
        T, e = closer_of_ray_pose(params, v, *closer_sign(params, v, pose_from_G(G)))
        poses.append(T)
        errors.append(e)
    info = {"iac": iac, "skew": float(K[0, 1]), "xi2_per_view": xi2.tolist(),
            "dlt_singular_ratio": conds, "rmse_px_per_view": errors}
    if iac == "circular-points" and iac_views is not None:
        info["iac_views"] = iac_views
    return params, poses, info


def _iac_from_fuller_views(Hs, views, omega):
    """The IAC from the views with the most corners, where that of every view is not definite.

    Views of partly hidden boards (fewer corners, a smaller patch of the
    image) give the noisiest ``H_cata``; one of them can tip the circular
    points' least squares into an indefinite ``omega``. Then the views with
    the fewest corners are left out of this step one at a time (every view is
    still decomposed and refined), down to 3 views. Returns ``(omega, the ids
    of the views it used)``, or the all-view ``omega`` and None where the
    views have equal corner counts (full boards: nothing to leave out) or no
    subset gives a definite one (and for points off the board plane z = 0).
    """
    counts = np.array([len(v) for v in views])
    if counts.min() == counts.max() or any(np.any(v.object_points[:, 2] != 0) for v in views):
        return omega, None  # full boards, or no board at all (a 3D target's points: no H_cata to trust)
    order = np.argsort(-counts, kind="stable")
    for k in range(len(views) - 1, 2, -1):
        keep = sorted(order[:k].tolist())
        candidate = iac_from_circular_points([Hs[i] for i in keep])
        if calibration_matrix(candidate) is not None:
            return candidate, [views[i].view for i in keep]
    return omega, None


# -- the refinement cascade ------------------------------------------------------------
def ray_alignment(views, ucm_params, poses, free_xi: bool, info: dict, stage: str):
    """Steps 1-2 of sec. 4.2: poses (and ``xi``) minimising ``|v x w|``; ``K`` fixed."""
    ucm = MODELS.get("ucm")
    P, q, idx = stack_views(views)
    V, M = len(views), len(P)
    K4 = np.asarray(ucm_params[:4], dtype=float)
    xi0 = float(ucm_params[4])
    n_i = 1 if free_xi else 0
    x0 = np.concatenate([[xi0] if free_xi else [], np.concatenate([pose_vector(T) for T in poses])])

    def residuals(x):
        xi = x[0] if free_xi else xi0
        pv = x[n_i:].reshape(V, 6)
        R = rotations(pv[:, :3])[0]
        w = np.einsum("nij,nj->ni", R[idx], P) + pv[idx, 3:]
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        v, ok = ucm.unproject(np.concatenate([K4, [xi]]), q)
        r = np.cross(v, w)
        r[~ok] = _RAY_OUT_OF_DOMAIN
        return r.ravel()

    rows = np.arange(3 * M)
    cols = n_i + 6 * idx[rows // 3, None] + np.arange(6)
    S = sp.csr_matrix((np.ones(rows.size * 6), (np.repeat(rows, 6), cols.ravel())), shape=(3 * M, len(x0)))
    if free_xi:
        S = sp.hstack([sp.csr_matrix(np.ones((3 * M, 1))), S[:, 1:]]).tocsr()
    lo = np.full(len(x0), -np.inf)
    hi = np.full(len(x0), np.inf)
    if free_xi:
        lo[0], hi[0] = XI_BOUNDS
        x0[0] = np.clip(x0[0], *XI_BOUNDS)
    x = solve(FunctionProblem(x0, residuals, jac_sparsity=S), RAY_SOLVER, stage, info, "gasparini",
              max_nfev=_RAY_MAX_NFEV, bounds=(lo, hi))
    xi = float(x[0]) if free_xi else xi0
    return np.concatenate([K4, [xi]]), [pose_matrix(pv) for pv in x[n_i:].reshape(V, 6)]


@METHODS.register("gasparini-2009-linear")
class Gasparini2009Linear(Method):
    """Gasparini et al. 2009, closed form: H_cata by DLT, IAC, xi and poses by decomposition."""

    name = "gasparini-2009-linear"
    model = "ucm"
    description = "Gasparini-Sturm-Barreto 2009, closed form: lifted 6x6 H_cata by DLT, IAC, decomposition (UCM)"
    solver = "lifted DLT + IAC, closed form"
    version = "2"  # the cache key: 2 = the multi-view null-space IAC averages the views' null vectors

    def __init__(self, iac: str = "auto"):
        # iac: "circular-points" (>= 3 views), "para-null-space" (xi = 1, >= 1 view) or "auto"
        if iac not in IAC_CHOICES:
            raise ValueError(f"iac must be one of {', '.join(IAC_CHOICES)}, got {iac!r}")
        self.iac = iac
        if iac == "para-null-space":
            self.min_views = 1

    def _linear(self, observations: Observations):
        views, skipped = self.usable_views(observations, _MIN_POINTS_PER_VIEW)
        t0 = time.perf_counter()
        params, poses, lin = linear_calibration(views, observations.image_size, self.iac)
        lin["seconds"] = time.perf_counter() - t0
        lin["params"] = MODELS.get("ucm").params_to_dict(params)
        return views, params, poses, {"views_dropped": list(skipped), "linear": lin}

    def _result(self, observations, model, params, views, poses, info, t_start):
        info["seconds"] = time.perf_counter() - t_start
        return self.result(observations, params, {v.view: T for v, T in zip(views, poses)}, info,
                           views_used=[v.view for v in views], model=model)

    def calibrate(self, observations: Observations) -> Calibration:
        t_start = time.perf_counter()
        views, params, poses, info = self._linear(observations)
        return self._result(observations, "ucm", params, views, poses, info, t_start)


@METHODS.register("gasparini-2009")
class Gasparini2009(Gasparini2009Linear):
    """Gasparini et al. 2009: the closed form, then the three-step refinement cascade of sec. 4.2."""

    name = "gasparini-2009"
    model = "ucm-tilt-brown"
    description = ("Gasparini-Sturm-Barreto 2009: closed form + 3-step refinement "
                   "(poses; xi + poses; all + tilt on reprojection error; distortion fixed at 0)")
    solver = "lifted DLT + IAC start, three-step Levenberg-Marquardt (section 4.2)"

    def __init__(self, iac: str = "auto", distortion: bool = False, tilt: bool = True, max_nfev: int = 200):
        super().__init__(iac)
        self.distortion = bool(distortion)
        self.tilt = bool(tilt)
        self.max_nfev = int(max_nfev)

    def calibrate(self, observations: Observations) -> Calibration:
        t_start = time.perf_counter()
        views, params, poses, info = self._linear(observations)
        info["distortion"] = "free" if self.distortion else "fixed at 0 (omnibench's rigs have none)"
        info["tilt"] = "free" if self.tilt else "fixed at 0"
        params, poses = ray_alignment(views, params, poses, False, info, "1: poses (K, xi fixed)")
        params, poses = ray_alignment(views, params, poses, True, info, "2: xi + poses (K fixed)")
        cls = MODELS.get(self.model)
        full = cls.from_ucm(*params)
        # 3a: K, xi and the poses on the reprojection error, the extra terms still at 0
        free = np.array([True] * 5 + [False] * 7)
        full, poses = refine(cls, views, full, free, poses, "3a: K + xi + poses", info, self.name, REFINE_SOLVER,
                             max_nfev=self.max_nfev)
        poses = self._repose(cls, full, views, poses, info)
        # 3b: everything, with the tilt (and the distortion where asked)
        free = np.array([True] * 5 + [self.tilt] * 2 + [self.distortion] * 5)
        full, poses = refine(cls, views, full, free, poses, "3b: all", info, self.name, REFINE_SOLVER,
                             max_nfev=self.max_nfev)
        return self._result(observations, self.model, full, views, poses, info, t_start)

    def _repose(self, cls, params, views, poses, info):
        """Each view posed afresh with the current intrinsics, kept where that projects closer.

        From a poor closed form (noise) a view's pose can stay in a local minimum
        of step 3a; a new linear pose from the refined intrinsics gets it out.
        """
        cal = Calibration(method=self.name, model=cls.name, params=cls.params_to_dict(params))
        out, moved = [], []
        for v, T in zip(views, poses):
            e = _view_error_model(cal, v, T)
            try:
                T2 = solve_pose(cal, v.object_points, v.image_points)
            except CalibrationFailed:
                out.append(T)
                continue
            if _view_error_model(cal, v, T2) < 0.999 * e:
                out.append(T2)
                moved.append(v.view)
            else:
                out.append(T)
        info["views_reposed"] = moved
        return out


__all__ = ["Gasparini2009Linear", "Gasparini2009", "catadioptric_homography", "decompose",
           "iac_from_circular_points", "iac_from_null_space", "linear_calibration"]
