"""``scaramuzza-2006``: OCamCalib's calibration of the Taylor polynomial model.

Scaramuzza, Martinelli and Siegwart, IROS 2006 / ICVS 2006 (Caron eq.
3.18-3.20). The model is :class:`~omnibench.methods.models.scaramuzza.ScaramuzzaModel`:
a pixel at offset ``(u', v')`` from the centre sees the ray ``(u', v', P(rho'))``.
For a board point ``X = (X, Y, 0)`` seen from pose ``[r1 r2 r3 | t]``,
``lambda (u', v', P(rho')) = X r1 + Y r2 + t``; the cross product with the ray
gives three equations, and:

1. **extrinsics, linearly** (per view): the third one, ``u' (r21 X + r22 Y + t2) -
   v' (r11 X + r12 Y + t1) = 0``, is free of ``P``: a homogeneous system in
   ``(r11, r12, r21, r22, t1, t2)`` (SVD). ``r31, r32`` and the scale follow from
   ``|r1| = |r2|``, ``r1 . r2 = 0`` (a biquadratic, two solutions that differ by
   the sign of ``(r31, r32)``);
2. **polynomial and t3, linearly** (all views together): the first two
   equations, ``A P(rho') - v' t3 = B`` and ``C P(rho') - u' t3 = D``, are linear
   in ``a0, a2..aN`` (``a1 = 0``) and the ``t3`` of every view. Of the two
   solutions of step 1 the one with ``a0 > 0`` (our ``z`` looks forward) is kept,
   and the pose's overall sign puts the board in front of its rays;
3. **centre search**: steps 1-2 assume the centre; OCamCalib repeats them on a
   grid of centres and keeps the one with the smallest reprojection error.
   Here: a 5 x 5 grid (half-width 10 % of the smaller image side), shrunk by
   half around the best centre four times;
4. **non-linear refinement** of ``fx fy cx cy a2..aN`` and every pose on the
   reprojection error (Levenberg-Marquardt, analytic Jacobian, the poses
   eliminated by the Schur complement: the ``schur-lm`` solver of
   :mod:`~omnibench.methods.lsq`).

Steps 1-3 assume square pixels (``fx = fy``, as OCamCalib's start does); step 4
frees them. The linear algebra runs in pixels divided by half the image
diagonal, so that ``rho'^N`` stays near 1. ``degree`` (2..6, default 4) is the
polynomial's; coefficients above it stay 0.

One departure: steps 1-3 use the degree ``min(N, 3)``, and step 4 refines at
that degree first, then with every term of degree ``N``. With noise the
linear estimate of a higher degree is unstable: at 0.5 px on the central
hyperbolic rig, degree 4 gave 16 px RMSE at the true centre and put the best
grid centre 100 px off; degree 3 finds the centre within 5 px.
"""

from __future__ import annotations

import time

import numpy as np

from omnibench.conventions import make_T
from omnibench.errors import CalibrationFailed
from omnibench.observations import Observations

from . import METHODS
from .base import Calibration, Method
from .models import MODELS
from .models.scaramuzza import MAX_DEGREE
from .lsq import OUT_OF_DOMAIN_PX, refine

_MIN_POINTS_PER_VIEW = 6
_GRID = 5
_GRID_LEVELS = 5
_GRID_HALF_WIDTH = 0.10  # of the smaller image side
# the linear start and the centre search stop at this degree (see the module docstring)
_LINEAR_DEGREE = 3
# the named solver (methods/lsq/solvers.py) of the refinement, pinned
REFINE_SOLVER = "schur-lm"


class _Stacked:
    """The corners of all views in one array, with per-view sums (``np.add.reduceat``)."""

    def __init__(self, views):
        self.X = np.concatenate([v.object_points for v in views])
        self.q = np.concatenate([v.image_points for v in views])
        counts = np.array([len(v) for v in views])
        self.view = np.repeat(np.arange(len(views)), counts)
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self.n_views = len(views)

    def sums(self, a):
        """Per-view sums of ``a (M, ...)`` -> ``(V, ...)``."""
        return np.add.reduceat(a, self.starts, axis=0)


def linear_fit(data: _Stacked, centre, scale, degree):
    """Steps 1-2 for a given centre: ``(poly (degree,), poses [4x4])``, or None.

    ``poly`` = ``(a0, a2, ..., aN)`` with ``rho'`` in pixels / ``scale``. All
    views at once: per-view normal equations, summed with ``reduceat``.
    """
    X, vi = data.X, data.view
    d = (data.q - centre) / scale
    u, v = d[:, 0], d[:, 1]
    # step 1: u' (r21 X + r22 Y + t2) - v' (r11 X + r12 Y + t1) = 0, smallest eigenvector per view
    A1 = np.stack([-v * X[:, 0], -v * X[:, 1], u * X[:, 0], u * X[:, 1], -v, u], axis=1)
    G = data.sums(A1[:, :, None] * A1[:, None, :])
    h = np.linalg.eigh(G)[1][:, :, 0]
    r11, r12, r21, r22, t1, t2 = h.T
    a = (r12 * r12 + r22 * r22) - (r11 * r11 + r21 * r21)  # r31^2 - r32^2
    b = -(r11 * r12 + r21 * r22)  # r31 r32
    s = np.sqrt(a * a + 4.0 * b * b)
    r31 = np.sqrt(np.maximum(0.5 * (a + s), 0.0))
    r32 = np.sqrt(np.maximum(0.5 * (s - a), 0.0)) * np.where(b >= 0, 1.0, -1.0)
    with np.errstate(divide="ignore"):
        k = 1.0 / np.sqrt(r11 * r11 + r21 * r21 + r31 * r31)
    if not np.all(np.isfinite(k)):
        return None
    R12 = k[:, None, None] * np.stack([np.stack([r11, r12], -1), np.stack([r21, r22], -1),
                                       np.stack([r31, r32], -1)], axis=1)  # (V, 3, 2)
    t12 = k[:, None] * np.stack([t1, t2], axis=1)
    # step 2, per corner: A P(rho') - v' t3 = v' w and C P(rho') - u' t3 = u' w,
    # A = r21 X + r22 Y + t2, C = r11 X + r12 Y + t1, w = r31 X + r32 Y
    Rp = R12[vi]
    Cc = np.einsum("nj,nj->n", X[:, :2], Rp[:, 0]) + t12[vi, 0]
    Ac = np.einsum("nj,nj->n", X[:, :2], Rp[:, 1]) + t12[vi, 1]
    w = np.einsum("nj,nj->n", X[:, :2], Rp[:, 2])
    rho = np.hypot(u, v)
    powers = np.stack([np.ones_like(rho)] + [rho**j for j in range(2, degree + 1)], axis=1)
    rows1 = np.concatenate([Ac[:, None] * powers, -v[:, None]], axis=1)
    rows2 = np.concatenate([Cc[:, None] * powers, -u[:, None]], axis=1)
    rhs1, rhs2 = v * w, u * w
    # the other solution of step 1 negates (r31, r32), hence w and the solution of
    # step 2: view by view, keep the one with a0 > 0
    N = data.sums(rows1[:, :, None] * rows1[:, None, :] + rows2[:, :, None] * rows2[:, None, :])
    y = data.sums(rows1 * rhs1[:, None] + rows2 * rhs2[:, None])
    try:
        a0 = np.linalg.solve(N, y[..., None])[:, 0, 0]
    except np.linalg.LinAlgError:
        return None
    flip = np.where(a0 < 0, -1.0, 1.0)
    R12 = R12 * np.stack([np.ones_like(flip), np.ones_like(flip), flip], axis=1)[:, :, None]
    rhs1, rhs2 = rhs1 * flip[vi], rhs2 * flip[vi]
    # all views together: the polynomial (shared) and t3 (one per view)
    V, n_p = data.n_views, degree
    P1, P2 = rows1[:, :n_p], rows2[:, :n_p]
    Nfull = np.zeros((n_p + V, n_p + V))
    Nfull[:n_p, :n_p] = P1.T @ P1 + P2.T @ P2
    Npt = data.sums(P1 * rows1[:, n_p:] + P2 * rows2[:, n_p:]).T  # (n_p, V)
    Nfull[:n_p, n_p:], Nfull[n_p:, :n_p] = Npt, Npt.T
    Nfull[np.arange(n_p, n_p + V), np.arange(n_p, n_p + V)] = data.sums(u * u + v * v)
    yfull = np.concatenate([P1.T @ rhs1 + P2.T @ rhs2, data.sums(-v * rhs1 - u * rhs2)])
    col = np.sqrt(np.diag(Nfull))
    col[col == 0] = 1.0
    try:
        sol = np.linalg.solve(Nfull / np.outer(col, col), yfull / col) / col
    except np.linalg.LinAlgError:
        return None
    poly, t3 = sol[:n_p], sol[n_p:]
    if not poly[0] > 0:
        return None
    r1, r2 = R12[:, :, 0], R12[:, :, 1]
    U, _, Vt = np.linalg.svd(np.stack([r1, r2, np.cross(r1, r2)], axis=2))
    R = U @ Vt
    t = np.concatenate([t12, t3[:, None]], axis=1)
    # the pose's overall sign: board points along (not against) their rays
    ray = np.concatenate([d, (powers @ poly)[:, None]], axis=1)
    p = np.einsum("nij,nj->ni", R[vi], X) + t[vi]
    sign = np.where(data.sums(np.einsum("ij,ij->i", p, ray)) < 0, -1.0, 1.0)
    R = R * np.stack([sign, sign, np.ones_like(sign)], axis=1)[:, None, :]  # r1, r2 -> -r1, -r2
    t = t * sign[:, None]
    return poly, [make_T(Ri, ti) for Ri, ti in zip(R, t)]


def params_from_poly(poly, centre, scale, degree):
    """Model parameters ``fx fy cx cy a2..a6`` from the scaled-pixel polynomial ``(a0, a2..aN)``."""
    b0 = poly[0]
    a = np.zeros(MAX_DEGREE - 1)
    for j in range(1, degree):
        k = j + 1
        a[k - 2] = poly[j] * b0 ** (k - 1)
    f = scale * b0
    return np.concatenate([[f, f, centre[0], centre[1]], a])


def _score(model, data: _Stacked, params, poses) -> float:
    """Reprojection RMSE (px), corners outside the domain counted at ``OUT_OF_DOMAIN_PX``."""
    T = np.array(poses)[data.view]
    p = np.einsum("nij,nj->ni", T[:, :3, :3], data.X) + T[:, :3, 3]
    q, ok = model.project(params, p)
    e2 = np.where(ok, np.sum((q - data.q) ** 2, axis=1), OUT_OF_DOMAIN_PX**2)
    return float(np.sqrt(np.mean(np.minimum(e2, OUT_OF_DOMAIN_PX**2))))


@METHODS.register("scaramuzza-2006")
class Scaramuzza2006(Method):
    """OCamCalib: linear extrinsics and polynomial, centre search, non-linear refinement."""

    name = "scaramuzza-2006"
    model = "scaramuzza"
    description = "Scaramuzza 2006 (OCamCalib): Taylor polynomial, linear 2-step + centre search + refinement"
    solver = "linear least squares + centre search + Levenberg-Marquardt"

    def __init__(self, degree: int = 4, refine: bool = True, max_nfev: int = 200):
        if not 2 <= int(degree) <= MAX_DEGREE:
            raise ValueError(f"{self.name}: degree must be 2..{MAX_DEGREE}, got {degree}")
        self.degree = int(degree)
        self.refine = bool(refine)
        self.max_nfev = int(max_nfev)

    def centre_search(self, views, image_size):
        """Best ``(score_px, centre, params, poses)`` of the shrinking grid of centres."""
        W, H = image_size
        scale = 0.5 * float(np.hypot(W, H))
        degree = min(self.degree, _LINEAR_DEGREE)
        cls = MODELS.get(self.model)
        centre = np.array([(W - 1) / 2.0, (H - 1) / 2.0])
        half = _GRID_HALF_WIDTH * min(W, H)
        data = _Stacked(views)
        best = None
        offsets = np.linspace(-1.0, 1.0, _GRID)
        for _ in range(_GRID_LEVELS):
            for dx in offsets:
                for dy in offsets:
                    c = centre + half * np.array([dx, dy])
                    fit = linear_fit(data, c, scale, degree)
                    if fit is None:
                        continue
                    params = params_from_poly(fit[0], c, scale, degree)
                    s = _score(cls, data, params, fit[1])
                    if best is None or s < best[0]:
                        best = (s, c, params, fit[1])
            if best is None:
                raise CalibrationFailed(f"{self.name}: the linear estimate failed at every centre of the grid",
                                        stage="initialisation")
            centre = best[1]
            half *= 0.5
        return best

    def calibrate(self, observations: Observations) -> Calibration:
        t_start = time.perf_counter()
        views, skipped = self.usable_views(observations, _MIN_POINTS_PER_VIEW)
        cls = MODELS.get(self.model)
        info = {"degree": self.degree, "views_dropped": list(skipped)}
        t0 = time.perf_counter()
        score, centre, params, poses = self.centre_search(views, observations.image_size)
        info["linear"] = {"rmse_px": score, "centre": centre.tolist(), "params": cls.params_to_dict(params),
                          "seconds": time.perf_counter() - t0}
        if self.refine:
            # first at the linear start's degree, then with every term of the degree asked
            for degree in sorted({min(self.degree, _LINEAR_DEGREE), self.degree}):
                free = np.array([True] * 4 + [k <= degree for k in range(2, MAX_DEGREE + 1)])
                params, poses = refine(cls, views, params, free, poses, f"joint-degree-{degree}", info,
                                       self.name, REFINE_SOLVER, max_nfev=self.max_nfev)
        info["seconds"] = time.perf_counter() - t_start
        return self.result(observations, params, {v.view: T for v, T in zip(views, poses)}, info,
                           views_used=[v.view for v in views])


__all__ = ["Scaramuzza2006", "linear_fit", "params_from_poly"]
