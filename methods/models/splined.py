"""A splined stereographic model: mrcal's ``LENSMODEL_SPLINED_STEREOGRAPHIC``, re-implemented."""

from __future__ import annotations

import numpy as np

from . import MODELS
from ._core import normalised, unit
from .base import CalibrationExample, DomainExample, JointProjectionModel

_NEWTON_ITERS = 30
_NEWTON_TOL = 1e-12


def _basis(t):
    """Uniform cubic B-spline weights ``(..., 4)`` and their derivatives in ``t``."""
    t2, t3, s = t * t, t * t * t, 1.0 - t
    b = np.stack([s * s * s, 3 * t3 - 6 * t2 + 4, -3 * t3 + 3 * t2 + 3 * t + 1, t3], axis=-1) / 6.0
    db = np.stack([-3 * s * s, 9 * t2 - 12 * t, -9 * t2 + 6 * t + 3, 3 * t2], axis=-1) / 6.0
    return b, db


def _knot_names(nx: int, ny: int) -> tuple[str, ...]:
    return tuple(f"du{c}_{j}_{i}" for j in range(ny) for i in range(nx) for c in "xy")


@MODELS.register("splined")
class SplinedStereographicModel(JointProjectionModel):
    """Stereographic projection plus a cubic B-spline correction: mrcal's splined model.

    Parameters ``fx fy cx cy`` then, for every knot ``(j, i)`` (row-major,
    ``j`` along y), the correction ``dux_j_i duy_j_i`` at that knot (unitless).
    The knot grid is fixed by class attributes: ``NX x NY`` knots at spacing
    ``h = 4 tan(FOV_X_DEG / 4) / (NX - 3)``, centred on the axis. For
    ``p = (x, y, z)``::

        u = 2 (x, y) / (|p| + z)                 # stereographic, |u| = 2 tan(theta / 2)
        du = sum_ab B(u_x / h - i_a) B(u_y / h - j_b) C[j_b, i_a]   # 4 x 4 knots around u
        q = (fx (u_x + du_x) + cx, fy (u_y + du_y) + cy)

    with ``B`` the uniform cubic B-spline (not interpolating: at a knot the
    surface is ``(4 C + neighbours) / 6`` in each direction). This is exactly
    mrcal's ``LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=NX_Ny=NY_fov_x_deg=FOV_X_DEG``
    (same knots, intrinsics layout and extrapolation; ``tests/test_mrcal.py``
    compares the two). It is a generic central model, not a lens law: it can
    follow any smooth radially-asymmetric lens inside the knot grid, it knows
    nothing outside it, and the core ``fx fy cx cy`` is redundant with the
    spline (an affine correction is representable), so fits need the
    regularisation of :meth:`prior_residuals` (ours: smoothness plus a
    ridge; mrcal's own solver regularises differently).

    Valid domain: ``p`` not 0 and not on the backward axis, and ``u`` inside
    the region where the spline has all its knots: ``|u_x| <= (NX - 3) h / 2``
    (that is ``theta <= FOV_X_DEG / 2`` along x) and ``|u_y| <= (NY - 3) h / 2``.
    Outside it the edge polynomials are extrapolated (as mrcal does) but
    ``valid`` is False.

    Unprojection solves ``u + du(u) = (q - c) / f`` by Newton's method, then
    ``v = (4 u, 4 - |u|^2) / (4 + |u|^2)``; invalid unless it converges inside
    the domain with a positive Jacobian determinant.
    """

    name = "splined"
    ORDER = 3
    NX = 10
    NY = 10
    FOV_X_DEG = 240.0
    # regularisation weights, pixels per unit of du (see prior_residuals)
    SMOOTHNESS_PX = 3.0
    RIDGE_PX = 3.0
    _prior = None
    param_names = ("fx", "fy", "cx", "cy") + _knot_names(NX, NY)

    @classmethod
    def mrcal_lensmodel(cls) -> str:
        return (f"LENSMODEL_SPLINED_STEREOGRAPHIC_order={cls.ORDER}_Nx={cls.NX}_Ny={cls.NY}"
                f"_fov_x_deg={cls.FOV_X_DEG:g}")

    @classmethod
    def knot_spacing(cls) -> float:
        return 4.0 * np.tan(np.radians(cls.FOV_X_DEG) / 4.0) / (cls.NX - 3)

    @classmethod
    def knots(cls):
        """Knot positions along x ``(NX,)`` and y ``(NY,)`` in stereographic units."""
        h = cls.knot_spacing()
        return (np.arange(cls.NX) - (cls.NX - 1) / 2.0) * h, (np.arange(cls.NY) - (cls.NY - 1) / 2.0) * h

    @classmethod
    def _segment(cls, u, n):
        """Segment index (first of the 4 knots) and local coordinate along one axis."""
        h = cls.knot_spacing()
        s = u / h + (n - 1) / 2.0  # position in knot units
        i0 = np.clip(np.floor(np.where(np.isfinite(s), s, 0.0)), 1, n - 3).astype(int)
        return i0 - 1, s - i0

    @classmethod
    def _spline(cls, params, u_x, u_y, jac):
        C = np.asarray(params[4:], dtype=float).reshape(cls.NY, cls.NX, 2)
        i0, t_x = cls._segment(u_x, cls.NX)
        j0, t_y = cls._segment(u_y, cls.NY)
        bx, dbx = _basis(t_x)
        by, dby = _basis(t_y)
        a = np.arange(4)
        rows = (j0[..., None] + a)[..., :, None]
        cols = (i0[..., None] + a)[..., None, :]
        Cg = C[rows, cols]  # (..., 4 (y), 4 (x), 2)
        du = np.einsum("...b,...a,...bac->...c", by, bx, Cg)
        if not jac:
            return du, None, None, None
        h = cls.knot_spacing()
        d_du_d_ux = np.einsum("...b,...a,...bac->...c", by, dbx, Cg) / h
        d_du_d_uy = np.einsum("...b,...a,...bac->...c", dby, bx, Cg) / h
        d_du_d_u = np.stack([d_du_d_ux, d_du_d_uy], axis=-1)  # (..., 2 (component), 2 (u))
        weights = by[..., :, None] * bx[..., None, :]  # (..., 4, 4)
        index = 4 + 2 * (rows * cls.NX + cols)  # parameter index of component x
        return du, d_du_d_u, weights, index

    @classmethod
    def _in_domain(cls, u_x, u_y):
        h = cls.knot_spacing()
        with np.errstate(invalid="ignore"):
            return (np.abs(u_x) <= (cls.NX - 3) * h / 2.0 + 1e-12) & (np.abs(u_y) <= (cls.NY - 3) * h / 2.0 + 1e-12)

    relaxes_folds = False  # no folds to relax

    @classmethod
    def _project(cls, params, p, jac):
        params = np.asarray(params, dtype=float).reshape(len(cls.param_names))
        fx, fy, cx, cy = params[:4]
        p = np.asarray(p, dtype=float)
        d = np.linalg.norm(p, axis=-1)
        s = d + p[..., 2]
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(s) & (d > 0) & (s > 1e-12 * d)
        s = np.where(valid, s, 1.0)
        u_x, u_y = 2.0 * p[..., 0] / s, 2.0 * p[..., 1] / s
        u_x, u_y = np.where(valid, u_x, 0.0), np.where(valid, u_y, 0.0)
        valid &= cls._in_domain(u_x, u_y)
        du, d_du_d_u, weights, index = cls._spline(params, u_x, u_y, jac)
        w_x, w_y = u_x + du[..., 0], u_y + du[..., 1]
        q = np.stack([fx * w_x + cx, fy * w_y + cy], axis=-1)
        if not jac:
            return q, None, None, valid
        d_safe = np.where(valid, d, 1.0)
        d_s_d_p = p / d_safe[..., None]
        d_s_d_p[..., 2] += 1.0
        zero = np.zeros_like(s)
        d_u_d_p = np.stack([np.stack([2.0 / s, zero, zero], axis=-1), np.stack([zero, 2.0 / s, zero], axis=-1)], axis=-2)
        d_u_d_p -= (np.stack([u_x, u_y], axis=-1) / s[..., None])[..., None] * d_s_d_p[..., None, :]
        d_w_d_u = d_du_d_u + np.eye(2)
        f = np.array([fx, fy])[:, None]
        d_q_d_p = f * (d_w_d_u @ d_u_d_p)
        d_q_d_params = np.zeros(q.shape + (len(cls.param_names),))
        d_q_d_params[..., 0, 0], d_q_d_params[..., 1, 1] = w_x, w_y
        d_q_d_params[..., 0, 2], d_q_d_params[..., 1, 3] = 1.0, 1.0
        lead = np.indices(weights.shape[:-2])
        lead = tuple(ax[..., None, None] for ax in lead)
        d_q_d_params[lead + (0, index)] = fx * weights
        d_q_d_params[lead + (1, index + 1)] = fy * weights
        return q, d_q_d_p, d_q_d_params, valid

    @classmethod
    def unproject(cls, params, q):
        params = np.asarray(params, dtype=float).reshape(len(cls.param_names))
        m_x, m_y = normalised(params, q)
        ok = np.isfinite(m_x) & np.isfinite(m_y)
        m_x, m_y = np.where(ok, m_x, 0.0), np.where(ok, m_y, 0.0)
        u_x, u_y = m_x.copy(), m_y.copy()
        for _ in range(_NEWTON_ITERS):
            du, J, _, _ = cls._spline(params, u_x, u_y, jac=True)
            e_x, e_y = u_x + du[..., 0] - m_x, u_y + du[..., 1] - m_y
            a, b = 1.0 + J[..., 0, 0], J[..., 0, 1]
            c, d = J[..., 1, 0], 1.0 + J[..., 1, 1]
            det = a * d - b * c
            det = np.where(det == 0, np.nan, det)
            with np.errstate(invalid="ignore"):
                u_x = np.nan_to_num(u_x - (d * e_x - b * e_y) / det, nan=0.0)
                u_y = np.nan_to_num(u_y - (a * e_y - c * e_x) / det, nan=0.0)
        du, J, _, _ = cls._spline(params, u_x, u_y, jac=True)
        err = np.hypot(u_x + du[..., 0] - m_x, u_y + du[..., 1] - m_y)
        det = (1.0 + J[..., 0, 0]) * (1.0 + J[..., 1, 1]) - J[..., 0, 1] * J[..., 1, 0]
        ok &= (err <= _NEWTON_TOL * np.maximum(1.0, np.hypot(m_x, m_y))) & (det > 0) & cls._in_domain(u_x, u_y)
        r2 = u_x * u_x + u_y * u_y
        v = np.stack([4.0 * u_x, 4.0 * u_y, 4.0 - r2], axis=-1) / (4.0 + r2)[..., None]
        return unit(v, ok)

    @classmethod
    def _prior_matrix(cls) -> np.ndarray:
        """Rows of the regularisation: smoothness (second differences) and a ridge, in pixels."""
        if cls.__dict__.get("_prior") is None:
            n_c = 2 * cls.NX * cls.NY
            index = np.arange(n_c).reshape(cls.NY, cls.NX, 2)
            rows = []

            def add(terms):  # terms: [(index array, weight)]
                R = np.zeros((terms[0][0].size, n_c))
                for idx, w in terms:
                    R[np.arange(idx.size), idx.ravel()] += w
                rows.append(cls.SMOOTHNESS_PX * R)

            add([(index[:, :-2], 1.0), (index[:, 1:-1], -2.0), (index[:, 2:], 1.0)])   # d2/dx2
            add([(index[:-2], 1.0), (index[1:-1], -2.0), (index[2:], 1.0)])            # d2/dy2
            add([(index[1:, 1:], 1.0), (index[1:, :-1], -1.0), (index[:-1, 1:], -1.0), (index[:-1, :-1], 1.0)])
            rows.append(cls.RIDGE_PX * np.eye(n_c))
            R = np.concatenate(rows)
            cls._prior = np.concatenate([np.zeros((len(R), 4)), R], axis=1)
        return cls._prior

    @classmethod
    def prior_residuals(cls, params):
        """Smoothness and ridge residuals on the spline values (the core is free).

        ``SMOOTHNESS_PX`` times the second differences of the knot values along
        x, along y and across (a discrete thin-plate energy): knots that no
        corner constrains follow their neighbours smoothly instead of staying
        at 0. ``RIDGE_PX`` times the values themselves: it fixes what the
        smoothness leaves free, the affine part of the correction, which the
        core ``fx fy cx cy`` and a rotation of every pose about the axis can
        absorb (a gauge freedom). Both are small against the reprojection
        residuals where corners are (tens of corners per knot, ~100 px per
        unit), yet they bias exact fits: 2e-3 px training RMSE on sigma = 0
        points of a splined truth (tests/test_ba.py, 14 views). Measured on
        that data: smoothness 1 / ridge 0.1 px gave 4e-4 px there but 0.75 px
        held-out at sigma = 0.5 (over-fitting) in 6 times the time (a weakly
        held gauge); 3 / 3 px gives 0.69 px.
        """
        P = cls._prior_matrix()
        return P @ np.asarray(params, dtype=float), P.copy()


def _axis_kept(params: np.ndarray) -> np.ndarray:
    """``params`` with the correction shifted so that the optical axis lands on ``(cx, cy)``.

    The B-spline weights sum to 1, so a constant added to every knot is a
    shift of the whole image.
    """
    cls = SplinedStereographicModel
    C = params[4:].reshape(cls.NY, cls.NX, 2)
    q0, _ = cls.project(params, np.array([0.0, 0.0, 1.0]))
    C = C - (q0 - params[2:4]) / params[:2]
    return np.concatenate([params[:4], C.ravel()])


def _random_correction(f: float = 250.0, amplitude: float = 0.03, seed: int = 0) -> tuple[float, ...]:
    """A splined model with a random smooth-ish correction, axis on ``(cx, cy)`` (the generic tests)."""
    cls = SplinedStereographicModel
    C = amplitude * np.random.default_rng(seed).standard_normal((cls.NY, cls.NX, 2))
    return tuple(_axis_kept(np.concatenate([[f, f + 1.0, 512.0, 384.0], C.ravel()])).tolist())


def _smooth_correction(f: float = 250.0) -> tuple[float, ...]:
    """A splined model whose correction is a smooth field (tens of pixels), axis on ``(cx, cy)``."""
    ux, uy = np.meshgrid(*SplinedStereographicModel.knots())
    r2 = ux**2 + uy**2
    C = np.stack([0.03 * ux * r2 / (4 + r2) + 0.01 * uy**2 / (4 + r2),
                  0.03 * uy * r2 / (4 + r2) + 0.01 * ux**2 / (4 + r2)], axis=-1)
    return tuple(_axis_kept(np.concatenate([[f, f + 1.0, 512.0, 384.0], C.ravel()])).tolist())


# declared after the class: the examples are made with its own projection
SplinedStereographicModel.examples = {
    # the knot grid covers |u_x|, |u_y| <= 2 tan(60 deg): every direction to 120 deg, none past the grid's
    # corner at 135.5 deg
    "random": DomainExample(_random_correction(), 119.0, 136.0),
    "stereographic": DomainExample(_random_correction(amplitude=0.0), 119.0, 136.0),
}
# 14 views: knots without corners are set by the regulariser, the rest by the data
SplinedStereographicModel.calibration_example = CalibrationExample(_smooth_correction(), 90.0, training_views=14)
SplinedStereographicModel.family = None  # a generic model: its f is a stereographic core's, no rig's
