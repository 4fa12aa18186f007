"""``jeng-tsai-2008``: a hypercatadioptric camera calibrated without the single-viewpoint assumption.

Jeng and Tsai, "Analytic image unwarping by a systematic calibration method
for omni-directional cameras with hyperbolic-shaped mirrors", Image and
Vision Computing 26 (2008). The mirror's shape (``a, b``, the rim) is the
manufacturer's (the ``mirror_shape`` prior); the camera's pose relative to
the mirror, its intrinsics and its radial distortion are estimated, and the
image formation is the exact reflection: no viewpoint is assumed
(:class:`~omnibench.methods.models.hyperbolic_noncentral.HyperbolicNonCentralModel`).

What this implements, and how it departs from the paper:

- **Initialisation** (``start``, sec. 3.2-3.3). ``"auto"`` (default): the
  paper's, where the observations hold the rim ring
  (:class:`~omnibench.observations.RimRingObservation`: 16 marks on a
  paper ring on the mirror's rim, seen directly, some outside the image),
  else the central fit, with the reason in ``info["start"]``; ``"rim-ring"``
  (fails without a ring) or ``"central"`` force one. The ring's start:
  Tsai's single-view coplanar method (:func:`tsai_coplanar`) gives the
  base plane's pose ``p_cam = R p_base + T`` (eq. 4, 9), turned into the
  camera's pose in the mirror frame (eqs. 10-11, :func:`ring_start_params`;
  the ring's marks also fix the turn about the axis). As in the paper ``f``
  is known, not estimated: from the central fit below (``f = f_u (b^2 +
  c^2) / a^2``), because a ring seen nearly along its axis gives only
  ``f / T_z`` (with ``f`` free, 0.5 px of noise moved the camera by 63 mm on
  the ``jeng-tsai-2008`` rig); the principal point at the image centre, as
  the paper's ``C_x = w / 2``. ``kappa`` is estimated from the ring only with
  ``distortion=True``: twelve points on one circle image at almost one
  radius, so ``kappa`` trades against ``T_z`` (0.5 px of noise: 7 mm). Each board is
  then posed through the exact model. The central start: the unified model
  by :class:`~omnibench.methods.gasparini_2009.Gasparini2009` (tilt and
  distortion fixed), the camera at the outer focus, aligned, and its board
  poses.
- **Refinement** (the paper's "second" stage in issue 4): the focal lengths,
  principal point, the camera's rotation (``rx ry``) and position
  (``tx ty tz``) relative to the mirror and every board pose, by
  Levenberg-Marquardt on the reprojection error through the exact
  reflection (analytic Jacobians). ``kappa`` (Tsai's radial distortion) is
  **fixed at 0 by default** (``distortion=True`` frees it): the rigs have none.
  The mirror is symmetric about its axis, so turning the camera and every
  board about it changes no pixel: ``rz`` is held at its start (the ring's,
  or 0 from the central fit) to fix that gauge; from the ring start
  :func:`ring_gauge` then turns the result to fit the ring again and the
  calibration is the rig's; from the central start, only up to a turn about the axis
  (:meth:`HyperbolicNonCentralModel.rotate_about_axis`).
- **Not in the paper** (``ring_in_refinement=True``, the default where a
  ring is observed; ``False`` is the two stages as described): the ring's
  points join the boards' corners in the refinement
  (:class:`RingAndBoardsProblem`, ``rz`` then free), which pins the camera's
  pose where the boards alone let its tilt trade against the principal point
  (0.5 px on the ``jeng-tsai-2008`` rig, 8 views: boards only end 3.5 mm /
  11.2 deg / 127 px from the truth, boards + ring 0.39 mm / 0.18 deg / 4 px;
  the paper's own calibration used the ring alone, with no boards at all).
- **Back-projection** (sec. 4, eqs. 13-28): :func:`back_project_paper`
  transcribes the paper's analytic formulas (mirror point from the camera
  ray, eqs. 26-28; normal, eqs. 13-16; the incident ray from coplanarity and
  equal angles, eqs. 17-25). Two fixes: eq. 27's ``K6`` has ``K3^2`` where
  the paper prints ``K2^2`` (the derivation gives ``K3``), and ``C_m``'s
  ``K_m`` is ``K_m1``. The paper leaves two root choices to the reader:
  the mirror point is the nearer intersection on the mirror's sheet, ahead of
  the camera, and of the two unit vectors with the right angle to the
  normal in the plane of incidence, one is the ray back to the camera; the
  other is the incident ray. Where ``x_i = x_cw`` (eq. 26's ``tan``) or the
  elimination of eqs. 23-24 divides by zero, the same formulas run with x
  and y exchanged (the mirror is symmetric). The model's own
  ``unproject_rays`` is the same ray in vector form.
- **Unwarping** (sec. 5): :func:`view_plane`, :func:`top_view`,
  :func:`side_view` and :func:`unwarp` resample an omni-image onto a
  perspective view plane placed in the world, for any calibration, central
  or not.
"""

from __future__ import annotations

import time

import numpy as np

from omnibench.conventions import matrix_to_rotvec, normalize, rotvec_to_matrix
from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.observations import Observations

from . import METHODS
from .base import Calibration
from .common import split_views, training_rmse
from .gasparini_2009 import Gasparini2009
from .models import MODELS
from .refine import ReprojectionProblem, pose_matrix, refine, solve

_MIN_POINTS_PER_VIEW = 12
_MIN_RING_POINTS = 6
_START_JUDGE_VIEWS = 4  # boards on which the two rim-ring starts (f from the central fit / the ring) compete
#: where the camera's pose starts: the paper's rim ring where observed (else the central fit), or either
STARTS = ("auto", "rim-ring", "central")
_FLIP = np.array([1.0, 1.0, -1.0])


# -- section 4: the paper's analytic back-projection --------------------------------
def _mirror_point_paper(Cw, I, a, b):
    """Eqs. 26-28 with ``x`` the dominant horizontal axis of the ray: ``M (N, 3)`` and validity."""
    c = np.sqrt(a * a + b * b)
    xcw, ycw, zcw = Cw
    xi, yi, zi = I[:, 0], I[:, 1], I[:, 2]
    with np.errstate(all="ignore"):
        tan_phi = (yi - ycw) / (xi - xcw)
        K1 = ycw - xcw * tan_phi
        K2 = (zi - zcw) / (xi - xcw)
        K3 = zcw + c - xcw * K2
        K4 = b * b * (1.0 + tan_phi**2) - a * a * K2**2
        K5 = b * b * K1 * tan_phi - a * a * K2 * K3
        K6 = a * a * b * b + b * b * K1**2 - a * a * K3**2  # the paper prints K2^2
        disc = np.sqrt(np.maximum(K5 * K5 - K4 * K6, 0.0))
        best, best_d = np.full((len(xi), 3), np.nan), np.full(len(xi), np.inf)
        for sign in (1.0, -1.0):
            xm = (-K5 + sign * disc) / K4
            ym = K1 + xm * tan_phi
            z_line = K3 - c + K2 * xm
            ahead = (xm - xcw) * (xi - xcw) >= 0  # the paper's rule
            upper = z_line + c > 0  # on the mirror's sheet, not the other one
            d = np.hypot(xm - xcw, np.hypot(ym - ycw, z_line - zcw))
            take = ahead & upper & (d < best_d) & np.isfinite(d)
            zm = -c + b * np.sqrt(1.0 + (xm * xm + ym * ym) / (a * a))  # eq. 28
            best = np.where(take[:, None], np.stack([xm, ym, zm], axis=-1), best)
            best_d = np.where(take, d, best_d)
    return best, (K5 * K5 - K4 * K6 >= 0) & np.isfinite(best_d)


def _incident_ray_paper(Cw, M, a, b):
    """Eqs. 13-25: the unit incident direction ``w (N, 3)`` at mirror points ``M``, and ``|den|``."""
    c = np.sqrt(a * a + b * b)
    xcw, ycw, zcw = Cw
    xm, ym, zm = M[:, 0], M[:, 1], M[:, 2]
    with np.errstate(all="ignore"):
        phi = np.arctan2(ym, xm)  # eq. 13
        rm = np.hypot(xm, ym)
        root = np.sqrt(a**4 + c * c * rm * rm)
        sd, cd = b * rm / root, a * np.sqrt(a * a + rm * rm) / root  # eq. 16
        sp, cp = np.sin(phi), np.cos(phi)
        n = np.stack([sd * cp, sd * sp, -cd], axis=-1)
        Km1 = (ym - ycw) * cd + (zm - zcw) * sd * sp  # eq. 17
        Km2 = (xm - xcw) * cd + (zm - zcw) * sd * cp
        Km3 = (xcw - xm) * sd * sp - (ycw - ym) * sd * cp
        o = np.stack([xcw - xm, ycw - ym, zcw - zm], axis=-1)
        o_u = o / np.linalg.norm(o, axis=-1, keepdims=True)
        cos_rho = np.einsum("ij,ij->i", o_u, n)  # eq. 19
        den = Km2 * cd - Km3 * sd * sp
        Am = (Km1 * cd + Km3 * sd * cp) / den  # eq. 23
        Bm = -Km3 * cos_rho / den
        Cm = (Km1 * sp + Km2 * cp) * sd / den  # eq. 24 (the paper's "K_m" is K_m1)
        Dm = -Km2 * cos_rho / den
        qa = 1.0 + Am**2 + Cm**2
        qb = Am * Bm + Cm * Dm
        qc = Bm**2 + Dm**2 - 1.0
        sq = np.sqrt(np.maximum(qb * qb - qa * qc, 0.0))
        best, best_gap = np.full(M.shape, np.nan), np.full(len(xm), -np.inf)
        for sign in (1.0, -1.0):  # eq. 25: one root is the ray back to the camera
            wx = (-qb + sign * sq) / qa
            w = np.stack([wx, Am * wx + Bm, Cm * wx + Dm], axis=-1)
            gap = np.linalg.norm(w - o_u, axis=-1)
            take = gap > best_gap
            best = np.where(take[:, None], w, best)
            best_gap = np.where(take, gap, best_gap)
    return best, np.abs(den)


def back_project_paper(params, q):
    """Jeng and Tsai's analytic back-projection: pixels ``(N, 2)`` to ``(M, w, valid)`` in the mirror frame.

    ``params`` of ``hyperbolic-noncentral``; ``M`` the mirror point, ``w`` the
    unit direction from it towards the scene (the incident ray reversed).
    """
    model = MODELS.get("hyperbolic-noncentral")
    params = np.asarray(params, dtype=float)
    fx, fy, cx, cy, kappa, a, b, rim = params[:8]
    R, _, C = model._camera(params)
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    md = np.stack([(q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy], axis=-1)
    m = md * (1.0 + kappa * np.sum(md * md, axis=-1))[:, None]  # eq. 9: ideal from distorted
    I = C + np.concatenate([m, np.ones((len(m), 1))], axis=1) @ R.T  # eq. 12, the image point
    swap = np.abs(I[:, 1] - C[1]) > np.abs(I[:, 0] - C[0])
    P = [0, 1, 2]
    Ps = [1, 0, 2]
    M0, ok0 = _mirror_point_paper(C, I, a, b)
    M1, ok1 = _mirror_point_paper(C[Ps], I[:, Ps], a, b)
    M = np.where(swap[:, None], M1[:, Ps], M0[:, P])
    ok = np.where(swap, ok1, ok0)
    w0, den0 = _incident_ray_paper(C, M, a, b)
    w1, den1 = _incident_ray_paper(C[Ps], M[:, Ps], a, b)
    w = np.where((den1 > den0)[:, None], w1[:, Ps], w0)
    ok &= (M[:, 0] ** 2 + M[:, 1] ** 2 <= rim * rim) & np.all(np.isfinite(w), axis=-1)
    return M, w, ok


# -- section 3.2: Tsai's single-view coplanar calibration from the rim ring ------------
def _ring_residuals(x, P, q, cx, cy, focal_px, aspect, distortion):
    """Eq. 9 in pixels: ``f (m_d (1 + kappa |m_d|^2) - m)``, ``m_d = (q - c) / f``, ``m`` the point's ideal image.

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
    ``f``, ``T_z`` and ``kappa`` (solved by SVD, so that no ``T_y`` near 0, which a
    ring centred on the axis has, is divided by); the scale from the 2x2
    block's largest singular value (a rotation's upper-left 2x2 block has
    singular values 1 and ``|r33|``), its sign from the points' being in front;
    (2) the rotation's third column from orthonormality, up to the tilt's
    sign; (3) for each sign, ``f`` and ``T_z`` (or ``T_z`` alone) by linear least
    squares, ``kappa = 0``, kept where ``f, T_z > 0``; (4) Levenberg-Marquardt on
    eq. 9 over the pose, ``kappa`` (if ``distortion``) and ``f`` (if free) from
    each kept candidate; the lower cost wins. Near fronto-parallel
    ``r13, r23 = sqrt(1 - ...)`` are roots of small numbers: (1)-(2) give the
    tilt poorly (and its sign not at all) and (4) recovers it from the
    perspective. Where (3) cannot tell ``f`` from ``T_z`` (a ring seen along its
    axis: only ``f / T_z`` is observed) ``cond_f_tz`` is large; ``kappa`` on points
    of one circle, imaged at nearly one radius, trades against ``T_z`` too.
    """
    from scipy.optimize import least_squares

    P = np.asarray(P_base, dtype=float).reshape(-1, 3)
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    if len(P) < 6:
        raise CalibrationFailed(f"tsai: {len(P)} ring points, need 6")
    if np.abs(P[:, 2]).max() > 1e-12:
        raise CalibrationFailed("tsai: the coplanar method needs points on z = 0")
    cx, cy = principal_point
    X = q[:, 0] - cx
    Y = (q[:, 1] - cy) * (aspect if focal_px is None else focal_px[0] / focal_px[1])  # in fx units
    x, y = P[:, 0], P[:, 1]
    # (1) radial alignment: X (r21 x + r22 y + Ty) - Y (r11 x + r12 y + Tx) = 0
    A = np.stack([-Y * x, -Y * y, -Y, X * x, X * y, X], axis=1)
    sv = np.linalg.svd(A / np.linalg.norm(A, axis=1, keepdims=True), full_matrices=False)
    v = sv[2][-1]
    C = np.array([[v[0], v[1]], [v[3], v[4]]])
    s_C = np.linalg.svd(C, compute_uv=False)
    v = v / s_C[0]
    far = np.argmax(X**2 + Y**2)
    if (v[0] * x[far] + v[1] * y[far] + v[2]) * X[far] + (v[3] * x[far] + v[4] * y[far] + v[5]) * Y[far] < 0:
        v = -v
    r11, r12, Tx, r21, r22, Ty = v
    # (2) the third column from orthonormality (rows 1 and 2 orthogonal)
    r13 = np.sqrt(max(0.0, 1.0 - r11**2 - r12**2))
    r23 = np.sqrt(max(0.0, 1.0 - r21**2 - r22**2))
    if r11 * r21 + r12 * r22 > 0:
        r23 = -r23
    candidates = []
    for sign in (1.0, -1.0):  # the tilt's sign: (1)-(2) cannot tell; keep both and let (4) choose
        row1 = np.array([r11, r12, sign * r13])
        row2 = np.array([r21, r22, sign * r23])
        row2 -= row1 * (row1 @ row2) / (row1 @ row1)  # orthogonalise (noise), keep row 1
        U, _, Vt = np.linalg.svd(np.stack([row1, row2, np.cross(row1, row2)]))
        R = U @ Vt
        xc = R[0, 0] * x + R[0, 1] * y + Tx
        yc = R[1, 0] * x + R[1, 1] * y + Ty
        w = R[2, 0] * x + R[2, 1] * y
        # (3) X (w + Tz) = f xc, Y (w + Tz) = f yc
        if focal_px is None:
            M = np.concatenate([np.stack([xc, -X], 1), np.stack([yc, -Y], 1)])
            f, Tz = np.linalg.lstsq(M, np.concatenate([X * w, Y * w]), rcond=None)[0]
            cond = float(np.linalg.cond(M / np.linalg.norm(M, axis=0)))
        else:
            f = float(focal_px[0])
            Tz = float(np.sum(X * (f * xc - X * w) + Y * (f * yc - Y * w)) / np.sum(X * X + Y * Y))
            cond = np.nan
        if f > 0 and Tz > 0:
            candidates.append({"R": R, "T": np.array([Tx, Ty, Tz]), "f": float(f), "cond_f_tz": cond})
    if not candidates:
        raise CalibrationFailed("tsai: no solution with the plane in front of the camera")
    # (4) Levenberg-Marquardt on eq. 9 from each candidate
    focal = None if focal_px is None else (float(focal_px[0]), float(focal_px[1]))
    best = None
    for cand in candidates:
        x0 = np.concatenate([matrix_to_rotvec(cand["R"]), cand["T"], [0.0] if distortion else [],
                             [cand["f"]] if focal is None else []])
        res = least_squares(_ring_residuals, x0, args=(P, q, cx, cy, focal, aspect, distortion), method="lm",
                            x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=1000)
        if best is None or res.cost < best[1].cost:
            best = (cand, res)
    cand, res = best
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


def ring_start_params(cls, tsai: dict, a: float, b: float, rim: float, cx: float, cy: float) -> np.ndarray:
    """The model's parameters from the ring's pose (their sec. 3.3, eqs. 10-11).

    ``p_cam = R p_base + T`` and ``p_mirror = p_base + (0, 0, d)``, ``d = b + h - c``:
    the camera's rotation in the mirror frame is ``R^T`` and its centre
    ``-R^T T + (0, 0, d)``; the model's ``t`` is that centre's offset from the
    outer focus ``(0, 0, -2c)`` (no sign reversal of single angles, as their
    eq. 11 approximates).
    """
    c = np.hypot(a, b)
    d = -c + b * np.sqrt(1.0 + rim * rim / (a * a))
    R_mirror_cam = tsai["R"].T
    t = -R_mirror_cam @ tsai["T"] + np.array([0.0, 0.0, d + 2.0 * c])
    params = np.zeros(len(cls.param_names))
    params[:8] = [tsai["fx"], tsai["fy"], cx, cy, tsai["kappa"], a, b, rim]
    params[8:11] = matrix_to_rotvec(R_mirror_cam)
    params[11:14] = t
    return params


def ring_pixels(cls, params, P_base) -> np.ndarray:
    """Pixels ``(K, 2)`` of ring points ``P_base (K, 3)`` (base frame) seen directly by the model's camera."""
    params = np.asarray(params, dtype=float)
    fx, fy, cx, cy, kappa, a, b, rim = params[:8]
    R, _, C = cls._camera(params)
    d = -np.hypot(a, b) + b * np.sqrt(1.0 + rim * rim / (a * a))
    pc = (np.asarray(P_base, dtype=float) + np.array([0.0, 0.0, d]) - C) @ R
    md, _ = cls._distort(pc[:, :2] / pc[:, 2:3], kappa)
    return np.stack([fx * md[:, 0] + cx, fy * md[:, 1] + cy], axis=-1)


def ring_gauge(cls, params, poses, ring) -> tuple[np.ndarray, list, dict]:
    """The turn about the mirror axis that the boards cannot see, from the ring: ``(params, poses, record)``.

    Turning the camera and every board about the axis changes no board pixel
    (:meth:`~omnibench.methods.models.hyperbolic_noncentral.HyperbolicNonCentralModel.rotate_about_axis`)
    but turns the ring's image: the angle minimising the ring's reprojection
    error is applied to the camera and, as ``Rz @ T``, to every board pose (a
    turn about z is the same in the mirror frame and in the model frame,
    which only reverses z).
    """
    from scipy.optimize import minimize_scalar

    from omnibench.conventions import make_T

    def cost(alpha):
        q = ring_pixels(cls, cls.rotate_about_axis(params, alpha), ring.object_points)
        return float(np.sum((q - ring.image_points) ** 2))

    before = np.sqrt(cost(0.0) / max(len(ring), 1))
    alpha = float(minimize_scalar(cost, bounds=(-0.3, 0.3), method="bounded", options={"xatol": 1e-10}).x)
    Rz = make_T(rotvec_to_matrix([0.0, 0.0, alpha]), [0.0, 0.0, 0.0])
    out = cls.rotate_about_axis(params, alpha)
    record = {"turn_rad": alpha, "ring_rms_px_before": float(before),
              "ring_rms_px": float(np.sqrt(cost(alpha) / max(len(ring), 1)))}
    return out, [Rz @ T for T in poses], record


class RingAndBoardsProblem(ReprojectionProblem):
    """The boards' reprojection error through the exact reflection plus the ring's, seen directly.

    Not the paper's (its second stage uses the boards alone): the ring's
    points pin the camera's pose relative to the mirror, which the boards see
    only through the reflection (where a tilt of the camera trades against
    the principal point). Rows: the boards' corners, then the ring's points
    (pixels, equal weights); the ring's Jacobian by central differences.
    """

    def __init__(self, model, views, params, free, poses, ring):
        super().__init__(model, views, params, free, poses)
        self.ring = ring

    def _ring_residuals(self, params):
        return (ring_pixels(self.model, params, self.ring.object_points) - self.ring.image_points).ravel()

    def residuals(self, x):
        return np.concatenate([super().residuals(x), self._ring_residuals(self.unpack(x)[0])])

    def jacobian(self, x):
        import scipy.sparse as sp

        params, _ = self.unpack(x)
        J = np.zeros((2 * len(self.ring), len(x)))
        for k, j in enumerate(np.flatnonzero(self.free)):
            h = 1e-6 * max(abs(params[j]), 1e-3)
            lo, hi = params.copy(), params.copy()
            lo[j] -= h
            hi[j] += h
            J[:, k] = (self._ring_residuals(hi) - self._ring_residuals(lo)) / (2 * h)
        return sp.vstack([super().jacobian(x), sp.csr_matrix(J)]).tocsr()


# -- section 5: unwarping onto perspective view planes --------------------------------
def view_plane(centre, normal, up, width_m: float, height_m: float, shape: tuple[int, int]) -> np.ndarray:
    """World points ``(rows, cols, 3)`` of a rectangular view plane, one per output pixel.

    ``centre`` the plane's centre, ``normal`` its normal (the side facing the
    camera does not matter), ``up`` a direction for the output's rows (minus
    image ``v``); metres, in the calibration's frame.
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
    """Sec. 5.1's top view ``R_T``: a square parallel to the mirror base, ``distance_m`` below it.

    In the model frame of a hyperbolic calibration (the mirror frame with z
    reversed) the scene below the mirror is at ``+z``.
    """
    return view_plane([0.0, 0.0, distance_m], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], size_m * shape[1] / shape[0],
                      size_m, shape)


def side_view(azimuth_rad: float, distance_m: float = np.sqrt(2.0), width_m: float = 2.0 * np.sqrt(2.0),
              height_m: float = 2.0, shape=(240, 320)) -> np.ndarray:
    """Sec. 5.1's side views: a vertical plane (parallel to the mirror axis) at ``distance_m`` from it."""
    d = np.array([np.cos(azimuth_rad), np.sin(azimuth_rad), 0.0])
    return view_plane(distance_m * d, d, [0.0, 0.0, -1.0], width_m, height_m, shape)


def unwarp(calibration, image: np.ndarray, plane_points: np.ndarray):
    """Resample ``image`` onto view-plane points ``(rows, cols, 3)``: ``(view, valid)``.

    Each plane point is projected through ``calibration`` (central or not:
    the point, not a direction, is projected, as the paper's unwarping needs
    for a non-central camera) and the image is sampled bilinearly there.
    """
    import cv2

    q, valid = calibration.project(plane_points)
    H, W = image.shape[:2]
    valid &= (q[..., 0] >= -0.5) & (q[..., 0] <= W - 0.5) & (q[..., 1] >= -0.5) & (q[..., 1] <= H - 0.5)
    maps = np.where(valid[..., None], q, -1.0).astype(np.float32)
    view = cv2.remap(image, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return view, valid


# -- the method ---------------------------------------------------------------------
@METHODS.register("jeng-tsai-2008")
class JengTsai2008:
    """Jeng and Tsai 2008: known hyperbolic mirror, camera pose and intrinsics by the exact reflection."""

    name = "jeng-tsai-2008"
    model = "hyperbolic-noncentral"
    description = ("Jeng-Tsai 2008: known hyperbolic mirror, camera pose from the rim ring (Tsai) refined through "
                   "the exact reflection (non-central; central-fit start without a ring, kappa fixed at 0)")
    solver = "Levenberg-Marquardt through the exact reflection"  # for the report's method table
    needs: tuple[str, ...] = ("mirror_shape",)
    min_views = 3
    version = "3"  # the cache key: 2 = the rim-ring start and the ring in the refinement; 3 = starts judged on 4 boards

    def __init__(self, distortion: bool = False, max_nfev: int = 200, start: str = "auto",
                 ring_in_refinement: bool = True):
        if start not in STARTS:
            raise ConfigError(f"{self.name}: start {start!r}; valid: {', '.join(STARTS)}", "start")
        self.distortion = bool(distortion)
        self.max_nfev = int(max_nfev)
        self.start = start
        self.ring_in_refinement = bool(ring_in_refinement)

    @staticmethod
    def priors_unusable(priors: dict) -> str | None:
        """The runner's skip reason where the mirror is known but is not a hyperboloid."""
        kind = (priors.get("mirror_shape") or {}).get("kind")
        return None if kind == "hyperboloid" else f"needs a hyperboloidal mirror_shape, the rig's mirror is a {kind}"

    def calibrate(self, observations: Observations) -> Calibration:
        t_start = time.perf_counter()
        shape = observations.priors.get("mirror_shape")
        if not shape:
            raise CalibrationFailed(f"{self.name}: needs the mirror_shape prior")
        if shape.get("kind") != "hyperboloid":
            raise CalibrationFailed(f"{self.name}: the mirror is a {shape.get('kind')!r}, not a hyperboloid")
        a, b, rim = float(shape["a"]), float(shape["b"]), float(shape["rim_radius"])
        views, skipped = split_views(observations, _MIN_POINTS_PER_VIEW)
        if len(views) < self.min_views:
            raise CalibrationFailed(f"{self.name}: {len(views)} usable views, need {self.min_views}")
        cls = MODELS.get(self.model)
        info = {"views_dropped": list(skipped), "mirror_shape": {"a": a, "b": b, "rim_radius": rim},
                "distortion": "free" if self.distortion else "fixed at 0 (omnibench's rigs have none)",
                "gauge": "rz fixed at its start: the turn about the mirror axis is not observable on the boards"}
        # the central (unified-model) fit: the fallback start, and the focal length for the ring's
        t0 = time.perf_counter()
        try:
            central = Gasparini2009(tilt=False).calibrate(observations.subset([v.view for v in views]))
        except CalibrationFailed as e:
            # without it the ring alone can start (f from the ring); without a ring this is the end
            if observations.rim_ring is None or self.start == "central":
                raise CalibrationFailed(f"{self.name}: the central fit failed ({e.reason})") from None
            central = None
            info["central_fit"] = {"failed": e.reason, "seconds": time.perf_counter() - t0}
        if central is not None:
            u = central.params
            info["central_fit"] = {"params": {k: u[k] for k in ("fx", "fy", "cx", "cy", "xi")},
                                   "rmse_train_px": central.info["rmse_train_px"],
                                   "seconds": time.perf_counter() - t0, "mirror_xi": cls.ucm_equivalent(a, b)[0]}
            central_params = cls.from_ucm(u["fx"], u["fy"], u["cx"], u["cy"], u["xi"], a, b, rim)
            central_poses = [central.T_cam_target[v.view] for v in views]
        else:  # no central poses: the ring's start poses every board from its bearings
            central_params = None
            central_poses = [None for _ in views]
        names = cls.param_names
        free = np.array([n in ("fx", "fy", "cx", "cy", "rx", "ry", "tx", "ty", "tz") or
                         (n == "kappa" and self.distortion) for n in names])
        ring = (self._ring_start(cls, observations, central_params, a, b, rim, info, views, central_poses)
                if self.start != "central" else None)
        if ring is not None:
            ring, poses = ring  # the ring gives the camera; each board was posed through the exact model
            try:
                params, poses = self._refine(cls, views, ring, free, poses, observations.rim_ring, info)
            except CalibrationFailed as e:
                if self.start == "rim-ring":
                    raise
                info["ring_start_failed"] = f"the refinement from the rim-ring start failed ({e})"
                info.pop("stages", None)
                ring = None
        if ring is None:
            if central_params is None:
                raise CalibrationFailed(f"{self.name}: the central fit failed ({info['central_fit']['failed']}) "
                                        f"and so did the rim-ring start ({info.get('ring_start_failed')})")
            info["start"] = ("central fit (gasparini-2009, unified model): " +
                             ("asked for" if self.start == "central" else info.pop("ring_start_failed")))
            poses = self._pose_views(cls, central_params, views, central_poses)
            params, poses = self._refine(cls, views, central_params, free, poses, None, info)
        info["seconds"] = time.perf_counter() - t_start
        cal = Calibration(method=self.name, model=self.model, params=cls.params_to_dict(params),
                          T_cam_target={v.view: T for v, T in zip(views, poses)},
                          views_used=[v.view for v in views], info=info)
        cal.info["rmse_train_px"], cal.info["corners_outside_domain"] = training_rmse(cal, observations)
        return cal

    def _refine(self, cls, views, params, free, poses, ring, info):
        """The second stage: the boards through the exact reflection (and the ring, if asked and given)."""
        if ring is not None and self.ring_in_refinement:
            free = free | (np.array(cls.param_names) == "rz")  # the ring's marks see the turn about the axis
            problem = RingAndBoardsProblem(cls, views, params, free, poses, ring)
            x = solve(problem, "exact reflection + rim ring", info, self.name, max_nfev=self.max_nfev, solver="lm")
            if not problem.valid(x).all():
                raise CalibrationFailed(f"{self.name}: corners left the {cls.name} domain at the solution")
            params, pose_vecs = problem.unpack(x)
            info["gauge"] = "rz free: the ring's marks fix the turn about the mirror axis"
            info["ring_rms_px"] = float(np.sqrt(np.mean(problem._ring_residuals(params) ** 2)))
            return params, [pose_matrix(pv) for pv in pose_vecs]
        params, poses = refine(cls, views, params, free, poses, "exact reflection", info, self.name,
                               max_nfev=self.max_nfev)
        if ring is not None:  # the one angle the boards do not see, from the ring again
            params, poses, info["ring_gauge"] = ring_gauge(cls, params, poses, ring)
            info["gauge"] = "rz held in the refinement, then turned to fit the ring (ring_gauge)"
        return params, poses

    def _ring_start(self, cls, observations, central_params, a, b, rim, info, views, central_poses):
        """The paper's start (sec. 3.2-3.3) from the rim ring: ``(params, board poses)``, or None with
        ``info["ring_start_failed"]``.

        Tsai's coplanar method with ``f`` known, as the paper assumes: here the
        focal length of the central fit (``f = f_u (b^2 + c^2) / a^2``), since a
        ring seen along its axis cannot give ``f`` and ``T_z`` apart (measured:
        ``tests/test_rim_ring.py``); the principal point at the image centre
        (their ``C_x = w / 2``, in OpenCV pixel centres ``(w - 1) / 2``).
        The central fit's ``f`` is biased where the camera is far from aligned,
        so Tsai's method also runs with ``f`` free (square pixels); of the two
        starts, each with every board posed through the exact model, the one
        whose boards and ring reproject closer is kept (``info["ring_focal"]``).
        A statistical test on the ring alone chose wrongly: with the principal
        point held at the image centre the ring's own ``f`` absorbs that error
        (measured: 147 px instead of 780 at 0.5 px on the central rig, preferred
        by a likelihood-ratio test at 99.9 %).
        """
        ring = observations.rim_ring
        if ring is None:
            if self.start == "rim-ring":
                raise CalibrationFailed(f"{self.name}: start 'rim-ring' but the observations have no rim ring")
            info["ring_start_failed"] = "no rim ring observed (the dataset has none)"
            return None
        if len(ring) < _MIN_RING_POINTS:
            if self.start == "rim-ring":
                raise CalibrationFailed(f"{self.name}: {len(ring)} rim-ring points, need {_MIN_RING_POINTS}")
            info["ring_start_failed"] = f"{len(ring)} rim-ring points observed, need {_MIN_RING_POINTS}"
            return None
        w, h = observations.image_size
        pp = (0.5 * (w - 1), 0.5 * (h - 1))
        t0 = time.perf_counter()
        tsai = None
        if central_params is not None:
            focal = (float(central_params[0]), float(central_params[1]))
            try:
                tsai = tsai_coplanar(ring.object_points, ring.image_points, pp, focal, distortion=self.distortion)
            except CalibrationFailed as e:
                if self.start == "rim-ring":
                    raise
                info["ring_start_failed"] = f"Tsai's coplanar method failed on the rim ring ({e})"
                return None
        # f free too, with square pixels (their S_x = w_i / w_s, S_y = h_i / h_s: the sensor's data):
        # a ring tilted about an image axis gives one focal length, not two
        try:
            free = tsai_coplanar(ring.object_points, ring.image_points, pp, None, aspect=1.0,
                                 distortion=self.distortion)
        except CalibrationFailed:
            free = None
        choice = {"central_f_px": float(central_params[0]) if central_params is not None else None}
        # the candidates are compared on a few boards (posing through the exact model is the cost of
        # this step), the winner's boards are all posed afterwards
        judge = np.unique(np.linspace(0, len(views) - 1, min(len(views), _START_JUDGE_VIEWS)).round().astype(int))
        j_views, j_poses = [views[i] for i in judge], [central_poses[i] for i in judge]
        candidates = [(s_, c_) for s_, c_ in (("the central fit", tsai), ("the ring", free))
                      if c_ is not None and c_["fx"] > 0]
        best = None
        for source, cand in candidates:
            p = ring_start_params(cls, cand, a, b, rim, *pp)
            try:
                if len(candidates) > 1 and len(judge) < len(views):
                    cost = self._start_cost(cls, p, j_views, self._pose_views(cls, p, j_views, j_poses, always=True),
                                            ring)
                    poses = None
                else:
                    poses = self._pose_views(cls, p, views, central_poses, always=True)
                    cost = self._start_cost(cls, p, views, poses, ring)
            except CalibrationFailed:  # a board this start cannot pose
                poses, cost = None, float("inf")
            choice["ring_f_px" if source == "the ring" else "central_cost_px2"] = (
                cand["fx"] if source == "the ring" else cost)
            if source == "the ring":
                choice["ring_cost_px2"] = cost
            if best is None or cost < best[0]:
                best = (cost, source, cand, p, poses)
        info["ring_focal"] = choice
        if best is None or not np.isfinite(best[0]):
            if self.start == "rim-ring":
                raise CalibrationFailed(f"{self.name}: no rim-ring start reprojects the boards")
            info["ring_start_failed"] = "no rim-ring start reprojects every board corner"
            return None
        _, source, tsai, params, poses = best
        if poses is None:
            try:
                poses = self._pose_views(cls, params, views, central_poses, always=True)
            except CalibrationFailed as e:
                if self.start == "rim-ring":
                    raise
                info["ring_start_failed"] = f"a board could not be posed from the rim-ring start ({e.reason})"
                return None
        info["start"] = (f"rim-ring: Tsai's coplanar method on {len(ring)} of {ring.marks} ring points "
                         f"(f from {source}, principal point at the image centre, kappa "
                         f"{'free' if self.distortion else 'fixed at 0'})")
        info["ring_start"] = {"params": cls.params_to_dict(params), "rms_px": tsai["rms_px"], "nfev": tsai["nfev"],
                              "points": len(ring), "seconds": time.perf_counter() - t0,
                              "R_cam_base": tsai["R"].tolist(), "T_cam_base_m": tsai["T"].tolist()}
        return params, poses

    def _start_cost(self, cls, params, views, poses, ring) -> float:
        """Sum of squared pixel residuals of the boards and the ring at a start (inf off the domain)."""
        cal = Calibration(method=self.name, model=self.model, params=cls.params_to_dict(params))
        total = float(np.sum((ring_pixels(cls, params, ring.object_points) - ring.image_points) ** 2))
        for v, T in zip(views, poses):
            q, ok = cal.project(v.object_points @ T[:3, :3].T + T[:3, 3])
            if not ok.all():
                return float("inf")
            total += float(np.sum((q - v.image_points) ** 2))
        return total if np.isfinite(total) else float("inf")

    def _pose_views(self, cls, params, views, poses, always: bool = False):
        from .pose import solve_pose

        cal = Calibration(method=self.name, model=self.model, params=cls.params_to_dict(params))
        out = []
        for v, T in zip(views, poses):  # T None: no prior pose, a linear one from the bearings
            if T is not None and not always and cal.project(v.object_points @ T[:3, :3].T + T[:3, 3])[1].all():
                out.append(T)
                continue
            try:
                out.append(solve_pose(cal, v.object_points, v.image_points, T_init=T))
            except CalibrationFailed:
                if T is None:
                    raise
                out.append(T)
        return out


__all__ = ["JengTsai2008", "RingAndBoardsProblem", "STARTS", "back_project_paper", "ring_gauge", "ring_pixels",
           "ring_start_params", "tsai_coplanar", "view_plane", "top_view", "side_view", "unwarp"]
