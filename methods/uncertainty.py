"""Projection uncertainty of a calibration: the covariance at its solution, propagated to pixels.

Any :class:`~omnibench.methods.base.Calibration` (ours, the papers' methods,
OpenCV's, mrcal's: all give one of our models with the training poses
``T_cam_target``) is re-linearised at its solution with the least-squares
room's :class:`~omnibench.methods.lsq.ReprojectionProblem` over the views it
used. State ``x = (free intrinsics, then 6 per view: r, t)`` as in that
problem (rotation vectors, metres).

Convention:
    residuals in pixels per axis; the per-axis noise estimate
    ``sigma_hat^2 = SSR / (2N - p)`` (N corners, p = free intrinsics + 6 V);
    the covariance of the state ``sigma_hat^2 (J^T J)^-1`` (px^2-scaled:
    its entries carry the units of the state's products).

The projection uncertainty is mrcal's, with its mean-frames gauge (the
camera frame of a calibration is only defined through its poses): a pixel
``q`` is unprojected with the reference calibration to the point at range
``range_m`` along its ray, that point is expressed in each training view's
target frame (the reference's poses), mapped back to the camera through the
other calibration's poses of the same views, averaged over the views, and
projected with the other calibration (:func:`gauge_mapped_pixels`). Its
Jacobian with respect to the state, at the solution, propagates the
covariance (:func:`projection_covariance`); :func:`worst_sigma` is the 1-sigma
of the worst direction, pixels.

A model's regularisation rows (the splined model's, pinhole-rational's:
``prior_residuals``) stay in ``J`` as the fit had them: their information
counts as observations of the same noise. The robust loss a result records
(``info["loss"]``: Huber) weights only the minimum test (``gradient_cosine``),
not the covariance: it predicts the spread in the loss's quadratic region.

Which parameters are free: every model parameter except ``fixed`` (the
method's ``fixed_at_zero`` and its held names) and those the methods never
estimate, read from the result itself (:func:`free_mask`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from omnibench.errors import OmnibenchError
from omnibench.so3 import rotations, skew

from .lsq import ReprojectionProblem
from .models import MODELS

#: J^T J (Jacobi-scaled to a unit diagonal) with a smaller eigenvalue ratio is singular: a gauge freedom or
#: degenerate data, no covariance
MIN_RCOND = 1e-12
#: largest cosine between the residual vector and a Jacobian column at a least-squares minimum (J^T r = 0)
MINIMUM_COSINE = 1e-3
#: a training RMSE (px) below this is an exact fit (exact observations): the residuals are round-off, the
#: covariance scales to 0 and the gradient test means nothing
EXACT_FIT_PX = 1e-6
#: a training view with fewer valid corners than this cannot be posed: left out of the linearisation
MIN_CORNERS_PER_VIEW = 4
#: parameters of a model that no method estimates: the mirror's shape and rim are the hyperboloid's prior
#: (Jeng and Tsai), never fitted
NOT_ESTIMATED = {"hyperbolic-noncentral": ("a", "b", "rim_radius")}
#: parameters that board residuals cannot see (a gauge freedom of the reprojection problem), held in the
#: linearisation (:func:`free_mask`)
BOARD_GAUGE = {"hyperbolic-noncentral": ("rz",)}


class UncertaintyUnavailable(OmnibenchError):
    """No covariance can be given for a calibration; ``reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason

    def __reduce__(self):  # picklable (forked tasks)
        return (type(self), (self.reason,))


@dataclass
class Linearisation:
    """A calibration linearised at its solution over its training views.

    free_names: the intrinsic parameters estimated (model names, model order);
    view_ids: the training views in state order; cov ``(p, p)``: the
    covariance ``sigma_hat^2 (J^T J)^-1`` of the full state (free intrinsics,
    then ``r, t`` per view); sigma_hat_px: the per-axis noise estimate
    ``sqrt(SSR / (2N - p))``; n_corners: N; n_params: p.
    gradient_cosine: the largest cosine between the (robust loss-weighted,
    as the result records its loss) residual vector and a Jacobian column (0
    at a least-squares minimum); at_minimum: it is below
    :data:`MINIMUM_COSINE` or the fit is exact (training RMSE below
    :data:`EXACT_FIT_PX`: round-off residuals, cosine NaN; otherwise the covariance is only the linearisation
    at the point the method returned: the linear methods).
    """

    free_names: list[str]
    view_ids: list[int]
    cov: np.ndarray
    sigma_hat_px: float
    n_corners: int
    n_params: int
    gradient_cosine: float = float("nan")
    at_minimum: bool = True
    free: np.ndarray = field(default=None, repr=False)  # (n,) boolean mask over the model's param_names

    @property
    def n_free(self) -> int:
        return len(self.free_names)

    @property
    def intrinsics_cov(self) -> np.ndarray:
        """The marginal covariance ``(n_free, n_free)`` of the free intrinsics."""
        return self.cov[: self.n_free, : self.n_free]

    def param_sigmas(self) -> dict[str, float]:
        """1-sigma of each free intrinsic parameter, by name (its units)."""
        return {n: float(np.sqrt(max(s, 0.0))) for n, s in zip(self.free_names, np.diag(self.intrinsics_cov))}


def free_mask(cal, fixed=(), hold_gauge: bool = True) -> np.ndarray:
    """Which of the model's parameters ``(n,)`` the calibration estimated.

    Every parameter except: ``fixed`` (names); those of :data:`NOT_ESTIMATED`;
    a parameter exactly 0 in the result (a method holds it there: the
    distortion a method fixes at 0, the polynomial terms above the degree it
    chose; a fitted float does not land on 0 exactly); with ``hold_gauge`` the
    gauge directions of :data:`BOARD_GAUGE` (the non-central hyperboloid's turn
    ``rz`` about the mirror axis: the boards cannot see it, a turn of the camera
    and of every pose together leaves every residual unchanged; jeng-tsai-2008
    fixes it with the rim ring's marks, a block the re-linearisation does not
    have). Holding a gauge direction does not change the projection
    covariance: the mean-frames map absorbs it through the poses.
    """
    model = MODELS.get(cal.model)
    names = model.param_names
    held = set(fixed) | set(NOT_ESTIMATED.get(cal.model, ()))
    if hold_gauge:
        held |= set(BOARD_GAUGE.get(cal.model, ()))
    vec = cal.param_vector
    return np.array([n not in held and vec[k] != 0.0 for k, n in enumerate(names)])


def held_names(method) -> tuple[str, ...]:
    """The parameters ``method`` holds by declaration: its ``fixed_at_zero`` and, for the bundle adjustment,
    its ``fixed`` (the rest of what it holds :func:`free_mask` finds in its result)."""
    return tuple(getattr(method, "fixed_at_zero", ())) + tuple(getattr(method, "fixed", ()) or ())


def count_params(cal, fixed=()) -> int:
    """p: the free intrinsics plus 6 per posed training view (no Jacobian needed)."""
    return int(free_mask(cal, fixed).sum()) + 6 * len(cal.T_cam_target)


def _problem(cal, views, fixed=(), hold_gauge: bool = True, extra=()):
    """The reprojection problem at the solution over ``views`` (corners the result can project)."""
    model = MODELS.get(cal.model)
    keep, used = [], []
    for v in views:
        q, ok = cal.project_view(cal.T_cam_target[v.view], v.object_points)
        ok = ok & np.all(np.isfinite(q), axis=-1)
        if ok.sum() >= MIN_CORNERS_PER_VIEW:
            keep.append(ok)
            used.append(v)
    if not used:
        raise UncertaintyUnavailable("no training view with enough corners the result can project")
    problem = ReprojectionProblem.from_views(model, used, cal.param_vector, free_mask(cal, fixed, hold_gauge),
                                             [cal.T_cam_target[v.view] for v in used], keep=keep, extra=tuple(extra))
    return problem, used


def _loss_weights(cal, r, n_corner_rows: int) -> np.ndarray:
    """Per-residual weights ``rho'`` of the robust loss the result records (``info["loss"]``, ``"f_scale_px"``):
    the gradient of its cost is ``J^T (w r)``. Huber (scipy's, per component): ``min(1, f / |r|)``; 1 otherwise
    and for the rows after the corners (the model's priors)."""
    w = np.ones_like(r)
    if cal.info.get("loss") == "huber":
        f = float(cal.info.get("f_scale_px", 1.0))
        a = np.abs(r[:n_corner_rows])
        w[:n_corner_rows] = np.where(a > f, f / np.maximum(a, 1e-300), 1.0)
    return w


def linearise(cal, train_obs, fixed=(), hold_gauge: bool = True, extra=()) -> Linearisation:
    """The covariance of ``cal``'s state at its solution over the training views it was posed in.

    train_obs: the :class:`Observations` it was calibrated on (views without
    a pose in ``cal.T_cam_target`` are skipped); fixed: names held (the
    method's ``fixed_at_zero`` and fixed names; see :func:`free_mask`, also for ``hold_gauge``). extra:
    the residual blocks the method's fit had beside the boards (``Method.extra_residuals``: jeng-tsai-2008's
    rim ring, whose points carry the same per-axis noise): their rows are observations, in ``J``, the SSR
    and the degrees of freedom (the model's regularisation rows are in ``J`` only).
    Raises :class:`UncertaintyUnavailable` with a reason where no covariance
    exists: no degrees of freedom left (2N <= p), a parameter no residual
    sees, a singular or ill-conditioned ``J^T J`` (a gauge freedom, degenerate
    data; rcond below :data:`MIN_RCOND`).
    """
    views = [v for v in train_obs.views if v.view in cal.T_cam_target]
    problem, used = _problem(cal, views, fixed, hold_gauge, extra)
    x = problem.x0
    n_corners = len(problem.P)
    n_extra = sum(len(block.residuals(cal.param_vector)) for block in extra)  # observed rows after the priors'
    p = len(x)
    dof = 2 * n_corners + n_extra - p
    if dof <= 0:
        raise UncertaintyUnavailable(f"{n_corners} corners give {2 * n_corners + n_extra} residuals for {p} unknowns")
    r = problem.residuals(x)
    J = problem.jacobian(x)
    ssr = float(np.sum(r[: 2 * n_corners] ** 2) + (np.sum(r[len(r) - n_extra:] ** 2) if n_extra else 0.0))
    free_names = [n for n, f in zip(problem.model.param_names, problem.free) if f]
    names = free_names + [f"view {v.view} {c}" for v in used for c in ("rx", "ry", "rz", "tx", "ty", "tz")]
    JtJ = (J.T @ J).toarray()
    if not (np.all(np.isfinite(JtJ)) and np.isfinite(ssr)):
        raise UncertaintyUnavailable("non-finite residuals or Jacobian at the solution")
    d = np.sqrt(np.diag(JtJ))
    if np.any(d == 0):
        raise UncertaintyUnavailable(f"no residual depends on {names[int(np.argmin(d))]}")
    S = JtJ / np.outer(d, d)
    w, V = np.linalg.eigh(S)
    if not w[0] > MIN_RCOND * w[-1]:
        weakest = names[int(np.argmax(np.abs(V[:, 0])))]
        raise UncertaintyUnavailable(f"J^T J is singular (rcond {w[0] / w[-1]:.2g}: a gauge freedom or degenerate "
                                     f"data; weakest direction mostly {weakest})")
    sigma2 = ssr / dof
    cov = sigma2 * (V / w) @ V.T / np.outer(d, d)
    rw = r * _loss_weights(cal, r, 2 * n_corners)
    g = np.abs(J.T @ rw)
    col_norm = np.sqrt(np.asarray(J.multiply(J).sum(axis=0)).ravel())
    cosine = float(np.max(g / np.maximum(col_norm * np.linalg.norm(rw), 1e-300)))
    exact = np.sqrt(ssr / n_corners) < EXACT_FIT_PX
    return Linearisation(free_names=free_names, view_ids=[v.view for v in used], cov=cov,
                         sigma_hat_px=float(np.sqrt(sigma2)), n_corners=n_corners, n_params=p,
                         gradient_cosine=float("nan") if exact else cosine, at_minimum=exact or cosine < MINIMUM_COSINE,
                         free=problem.free.copy())


def _points_at_range(cal, q, range_m):
    """Camera-frame points ``(M, 3)`` at ``range_m`` along ``cal``'s rays of pixels ``q``, validity ``(M,)``."""
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    o, d, ok = cal.rays(q)
    p = np.asarray(o, float) + range_m * np.asarray(d, float)
    return p, np.asarray(ok, bool) & np.all(np.isfinite(p), axis=-1)


def gauge_mapped_pixels(cal_ref, cal, q, range_m, view_ids=None) -> np.ndarray:
    """Pixels ``(M, 2)`` of ``q (M, 2)`` mapped from ``cal_ref`` to ``cal`` through the mean training frame.

    mrcal's mean-frames gauge: the point at ``range_m`` (metres, along
    ``cal_ref``'s ray from its origin) is expressed in each training view's
    target frame with ``cal_ref``'s pose, mapped back to the camera with
    ``cal``'s pose of the same view, averaged over the views and projected
    with ``cal``. view_ids: the views (default every view both posed). NaN
    where not mappable (a ray ``cal_ref`` cannot unproject, a point ``cal``
    cannot project, no common view).
    """
    if view_ids is None:
        view_ids = [k for k in cal_ref.T_cam_target if k in cal.T_cam_target]
    p_ref, ok = _points_at_range(cal_ref, q, range_m)
    out = np.full(p_ref.shape[:-1] + (2,), np.nan)
    if not view_ids:
        return out
    p_mean = np.zeros_like(p_ref)
    for k in view_ids:
        A, B = np.asarray(cal_ref.T_cam_target[k], float), np.asarray(cal.T_cam_target[k], float)
        p_t = (p_ref - A[:3, 3]) @ A[:3, :3]  # R^T (p - t)
        p_mean += p_t @ B[:3, :3].T + B[:3, 3]
    p_mean /= len(view_ids)
    qq, okp = cal.project(p_mean)
    good = ok & okp & np.all(np.isfinite(qq), axis=-1)
    out[good] = qq[good]
    return out


def projection_jacobian(cal, lin: Linearisation, q, range_m):
    """``d gauge_mapped_pixels(cal, cal', q) / d state'`` at ``cal' = cal``: ``(M, 2, p)``, validity ``(M,)``.

    Analytic: the mean-frame point ``p = mean_i (R_i p_t_i + t_i)`` with
    ``p_t_i`` fixed (the reference's target-frame points), so
    ``d p / d r_i = -R_i [p_t_i]_x J_r(r_i) / V`` and ``d p / d t_i = I / V``;
    then the model's ``project_jac``.
    """
    model = MODELS.get(cal.model)
    p_ref, ok = _points_at_range(cal, q, range_m)
    M, V = len(p_ref), len(lin.view_ids)
    from .lsq import pose_vector

    pv = np.array([pose_vector(cal.T_cam_target[k]) for k in lin.view_ids])
    R, J_r = rotations(pv[:, :3])
    _, d_q_d_p, d_q_d_params, okp = model.project_jac(cal.param_vector, p_ref)
    Jq = np.zeros((M, 2, lin.n_params))
    Jq[..., : lin.n_free] = d_q_d_params[..., lin.free]
    for i in range(V):
        p_t = (p_ref - pv[i, 3:]) @ R[i]
        d_p_d_r = -np.einsum("ij,njk,kl->nil", R[i], skew(p_t), J_r[i])
        c = lin.n_free + 6 * i
        Jq[..., c:c + 3] = d_q_d_p @ d_p_d_r / V
        Jq[..., c + 3:c + 6] = d_q_d_p / V
    valid = ok & okp & np.all(np.isfinite(Jq), axis=(1, 2))
    Jq[~valid] = np.nan
    return Jq, valid


def projection_covariance(cal, lin: Linearisation, q, range_m) -> np.ndarray:
    """Covariance ``(M, 2, 2)`` (px^2) of ``gauge_mapped_pixels(cal, cal', q, range_m)`` over calibrations ``cal'``.

    ``Jq cov Jq^T`` with :func:`projection_jacobian`; NaN where not mappable.
    """
    Jq, _ = projection_jacobian(cal, lin, q, range_m)
    return np.einsum("mij,jk,mlk->mil", Jq, lin.cov, Jq, optimize=True)


def worst_sigma(cov2) -> np.ndarray:
    """``(M,)`` sqrt of the largest eigenvalue of each ``(2, 2)`` covariance: the worst-direction 1-sigma, px."""
    c = np.asarray(cov2, dtype=float)
    a, b, d = c[..., 0, 0], 0.5 * (c[..., 0, 1] + c[..., 1, 0]), c[..., 1, 1]
    lam = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b**2)
    return np.sqrt(np.maximum(lam, 0.0))


def heldout_intrinsics_trace(cal, lin: Linearisation, view, T_cam_target) -> tuple[int, float]:
    """``(n, trace((I - P_pose) J_int Sigma_int J_int^T))`` of one held-out view at its solved pose.

    The intrinsics' share of the view's expected SSR (px^2) after its 6 pose
    parameters are re-fitted: J_int ``(2n, n_free)`` the corners' Jacobian with
    respect to the free intrinsics, P_pose the projector onto the pose
    Jacobian's columns, Sigma_int the intrinsic block of ``lin.cov``. n: the
    corners ``cal`` can project (0 and NaN where the view cannot be used).
    """
    model = MODELS.get(cal.model)
    q, ok = cal.project_view(T_cam_target, view.object_points)
    ok = ok & np.all(np.isfinite(q), axis=-1)
    n = int(ok.sum())
    if n < MIN_CORNERS_PER_VIEW:
        return 0, float("nan")
    problem = ReprojectionProblem.from_views(model, [view], cal.param_vector, lin.free, [T_cam_target],
                                             keep=[ok])
    J_i, J_p = problem.corner_blocks(problem.x0)
    J_i, J_p = J_i.reshape(2 * n, -1), J_p.reshape(2 * n, 6)
    Q, _ = np.linalg.qr(J_p)
    A = J_i - Q @ (Q.T @ J_i)  # (I - P_pose) J_int
    return n, float(np.sum(lin.intrinsics_cov * (A.T @ A)))


__all__ = ["EXACT_FIT_PX", "Linearisation", "MIN_RCOND", "UncertaintyUnavailable", "count_params", "free_mask",
           "gauge_mapped_pixels", "heldout_intrinsics_trace", "linearise", "projection_covariance",
           "projection_jacobian", "worst_sigma"]
